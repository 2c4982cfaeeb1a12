"""The one FMI 2.0 co-simulation slave that every project FMU is made of.

``CoreSlave`` wraps a core object that follows the protocol of
``ehaplant.interface`` and closes pythonfmu 0.7's known gaps:

- the FMU interface is registered from the core's declared ``INPUTS``,
  ``OUTPUTS`` and ``Params`` fields, so it cannot drift from the core;
- the model description is complete (units, variability, initial, model
  structure with real dependencies, default experiment, descriptions, honest
  capability flags) -- see ``fmus.modeldescription``;
- the FMU state covers the whole internal state (the core object, every
  variable value, the time and the mode), deep-copied on get and on set;
- no Python exception ever reaches pythonfmu's C++ layer: there it would be
  reported as fmi2Fatal and then free the Python instance while the host
  still holds it (the next call crashes the process). Every FMI entry point
  catches, logs a message naming the FMU, the instance, the call, the time
  and the cause, and reports failure the only way the binary allows: a
  do-step returns fmi2Discard, any other call logs at fmi2Error and leaves
  the instance in an error state, in which every later do-step is refused.
"""
from __future__ import annotations

import copy
import dataclasses
import math
import pickle
from typing import Any, ClassVar

from pythonfmu import Fmi2Slave
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Integer, Real, String

__all__ = ["CoreSlave", "VarSpec"]

_INSTANTIATED, _INIT, _STEP, _TERMINATED, _ERROR = (
    "instantiated", "initialization", "stepping", "terminated", "error")
_NAN = float("nan")
_INF = float("inf")
_isfinite = math.isfinite


@dataclasses.dataclass(frozen=True)
class VarSpec:
    """One FMU variable as the model description shows it."""

    name: str
    vr: int
    causality: str          # "input" | "output" | "parameter"
    kind: str               # "real" | "integer" | "string"
    unit: str
    description: str
    start: Any
    depends_on: tuple[str, ...] = ()


class CoreSlave(Fmi2Slave):
    """Base slave of every project FMU; a subclass sets ``core_class`` and little else."""

    core_class: ClassVar[type]
    #: (startTime, stopTime, stepSize, tolerance) written as DefaultExperiment
    experiment: ClassVar[tuple[float, float, float, float]] = (0.0, 1.0, 1e-3, 1e-6)
    #: extra parameters of the FMU that are not fields of the core's Params:
    #: (name, unit, description, default); passed to ``configure_core``
    extra_parameters: ClassVar[tuple[tuple[str, str, str, float], ...]] = ()

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        # PythonFMU 0.7's binary crashes the host at the second fmi2Instantiate
        # (SIGSEGV in its lookup of the slave class) when the slave class body
        # defines no function of its own; measured here, and a function added
        # to the class afterwards does not help. So every slave class must
        # define at least one method in its body (``configure_core`` will do).
        if not any(callable(v) and getattr(v, "__module__", None) == cls.__module__
                   for v in vars(cls).values()):
            raise TypeError(f"{cls.__name__}: a pythonfmu slave class must define a method in its "
                            f"body (PythonFMU 0.7 crashes on re-instantiation otherwise)")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        cls = self.core_class
        self.modelName = cls.NAME
        self.description = cls.DESCRIPTION
        self.author = "EHA co-simulation toolkit"
        self.license = "MIT"
        self.specs: list[VarSpec] = []
        self._vals: list[Any] = []
        for sig in cls.INPUTS:
            self._declare(sig.name, "input", "real", sig.unit, sig.description, float(sig.start))
        for sig in cls.OUTPUTS:
            self._declare(sig.name, "output", "real", sig.unit, sig.description, _NAN,
                          tuple(sig.depends_on))
        defaults = cls.Params()
        for f in dataclasses.fields(cls.Params):
            kind = f.metadata.get("kind", "real")
            self._declare(f.name, "parameter", kind, f.metadata.get("unit", "1"),
                          f.metadata.get("description", f.name), getattr(defaults, f.name))
        for name, unit, description, default in self.extra_parameters:
            self._declare(name, "parameter", "real", unit, description, float(default))
        n_in, n_out = len(cls.INPUTS), len(cls.OUTPUTS)
        self._n_in, self._n_io = n_in, n_in + n_out
        self._in_set = frozenset(range(n_in))
        self._in_list = list(range(n_in))
        self._real_set = frozenset(s.vr for s in self.specs if s.kind == "real")
        self._kind = {s.vr: s.kind for s in self.specs}
        self._param_vrs = [s.vr for s in self.specs if s.causality == "parameter"]
        self._n_core_params = len(dataclasses.fields(cls.Params))
        self._feedthrough = (not getattr(cls, "SAMPLED", True)
                             and any(s.depends_on for s in self.specs if s.causality == "output"))
        self._fused = hasattr(cls, "step_outputs")   # step and outputs in one call
        self._phase = _INSTANTIATED
        self._time = 0.0
        self._start_time = 0.0
        self._dirty = True
        self._error_text = ""
        self.core = None

    # ------------------------------------------------------------------ interface
    def _declare(self, name, causality, kind, unit, description, start, depends_on=()):
        vr = len(self.specs)
        spec = VarSpec(name, vr, causality, kind, unit, description, start, depends_on)
        self.specs.append(spec)
        self._vals.append(start)
        var_cls = {"real": Real, "integer": Integer, "string": String}[kind]
        variability = Fmi2Variability.fixed if causality == "parameter" else Fmi2Variability.continuous
        initial = {"parameter": Fmi2Initial.exact, "output": Fmi2Initial.calculated}.get(causality)
        self.register_variable(var_cls(
            name, causality=getattr(Fmi2Causality, causality), description=description,
            variability=variability, initial=initial,
            getter=lambda vr=vr: self._vals[vr],
            setter=lambda value, vr=vr: self._vals.__setitem__(vr, value)))

    def to_xml(self, model_options=None):
        from fmus.modeldescription import model_description

        return model_description(self)

    # ------------------------------------------------------------------ errors
    def _fail(self, call: str, cause: Any, *, enter_error: bool = True) -> None:
        if isinstance(cause, BaseException):
            cause = f"{type(cause).__name__}: {cause}"
        msg = (f"{self.modelName} instance '{self.instance_name}': {call} at t={self._time!r} s "
               f"failed: {cause}")
        if self._phase != _ERROR:  # a refused do-step names the first cause
            self._error_text = msg
        if enter_error:
            self._phase = _ERROR
        self.log(msg, status=Fmi2Status.error)

    def _warn(self, call: str, cause: str) -> None:
        self.log(f"{self.modelName} instance '{self.instance_name}': {call}: {cause}",
                 status=Fmi2Status.warning)

    # ------------------------------------------------------------------ core
    def _params(self):
        v = self._vals
        base = self._n_core_params
        core_values = {self.specs[vr].name: v[vr] for vr in self._param_vrs[:base]}
        return self.core_class.Params(**core_values)

    def configure_core(self, core, extra: dict[str, float]) -> None:
        """Hook for subclasses: apply ``extra_parameters`` to a new core."""

    def _make_core(self):
        core = self.core_class(self._params())
        extra = {self.specs[vr].name: self._vals[vr] for vr in self._param_vrs[self._n_core_params:]}
        self.configure_core(core, extra)
        core.reset(self._start_time)
        return core

    def _refresh_outputs(self) -> None:
        v = self._vals
        v[self._n_in:self._n_io] = self.core.outputs(*v[:self._n_in])
        self._dirty = False

    # ------------------------------------------------------------------ FMI calls
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        try:
            if self._phase != _INSTANTIATED:
                self._fail("fmi2SetupExperiment", "only allowed after fmi2Instantiate")
                return
            if not math.isfinite(start_time):
                self._fail("fmi2SetupExperiment", f"start time must be finite, got {start_time!r}")
                return
            self._start_time = float(start_time)
            self._time = float(start_time)
        except Exception as exc:  # noqa: BLE001 - must never reach the C++ layer
            self._fail("fmi2SetupExperiment", exc)

    def enter_initialization_mode(self):
        try:
            if self._phase != _INSTANTIATED:
                self._fail("fmi2EnterInitializationMode", f"not allowed in state '{self._phase}'")
                return
            self._phase = _INIT
            self._dirty = True
        except Exception as exc:  # noqa: BLE001
            self._fail("fmi2EnterInitializationMode", exc)

    def exit_initialization_mode(self):
        try:
            if self._phase != _INIT:
                self._fail("fmi2ExitInitializationMode", f"not allowed in state '{self._phase}'")
                return
            self.core = self._make_core()
            self._time = self._start_time
            self._refresh_outputs()
            self._phase = _STEP
        except Exception as exc:  # noqa: BLE001 - invalid parameters land here
            self._fail("fmi2ExitInitializationMode", exc)

    def do_step(self, current_time, step_size):
        try:
            t0 = self._time
            if (self._phase != _STEP or not 0.0 < step_size < _INF
                    or abs(current_time - t0) > 1e-9 * max(1.0, abs(t0))):
                return self._refuse_step(current_time, step_size)
            v = self._vals
            n_in = self._n_in
            u = v[:n_in]  # inputs have value references 0 .. n_in-1, outputs the next ones
            total = sum(u)
            if total - total != 0.0:  # NaN or inf somewhere (or an overflowing sum)
                bad = [i for i, x in enumerate(u) if not _isfinite(x)]
                if bad:
                    i = bad[0]
                    self._fail("fmi2DoStep", f"input {self.specs[i].name} is not finite ({u[i]!r})",
                               enter_error=False)
                    return False
            core = self.core
            if self._fused:
                outs = core.step_outputs(current_time, step_size, *u)
            else:
                core.step(current_time, step_size, *u)
                outs = core.outputs(*u)
            total = sum(outs)
            if total - total != 0.0:
                bad = [i for i, x in enumerate(outs) if not _isfinite(x)]
                if bad:
                    i = bad[0]
                    raise ArithmeticError(f"output {self.specs[n_in + i].name} is not finite "
                                          f"({outs[i]!r})")
            v[n_in:self._n_io] = outs
            self._dirty = False
            self._time = current_time + step_size
            return True
        except Exception as exc:  # noqa: BLE001
            self._fail("fmi2DoStep", exc)
            return False

    def _refuse_step(self, current_time, step_size) -> bool:
        """The slow path of do_step: say why the step is refused (state, size or time)."""
        if self._phase != _STEP:
            why = self._error_text if self._phase == _ERROR else f"not allowed in state '{self._phase}'"
            self._fail("fmi2DoStep", why, enter_error=False)
        elif not (step_size > 0 and math.isfinite(step_size)):
            self._fail("fmi2DoStep", f"communication step size must be positive and finite, "
                                     f"got {step_size!r}", enter_error=False)
        else:
            self._fail("fmi2DoStep", f"step starts at {current_time!r} s but the FMU is at "
                                     f"{self._time!r} s", enter_error=False)
        return False

    def terminate(self):
        try:
            if self._phase == _TERMINATED:
                self._warn("fmi2Terminate", "already terminated")
            elif self._phase == _INSTANTIATED:
                self._fail("fmi2Terminate", "not allowed before initialization", enter_error=False)
                self._phase = _TERMINATED
            elif self._phase != _ERROR:
                self._phase = _TERMINATED
        except Exception as exc:  # noqa: BLE001
            self._fail("fmi2Terminate", exc)

    # ------------------------------------------------------------------ get / set
    def get_real(self, vrs):
        try:
            if self._dirty or not self._real_set.issuperset(vrs):
                return self._get_real_checked(vrs)
            v = self._vals
            return [v[i] for i in vrs]
        except Exception as exc:  # noqa: BLE001
            self._fail("fmi2GetReal", exc, enter_error=self._phase != _INIT)
            return [_NAN] * len(vrs)

    def _get_real_checked(self, vrs):
        """get_real's slow path: unknown references, outputs to compute first."""
        if not self._real_set.issuperset(vrs):
            bad = [vr for vr in vrs if vr not in self._real_set]
            self._fail("fmi2GetReal", f"no Real variable with value reference(s) {bad}",
                       enter_error=False)
            return [_NAN] * len(vrs)
        if self._dirty and self._phase in (_INIT, _STEP):
            if self.core is None or self._phase == _INIT:
                self.core = self._make_core()
            self._refresh_outputs()
        v = self._vals
        return [v[i] for i in vrs]

    def set_real(self, vrs, values):
        try:
            v = self._vals
            if vrs == self._in_list:                  # all inputs, in order: the usual call
                v[:self._n_in] = values
            elif self._in_set.issuperset(vrs):
                for vr, value in zip(vrs, values):
                    v[vr] = value
            else:
                self._set_checked("fmi2SetReal", "real", vrs, values)
                return
            if self._feedthrough:
                self._dirty = True
        except Exception as exc:  # noqa: BLE001
            self._fail("fmi2SetReal", exc, enter_error=False)

    def _set_checked(self, call, kind, vrs, values):
        for vr, value in zip(vrs, values):
            if self._kind.get(vr) != kind:
                self._fail(call, f"no {kind} variable with value reference {vr}", enter_error=False)
                continue
            spec = self.specs[vr]
            if spec.causality == "output":
                self._fail(call, f"{spec.name} is an output and cannot be set", enter_error=False)
                continue
            if spec.causality == "parameter" and self._phase not in (_INSTANTIATED, _INIT):
                self._fail(call, f"parameter {spec.name} is fixed: it can only be set before "
                                 f"fmi2ExitInitializationMode", enter_error=False)
                continue
            self._vals[vr] = value
            self._dirty = True

    def get_integer(self, vrs):
        try:
            return [int(self._get_kind("fmi2GetInteger", "integer", vr, 0)) for vr in vrs]
        except Exception as exc:  # noqa: BLE001
            self._fail("fmi2GetInteger", exc, enter_error=False)
            return [0] * len(vrs)

    def set_integer(self, vrs, values):
        try:
            self._set_checked("fmi2SetInteger", "integer", vrs, values)
        except Exception as exc:  # noqa: BLE001
            self._fail("fmi2SetInteger", exc, enter_error=False)

    def get_string(self, vrs):
        try:
            return [str(self._get_kind("fmi2GetString", "string", vr, "")) for vr in vrs]
        except Exception as exc:  # noqa: BLE001
            self._fail("fmi2GetString", exc, enter_error=False)
            return [""] * len(vrs)

    def set_string(self, vrs, values):
        try:
            self._set_checked("fmi2SetString", "string", vrs, values)
        except Exception as exc:  # noqa: BLE001
            self._fail("fmi2SetString", exc, enter_error=False)

    def get_boolean(self, vrs):
        self._fail("fmi2GetBoolean", "this FMU has no Boolean variables", enter_error=False)
        return [False] * len(vrs)

    def set_boolean(self, vrs, values):
        self._fail("fmi2SetBoolean", "this FMU has no Boolean variables", enter_error=False)

    def _get_kind(self, call, kind, vr, default):
        if self._kind.get(vr) != kind:
            self._fail(call, f"no {kind} variable with value reference {vr}", enter_error=False)
            return default
        return self._vals[vr]

    # ------------------------------------------------------------------ FMU state
    _STATE_KEYS = ("_vals", "_phase", "_time", "_start_time", "_dirty", "_error_text", "core")

    def _get_fmu_state(self):
        try:
            state = copy.deepcopy({k: getattr(self, k) for k in self._STATE_KEYS})
            state["model"] = self.modelName
            return state
        except Exception as exc:  # noqa: BLE001
            self._fail("fmi2GetFMUstate", exc, enter_error=False)
            return {}

    def _set_fmu_state(self, state):
        try:
            if not isinstance(state, dict) or set(state) != set(self._STATE_KEYS) | {"model"}:
                self._fail("fmi2SetFMUstate", "not a state of this FMU", enter_error=False)
                return
            if state["model"] != self.modelName or len(state["_vals"]) != len(self._vals):
                self._fail("fmi2SetFMUstate", f"a state of {state['model']}, not of {self.modelName}",
                           enter_error=False)
                return
            for key, value in copy.deepcopy(state).items():
                if key != "model":
                    setattr(self, key, value)
        except Exception as exc:  # noqa: BLE001
            self._fail("fmi2SetFMUstate", exc, enter_error=False)

    @staticmethod
    def _fmu_state_to_bytes(state):
        try:
            return pickle.dumps(state, protocol=4)
        except Exception:  # noqa: BLE001 - an empty blob fails to restore, with a message
            return b""

    @staticmethod
    def _fmu_state_from_bytes(data):
        try:
            return pickle.loads(data)
        except Exception:  # noqa: BLE001
            return {}
