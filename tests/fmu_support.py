"""Helpers for tests that drive the project's FMUs through fmpy."""
from __future__ import annotations

import shutil
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE
from fmpy.fmi2 import calloc, free


def build_into(tmp_root: Path, names=None) -> Path:
    """Build (only what is stale) into a shared folder under pytest's base temp dir."""
    from fmus.build import build_all

    dest = tmp_root / "fmus"
    build_all(dest, names, only_stale=True)
    return dest


# PythonFMU 0.7's binary keeps the callbacks of a freed instance (a callbacks
# struct collected after fmi2FreeInstance crashes a later fmi2Instantiate), so
# one struct lives as long as the process and routes messages by instance name.
_ROUTES: dict[str, list] = {}


def _log(env, inst, status, category, message):
    sink = _ROUTES.get(inst.decode() if inst else "")
    if sink is not None:
        sink.append((status, message.decode() if message else ""))


_LOGGER = fmi2CallbackLoggerTYPE(_log)
_CALLBACKS = fmi2CallbackFunctions()
_CALLBACKS.logger = _LOGGER
_CALLBACKS.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
_CALLBACKS.freeMemory = fmi2CallbackFreeMemoryTYPE(free)


class Instance:
    """One FMU instance through fmpy's low-level API, with its log messages kept."""

    def __init__(self, fmu: Path, name: str = "inst", unzip: str | None = None):
        self.md = read_model_description(str(fmu))
        self.unzip = unzip or extract(str(fmu))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.messages: list[tuple[int, str]] = []
        _ROUTES[name] = self.messages
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(loggingOn=True, callbacks=_CALLBACKS)

    def init(self, start=0.0, **params):
        self.fmu.setupExperiment(startTime=start, tolerance=1e-6)
        for k, v in params.items():
            if isinstance(v, str):
                self.fmu.setString([self.vr[k]], [v])
            else:
                self.fmu.setReal([self.vr[k]], [float(v)])
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        return self

    def set(self, **values):
        self.fmu.setReal([self.vr[k] for k in values], [float(v) for v in values.values()])

    def get(self, *names):
        return self.fmu.getReal([self.vr[n] for n in names])

    def close(self):
        """Terminate and free the instance, but keep the library loaded: unloading
        PythonFMU 0.7's binary in a Python host corrupts the heap now and then
        (measured: 9 of 100 runs aborted at exit under load, 0 of 100 without dlclose)."""
        self.fmu.terminate()
        self.fmu.fmi2FreeInstance(self.fmu.component)

    def errors(self):
        return [m for s, m in self.messages if s >= 2]


def remove_unzip(inst: Instance) -> None:
    shutil.rmtree(inst.unzip, ignore_errors=True)
