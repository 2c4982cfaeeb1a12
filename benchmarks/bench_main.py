"""The main job's speed goals (issues 15 and 23), as real-time factors and ratios measured in one run.

    python benchmarks/bench_main.py [--rounds N] [--python] [--profile] [--out FILE]
    python benchmarks/bench_main.py --plots [--base OLD_CHECKOUT --base-python PY] [--rounds N]

Each figure is one whole ``eha run scenarios/paper.toml --no-plots`` process (88 s
simulated: 8 cases), timed from its start to its exit, as a user sees it:

- ``cold``: the first run after install: the cache folder empty (``XDG_CACHE_HOME`` points
  at a fresh temporary folder; the C kernel and the C loop were built by pip install);
- ``warm``: the second run (the same cache folder), the default ``--jobs`` (the CPUs);
- ``warm-jobs1``: the same with ``--jobs 1`` (one process: the cases one after another);
- ``sine-FLFC``: ``--case sine-FLFC`` alone (20 s simulated), warm;
- ``python`` (with ``--python``): ``EHA_KERNEL=python``, the pure-Python kernel, for
  comparison (slow: about a minute on 2 cores).

The real-time factor is simulated time / wall time of the process. The CPU column counts
every process of the run: on Linux this benchmark is a child subreaper
(``PR_SET_CHILD_SUBREAPER``), so the processes that the run leaves behind when it exits
(multiprocessing's forkserver and its worker processes, which the ``eha`` process does
not wait for) become its children, and it waits for them after each run; their CPU time
joins the column with that of the ``eha`` process and the figure-drawing processes it
waited for. Elsewhere the column is the ``eha`` process and the children it waited for
(with ``--jobs`` > 1 that leaves out the workers). Goals: warm ≥ 15× on
2 cores at load ≤ 1, cold within 2× of warm (cold/warm ≤ 2), sine-FLFC ≥ 25× (checked
for the case as ``eha run`` reports it and for its whole process, start-up included).
The machine may be shared: every run records the 1-minute load average before and after it and the CPU
time of the process and its workers; with ``--rounds N`` the warm runs are repeated in
interleaved rounds (warm, warm-jobs1, sine-FLFC, …) and the figures are the best (least
disturbed) and the median. ``--profile`` adds a pyinstrument profile of the warm sine-FLFC
case in one process (``--jobs 1``), its top lines printed (needs the ``bench`` extra).

``--plots`` (issue 23) adds, in every round, the whole ``eha run scenarios/paper.toml``
process *with* its eight figures (``plots``) beside the same without (``warm``), and with
``--base DIR`` the same two runs of another checkout of the project (``base-warm``,
``base-plots``: e.g. the code before, with ``--base-python`` the Python of its own venv),
interleaved, so that the before and after are measured side by side. The other checkout's
FMUs are built from its own source into a temporary folder (``--fmu-dir``), and with
``--base`` neither tree writes bytecode (``PYTHONDONTWRITEBYTECODE=1``: every process of
both compiles the project's modules, about 0.2 s), so that nothing is written into the
other checkout. (A ``PYTHONPYCACHEPREFIX`` would make its processes compile numpy, scipy
and matplotlib too, the caches of the installed packages being ignored.) Goal (issue 23):
the whole process with its figures ≤ 3.0 s, at load ≤ 1 on 2 cores.

The FMUs are built (if stale) before anything is timed. Writes ``benchmarks/results/
main.json``.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
SIMULATED = {"paper": 88.0, "sine-FLFC": 20.0}
GOALS = {"warm_rtf": 15.0, "cold_over_warm": 2.0, "sine_flfc_rtf": 25.0, "plots_wall_s": 3.0}


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _become_subreaper() -> bool:
    """Make this process the reaper of the orphans among its descendants (Linux), so that
    :func:`_reap_orphans` can wait for them and count their CPU time; False elsewhere."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes
    libc = ctypes.CDLL(None, use_errno=True)
    return libc.prctl(36, 1, 0, 0, 0) == 0              # PR_SET_CHILD_SUBREAPER


def _reap_orphans(timeout: float = 10.0) -> None:
    """Wait for the processes a run left behind (they end when the run's pipes close)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return                                        # none left
        if pid == 0:
            if time.monotonic() > deadline:
                print("warning: a process of the run is still alive; its CPU time is not "
                      "counted", file=sys.stderr)
                return
            time.sleep(0.005)


def run_eha(args: list[str], env: dict, out: Path, *, plots: bool = False,
            python: str = sys.executable, root: Path = ROOT) -> dict:
    """One ``eha run`` process (of the checkout ``root``, with ``python``): wall, CPU (itself
    and its workers), load before/after."""
    cmd = [python, "-m", "scenarios.cli", "run", str(root / "scenarios" / "paper.toml"),
           *([] if plots else ["--no-plots"]), "--out", str(out), *args]
    load0 = os.getloadavg()[0]
    cpu0 = _children_cpu()
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, cwd=root, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    _reap_orphans()
    cpu = _children_cpu() - cpu0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    summary = json.loads((out / "summary.json").read_text())
    sim = summary["metadata"]["simulated_time_s"]
    return {"wall_s": wall, "cpu_s": cpu, "simulated_s": sim, "rtf": sim / wall,
            "kernel": summary["metadata"]["kernel"], "load_before": load0,
            "load_after": os.getloadavg()[0], "header": proc.stderr.splitlines()[0],
            "cases": {n: round(c["real_time_factor"], 2) for n, c in summary["cases"].items()},
            "figures": len(list(out.glob("*.png")))}


def _env(cache: Path, root: Path = ROOT, **extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "EHA_KERNEL"}
    env.update(XDG_CACHE_HOME=str(cache), PYTHONPATH=str(root), **extra)
    return env


def _line(name: str, r: dict) -> str:
    return (f"{name:<12} {r['wall_s']:8.2f} {r['cpu_s']:8.2f} {r['rtf']:8.2f} "
            f"{r['load_before']:6.2f} {r['load_after']:6.2f}  {r['kernel']}")


def profile(env: dict, out: Path, top: int = 40) -> str:
    """pyinstrument's flat profile (self time per function) of the warm sine-FLFC case in
    one process."""
    if shutil.which("pyinstrument", path=str(Path(sys.executable).parent)) is None:
        try:
            import pyinstrument  # noqa: F401
        except ImportError:
            return "(pyinstrument is not installed: pip install -e '.[bench]')"
    cmd = [sys.executable, "-m", "pyinstrument", "-p", "flat", "-p", "show_all",
           "-o", str(out / "profile.txt"),
           "-m", "scenarios.cli", "run", str(PAPER), "--no-plots", "--case", "sine-FLFC",
           "--jobs", "1", "--out", str(out / "prof")]
    subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True, check=True)
    return "\n".join((out / "profile.txt").read_text().splitlines()[:top])


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=2, help="rounds of the warm runs (default 2)")
    ap.add_argument("--python", action="store_true", help="also the pure-Python kernel")
    ap.add_argument("--profile", action="store_true", help="profile the warm sine-FLFC case")
    ap.add_argument("--plots", action="store_true",
                    help="also the whole run with its figures, beside --no-plots (issue 23)")
    ap.add_argument("--base", default=None, metavar="DIR",
                    help="with --plots: another checkout (e.g. the code before), run side by "
                         "side")
    ap.add_argument("--base-python", default=sys.executable, metavar="PY",
                    help="the Python of --base (default: this one)")
    ap.add_argument("--plots-only", action="store_true",
                    help="with --plots: only the runs with and without figures (no cold, "
                         "--jobs 1 or sine-FLFC runs)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "main.json"))
    return ap


class _Runs:
    """The timed ``eha run`` processes, by run name, each printed as it ends."""

    def __init__(self, tmp: Path, env: dict):
        self.tmp = tmp
        self.env = env
        self.runs: dict[str, list[dict]] = {}

    def one(self, name, extra, env=None, **kw) -> None:
        r = run_eha(extra, self.env if env is None else env, self.tmp / name, **kw)
        self.runs.setdefault(name, []).append(r)
        print(_line(name, r), flush=True)
        shutil.rmtree(self.tmp / name, ignore_errors=True)


def _measure(args, tmp: Path) -> tuple[dict[str, list[dict]], str | None]:
    """Every run of the benchmark, in its order (ABBA rounds), and the profile if asked."""
    cache = tmp / "cache"                       # an empty cache: the first run validates
    cache.mkdir()
    env = _env(cache)
    print(f"{'run':<12} {'wall [s]':>8} {'CPU [s]':>8} {'RTF':>8} {'load0':>6} "
          f"{'load1':>6}  kernel")
    r = _Runs(tmp, env)
    one, runs = r.one, r.runs
    base = Path(args.base).resolve() if args.base else None
    if base is not None:
        base_fmus, base_cache = tmp / "base-fmus", tmp / "base-cache"
        base_cache.mkdir()
        # neither tree writes bytecode (nothing is written into the other checkout), so
        # both compile the project's own modules in every process, as equals
        env["PYTHONDONTWRITEBYTECODE"] = "1"
        base_env = _env(base_cache, base, PYTHONDONTWRITEBYTECODE="1")
        subprocess.run([args.base_python, "-m", "scenarios.cli", "build", "--out",
                        str(base_fmus)], cwd=base, check=True, capture_output=True,
                       env=base_env)
        base_kw = dict(env=base_env, python=args.base_python, root=base)
        base_args = ["--fmu-dir", str(base_fmus), "--no-build"]
        one("base-warm", base_args, **base_kw)          # its caches: compiled, then warm
    args.plots = args.plots or args.plots_only
    one("warm" if args.plots_only else "cold", [])      # the first run validates the scenario
    if args.plots_only:
        runs.pop("warm")
    for i in range(args.rounds):
        mine = [lambda: one("warm", [])]
        if args.plots:
            mine.append(lambda: one("plots", [], plots=True))
        theirs = [] if base is None else [
            lambda: one("base-warm", base_args, **base_kw),
            lambda: one("base-plots", base_args, plots=True, **base_kw)]
        # ABBA: the other checkout first in every other round, so that a load that
        # rises or falls over the rounds favours neither
        for run in (mine + theirs if i % 2 == 0 else theirs + mine):
            run()
        if not args.plots_only:
            one("warm-jobs1", ["--jobs", "1"])
            one("sine-FLFC", ["--case", "sine-FLFC"])
    if base is not None:
        runs["base-warm"] = runs["base-warm"][1:]          # the first one warmed its caches
    if args.python:
        one("python", [], env=_env(cache, EHA_KERNEL="python"))
    prof = profile(env, tmp) if args.profile else None
    return runs, prof


def _figures(runs: dict[str, list[dict]], plots_only: bool) -> dict:
    """The figures of the runs: best and median real-time factors, the ratios."""
    def best(name):
        return max(runs[name], key=lambda r: r["rtf"])

    for name in ("plots", "base-plots"):
        if any(r["figures"] != 8 for r in runs.get(name, [])):
            raise SystemExit(f"{name}: a run did not write the 8 figures")

    figures = {"cpus": os.cpu_count(), "warm_rtf": best("warm")["rtf"],
               "warm_wall_s": best("warm")["wall_s"],
               "warm_rtf_median": statistics.median(r["rtf"] for r in runs["warm"])}
    if not plots_only:
        warm, cold, sine = best("warm"), runs["cold"][0], best("sine-FLFC")
        figures.update({
            "warm_jobs1_rtf": best("warm-jobs1")["rtf"],
            "cold_rtf": cold["rtf"],
            "cold_over_warm": cold["wall_s"] / warm["wall_s"],
            # side by side: the first warm run against the cold run just before it
            "cold_over_first_warm": cold["wall_s"] / runs["warm"][0]["wall_s"],
            "jobs1_over_jobs": [a["wall_s"] / b["wall_s"] for a, b in zip(runs["warm-jobs1"],
                                                                          runs["warm"])],
            "sine_flfc_rtf": sine["rtf"],
            "sine_flfc_case_rtf": sine["cases"]["sine-FLFC"],
        })
    figures["load_max"] = max(r["load_before"] for rs in runs.values() for r in rs)
    if "plots" in runs:
        figures["plots_wall_s"] = best("plots")["wall_s"]
        figures["plots_wall_s_median"] = statistics.median(r["wall_s"] for r in runs["plots"])
        figures["plots_over_no_plots"] = [a["wall_s"] / b["wall_s"]
                                          for a, b in zip(runs["plots"], runs["warm"])]
        # CPU seconds of the whole run (every process, see the CPU column) and the cores it
        # kept busy: with 2 cores the wall time cannot fall below CPU / 2
        for name, key in (("warm", "no_plots"), ("plots", "plots")):
            figures[f"{key}_cpu_s_median"] = statistics.median(r["cpu_s"] for r in runs[name])
            figures[f"{key}_cores_busy_median"] = statistics.median(
                r["cpu_s"] / r["wall_s"] for r in runs[name])
    if "base-plots" in runs:
        figures["base_plots_wall_s"] = best("base-plots")["wall_s"]
        figures["base_no_plots_wall_s"] = best("base-warm")["wall_s"]
        figures["base_plots_over_no_plots"] = [a["wall_s"] / b["wall_s"] for a, b in
                                               zip(runs["base-plots"], runs["base-warm"])]
        # side by side, round by round: the run with figures before / now
        figures["base_plots_over_plots"] = [a["wall_s"] / b["wall_s"]
                                            for a, b in zip(runs["base-plots"], runs["plots"])]
    if "python" in runs:
        figures["python_rtf"] = runs["python"][0]["rtf"]
        figures["python_over_warm"] = runs["python"][0]["wall_s"] / runs["warm"][-1]["wall_s"]
    return figures


def _goals(figures: dict, plots_only: bool) -> dict[str, bool]:
    goals = {"warm_rtf >= 15": figures["warm_rtf"] >= GOALS["warm_rtf"]}
    if not plots_only:
        goals.update({
            "cold/warm <= 2": figures["cold_over_warm"] <= GOALS["cold_over_warm"],
            # the case as eha run reports it (summary.json), and its whole process with the
            # start-up (Python, the imports, the scenario's validation) included
            "sine-FLFC case rtf >= 25": figures["sine_flfc_case_rtf"] >= GOALS["sine_flfc_rtf"],
            "sine-FLFC whole process rtf >= 25": figures["sine_flfc_rtf"]
            >= GOALS["sine_flfc_rtf"],
        })
    if "plots_wall_s" in figures:
        goals["whole process with figures <= 3.0 s"] = (figures["plots_wall_s"]
                                                       <= GOALS["plots_wall_s"])
    return goals


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    subreaper = _become_subreaper()

    subprocess.run([sys.executable, "-m", "scenarios.cli", "build", "--stale"], cwd=ROOT,
                   check=True, capture_output=True, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    with tempfile.TemporaryDirectory(prefix="bench-main-") as tmp:
        runs, prof = _measure(args, Path(tmp))
    figures = _figures(runs, args.plots_only)
    goals = _goals(figures, args.plots_only)
    print()
    for k, v in figures.items():
        print(f"  {k}: {v if not isinstance(v, float) else round(v, 2)}")
    print("goals (valid at load <= 1 on 2 cores; load here up to "
          f"{figures['load_max']:.1f}):")
    for k, ok in goals.items():
        print(f"  {k}: {'met' if ok else 'NOT met'}")
    if prof:
        print("\nprofile of the warm sine-FLFC case (--jobs 1):\n" + prof)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"runs": runs, "figures": figures, "goals": goals,
                               "cpu_counts_every_process": subreaper,
                               "profile": prof, "python": platform.python_version(),
                               "platform": platform.platform()}, indent=1))
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
