"""The Python API (scenarios.api): the README's example as it stands, in-memory results equal
to the files of `eha run` (CSV byte for byte, the MAT-file read back with loadmat), overrides,
errors, and the conventions of the command (``--version``, ``python -m scenarios``).

The paper's study with short stop times (0.3 s steps, 1 s sines: 5.2 s simulated) is run
once by `eha run --format csv,mat --jobs 2` and once in memory.
"""
from __future__ import annotations

import io
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import scenarios
from scenarios.cli import EXIT_CODES, main
from scenarios.cosim.results import jsonable, read_csv

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
TIMING = ("wall_time_s", "real_time_factor")


def example() -> tuple[str, str]:
    """(where, code) of the API example: the first ```python block of README.md's "Python
    API" section when the README has one, else of docs/api.md."""
    fence = re.compile(r"^```python\n(.*?)^```", re.M | re.S)
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    section = re.search(r"^(#+) Python API[^\n]*\n(.*?)(?=^#{1,2} |\Z)", readme, re.M | re.S)
    if section:
        block = fence.search(section.group(2))
        if block:
            return "README.md", block.group(1)
    block = fence.search((ROOT / "docs" / "api.md").read_text(encoding="utf-8"))
    assert block, "docs/api.md has no ```python block"
    return "docs/api.md", block.group(1)


@pytest.fixture
def project_fmus(project_fmu_dir, monkeypatch):
    """scenarios.load() finds the session's FMUs where it looks by default."""
    from scenarios.model import fmu
    monkeypatch.setattr(fmu, "project_fmu_dir", lambda: project_fmu_dir)
    return project_fmu_dir


def test_the_readme_example_runs(tmp_path, monkeypatch, project_fmus):
    where, code = example()
    monkeypatch.chdir(tmp_path)
    (tmp_path / "scenarios").symlink_to(ROOT / "scenarios")
    ns: dict = {"__name__": "__example__"}
    exec(compile(code, where, "exec"), ns)
    res, run = ns["res"], ns["run"]
    assert res.status == "ok" and res.units["plant.x"] == "m"
    assert isinstance(ns["x"], np.ndarray) and len(ns["x"]) == len(ns["t"]) == 20001
    assert 1e-8 < res.metrics["max_abs_error_m"] < 1e-5
    assert res.case.components["plant"].parameters["m_p"] == 24.0
    assert [r["pair"] for r in run.comparison["eta"]] == ["FLFC-LFC"]
    assert "η FLFC-LFC" in run.tables
    assert (tmp_path / "fig13.png").stat().st_size > 10_000
    from scipy.io import loadmat
    mat = loadmat(tmp_path / "results" / "what-if" / "paper.mat", squeeze_me=True,
                  struct_as_record=False)
    assert np.array_equal(mat["sine_FLFC"].plant_x, ns["x"])
    assert json.loads((tmp_path / "results" / "what-if" / "summary.json").read_text())[
        "metadata"]["overrides"] == {"plant.m_p": 24.0, "plant.alpha": 0.0}


# ----------------------------------------------------------------------------- short study

@pytest.fixture(scope="module")
def short_paper(tmp_path_factory) -> Path:
    from tests.support.fmu_support import short_paper
    return short_paper(tmp_path_factory.mktemp("short"))


@pytest.fixture(scope="module")
def cli_out(tmp_path_factory, short_paper, project_fmu_dir) -> Path:
    out = tmp_path_factory.mktemp("cli")
    stdout, stderr = io.StringIO(), io.StringIO()
    old = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = stdout, stderr
    try:
        code = main(["run", str(short_paper), "--out", str(out), "--format", "csv,mat",
                     "--jobs", "2", "--fmu-dir", str(project_fmu_dir)])
    finally:
        sys.stdout, sys.stderr = old
    assert code == 0, stderr.getvalue()
    assert "Results in" in stdout.getvalue() and "paper.mat" in stdout.getvalue()
    return out


@pytest.fixture(scope="module")
def study(short_paper, project_fmu_dir):
    return scenarios.load(short_paper, fmu_dir=project_fmu_dir, build=False)


@pytest.fixture(scope="module")
def memory_run(study):
    return study.run()


def test_cases_and_factors(study):
    assert list(study.cases) == [f"{s}-{c}" for s in ("step", "sine")
                                 for c in ("PID", "FPID", "LFC", "FLFC")]
    assert study.cases["sine-FLFC"] == {"signal": "sine", "controller": "FLFC"}
    assert study.factors == {"signal": ["step", "sine"],
                             "controller": ["PID", "FPID", "LFC", "FLFC"]}
    assert study.case("step-PID").experiment.stop == 0.3


def test_in_memory_results_are_those_of_eha_run(memory_run, cli_out, tmp_path):
    summary = json.loads((cli_out / "summary.json").read_text())
    assert memory_run.out_dir is None and list(memory_run) == list(summary["cases"])
    for name, res in memory_run.items():
        cols, rows = read_csv(cli_out / f"{name}.csv")
        assert res.status == "ok" and res.columns == cols
        assert res.data.dtype.names == tuple(cols) and len(res.data) == len(rows)
        for j, col in enumerate(cols):
            assert np.array_equal(res[col], rows[:, j]), (name, col)
        assert jsonable(res.metrics) == summary["cases"][name]["metrics"]      # NaN: null
    assert memory_run["sine-FLFC"].units["plant.p1"] == "Pa"
    assert memory_run["sine-FLFC"].units["time"] == "s"
    # written afterwards: the same CSVs byte for byte, the same summary but the timing
    files = memory_run.save(tmp_path, plots=False)
    assert {p.name for p in files} == {f"{n}.csv" for n in memory_run} | {"summary.json",
                                                                            "summary.md"}
    for name in memory_run:
        assert (tmp_path / f"{name}.csv").read_bytes() == (cli_out / f"{name}.csv").read_bytes()
    mine = json.loads((tmp_path / "summary.json").read_text())
    for s in (mine, summary):
        for c in s["cases"].values():
            for k in TIMING:
                c.pop(k)
        for k in TIMING + ("kernel",):
            s["metadata"].pop(k)
    summary.pop("mat")
    assert mine == summary


def _text(v) -> str:
    """A MATLAB char array as loadmat gives it: '' comes back as an empty array."""
    return "" if np.size(v) == 0 else str(v)


def test_the_mat_file_holds_the_csvs(cli_out, memory_run):
    from scipy.io import loadmat
    summary = json.loads((cli_out / "summary.json").read_text())
    assert summary["mat"]["file"] == "paper.mat"
    mat = loadmat(cli_out / "paper.mat", squeeze_me=True, struct_as_record=False)
    study = mat["study"]
    assert list(study.cases) == list(summary["cases"])
    for name, entry in summary["cases"].items():
        struct_name = summary["mat"]["structs"][name]
        assert struct_name == name.replace("-", "_") and getattr(study.structs, struct_name)
        s = mat[struct_name]
        assert s.name == name and s.status == "ok" and _text(s.error) == ""
        cols, rows = read_csv(cli_out / entry["csv"])
        for j, col in enumerate(cols):
            field = col.replace(".", "_")
            assert getattr(s.signals, field) == col
            assert np.array_equal(getattr(s, field), rows[:, j]), (name, col)
            assert _text(getattr(s.units, field)) == memory_run[name].units[col]
        for k, v in entry["metrics"].items():
            got = getattr(s.metrics, k)
            assert (v is None and np.isnan(got)) or got == v, (name, k)
        assert s.factors.controller == entry["controller"]
        assert s.metadata.algorithm == "gauss-seidel"
    assert study.eta_pct.FLFC_LFC == summary["eta_pct"]["FLFC-LFC"]
    assert study.metadata.scenario_sha256 == summary["metadata"]["scenario_sha256"]
    assert s.units.plant_x == "m" and s.units.time == "s"


def test_figures_in_memory_and_in_files(cli_out, memory_run):
    pngs = sorted(p.name for p in cli_out.glob("*.png"))
    assert len(pngs) == 8
    figs = memory_run.figures(pyplot=False)
    assert sorted(figs) == pngs
    sup = figs["fig11_sine_all.png"]._suptitle.get_text()
    assert sup.startswith("Fig. 11") and "PID, FPID, LFC, FLFC" in sup
    import matplotlib.pyplot as plt
    shown = memory_run.figures()                       # pyplot's: plt.show() shows them
    try:
        assert all(plt.fignum_exists(f.number) for f in shown.values())
    finally:
        for f in shown.values():
            plt.close(f)


def test_overrides(study, memory_run):
    base = memory_run["sine-FLFC"]
    same = study.run_case("sine-FLFC", overrides={"plant.m_p": 20.0})   # the default
    assert np.array_equal(same.data, base.data)
    heavier = study.run(["sine-FLFC"], overrides={"plant.m_p": 24.0, "plant.alpha": 0.0})
    res = heavier["sine-FLFC"]
    assert list(heavier) == ["sine-FLFC"] and res.status == "ok"
    assert res.case.components["plant"].parameters == {**base.case.components["plant"].parameters,
                                                      "m_p": 24.0, "alpha": 0.0}
    assert not np.array_equal(res["plant.x"], base["plant.x"])
    assert heavier.summary["metadata"]["overrides"] == {"plant.m_p": 24.0, "plant.alpha": 0.0}
    fig = heavier.figures(pyplot=False)["fig13_error_LFC_FLFC.png"]
    assert fig._suptitle.get_text().endswith("; overrides: plant.m_p = 24, plant.alpha = 0")
    jac = study.run_case("sine-FLFC", master="jacobi", step=2e-3, tolerance=1e-6)
    assert jac.algorithm == "jacobi" and jac.coupling_delay == {"controller": 1}
    assert len(jac["time"]) == 501 and jac["time"][1] == 2e-3
    assert jac.case.experiment.tolerance == 1e-6


def test_bad_input_is_one_exception_with_every_problem(study):
    with pytest.raises(scenarios.ScenarioError) as e:
        study.run(["sine-FLC"])
    assert e.value.problems == [f"{study.path}: cases: unknown case 'sine-FLC' (cases: "
                                + ", ".join(study.cases) + ")"]
    with pytest.raises(scenarios.ScenarioError) as e:
        study.run(overrides={"plant.m_pp": 1.0, "plnt.x": 2.0, "plant.x": 1.0,
                             "plant.omega": 2.0, "plant.m_p": "heavy"},
                  master="newton", step=7e-3, tolerance=2.0)
    p = f"{study.path}: "
    assert e.value.problems == [
        p + "master: must be 'gauss-seidel' or 'jacobi', got 'newton'",
        p + "overrides['plant.m_pp']: component 'plant' (EhaPlant) has no variable 'm_pp'",
        p + "overrides['plnt.x']: unknown component 'plnt' (components: plant, controller, "
            "reference)",
        p + "overrides['plant.x']: plant.x is an output: only a parameter or an input that is "
            "not connected can be set",
        p + "overrides['plant.omega']: input plant.omega is connected (controller.omega -> "
            "plant.omega): it cannot also be given a value",
        p + "overrides['plant.m_p']: type mismatch: 'm_p' is Real, got a string ('heavy')",
        p + "step: experiment: (stop - start) = 0.3 is not a whole number of steps of 0.007",
        p + "tolerance: experiment tolerance must lie in (0, 1), got 2.0",
        p + "step: experiment: (stop - start) = 1.0 is not a whole number of steps of 0.007",
    ]
    assert str(e.value).startswith("9 problems in the scenario:\n  " + p + "master")
    with pytest.raises(scenarios.ScenarioError) as e:
        scenarios.load(study.path.parent / "missing.toml")
    assert "cannot read the scenario" in e.value.problems[0]


def test_a_failing_case_is_a_status_not_an_exception(study):
    run = study.run(["step-PID", "step-LFC"], overrides={"plant.m_p": -1.0})
    assert run.failed == ["step-PID", "step-LFC"]
    res = run["step-PID"]
    assert res.status == "failed" and "m_p" in res.error and res.data is None
    with pytest.raises(KeyError, match="failed, it has no signals"):
        res["plant.x"]
    assert "failed" in repr(res)


def test_a_script_without_the_main_guard_is_told_so(tmp_path, short_paper, project_fmu_dir):
    """jobs=2 from a script that runs its cases when imported: every worker imports it again
    (multiprocessing's rule), leaves at once without a traceback, and each case's error
    says what to do; the script itself goes on to its end."""
    script = tmp_path / "unguarded.py"
    script.write_text(
        "import json, scenarios\n"
        f"study = scenarios.load({str(short_paper)!r}, fmu_dir={str(project_fmu_dir)!r}, "
        "build=False)\n"
        "run = study.run(['step-PID', 'step-FPID'], jobs=2, plots=False)\n"
        "print(json.dumps({n: [r.status, r.error] for n, r in run.items()}))\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT)] + [p for p in [os.environ.get("PYTHONPATH")] if p])}
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=300, env=env)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    got = json.loads(proc.stdout)                     # printed once: no worker got that far
    assert list(got) == ["step-PID", "step-FPID"]
    for status, error in got.values():
        assert status == "failed"
        assert error.startswith(f"the script {script} is imported again by every worker")
        assert 'if __name__ == "__main__":' in error and "jobs=1" in error


def test_to_pandas(memory_run, monkeypatch):
    res = memory_run["step-FLFC"]
    try:
        import pandas  # noqa: F401
    except ImportError:
        pass
    else:
        df = res.to_pandas()
        assert list(df.columns) == res.columns and df.attrs["units"]["plant.x"] == "m"
        assert np.array_equal(df["plant.x"].to_numpy(), res["plant.x"])
    monkeypatch.setitem(sys.modules, "pandas", None)          # as where it is not installed
    with pytest.raises(ImportError, match="pip install pandas"):
        res.to_pandas()


def test_version_python_m_and_exit_codes(capsys):
    proc = subprocess.run([sys.executable, "-m", "scenarios", "--version"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and re.fullmatch(r"eha \S+ \(eha-cosim, Python \S+\)\n",
                                                 proc.stdout), proc
    assert scenarios.__version__ in proc.stdout
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    assert EXIT_CODES in text
    for code in ("0 ", "1 ", "2 ", "130", "141"):
        assert f"\n  {code}" in EXIT_CODES
    # the one table in the docs says the same
    doc = (ROOT / "docs" / "api.md").read_text(encoding="utf-8")
    for line in EXIT_CODES.splitlines()[1:]:
        code = line.split()[0]
        if code.isdigit():
            assert f"\n| {code} |" in doc, code
