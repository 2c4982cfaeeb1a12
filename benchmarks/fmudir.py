"""The project's FMUs for a benchmark: ``fmus/dist``, as ``eha run`` uses it, with the stale
ones built first."""
from __future__ import annotations

import sys
from pathlib import Path


def project_fmus(fmu_dir: str | Path | None = None) -> Path:
    """``fmu_dir`` as given, else the project's FMU folder with every stale FMU rebuilt."""
    if fmu_dir:
        return Path(fmu_dir)
    from fmus.build import build_all, stale
    from scenarios.model.fmu import project_fmu_dir
    folder = project_fmu_dir()
    todo = stale(folder)
    if todo:
        print(f"building {', '.join(todo)} ...", file=sys.stderr)
        build_all(folder, names=todo)
    return folder
