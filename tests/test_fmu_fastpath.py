"""The native shim's fast path for fmi2SetReal/fmi2GetReal/fmi2DoStep, and its exit fix.

The shim (fmus/native/shim.c) calls the slave's set_real/get_real/do_step directly when the
slave offered itself; ``EHA_FMU_FASTPATH=0`` at fmi2Instantiate sends every call through
PythonFMU's binary instead. Both ways must be the same FMU: the same numbers bit for bit, the
same statuses, the same log messages, the same last successful time, and a reset instance
that steps like a fresh one. Speed: ``python benchmarks/bench_cosim.py`` (the FMI floor).
"""
from __future__ import annotations

import dataclasses
import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from scenarios.cosim.master import run_case
from scenarios.scenario.loader import Experiment, load_scenario
from tests.support.fmu_support import Instance

ROOT = Path(__file__).resolve().parents[1]
FMI2_LAST_SUCCESSFUL_TIME = 2


@pytest.fixture
def fastpath(monkeypatch):
    """Set EHA_FMU_FASTPATH for the instances created afterwards ("1" or "0")."""
    def choose(on: bool) -> None:
        monkeypatch.setenv("EHA_FMU_FASTPATH", "1" if on else "0")
    return choose


def _native(fmu_dir: Path, name: str) -> Path:
    import json
    import zipfile
    fmu = fmu_dir / f"{name}.fmu"
    stamp = json.loads(zipfile.ZipFile(fmu).read("resources/eha_build.json"))
    if stamp["loading"] != "native":
        pytest.skip(f"{name} was built without the native shim ({stamp['loading']})")
    return fmu


def test_closed_loop_is_bit_identical_with_and_without_the_fast_path(project_fmu_dir, fastpath):
    _native(project_fmu_dir, "EhaPlant")
    paper = load_scenario(ROOT / "scenarios" / "paper.toml", fmu_dir=project_fmu_dir)
    case = next(c for c in paper.cases if c.name == "sine-FLFC")
    e = case.experiment
    case = dataclasses.replace(case, experiment=Experiment(e.start, 1.0, e.step, e.tolerance))
    runs = {}
    for on in (True, False):
        fastpath(on)
        runs[on] = run_case(case)
    assert runs[True].columns == runs[False].columns
    np.testing.assert_array_equal(runs[True].data, runs[False].data)
    assert runs[True].data.shape[0] == 1001


def _session(fmu: Path, on: bool, fastpath, name: str):
    """Steps, a NaN input (a refused step), a reset, steps again: what the host sees."""
    fastpath(on)
    inst = Instance(fmu, name=name).init()
    seen = {"outputs": [], "status": [], "last": []}
    outs = [v.name for v in inst.md.modelVariables if v.causality == "output"]
    ins = [v.name for v in inst.md.modelVariables if v.causality == "input"]
    for k in range(5):
        inst.set(**{n: 0.001 * (k + 1) for n in ins})
        inst.fmu.doStep(k * 1e-3, 1e-3)
        seen["outputs"].append(inst.get(*outs))
        seen["last"].append(inst.fmu.getRealStatus(FMI2_LAST_SUCCESSFUL_TIME))
    inst.set(**{ins[0]: float("nan")})
    try:
        inst.fmu.doStep(5e-3, 1e-3)
        seen["status"].append(0)
    except FMICallException as exc:
        seen["status"].append(exc.status)
    seen["last"].append(inst.fmu.getRealStatus(FMI2_LAST_SUCCESSFUL_TIME))
    inst.fmu.reset()
    inst.init()
    for k in range(3):
        inst.set(**{n: 0.002 * (k + 1) for n in ins})
        inst.fmu.doStep(k * 1e-3, 1e-3)
        seen["outputs"].append(inst.get(*outs))
    seen["log"] = [(s, m.replace(f"'{name}'", "'X'")) for s, m in inst.messages]
    inst.close()
    return seen


@pytest.mark.parametrize("model", ["EhaPlant", "FlfcController"])
def test_statuses_logs_and_last_successful_time_are_pythonfmus(project_fmu_dir, fastpath, model):
    fmu = _native(project_fmu_dir, model)
    fast = _session(fmu, True, fastpath, f"fast-{model}")
    slow = _session(fmu, False, fastpath, f"slow-{model}")
    assert fast["outputs"] == slow["outputs"]
    assert fast["status"] == slow["status"] == [2]          # fmi2Discard for the NaN input
    assert fast["last"] == slow["last"]
    assert fast["last"][:5] == pytest.approx([1e-3, 2e-3, 3e-3, 4e-3, 5e-3], abs=1e-15)
    assert fast["last"][5] == 5e-3                          # the refused step: where it began
    assert fast["log"] == slow["log"]
    assert any(s >= 3 and "not finite" in m for s, m in fast["log"]), fast["log"]
    # after the reset the instance steps like a fresh one (the shim took the new slave)
    assert fast["outputs"][5:] != fast["outputs"][:3]


EXIT_SCRIPT = textwrap.dedent("""
    import sys
    sys.path.insert(0, {root!r})
    from tests.support.fmu_support import Instance
    first = Instance({fmu!r})
    first.init()
    first.fmu.doStep(0.0, 1e-3)
    first.close()
    again = Instance({fmu!r}, unzip=first.unzip)
    again.init()
    again.fmu.doStep(0.0, 1e-3)
    print("DONE")
""")


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
def test_no_invalid_memory_access_when_the_host_exits(project_fmu_dir, tmp_path):
    """PythonFMU 0.7's binary reads (and releases again) its destroyed Python state at exit;
    the heap damage aborted about half of such processes. Valgrind sees the invalid read
    deterministically; the shim's exit handler removes it (docs/interop.md)."""
    fmu = _native(project_fmu_dir, "Reference")
    script = tmp_path / "exit.py"
    script.write_text(EXIT_SCRIPT.format(root=str(ROOT), fmu=str(fmu)))
    env = dict(os.environ, PYTHONMALLOC="malloc")
    r = subprocess.run(["valgrind", "--error-limit=no", "--num-callers=12", sys.executable,
                        str(script)], capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0 and "DONE" in r.stdout, r.stderr[-3000:]
    assert "ERROR SUMMARY" in r.stderr, r.stderr[-2000:]
    bad = [b for b in re.split(r"^==\d+== ?$", r.stderr, flags=re.M)
           if "Invalid" in b and "binaries/linux64" in b]
    assert not bad, "".join(bad)[:3000]


def test_ctrl_c_inside_an_fmu_interrupts_eha_run(project_fmu_dir, tmp_path):
    """A Ctrl-C that lands in the slave's Python code during a fast call loses that instance
    (fmi2Fatal, as in PythonFMU), but the shim raises the interrupt again in the host: eha run
    stops with exit status 130 ("interrupted") instead of failing the case and going on."""
    import signal
    import time
    _native(project_fmu_dir, "EhaPlant")
    scenario = tmp_path / "long.toml"
    scenario.write_text("""name = "long"
[experiment]
stop = 600.0
step = 1e-3
[components.plant]
fmu = "EhaPlant"
inputs = { omega = 0.0, F_load = 0.0 }
record = ["x"]
[study]
case_name = "{plant}"
[study.factors.plant.a]
components.plant.inputs = { omega = 0.0, F_load = 0.0 }
[study.factors.plant.b]
components.plant.inputs = { omega = 1.0, F_load = 0.0 }
""")
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "scenarios.cli", "run", str(scenario), "--out",
                             str(out), "--no-plots", "--jobs", "1", "--fmu-dir",
                             str(project_fmu_dir), "--no-build"], env=env, cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    csv = out / "a.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if csv.is_file() and csv.stat().st_size > 20000:       # well into the first case
            break
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, (proc.returncode, stderr[-2000:])
    assert "interrupted" in stderr and "Fatal" not in stdout + stderr, stderr[-2000:]
    assert not (out / "b.csv").exists()                         # the second case never ran
