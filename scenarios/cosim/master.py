"""The co-simulation master: runs one scenario case on fmpy's low-level FMI 2.0 API.

Semantics (docs/spec.md section 5)
--------------------------
The communication grid is ``t_k = start + k·h`` (computed, never summed),
k = 0…N. After initialisation every component's outputs are read: they are
the outputs at t_0. One *macro step* advances every component from t_k to
t_{k+1}; the outputs a component shows after its step are its outputs at
t_{k+1}.

**Gauss–Seidel** (the paper's loop; order e.g. controller → plant → reference):
the components step one after the other in the given order, and each reads its
inputs just before its own step. A component therefore sees the *new* outputs
(at t_{k+1}) of the components before it in the order and the *old* outputs
(at t_k) of the components after it. With controller → plant → reference the
controller samples yd(t_k) and the plant at t_k and computes its command u_k;
the plant then integrates [t_k, t_{k+1}] with u_k; the reference moves on to
t_{k+1}. The loop has no artificial delay beyond the controller's sampling.

**Jacobi**: all components read their inputs from the outputs at t_k, then all
step (the order is irrelevant; they could run in parallel). A component that
consumes the held output of a sampled component (the plant consuming the
controller's command) now gets the command computed at the *previous* step:
the plant integrates [t_k, t_{k+1}] with u_{k-1}. That is exactly one extra
communication step of delay in the loop (as with Simulink's FMU block).
Outputs that depend on the state only are unchanged; the first step uses the
controller's initial output.

**Multi-rate**: a component with ``every = n`` steps only at k ≡ 0 (mod n),
over [t_k, t_{k+n}], reading its inputs then; its outputs are held in between.

**Coupling delay** (spec 5.6): a component with an Integer parameter
``coupling_delay`` (LFC, FLFC) that the scenario does not set gets the delay this
plan adds to its output: 0 when its consumer in the loop reads the new output
(Gauss–Seidel, controller first), else 1 (:mod:`scenarios.model.coupling`). The
value used is ``RunResult.coupling_delay``.

Each CSV row k holds t_k and the outputs every component shows at t_k (for a
sampled controller: the command it held over [t_{k-1}, t_k]; row 0 holds the
outputs after initialisation).

Speed
-----
The master binds the FMUs' C functions directly (no per-call conversions of
fmpy's convenience wrappers), reads each component's outputs with one
``fmi2GetReal`` per step straight into a row of a preallocated buffer, and
passes inputs to ``fmi2SetReal`` as pointers into that buffer, laid out so that
a component's inputs are contiguous whenever possible (no copying). The inner
loop runs in C (``cloop.c``, compiled on first use, see :mod:`.cloop`): a list of
operations built from the plan (:func:`_loop_ops`), one ctypes call per chunk of
steps; it stops right after any call that returns a status other than OK or after
which an error was logged, and this module handles that exactly as its Python
loop does. Without a C compiler (or with ``EHA_MASTER_LOOP=python``) the inner
loop is generated Python source, specialised to the case: no loops over
components, no dictionary look-ups, one status test per call; the same calls
and results (tests/test_master.py compares them). The CSV is written a chunk of
rows at a time and flushed after each chunk.

Errors: any FMI status worse than warning raises :class:`FmiError` naming the
component, the FMI function, the communication time and the FMU's last log
messages; every instance is terminated and freed whatever happens.
"""
from __future__ import annotations

import atexit
import ctypes
import gc
import itertools
import os
import shutil
import sys
import time as _time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..model.case import ALGORITHMS, Case, Component
from ..model.coupling import with_coupling_delay

__all__ = ["FmiError", "RunResult", "run_case", "CHUNK", "quick_exit"]


def quick_exit(code: int):
    """End the process with ``code`` after Python's own clean-up (the ``atexit`` handlers,
    flushed streams) but without the C libraries' exit-time destructors.

    Why: PythonFMU 0.7's binary releases its Python state twice when the process exits
    with it loaded (its static ``pyState`` is destroyed, then its ELF destructor assigns to
    it); the damaged heap then aborts a later free of the exit-time clean-up (glibc's
    "corrupted double-linked list" in numpy's bundled libgfortran). The native shim of our
    FMUs prevents it (``fmus/native/shim.c``, checked under valgrind by
    ``tests/test_fmu_fastpath.py``); FMUs with the stock binary (the fallback build, other
    PythonFMU FMUs) still have it, so the project's own processes leave this way anyway.
    Every file the project writes is closed (and fsynced where it is written atomically)
    before this is called.
    """
    try:
        atexit._run_exitfuncs()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # noqa: BLE001 - a closed pipe: nothing more to say
                pass
        os._exit(code)

CHUNK = 500          # rows per buffer chunk: the CSV is flushed after each chunk
_STATUS = ["OK", "Warning", "Discard", "Error", "Fatal", "Pending"]
_LOG_KEEP = 20


class FmiError(RuntimeError):
    """An FMI call failed: the component, the function, the time and the FMU's log."""

    def __init__(self, component: str, model: str, function: str, status: int | None,
                 time: float | None, log: list[str], detail: str = ""):
        self.component, self.model, self.function = component, model, function
        self.status, self.time, self.log = status, time, list(log)
        label = _STATUS[status] if status is not None and 0 <= status < len(_STATUS) else status
        at = f" at t = {time!r} s" if time is not None else ""
        msg = f"{component} ({model}): {function} failed{at}"
        if status is not None:
            msg += f" with status {label}"
        if detail:
            msg += f": {detail}"
        if self.log:
            msg += "\n  FMU log: " + "\n           ".join(self.log[-5:])
        super().__init__(msg)


@dataclass
class RunResult:
    """What a run produced: the recorded columns, timing and the FMUs' identities."""

    case: Case
    algorithm: str
    columns: list[str]                 # "time" then "component.variable"
    data: np.ndarray | None            # rows × columns (None unless keep=True)
    steps: int
    wall_time_s: float                 # whole run, instantiation to free
    loop_time_s: float                 # the stepping loop alone
    guids: dict[str, str]              # component -> GUID
    warnings: list[str] = field(default_factory=list)
    loop_cpu_s: float = float("nan")   # CPU time of the stepping loop (robust under load)
    #: component -> the coupling_delay it ran with (scenario's value, else the plan's; 5.6)
    coupling_delay: dict[str, int] = field(default_factory=dict)
    #: which loop made the FMI calls: "c" (scenarios/cosim/cloop.c) or "python" (generated)
    loop: str = "python"

    @property
    def simulated_time_s(self) -> float:
        return self.steps * self.case.experiment.step

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second (> 1: faster than real time)."""
        return self.simulated_time_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")

    def column(self, name: str) -> np.ndarray:
        return self.data[:, self.columns.index(name)]


# ----------------------------------------------------------------------------- FMU files

_UNZIPPED: dict[str, str] = {}


def _unzip(path: Path) -> str:
    """Extract an FMU once per process (per content: copies of one FMU share one folder).

    Sharing the folder means a process loads each FMU binary once, whatever
    the path it was given under (an FMU extracted from an ``.ssp``, a
    compatibility package's copy): every PythonFMU binary loaded adds its own
    interpreter state, torn down when the process exits.
    Every entry is checked first (:func:`scenarios.model.archive.safe_extract`): an
    entry outside the archive's root, an absolute path or a link raises
    :class:`scenarios.model.archive.ArchiveError` naming the archive and the entry,
    and nothing is extracted.
    """
    import hashlib

    from ..model.archive import extraction_folder, safe_extract

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    key = h.hexdigest()
    d = _UNZIPPED.get(key)
    if d is None:
        d = str(extraction_folder(f"eha-{path.stem}-"))     # under this run's parent folder
        try:
            safe_extract(path, d)
        except BaseException:
            shutil.rmtree(d, True)
            raise
        atexit.register(shutil.rmtree, d, True)
        _UNZIPPED[key] = d
    return d


class _Log:
    """The logger callback: keeps the last messages of every instance."""

    def __init__(self):
        from fmpy import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
        self.messages: dict[str, deque] = {}
        self.sinks: dict[str, list] = {}        # instance name -> list of (status, text)
        self.warnings: list[str] = []
        self.errors: dict[str, list[str]] = {}
        self.flag = ctypes.c_int(0)             # 1 once an error is logged (the C loop reads it)
        self.callbacks = fmi2CallbackFunctions()
        self._logger = fmi2CallbackLoggerTYPE(self._log)      # keep a reference
        self.callbacks.logger = self._logger
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy              # formats printf arguments
            addLoggerProxy(ctypes.byref(self.callbacks))
        except Exception:                                       # pragma: no cover
            pass

    def _log(self, env, instance, status, category, message):
        try:
            name = instance.decode("utf-8", "replace") if instance else "?"
            text = message.decode("utf-8", "replace") if message else ""
            label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
            line = f"[{label}] {text}"
            sink = self.sinks.get(name)
            if sink is not None:
                sink.append((status, text))
            self.messages.setdefault(name, deque(maxlen=_LOG_KEEP)).append(line)
            if status == 1:
                self.warnings.append(f"{name}: {text}")
            elif status >= 3:
                # pythonfmu 0.7 cannot return fmi2Error from calls other than
                # do-step: they log at Error and return OK, so the log is checked
                self.errors.setdefault(name, []).append(line)
                self.flag.value = 1
        except Exception:                                       # never raise into C
            pass

    def last(self, instance: str) -> list[str]:
        return list(self.messages.get(instance, ()))

    def clear(self) -> None:
        self.messages.clear()
        self.warnings = []              # a new list: an earlier RunResult keeps its own
        # in place: the generated loop holds ``errors`` and tests it after every call
        self.errors.clear()
        self.flag.value = 0


_LOGGER: _Log | None = None


def _logger() -> _Log:
    """The process-wide logger. pythonfmu keeps the callbacks of an earlier instance
    after fmi2FreeInstance (a fresh callbacks struct per run crashes the next
    fmi2Instantiate once the old one is garbage-collected), so they live as long
    as the process."""
    global _LOGGER
    if _LOGGER is None:
        _LOGGER = _Log()
    _LOGGER.clear()
    return _LOGGER


def subscribe(instance_name: str, sink: list) -> None:
    """Append every later log message of ``instance_name`` to ``sink`` as (status, text)."""
    shared_callbacks()
    _LOGGER.sinks[instance_name] = sink


def shared_callbacks():
    """The process-wide FMI callbacks struct, for any code that instantiates FMUs.

    One struct for the process, because PythonFMU 0.7 keeps the callbacks of the
    first instance in a process for every later one; its variadic logger goes through fmpy's C proxy (a plain ctypes
    callback called variadically corrupted the host's heap now and then).
    Free such instances with ``fmi2FreeInstance``; the library can stay loaded.
    """
    global _LOGGER
    if _LOGGER is None:
        _LOGGER = _Log()
    return _LOGGER.callbacks


class _Instance:
    """One instantiated FMU with its C functions bound for the fast loop."""

    def __init__(self, comp: Component, log: _Log, index: int):
        from fmpy.fmi2 import FMU2Slave

        self.comp = comp
        self.name = comp.name
        self.model = comp.fmu.model_name
        self.log = log
        from ..model.archive import ArchiveError
        try:
            self.unzipdir = _unzip(comp.fmu.path)
        except ArchiveError as exc:
            raise FmiError(self.name, self.model, "extracting the FMU", None, None, [],
                           str(exc)) from None
        self.fmu = FMU2Slave(guid=comp.fmu.guid, unzipDirectory=self.unzipdir,
                             modelIdentifier=comp.fmu.model_identifier, instanceName=comp.name)
        self.initialized = False
        self.fatal = False          # after fmi2Fatal the standard allows no further call
        self.c = None
        dll = self.fmu.dll
        self.set_real = dll["fmi2SetReal"]
        self.get_real = dll["fmi2GetReal"]
        self.do_step = dll["fmi2DoStep"]
        for f in (self.set_real, self.get_real):
            f.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p]
            f.restype = ctypes.c_int
        self.do_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
        self.do_step.restype = ctypes.c_int

    def call(self, function: str, fn: Callable, *args, time=None):
        """Call an fmpy wrapper, turning its failure into an :class:`FmiError`."""
        try:
            result = fn(*args)
        except FmiError:
            raise
        except Exception as exc:
            status = getattr(exc, "status", None)
            if status == 4:
                self.fatal = True
            raise FmiError(self.name, self.model, function, status, time,
                           self.log.last(self.name),
                           "" if status is not None else str(exc)) from None
        self.check_log(function, time)
        return result

    def check_log(self, function: str, time) -> None:
        """Raise if the FMU logged an error (pythonfmu reports errors only in its log)."""
        errors = self.log.errors.pop(self.name, None)
        if errors:
            raise FmiError(self.name, self.model, function, None, time, self.log.last(self.name),
                           "the FMU logged an error")

    def setup(self, case: Case) -> None:
        e = case.experiment
        f = self.fmu
        self.call("fmi2Instantiate", f.instantiate, False, self.log.callbacks, True)
        self.c = f.component
        self.call("fmi2SetupExperiment", f.setupExperiment, e.tolerance, e.start, e.stop)
        values = dict(self.comp.parameters)
        values.update(self.comp.inputs)
        by_type: dict[str, tuple[list, list]] = {}
        for name, value in values.items():
            v = self.comp.fmu.variables[name]
            vrs, vals = by_type.setdefault(v.type, ([], []))
            vrs.append(v.valueReference)
            vals.append(value)
        setters = {"Real": ("fmi2SetReal", f.setReal, float),
                   "Integer": ("fmi2SetInteger", f.setInteger, int),
                   "Enumeration": ("fmi2SetInteger", f.setInteger, int),
                   "Boolean": ("fmi2SetBoolean", f.setBoolean, bool),
                   "String": ("fmi2SetString", f.setString, str)}
        for type_, (vrs, vals) in by_type.items():
            fname, setter, conv = setters[type_]
            self.call(fname, setter, vrs, [conv(x) for x in vals], time=e.start)
        self.call("fmi2EnterInitializationMode", f.enterInitializationMode, time=e.start)
        self.call("fmi2ExitInitializationMode", f.exitInitializationMode, time=e.start)
        self.initialized = True

    def close(self) -> None:
        f = self.fmu
        if self.fatal:
            # FMI 2.0 (2.1.3): after fmi2Fatal no function of the FMU may be called,
            # not even fmi2FreeInstance; the instance is left as it is
            self.c = None
            return
        try:
            if self.initialized:
                f.terminate()
        except Exception:
            pass
        try:
            if self.c is not None:
                # fmi2FreeInstance only, no dlclose (fmpy's freeInstance does both):
                # the next case of a study loads the same libraries again, and a
                # pythonfmu library's Python objects live on in the process anyway.
                f.fmi2FreeInstance(self.c)
        except Exception:
            pass
        self.c = None


# ----------------------------------------------------------------------------- the plan

def _u32(values) -> ctypes.Array:
    return (ctypes.c_uint * max(1, len(values)))(*values)


@dataclass
class _Plan:
    """Buffer layout and copy/pointer recipe of one case under one algorithm."""

    slices: dict[str, list[str]]                 # component -> fetched variable names
    offsets: dict[str, int]                      # component -> first column of its slice
    ncols: int
    inputs: dict[str, list[tuple]]               # dst -> runs (row 0|1, src col, dst pos, n)
    input_vars: dict[str, list[str]]             # dst -> input names in buffer order
    direct: dict[str, tuple[int, int] | None]    # dst -> (row, col) when zero-copy


def _reads_new(case: Case, algorithm: str, src: str, dst: str) -> bool:
    """Does ``dst`` read the outputs of ``src`` at t_{k+1} (already stepped)?"""
    if algorithm == "jacobi":
        return False
    order = case.order
    return order.index(src) < order.index(dst)


def _plan(case: Case, algorithm: str) -> _Plan:
    comps = list(case.components)
    # consumer groups: (src, dst) -> [(src_var, dst_var)] in connection order
    groups: dict[tuple[str, str], list[tuple[str, str]]] = {}
    for c in case.connections:
        groups.setdefault((c.src, c.dst), []).append((c.src_var, c.dst_var))

    def slice_of(comp: str, consumed_last: bool) -> list[str]:
        consumed: list[str] = []
        for (s, d), g in groups.items():
            if s == comp:
                for sv, _ in g:
                    if sv not in consumed:
                        consumed.append(sv)
        rest = [v for v in case.components[comp].record if v not in consumed]
        return rest + consumed if consumed_last else consumed + rest

    def evaluate(perm, flags):
        slices = {c: slice_of(c, fl) for c, fl in zip(perm, flags)}
        offsets, col = {}, 1
        for c in perm:
            offsets[c] = col
            col += len(slices[c])
        inputs, input_vars, direct, cost = {}, {}, {}, 0
        for dst in comps:
            items = []       # (row, col, dst_var)
            for (s, d), g in groups.items():
                if d != dst:
                    continue
                row = 1 if _reads_new(case, algorithm, s, d) else 0
                for sv, dv in g:
                    items.append((row, offsets[s] + slices[s].index(sv), dv))
            if not items:
                continue
            items.sort()
            runs = []
            for pos, (row, c, dv) in enumerate(items):
                if runs and runs[-1][0] == row and runs[-1][1] + runs[-1][3] == c:
                    r = runs[-1]
                    runs[-1] = (r[0], r[1], r[2], r[3] + 1)
                else:
                    runs.append((row, c, pos, 1))
            inputs[dst] = runs
            input_vars[dst] = [dv for _, _, dv in items]
            if len(runs) == 1:
                direct[dst] = (runs[0][0], runs[0][1])
            else:
                direct[dst] = None
                cost += len(runs)
        return cost, _Plan(slices, offsets, col, inputs, input_vars, direct)

    best = None
    perms = itertools.permutations(comps) if len(comps) <= 5 else [tuple(comps)]
    for perm in perms:
        for flags in itertools.product((False, True), repeat=len(perm)):
            cost, plan = evaluate(perm, flags)
            if best is None or cost < best[0]:
                best = (cost, plan)
            if cost == 0:
                return plan
    return best[1]


# ----------------------------------------------------------------------------- the loop

def _loop_source(case: Case, algorithm: str, plan: _Plan, insts: dict[str, _Instance],
                 ns: dict) -> str:
    """Source of ``segment(k0, k1, kbase)``: the macro steps k0 ≤ k < k1, unrolled.

    The source is built from indices and numbers only: component and model
    names (from the scenario and the FMUs' model descriptions, untrusted text)
    never enter it; the error paths get a component's name from ``N<i>``, a
    default argument bound to the string.
    """
    h = case.experiment.step
    row_bytes = plan.ncols * 8
    lines = ["def segment(k0, k1, kbase):",
             "    for k in range(k0, k1):",
             "        t = START + k * H",
             f"        rk = ADDR + (k - kbase) * {row_bytes}",
             f"        rk1 = rk + {row_bytes}"]
    args = ["START", "H", "ADDR", "memmove", "chk", "ERR", "chk_log"]
    rowname = ("rk", "rk1")
    for i, name in enumerate(case.order):
        inst = insts[name]
        every = case.components[name].every
        ns[f"c{i}"] = inst.c
        ns[f"set{i}"] = inst.set_real
        ns[f"get{i}"] = inst.get_real
        ns[f"do{i}"] = inst.do_step
        ns[f"N{i}"] = name
        args += [f"c{i}", f"set{i}", f"get{i}", f"do{i}", f"N{i}"]
        body = [f"# component {i} of the order"]
        if name in plan.inputs:
            runs = plan.inputs[name]
            nin = len(plan.input_vars[name])
            ns[f"ivr{i}"] = _u32([inst.comp.fmu.variables[v].valueReference
                                  for v in plan.input_vars[name]])
            args.append(f"ivr{i}")
            direct = plan.direct[name]
            if direct is not None:
                src = f"{rowname[direct[0]]} + {direct[1] * 8}"
            else:
                buf = (ctypes.c_double * nin)()
                ns[f"ibuf{i}"] = buf
                ns[f"IB{i}"] = ctypes.addressof(buf)
                args.append(f"IB{i}")
                for row, col, pos, n in runs:
                    body.append(f"memmove(IB{i} + {pos * 8}, {rowname[row]} + {col * 8}, {n * 8})")
                src = f"IB{i}"
            body += [f"s = set{i}(c{i}, ivr{i}, {nin}, {src})",
                     f"if s: chk(s, k, N{i}, 'fmi2SetReal')",
                     f"if ERR: chk_log(k, N{i}, 'fmi2SetReal')"]
        step = "H" if every == 1 else repr(every * h)
        body += [f"s = do{i}(c{i}, t, {step}, 1)",
                 f"if s: chk(s, k, N{i}, 'fmi2DoStep')",
                 f"if ERR: chk_log(k, N{i}, 'fmi2DoStep')"]
        nout = len(plan.slices[name])
        off = plan.offsets[name] * 8
        if nout:
            ns[f"ovr{i}"] = _u32([inst.comp.fmu.variables[v].valueReference
                                  for v in plan.slices[name]])
            args.append(f"ovr{i}")
            body += [f"s = get{i}(c{i}, ovr{i}, {nout}, rk1 + {off})",
                     f"if s: chk(s, k, N{i}, 'fmi2GetReal')",
                     f"if ERR: chk_log(k, N{i}, 'fmi2GetReal')"]
        if every == 1:
            lines += ["        " + b for b in body]
        else:
            lines.append(f"        if k % {every} == 0:")
            lines += ["            " + b for b in body]
            if nout:
                lines += ["        else:",
                          f"            memmove(rk1 + {off}, rk + {off}, {nout * 8})"]
    lines[0] = "def segment(k0, k1, kbase, " + ", ".join(f"{a}={a}" for a in args) + "):"
    return "\n".join(lines) + "\n"


def _loop_ops(case: Case, plan: _Plan, insts: dict[str, _Instance], keep: list):
    """The operations of one macro step for the C loop (``cloop.c``), in the order and with
    the values of :func:`_loop_source`'s ``segment``; with, per operation, the component and
    FMI function named in an error. ``keep`` holds the buffers the operations point into."""
    from . import cloop

    h = case.experiment.step
    ops, meta = [], []

    def op(kind, name, fname, every=1, fn=None, c=None, vr=None, n=0, src_row=0, src=0,
           dst=0, step=0.0):
        ops.append(cloop.Op(kind, every, fn, c, vr, n, src_row, src, dst, step))
        meta.append((name, fname))

    def addr(fn) -> int:
        return ctypes.cast(fn, ctypes.c_void_p).value

    for name in case.order:
        inst = insts[name]
        every = case.components[name].every
        if name in plan.inputs:
            nin = len(plan.input_vars[name])
            ivr = _u32([inst.comp.fmu.variables[v].valueReference for v in plan.input_vars[name]])
            keep.append(ivr)
            direct = plan.direct[name]
            if direct is not None:
                src_row, src = direct[0], direct[1] * 8
            else:
                buf = (ctypes.c_double * nin)()
                keep.append(buf)
                base = ctypes.addressof(buf)
                for row, col, pos, n in plan.inputs[name]:
                    op(cloop.OP_COPY, name, "", every, src_row=row, src=col * 8,
                       dst=base + pos * 8, n=n * 8)
                src_row, src = -1, base
            op(cloop.OP_SET, name, "fmi2SetReal", every, addr(inst.set_real), inst.c,
               ctypes.addressof(ivr), nin, src_row, src)
        step = h if every == 1 else every * h
        op(cloop.OP_DO, name, "fmi2DoStep", every, addr(inst.do_step), inst.c, step=step)
        nout = len(plan.slices[name])
        off = plan.offsets[name] * 8
        if nout:
            ovr = _u32([inst.comp.fmu.variables[v].valueReference for v in plan.slices[name]])
            keep.append(ovr)
            op(cloop.OP_GET, name, "fmi2GetReal", every, addr(inst.get_real), inst.c,
               ctypes.addressof(ovr), nout, dst=off)
            if every != 1:
                op(cloop.OP_HOLD, name, "", every, dst=off, n=nout * 8)
    array = (cloop.Op * max(1, len(ops)))(*ops)
    keep.append(array)
    return array, len(ops), meta


def _c_segment(fn, case: Case, plan: _Plan, insts: dict[str, _Instance], addr: int,
               log: _Log, chk: Callable, chk_log: Callable) -> Callable[[int, int, int], None]:
    """``segment(k0, k1, kbase)`` on the C loop: it runs until a call returns a status other
    than OK or an error is logged; that status or error is then handled exactly as the Python
    loop handles it (a warning noted, the loop resumed after that call; anything else
    raised)."""
    from . import cloop

    keep: list = []
    ops, nops, meta = _loop_ops(case, plan, insts, keep)
    exp = case.experiment
    row_bytes = plan.ncols * 8
    stop = cloop.Stop()
    stop_p = ctypes.addressof(stop)
    flag_p = ctypes.addressof(log.flag)
    ops_p = ctypes.addressof(ops)
    start, h = exp.start, exp.step

    def segment(k0: int, k1: int, kbase: int, _keep=keep) -> None:
        k, j = k0, 0
        while k < k1:
            if not fn(ops_p, nops, k, j, k1, kbase, addr, row_bytes, start, h, flag_p, stop_p):
                return
            k, j, status = stop.k, stop.op, stop.status
            name, fname = meta[j]
            if status:
                chk(status, k, name, fname)         # returns only for a warning
            if log.errors:
                chk_log(k, name, fname)             # raises
            log.flag.value = 0
            j += 1
            if j == nops:
                k, j = k + 1, 0
    return segment


def run_case(case: Case, *, csv_path: Path | None = None, algorithm: str | None = None,
             progress: Callable[[int, int], None] | None = None, keep: bool = True,
             chunk: int = CHUNK) -> RunResult:
    """Co-simulate one case; stream the recorded columns to ``csv_path`` if given.

    Parameters
    ----------
    case : a case from :func:`scenarios.scenario.loader.load_scenario`.
    csv_path : CSV file written while running (header ``"time","comp.var",…``).
    algorithm : ``"gauss-seidel"`` or ``"jacobi"``; default the case's own.
    progress : called as ``progress(k, n_steps)`` after every chunk of steps.
    keep : keep the recorded rows in memory (``RunResult.data``).

    Raises
    ------
    FmiError
        when an FMU call fails; the rows up to the last complete communication
        point are in the CSV.
    """
    from .results import CsvWriter

    algorithm = algorithm or case.algorithm
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm must be one of {ALGORITHMS}, got {algorithm!r}")
    t_wall = _time.perf_counter()
    # LFC/FLFC: the coupling delay of this plan, unless the scenario sets it (spec 5.6)
    case, delays, delay_warnings = with_coupling_delay(case, algorithm)
    exp = case.experiment
    n_steps = exp.n_steps
    plan = _plan(case, algorithm)
    columns = ["time"] + case.record_columns
    rec_cols = [0] + [plan.offsets[c.name] + plan.slices[c.name].index(v)
                      for c in case.components.values() for v in c.record]
    log = _logger()
    insts: dict[str, _Instance] = {}
    kept: list[np.ndarray] = []
    writer = CsvWriter(csv_path, columns) if csv_path is not None else None
    buf = np.zeros((chunk + 1, plan.ncols))
    addr = buf.ctypes.data
    kbase = 0

    def emit(nrows: int, first_k: int) -> None:
        rows = buf[:nrows]
        rows[:, 0] = exp.start + np.arange(first_k, first_k + nrows) * exp.step
        out = rows[:, rec_cols]
        if writer is not None:
            writer.write(out)
        if keep:
            kept.append(out.copy())

    loop_time = loop_cpu = 0.0
    state = {"k_fail": None}
    try:
        for i, (name, comp) in enumerate(case.components.items()):
            insts[name] = _Instance(comp, log, i)
        for inst in insts.values():
            inst.setup(case)
        for name, inst in insts.items():              # outputs at t_0
            names = plan.slices[name]
            if names:
                vals = inst.call("fmi2GetReal", inst.fmu.getReal,
                                 [inst.comp.fmu.variables[v].valueReference for v in names],
                                 time=exp.start)
                off = plan.offsets[name]
                buf[0, off:off + len(names)] = vals

        owner = [("", "")] * plan.ncols              # column -> (component, variable)
        for name, names in plan.slices.items():
            for j, v in enumerate(names):
                owner[plan.offsets[name] + j] = (name, v)

        def check_finite(r0: int, r1: int, kbase: int) -> None:
            """Refuse a NaN or inf among the outputs fetched into rows r0..r1-1."""
            rows = buf[r0:r1, 1:]
            if np.isfinite(rows).all():
                return
            r, j = np.argwhere(~np.isfinite(rows))[0]
            comp, var = owner[j + 1]
            k = kbase + r0 + int(r) - 1              # the step that produced row r0 + r
            state["k_fail"] = k
            t_out = exp.start + (k + 1) * exp.step
            raise FmiError(comp, insts[comp].model, "fmi2DoStep" if k >= 0 else "fmi2GetReal",
                           None, exp.start + max(k, 0) * exp.step, log.last(comp),
                           f"returned OK, but output {var} = {float(rows[r, j])!r} is not finite "
                           f"(at t = {t_out!r} s)" if k >= 0 else
                           f"output {var} = {float(rows[r, j])!r} is not finite at the start")

        check_finite(0, 1, 0)                         # the outputs at t_0

        def chk(status: int, k: int, comp: str, function: str) -> None:
            t = exp.start + k * exp.step
            if status == 1:
                log.warnings.append(f"{comp}: {function} returned Warning at t = {t!r} s")
                return
            if status == 4:
                insts[comp].fatal = True
            check_finite(1, k - kbase + 2, kbase)     # did a non-finite output come first?
            state["k_fail"] = k
            raise FmiError(comp, insts[comp].model, function, status, t, log.last(comp))

        def chk_log(k: int, comp: str, function: str) -> None:
            # an error logged with status OK (all PythonFMU can do outside do-step),
            # seen right after the call that logged it
            check_finite(1, k - kbase + 2, kbase)
            state["k_fail"] = k
            bad = comp if comp in log.errors else next(iter(log.errors))
            insts[bad].check_log(function if bad == comp else "an FMI call",
                                 exp.start + k * exp.step)

        ns = {"START": exp.start, "H": exp.step, "ADDR": addr, "memmove": ctypes.memmove,
              "chk": chk, "ERR": log.errors, "chk_log": chk_log}
        from . import cloop
        compiled = cloop.load()
        if compiled is not None:
            log.flag.value = 1 if log.errors else 0
            segment = _c_segment(compiled, case, plan, insts, addr, log, chk, chk_log)
        else:
            src = _loop_source(case, algorithm, plan, insts, ns)
            exec(compile(src, f"<master loop {case.name}>", "exec"), ns)
            segment = ns["segment"]

        t_loop = _time.perf_counter()
        c_loop = _time.process_time()
        k = 0
        # the loop makes no reference cycles (measured: a 20,000-step case leaves as much
        # cyclic garbage as a 2,000-step one, all of it from loading and freeing the FMUs),
        # so the cyclic collector would only walk the process's long-lived objects (numba's,
        # the FMUs') again and again; it is back on after the loop, as it was
        gc_was_on = gc.isenabled()
        gc.disable()
        try:
            while k < n_steps:
                k1 = min(k + chunk, n_steps)
                segment(k, k1, kbase)
                check_finite(k - kbase + 1, k1 - kbase + 1, kbase)
                k = k1
                if k - kbase == chunk:               # rows kbase..k-1 are complete
                    emit(chunk, kbase)
                    buf[0] = buf[chunk]
                    kbase = k
                if progress is not None:
                    progress(k, n_steps)
            emit(k - kbase + 1, kbase)             # the rest, t_N included
        finally:
            if gc_was_on:
                gc.enable()
            loop_time = _time.perf_counter() - t_loop
            loop_cpu = _time.process_time() - c_loop
    except FmiError:
        # rows kbase..k_fail are complete (row k_fail holds t_k of the failing step)
        if state["k_fail"] is not None and (writer is not None or keep):
            emit(state["k_fail"] - kbase + 1, kbase)
        raise
    finally:
        for inst in insts.values():
            inst.close()
        if writer is not None:
            writer.close()
    data = np.concatenate(kept) if keep and kept else None
    return RunResult(case, algorithm, columns, data, n_steps,
                     _time.perf_counter() - t_wall, loop_time,
                     {n: c.fmu.guid for n, c in case.components.items()},
                     delay_warnings + log.warnings, loop_cpu, delays,
                     "c" if compiled is not None else "python")
