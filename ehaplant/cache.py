"""The project's cache folder, and the small C sources compiled into it once per machine.

:func:`cache_root` is the folder (``$XDG_CACHE_HOME/eha-cosim``, default
``~/.cache/eha-cosim``); :func:`cached_library` compiles a C source there with the system C
compiler (:func:`compiler`) the first time it is asked for, under a file name that carries
the hash of the source, the compiler and the flags, and loads it on every later call. The
plant's C kernel (:mod:`ehaplant.ckernel`) and the master's C loop
(:mod:`scenarios.cosim.cloop`) are compiled this way; the FMU build takes the kernel's
library from here too. Standard library only (an FMU carries this module).
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TypeVar

__all__ = ["cache_root", "compiler", "compile_shared", "cached_library"]

T = TypeVar("T")
_temporary: dict[str, Path] = {}      # key -> a library compiled outside the cache folder


def cache_root() -> Path:
    """The project's cache folder: ``$XDG_CACHE_HOME/eha-cosim`` (an absolute
    ``XDG_CACHE_HOME``; a relative one is ignored, as the XDG specification says), else
    ``~/.cache/eha-cosim``. What is cached there is named by the hash of what made it."""
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    return (Path(xdg) if os.path.isabs(xdg) else Path.home() / ".cache") / "eha-cosim"


def compiler() -> str | None:
    """The system C compiler: ``$CC``, else ``cc``, ``gcc`` or ``clang`` on ``PATH`` (its full
    path), else ``None``."""
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def compile_shared(source: Path, target: Path, flag_sets: Sequence[Sequence[str]],
                   cc: str | None = None, libs: Sequence[str] = ("-lm",)) -> Path:
    """Compile ``source`` into the shared library ``target`` with the first of ``flag_sets``
    that compiles, atomically (a concurrent process loads either copy); a
    :class:`RuntimeError` naming the source and the compiler's last messages if none does
    or there is no compiler."""
    cc = cc or compiler()
    if cc is None:
        raise RuntimeError(f"no C compiler ($CC, cc, gcc or clang) to build {source}")
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.stem}-", suffix=".so")
    os.close(fd)
    try:
        for flags in flag_sets:
            proc = subprocess.run([cc, *flags, "-o", tmp, str(source), *libs],
                                  capture_output=True, text=True, timeout=120)
            if proc.returncode == 0:
                break
        else:
            raise RuntimeError(f"compiling {source} failed:\n{proc.stderr[-2000:]}")
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target


def cached_library(source: Path, stem: str, flag_sets: Sequence[Sequence[str]],
                   load: Callable[[str], T]) -> T | None:
    """``load(path)`` of ``source`` compiled for this machine: ``<cache>/<stem>-<hash>.so``,
    compiled there the first time (:func:`compile_shared`); where the cache folder cannot be
    written (or its copy does not load), a copy compiled into a temporary folder, once per
    process. ``None`` without a compiler or when compiling or loading fails."""
    cc = compiler()
    if cc is None or not Path(source).is_file():
        return None
    key = hashlib.sha256(Path(source).read_bytes() + b"\0" + cc.encode() + b"\0"
                         + "\0".join(" ".join(f) for f in flag_sets).encode()).hexdigest()[:16]
    for folder in (cache_root(), None):
        try:
            if folder is None:
                target = _temporary.get(key)
                if target is None or not target.is_file():
                    target = Path(tempfile.mkdtemp(prefix=f"eha-{stem}-")) / f"{stem}-{key}.so"
                    compile_shared(source, target, flag_sets, cc)
                    _temporary[key] = target
            else:
                target = folder / f"{stem}-{key}.so"
                if not target.is_file():
                    compile_shared(source, target, flag_sets, cc)
            return load(str(target))
        except (OSError, RuntimeError, subprocess.SubprocessError):
            continue
    return None
