"""A study's files in its output folder, the layout of ``eha run``: written only when asked.

    OUT/<case>.csv           per case (format "csv"), see :mod:`scenarios.cosim.results`
    OUT/<scenario name>.mat  one MAT-file for the study (format "mat"), see :mod:`.matfile`
    OUT/summary.json         metrics, η, metadata (:mod:`.report`), written atomically
    OUT/summary.md           the tables printed on the terminal
    OUT/<figure>.png         the declared figures (:mod:`.plots`)

:func:`scenarios.study.runner.run_study` streams the CSVs while the cases run and draws each
figure as soon as its cases are done (:class:`FigureWriter`); ``save()`` of the Python API
writes the same files afterwards from the results in memory (:func:`write_study`), byte for
byte the same CSVs (tests/test_api.py).
"""
from __future__ import annotations

import contextlib
import gc
import os
import sys
import threading
from pathlib import Path
from typing import Callable, Iterable, Mapping, Sequence

from ..cosim.results import CsvWriter, OutputError, write_json_atomic, write_text_atomic
from .report import format_tables

__all__ = ["FORMATS", "check_formats", "FigureWriter", "write_study", "summary_for",
           "mat_path"]

#: the signal file formats: one CSV per case, one MAT-file per study
FORMATS = ("csv", "mat")


def check_formats(formats: str | Iterable[str]) -> tuple[str, ...]:
    """``"csv"``, ``"mat"``, ``"csv,mat"`` or a sequence of them, as a tuple in the order of
    :data:`FORMATS`; ValueError naming what is not a format."""
    items = formats.split(",") if isinstance(formats, str) else list(formats)
    items = [str(f).strip().lower() for f in items]
    bad = [f for f in items if f not in FORMATS]
    if bad or not items:
        raise ValueError(f"format must be {' or '.join(FORMATS)} (or both, 'csv,mat'), "
                         f"got {', '.join(map(repr, bad or items)) or 'nothing'}")
    return tuple(f for f in FORMATS if f in items)


def mat_path(out_dir: Path, scenario_name: str) -> Path:
    return Path(out_dir) / f"{scenario_name}.mat"


def summary_for(summary: dict, formats: Sequence[str], structs: Mapping[str, str] | None,
                mat_file: str | None) -> dict:
    """summary.json for the files of ``formats``: each case's ``csv`` (None without the
    CSVs) and, with the MAT-file, ``mat: {file, structs}``."""
    out = dict(summary)
    out["cases"] = {n: {**c, "csv": c["csv"] if "csv" in formats else None}
                    for n, c in summary["cases"].items()}
    if "mat" in formats:
        keys = list(out)
        out["mat"] = {"file": mat_file, "structs": dict(structs or {})}
        # after the cases' keys, before the metadata (the end of the file)
        out = {k: out[k] for k in keys if k != "metadata"} | {"mat": out["mat"],
                                                               "metadata": out["metadata"]}
    return out


class FigureWriter:
    """Draws the declared figures of a run into ``out_dir``: with ``eager`` (on Linux),
    each as soon as the cases it shows are done (:meth:`case_done`), on a process forked
    from this one while the worker processes still run the other cases; the rest at
    :meth:`finish`, on up to ``parallel`` processes.

    ``selected`` are the cases of the run (a figure's other cases are "not run");
    ``data(name)`` gives a finished case's ``(columns, rows)``; ``cases`` maps every case
    name of the scenario to its :class:`~scenarios.model.case.Case`; ``note`` ends each
    figure's subtitle (the run's overrides). A thread imports matplotlib while the first
    cases run; the process that takes the cases' results does not draw (it forks), so the
    summary's wall time still ends with the last case. A process that runs other threads
    (a Jupyter kernel) is not forked (:func:`_alone`): its figures are drawn at
    :meth:`finish`. benchmarks/bench_figures.py measures the drawing on one process
    against several.
    """

    def __init__(self, figures, cases: Mapping, selected: Iterable[str], out_dir: Path,
                 data: Callable, algorithm: str | None = None, eager: bool = False,
                 note: str = ""):
        self.figures = list(figures)
        self.cases = dict(cases)
        self.selected = set(selected)
        self.out_dir = Path(out_dir)
        self.data = data
        self.algorithm = algorithm
        self.note = note                              # the subtitle's end (the overrides)
        self.status: dict[str, str] = {}
        self.drawn: dict[str, Path | None] = {}       # figure file -> path (None: no case ran)
        self._queued: set[str] = set()                # ready (drawn, being drawn or to be)
        self._todo: list = []                         # ready, not yet given to a process
        self._children: dict[int, list] = {}          # drawing process -> its figures
        self._import = None
        self._error: BaseException | None = None
        if eager and self.figures and _can_fork():
            self._import = threading.Thread(target=self._imports, name="eha-figures",
                                            daemon=True)
            self._import.start()

    def _imports(self) -> None:
        """matplotlib's import (the thread's whole work, while the first cases run): the
        processes forked to draw find it done."""
        try:
            from . import plots  # noqa: F401
            from matplotlib.backends import backend_agg  # noqa: F401
            from matplotlib.figure import Figure  # noqa: F401
        except BaseException as exc:                  # noqa: BLE001 - shown at finish
            self._error = exc

    def _ready(self, f) -> bool:
        return all(c in self.status for c in f.cases if c in self.selected)

    def _draw(self, f) -> None:
        from .plots import render_figure, save_figure
        fig = render_figure(f, self.cases, self.data, status=self.status,
                            algorithm=self.algorithm, note=self.note)
        self.drawn[f.file] = None if fig is None else save_figure(fig, self.out_dir / f.file)

    def case_done(self, name: str, status: str) -> None:
        """Case ``name`` has finished (``"ok"`` or ``"failed"``): with ``eager``, draw the
        figures it completes on a forked process (one such process at a time, once
        matplotlib is imported and no other thread runs; what waits is drawn by the next
        one or at :meth:`finish`)."""
        self.status[name] = status
        if self._import is None:
            return
        for f in self.figures:
            if f.file not in self._queued and self._ready(f):
                self._queued.add(f.file)
                self._todo.append(f)
        self._reap(block=False)
        if self._todo and not self._children and not self._import.is_alive() \
                and self._error is None and _alone():
            todo, self._todo = self._todo, []
            self._fork(todo)

    def _fork(self, figures: list) -> None:
        """Draw ``figures`` on a process forked from this one (no other thread runs now,
        :func:`_alone`): it leaves with ``os._exit`` (it calls no FMU and runs no exit-time
        destructor)."""
        for stream in (sys.stdout, sys.stderr):
            stream.flush()
        pid = os.fork()
        if pid == 0:
            gc.disable()                                     # see _gc_off
            code = 0
            try:
                for f in figures:
                    self._draw(f)
            except BaseException:                            # noqa: BLE001 - redone here
                code = 1
            finally:
                os._exit(code)
        self._children[pid] = figures

    def _reap(self, block: bool, redo: bool = True) -> None:
        """Take the drawing processes that have ended (with ``block``, all of them): with
        ``redo``, the figures of one that failed are drawn again here, where their error
        shows."""
        for pid in list(self._children):
            got, status = os.waitpid(pid, 0 if block else os.WNOHANG)
            if got == 0:
                continue
            figures = self._children.pop(pid)
            if os.waitstatus_to_exitcode(status) != 0 and redo:
                for f in figures:
                    self._draw(f)
            for f in figures:                               # those a child drew
                self.drawn.setdefault(f.file, self.out_dir / f.file)

    def close(self) -> None:
        """Wait for the import thread and the drawing processes (when the run stops on an
        error: nothing is drawn again)."""
        if self._import is not None:
            self._import.join()
            self._import = None
        self._reap(block=True, redo=False)

    def finish(self, parallel: int = 1) -> list[Path]:
        """Draw the figures not drawn yet, the costliest first (on up to ``parallel``
        processes, see :func:`_in_parallel`, beside one forked by :meth:`case_done` that
        may still draw), wait for every drawing process, remove the older file of each
        declared figure none of whose cases ran; the figures written, in the declared
        order."""
        if self._import is not None:
            self._import.join()
            self._import = None
        if self._error is not None:
            self._reap(block=True)
            raise self._error
        busy = {f.file for fs in self._children.values() for f in fs}
        left = [f for f in self.figures if f.file not in self.drawn and f.file not in busy]
        todo = [f for f in left if any(self.status.get(c) == "ok" for c in f.cases)]
        for f in left:
            if f not in todo:
                self.drawn[f.file] = None               # none of its cases ran
        _in_parallel([lambda f=f: self._draw(f) for f in todo], parallel,
                     [_figure_cost(f) for f in todo])
        for f in todo:                                  # those a child drew
            self.drawn.setdefault(f.file, self.out_dir / f.file)
        self._reap(block=True)
        for f in self.figures:
            if self.drawn.get(f.file) is None:
                (self.out_dir / f.file).unlink(missing_ok=True)
        return [p for f in self.figures if (p := self.drawn.get(f.file)) is not None]


def _figure_cost(f) -> int:
    """What drawing a figure costs, roughly (its lines and panels; measured for the paper's
    figures: a step response 0.22 s, the four sine responses 0.41 s, a gains figure of six
    panels 0.47 s)."""
    return len(f.cases) + (len(f.variables or ()) * len(f.cases) if f.kind == "gains" else 2)


@contextlib.contextmanager
def _gc_off():
    """Python's cycle collector off while figures are drawn: matplotlib makes many objects
    that it would scan again and again (about a tenth of the drawing time); the figures'
    cycles are collected once it is on again (a drawing process leaves without)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def _can_fork() -> bool:
    return sys.platform.startswith("linux") and hasattr(os, "fork")


def _alone() -> bool:
    """This process may fork now: on Linux, and no thread runs in it but this one (a child
    forked from a process with other threads, such as a Jupyter kernel's, can deadlock on a
    lock one of them held; Python 3.12 warns of it)."""
    return _can_fork() and threading.active_count() == 1


def _in_parallel(jobs: list[Callable[[], None]], parallel: int,
                 costs: Sequence[float] | None = None) -> None:
    """Run ``jobs``, on up to ``parallel`` processes forked from this one (on Linux, while
    no other thread runs, :func:`_alone`; else here, one after another): this process and
    each child take the next job not taken, the costliest first (``costs``, default the
    given order), from a pipe, until none is left; a child leaves with ``os._exit`` (it
    calls no FMU and runs no exit-time destructor). The jobs no child finished run again
    here, where their error shows."""
    n = min(parallel, len(jobs))
    if n <= 1 or not _alone() or len(jobs) > 16_000:        # the pipe holds 64 KiB
        with _gc_off():
            for job in jobs:
                job()
        return
    order = (sorted(range(len(jobs)), key=lambda i: -costs[i]) if costs is not None
             else list(range(len(jobs))))
    todo_r, todo_w = os.pipe()
    done_r, done_w = os.pipe()
    os.write(todo_w, b"".join(i.to_bytes(2, "little") for i in order))
    os.close(todo_w)

    def work(report: Callable[[int], None]) -> None:
        while len(got := os.read(todo_r, 2)) == 2:             # one job per read, atomic
            i = int.from_bytes(got, "little")
            jobs[i]()
            report(i)

    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    children = []
    for _ in range(n - 1):
        if not _alone():                                     # a thread has started since
            break
        pid = os.fork()
        if pid == 0:                                         # the child: jobs, then out
            gc.disable()                                     # see _gc_off
            code = 0
            try:
                work(lambda i: os.write(done_w, i.to_bytes(2, "little")))
            except BaseException:                            # noqa: BLE001 - redone below
                code = 1
            finally:
                os._exit(code)
        children.append(pid)
    os.close(done_w)
    done: set[int] = set()
    try:
        with _gc_off():
            work(done.add)
    finally:
        os.close(todo_r)
        for pid in children:
            os.waitpid(pid, 0)
        with os.fdopen(done_r, "rb") as f:
            got = f.read()
    done.update(int.from_bytes(got[k:k + 2], "little") for k in range(0, len(got), 2))
    for i in range(len(jobs)):
        if i not in done:
            jobs[i]()


def write_study(out_dir: Path, summary: dict, results: Mapping, *, scenario,
                formats: Sequence[str] = ("csv",), csv_written: bool = False,
                figures: FigureWriter | None = None, parallel: int = 1) -> list[Path]:
    """Write a study's files into ``out_dir``; the figures written.

    ``results`` maps each case that ran to its :class:`~scenarios.cosim.master.RunResult`;
    ``csv_written``: the CSVs were streamed while the cases ran (else they are written
    here, from ``results``). ``figures`` draws the rest of the figures (None: no plots).
    :class:`~scenarios.cosim.results.OutputError` if ``out_dir`` cannot be made.
    """
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(out_dir, exc) from None
    if "csv" in formats and not csv_written:
        for name, res in results.items():
            with CsvWriter(out_dir / f"{name}.csv", res.columns) as w:
                w.write(res.data)
    structs, mat_file = None, None
    if "mat" in formats:
        from .matfile import write_mat
        from .plots import column_units
        path = mat_path(out_dir, scenario.name)
        signals = {}
        for name in summary["cases"]:
            res = results.get(name)
            signals[name] = ((res.columns, res.data, column_units(res.case, res.columns))
                             if res is not None else (None, None, {}))
        structs = write_mat(path, summary, signals)
        mat_file = path.name
    shown = summary_for(summary, formats, structs, mat_file)
    write_json_atomic(out_dir / "summary.json", shown)
    write_text_atomic(out_dir / "summary.md", format_tables(shown, markdown=True))
    return figures.finish(parallel) if figures is not None else []
