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


class Instance:
    """One FMU instance through fmpy's low-level API, with its log messages kept."""

    def __init__(self, fmu: Path, name: str = "inst", unzip: str | None = None):
        self.md = read_model_description(str(fmu))
        self.unzip = unzip or extract(str(fmu))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.messages: list[tuple[int, str]] = []

        def log(env, inst, status, category, message):
            self.messages.append((status, message.decode() if message else ""))

        self._logger = fmi2CallbackLoggerTYPE(log)
        cb = fmi2CallbackFunctions()
        cb.logger = self._logger
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._cb = cb
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(loggingOn=True, callbacks=cb)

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
        self.fmu.terminate()
        self.fmu.freeInstance()

    def errors(self):
        return [m for s, m in self.messages if s >= 2]


def remove_unzip(inst: Instance) -> None:
    shutil.rmtree(inst.unzip, ignore_errors=True)
