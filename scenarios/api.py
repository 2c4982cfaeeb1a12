"""The toolkit's Python API, for scripts and notebooks: load a scenario, run its cases in
memory, and get their signals, metrics, tables and figures; files only when asked.

    import scenarios

    study = scenarios.load("scenarios/paper.toml")      # builds missing or stale FMUs
    study.cases                                          # {"step-PID": {"signal": ..., ...}, ...}
    run = study.run(["sine-FLFC"], overrides={"plant.m_p": 24.0, "plant.alpha": 0.0})
    res = run["sine-FLFC"]
    res["time"], res["plant.x"], res.units["plant.x"], res.metrics, res.status
    run.figures()                                        # {"fig11_sine_all.png": Figure, ...}
    run.save("results/what-if", format="mat")            # the layout of `eha run`

Everything that is wrong with the input (the scenario file, an override, a case name, a
master) raises :class:`ScenarioError`, whose ``problems`` list every problem as
``file: key: what is wrong``. A case that fails while it runs does not raise: its result
has ``status == "failed"`` and the FMU's message in ``error``, and the other cases run.
``eha run`` is this API (:meth:`Study.run` with an output folder). docs/api.md is the
guide.
"""
from __future__ import annotations

import dataclasses
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Iterable, Iterator, TextIO

import numpy as np

from .cosim.results import OutputError
from .model.case import ALGORITHMS, Case
from .scenariofile.loader import Scenario, ScenarioError

__all__ = ["load", "Study", "StudyResult", "CaseResult", "ScenarioError", "OutputError",
           "builder"]


def builder(fmu_dir: Path, build: bool = True, stream: TextIO | None = sys.stderr):
    """The loader's ``prepare`` hook: build the missing or stale project FMUs it names into
    ``fmu_dir`` (nothing when ``build`` is False), saying so on ``stream``."""

    def prepare(names: list[str]) -> None:
        if not build:
            return
        from fmus.build import build_all, stale
        todo = stale(fmu_dir, names)
        if todo:
            say = (lambda m: print(m, file=stream)) if stream is not None else (lambda m: None)
            say(f"Building {len(todo)} FMU{'s' if len(todo) != 1 else ''} "
                f"({', '.join(todo)}) into {fmu_dir}/ ...")
            build_all(fmu_dir, names=todo, progress=lambda m: say("  " + m))
    return prepare


def load(path: str | Path, *, fmu_dir: str | Path | None = None, build: bool = True,
         stream: TextIO | None = sys.stderr) -> "Study":
    """Read and check a scenario file (TOML) and expand its study into cases.

    Parameters
    ----------
    path : str or Path
        The scenario file, e.g. ``"scenarios/paper.toml"``.
    fmu_dir : str or Path, optional
        The folder of the project FMUs (default: ``fmus/dist/`` of the project).
    build : bool, default True
        Build the project FMUs the scenario uses that are missing or older than their
        source, as ``eha run`` does.
    stream : text stream or None, default ``sys.stderr``
        Where the build says what it builds; None: silent.

    Returns
    -------
    Study

    Raises
    ------
    ScenarioError
        With every problem of the file, each as ``file: key: what is wrong``.
    """
    from .model.fmu import project_fmu_dir
    from .scenariofile.loader import load_scenario

    folder = Path(fmu_dir) if fmu_dir is not None else project_fmu_dir()
    scenario = load_scenario(path, fmu_dir=folder, prepare=builder(folder, build, stream))
    return Study(scenario)


class Study:
    """A loaded scenario: its cases, and runs of them (:meth:`run`, :meth:`run_case`).

    Parameters
    ----------
    scenario : Scenario
        From :func:`scenarios.scenariofile.loader.load_scenario` (or an SSP archive's, as
        ``eha run x.ssp`` gives it); :func:`load` is the usual way to get a Study.
    """

    def __init__(self, scenario: Scenario):
        self.scenario = scenario

    @property
    def name(self) -> str:
        """The scenario's name (the default output folder is ``results/<name>/``)."""
        return self.scenario.name

    @property
    def path(self) -> Path:
        return self.scenario.path

    @property
    def description(self) -> str:
        return self.scenario.description

    @property
    def cases(self) -> dict[str, dict[str, str]]:
        """Every case's name and its factors' levels, in the scenario's order:
        ``{"step-PID": {"signal": "step", "controller": "PID"}, ...}``."""
        return {c.name: dict(c.factors) for c in self.scenario.cases}

    @property
    def factors(self) -> dict[str, list[str]]:
        """The study's factors and their levels: ``{"signal": ["step", "sine"], ...}``."""
        return {f: list(levels) for f, levels in self.scenario.factors.items()}

    def case(self, name: str) -> Case:
        """The resolved case ``name`` (its components, parameters, experiment, metrics)."""
        for c in self.scenario.cases:
            if c.name == name:
                return c
        raise ScenarioError([self._unknown([name])])

    def __repr__(self) -> str:
        return f"<Study {self.name!r}: {len(self.scenario.cases)} cases from {self.path}>"

    # ------------------------------------------------------------------ running

    def run(self, cases: str | Iterable[str] | None = None, *,
            overrides: Mapping[str, Any] | None = None, master: str | None = None,
            tolerance: float | None = None, step: float | None = None, jobs: int = 1,
            out: str | Path | None = None, format: str | Iterable[str] = "csv",
            plots: bool = True, stream: TextIO | None = None, lock: bool = True,
            kernel: str | None = None) -> "StudyResult":
        """Run cases of the study; every result stays in memory.

        Parameters
        ----------
        cases : str, list of str or None
            The cases to run (default: all), by name.
        overrides : dict, optional
            Start values for every case run, ``{"component.variable": value}``: a
            parameter (``"plant.m_p": 24.0``) or an input that is not connected; the
            scenario file is not changed.
        master : {"gauss-seidel", "jacobi"}, optional
            The master algorithm of every case (default: each case's own).
        tolerance : float, optional
            The experiment tolerance (passed to ``fmi2SetupExperiment``; the plant
            integrates at it), in (0, 1).
        step : float, optional
            The communication step [s]; ``stop - start`` must be a whole number of steps.
        jobs : int, default 1
            Worker processes running the cases; 1 runs them in this process. Every worker
            imports the main script again, so with jobs > 1 a script must run its cases
            under ``if __name__ == "__main__":``.
        out : str or Path, optional
            Also write the files of ``eha run`` into this folder while running (see
            :meth:`StudyResult.save` for writing them afterwards).
        format : "csv", "mat" or both ("csv,mat"), default "csv"
            The signal files written into ``out``: one CSV per case, one MAT-file.
        plots : bool, default True
            Draw the figures into ``out``.
        stream : text stream, optional
            Progress lines (``sys.stderr`` as in ``eha run``); default silent.
        lock : bool, default True
            Hold ``out/.eha.lock`` while writing (``eha run`` holds it itself).
        kernel : str, optional
            The plant kernel's name for the header line and the metadata (default: the
            one ``EHA_KERNEL`` selects).

        Returns
        -------
        StudyResult

        Raises
        ------
        ScenarioError
            An unknown case, override, master, tolerance or step: every problem, each as
            ``file: key: what is wrong``; nothing runs.
        OutputError
            ``out`` cannot be written (full, read-only).
        """
        from .study.output import check_formats
        from .study.runner import run_study

        names = self._selected(cases)
        try:
            formats = check_formats(format)
        except ValueError as exc:
            raise ScenarioError([f"{self.path}: format: {exc}"]) from None
        scenario = self._with(names, overrides, master, tolerance, step)
        meta = {"overrides": dict(overrides)} if overrides else None

        def go():
            return run_study(scenario, out, algorithm=master, stream=stream, plots=plots,
                             only=names, jobs=jobs, kernel=kernel, formats=formats,
                             metadata=meta)
        return StudyResult(_locked(out, go) if lock and out is not None else go(), self)

    def run_case(self, name: str, **options) -> "CaseResult":
        """Run one case in memory: :meth:`run` with ``cases=name``, the same keywords;
        its :class:`CaseResult`."""
        return self.run([name], **options)[name]

    # ------------------------------------------------------------------ checks

    def _unknown(self, names: list[str]) -> str:
        known = ", ".join(c.name for c in self.scenario.cases)
        return (f"{self.path}: cases: unknown case{'s' if len(names) > 1 else ''} "
                f"{', '.join(map(repr, names))} (cases: {known})")

    def _selected(self, cases) -> list[str] | None:
        if cases is None:
            return None
        names = [cases] if isinstance(cases, str) else list(cases)
        known = {c.name for c in self.scenario.cases}
        unknown = [n for n in names if n not in known]
        if unknown:
            raise ScenarioError([self._unknown(unknown)])
        return list(dict.fromkeys(names))

    def _with(self, names, overrides, master, tolerance, step) -> Scenario:
        """The scenario whose selected cases carry the overrides; ScenarioError listing
        every problem of them."""
        from .model import check
        from .scenariofile.loader import Problems, value_problem

        probs = Problems(self.path)
        if master is not None and master not in ALGORITHMS:
            probs.add("master", f"must be {' or '.join(map(repr, ALGORITHMS))}, got {master!r}")
        changed = []
        for case in self.scenario.cases:
            if names is not None and case.name not in names:
                changed.append(case)
                continue
            comps = dict(case.components)
            for key, value in (overrides or {}).items():
                where = f"overrides[{key!r}]"
                comp, _, var = str(key).partition(".")
                v, found = check.variable_of({n: c.fmu for n, c in comps.items()}, comp,
                                             var, ())
                for _, message in found:
                    probs.add(where, message)
                if v is None:
                    continue
                if isinstance(value, np.generic):
                    value = value.item()
                table = {"parameter": "parameters", "input": "inputs"}.get(v.causality)
                if table is None:
                    article = "an" if v.causality[:1] in "aeiou" else "a"
                    probs.add(where, f"{key} is {article} {v.causality}: only a parameter or "
                                     "an input that is not connected can be set")
                    continue
                feeds = [str(c) for c in case.connections if (c.dst, c.dst_var) == (comp, var)]
                if feeds:
                    probs.add(where, f"input {key} is connected ({feeds[0]}): it cannot also "
                                     "be given a value")
                    continue
                bad = [m for _, m in check.settable_problems(comp, table, v)]
                bad += [m for m in [value_problem(v, value)] if m is not None]
                for message in bad:
                    probs.add(where, message)
                if bad:
                    continue
                c = comps[comp]
                comps[comp] = dataclasses.replace(
                    c, **{table: {**getattr(c, table), var: value}})
            exp = case.experiment
            for key, new in (("step", step), ("tolerance", tolerance)):
                if new is None:
                    continue
                try:
                    exp = dataclasses.replace(exp, **{key: new})      # checked on creation
                except (ValueError, TypeError) as exc:
                    probs.add(key, str(exc))
            for c in comps.values():
                for _, message in check.every_problems(c.name, c.every, exp):
                    probs.add("step", f"component {c.name}: {message}")
            changed.append(dataclasses.replace(case, components=comps, experiment=exp))
        if probs:
            raise ScenarioError(probs.items)
        return dataclasses.replace(self.scenario, cases=changed)


def _locked(out, go):
    from .model.lock import OutputLock
    with OutputLock(Path(out)):
        return go()


class CaseResult:
    """One case's outcome: its recorded signals, their units, its metrics and its status.

    ``result["plant.x"]`` is a signal (a numpy array, SI units), ``result["time"]`` the
    communication points; ``result.data`` is all of them as one numpy structured array
    (one field per column, the names of the CSV header).

    Attributes
    ----------
    name : str
    factors : dict
        The case's levels, e.g. ``{"signal": "sine", "controller": "FLFC"}``.
    status : {"ok", "failed"}
    error : str or None
        Why the case failed (the FMU's message).
    metrics : dict
        ``max_abs_error_m``, ``rms_error_m``, ... as in summary.json (SI units, NaN where a
        metric does not exist); empty for a failed case or one without metrics.
    columns : list of str
        ``"time"`` and the recorded ``"component.variable"`` names.
    units : dict
        Each column's SI unit from the FMUs' model descriptions (``"m"``, ``"Pa"``, ``"s"``;
        ``""`` where the model description gives none).
    data : numpy structured array or None
        The recorded rows (None for a failed case).
    algorithm : str
        The master algorithm it ran with.
    coupling_delay : dict
        For LFC/FLFC components, the ``coupling_delay`` they ran with.
    warnings : list of str
    wall_time_s, simulated_time_s, real_time_factor : float
    case : Case
        The case as it ran (with the overrides).
    """

    def __init__(self, outcome, run_result, case: Case):
        self.name = outcome.name
        self.factors = dict(outcome.factors)
        self.status = outcome.status
        self.error = outcome.error
        self.metrics = dict(outcome.metrics)
        self.warnings = list(outcome.warnings)
        self.algorithm = outcome.algorithm or case.algorithm
        self.coupling_delay = dict(outcome.coupling_delay)
        self.wall_time_s = outcome.wall_time_s
        self.simulated_time_s = outcome.simulated_time_s
        self.case = run_result.case if run_result is not None else case
        from .study.plots import column_units
        self.columns = list(run_result.columns) if run_result is not None \
            else ["time"] + case.record_columns
        self.units = column_units(self.case, self.columns)
        self._rows = run_result.data if run_result is not None else None
        self.data = None
        if self._rows is not None:
            dtype = np.dtype([(c, np.float64) for c in self.columns])
            self.data = np.ascontiguousarray(self._rows, dtype=np.float64).view(dtype).reshape(-1)

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.simulated_time_s / self.wall_time_s if self.wall_time_s > 0 else float("nan")

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def __getitem__(self, column: str) -> np.ndarray:
        if self.data is None:
            raise KeyError(f"case {self.name} failed, it has no signals: {self.error}")
        if column not in self.columns:
            raise KeyError(f"{column!r} is not recorded in case {self.name} "
                           f"(recorded: {', '.join(self.columns)})")
        return self.data[column]

    def __contains__(self, column: object) -> bool:
        return self.data is not None and column in self.columns

    def to_pandas(self):
        """The signals as a :class:`pandas.DataFrame` (one column per signal, ``"time"``
        first; ``df.attrs["units"]`` holds the units). Needs pandas, which the toolkit does
        not depend on."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("to_pandas() needs pandas, which eha-cosim does not install: "
                              "pip install pandas") from None
        if self.data is None:
            raise KeyError(f"case {self.name} failed, it has no signals: {self.error}")
        df = pd.DataFrame({c: self.data[c] for c in self.columns})
        df.attrs["units"] = dict(self.units)
        return df

    def __repr__(self) -> str:
        if self.status != "ok":
            return f"<CaseResult {self.name}: failed: {(self.error or '').splitlines()[0]}>"
        m = self.metrics.get("max_abs_error_m")
        return (f"<CaseResult {self.name}: ok, {len(self.data)} rows x {len(self.columns)} "
                f"columns" + (f", max |e| {m:.4g} m" if m is not None else "") + ">")


class StudyResult(Mapping):
    """The outcome of :meth:`Study.run`: a mapping of case name to :class:`CaseResult` (in
    the scenario's order), the summary, the comparison table and the figures.

    Attributes
    ----------
    summary : dict
        The content of summary.json.
    out_dir : Path or None
        Where the run wrote its files (None: in memory only).
    figure_files : list of Path
        The figures the run wrote into ``out_dir``.
    """

    def __init__(self, run, study: Study):
        self._run = run
        self.study = study
        self.summary = run.summary
        self.out_dir = run.out_dir
        self.figure_files = list(run.figures)
        by_name = {c.name: c for c in run.scenario.cases}
        self.cases = {n: CaseResult(o, run.results.get(n), by_name[n])
                      for n, o in run.outcomes.items()}

    def __getitem__(self, name: str) -> CaseResult:
        try:
            return self.cases[name]
        except KeyError:
            raise KeyError(f"{name!r} did not run (ran: {', '.join(self.cases)})") from None

    def __iter__(self) -> Iterator[str]:
        return iter(self.cases)

    def __len__(self) -> int:
        return len(self.cases)

    @property
    def failed(self) -> list[str]:
        """The names of the cases that failed."""
        return [n for n, c in self.cases.items() if c.status != "ok"]

    @property
    def eta_pct(self) -> dict[str, float]:
        """The performance ratios ``η = (1 − e_a/e_b)·100 %`` of the compared pairs."""
        return dict(self.summary.get("eta_pct", {}))

    @property
    def comparison(self) -> dict | None:
        """The paper's comparison (Table 3) as data: the errors per level and the η rows
        beside the published values (:func:`scenarios.study.report.comparison`); None when
        the study compares nothing."""
        from .study.report import comparison
        return comparison(self.summary)

    @property
    def tables(self) -> str:
        """The tables ``eha run`` prints (comparison, η, steps, runs) as text."""
        return self._run.tables

    @property
    def markdown(self) -> str:
        """The same tables in Markdown (summary.md)."""
        from .study.report import format_tables
        return format_tables(self.summary, markdown=True)

    def _data(self, name: str):
        r = self._run.results.get(name)
        return (r.columns, r.data) if r is not None else None

    def figures(self, pyplot: bool = True) -> dict:
        """The study's declared figures that have a case that ran, as matplotlib figures
        (by file name: ``{"fig11_sine_all.png": Figure, ...}``), drawn from the results in
        memory. With ``pyplot`` (default) they are pyplot's: ``plt.show()`` shows them
        (in a notebook they show as cell output) and ``plt.close(fig)`` frees them; else
        plain figures that belong to no backend. ``fig.savefig(path)`` writes one. The
        subtitle names the run's overrides."""
        from .study.plots import overrides_note, render_figure
        status = {n: c.status for n, c in self.cases.items()}
        note = overrides_note(self.summary["metadata"].get("overrides"))
        cases = {c.name: c for c in self._run.scenario.cases}
        out = {}
        for f in self._run.scenario.figures:
            fig = render_figure(f, cases, self._data, status=status,
                                algorithm=self._run.algorithm, pyplot=pyplot, note=note)
            if fig is not None:
                out[f.file] = fig
        return out

    def save(self, out: str | Path, *, format: str | Iterable[str] = "csv",
             plots: bool = True, lock: bool = True) -> list[Path]:
        """Write the files of ``eha run`` into ``out``: per case ``<case>.csv`` (format
        ``"csv"``) and/or one ``<scenario>.mat`` (``"mat"``, or both: ``"csv,mat"``),
        summary.json, summary.md and (``plots``) the figures. The CSVs are those ``eha
        run`` writes, byte for byte. Returns the files written.

        Raises
        ------
        ScenarioError
            An unknown format.
        OutputError
            ``out`` cannot be written.
        """
        from .study.output import FigureWriter, check_formats, mat_path, write_study
        from .study.plots import overrides_note
        try:
            formats = check_formats(format)
        except ValueError as exc:
            raise ScenarioError([f"{self.study.path}: format: {exc}"]) from None
        out = Path(out)
        run = self._run

        def go() -> list[Path]:
            figs = None
            if plots and run.scenario.figures:
                figs = FigureWriter(run.scenario.figures, {c.name: c for c in run.scenario.cases},
                                    run.outcomes, out, self._data, run.algorithm,
                                    note=overrides_note(self.summary["metadata"].get("overrides")))
                for n, o in run.outcomes.items():
                    figs.case_done(n, o.status)
            drawn = write_study(out, self.summary, run.results, scenario=run.scenario,
                                formats=formats, figures=figs)
            files = [out / f"{n}.csv" for n in run.results] if "csv" in formats else []
            if "mat" in formats:
                files.append(mat_path(out, run.scenario.name))
            return files + [out / "summary.json", out / "summary.md"] + drawn
        return _locked(out, go) if lock else go()

    def __repr__(self) -> str:
        failed = self.failed
        return (f"<StudyResult {self.summary['scenario']}: {len(self)} case"
                f"{'s' if len(self) != 1 else ''}, "
                + (f"{len(failed)} failed>" if failed else "all ok>"))
