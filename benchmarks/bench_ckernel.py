"""The C kernel's two bindings side by side: the extension module and ctypes.

    python benchmarks/bench_ckernel.py [--rounds N] [--calls N]

``ehaplant/ckernel.c`` is loaded as a CPython extension module where Python's headers are
installed (the default binding) and through ctypes otherwise; both call the same C
functions and give the same results. Measured in one process, interleaved in rounds:

- the cost of one call of ``gammas``, ``rhs`` and ``advance_outputs`` (one 1 ms step of the
  plant on the sine, rtol 1e-8) through each binding, and of the Python kernel's
  ``gammas`` and ``rhs`` for scale (µs per call, best of the rounds);
- the FMU co-simulation of ``sine-FLFC`` of ``scenarios/paper.toml`` (20 s at 1 ms, the
  CSV written), as ``eha run`` runs it, with the plant and the FLFC's model on each
  binding: process CPU time and wall time, best and median of the rounds, the ratio
  measured within each round.

Writes ``benchmarks/results/ckernel.json``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import tempfile
import time
import timeit
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from ehaplant import ckernel                                  # noqa: E402
from ehaplant.kernel import python_kernel                     # noqa: E402
from ehaplant.params import EhaParams                         # noqa: E402


def per_call(kernel, calls: int) -> dict[str, float]:
    """µs per call of gammas, rhs and advance_outputs on ``kernel``."""
    P = kernel.pack(EhaParams().kernel())
    x, v, p1, p2 = 1e-3, 2e-3, 3.0e6, 2.0e6
    out = {"gammas": timeit.timeit(lambda: kernel.gammas(x, v, p1, p2, P), number=calls),
           "rhs": timeit.timeit(lambda: kernel.rhs(x, v, p1, p2, 10.0, 0.0, P), number=calls)}
    if kernel is not python_kernel:
        atol = kernel.pack([1e-8 * s for s in (1e-3, 1e-3, 1e5, 1e5)])
        n = max(1, calls // 20)
        state = [0.0, 0.0, 5e5, 6.7e5, 1e-4]

        def step(k=[0]):
            k[0] += 1
            w = 100.0 * math.sin(2 * math.pi * 0.1 * k[0] * 1e-3)
            r = kernel.advance_outputs(*state[:4], w, 0.0, 1e-3, state[4], 1e-3, 1e-8, atol, P)
            state[:5] = r[:5]
        out["advance_outputs"] = timeit.timeit(step, number=n) * calls / n
    return {k: t / calls * 1e6 for k, t in out.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds (best is kept)")
    ap.add_argument("--calls", type=int, default=100_000, help="calls per per-call figure")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "ckernel.json"))
    args = ap.parse_args(argv)

    ext = ckernel.c_kernel()
    if ext is None:
        print("no C kernel here (no compiler and no prebuilt library)")
        return 1
    if ext.binding != "extension":
        print("the C kernel loads through ctypes only here (no Python headers): nothing to compare")
        return 1
    bindings = {"extension": ext, "ctypes": ckernel.ctypes_kernel()}

    from fmudir import project_fmus
    from scenarios.cosim.master import run_case
    from scenarios.scenario.loader import load_scenario
    fmu_dir = project_fmus()
    scenario = load_scenario(ROOT / "scenarios" / "paper.toml", fmu_dir=fmu_dir)
    case = {c.name: c for c in scenario.cases}["sine-FLFC"]

    calls = {name: [] for name in (*bindings, "python")}
    loops = {name: [] for name in bindings}
    with tempfile.TemporaryDirectory(prefix="bench_ckernel_") as tmp:
        run_case(case, csv_path=Path(tmp) / "warm.csv", keep=False)      # loads everything
        for r in range(args.rounds):
            order = list(bindings) if r % 2 == 0 else list(bindings)[::-1]
            for name in order:
                calls[name].append(per_call(bindings[name], args.calls))
                ckernel._loaded[:] = [bindings[name]]     # the kernel the cores will take
                cpu, wall = time.process_time(), time.perf_counter()
                run_case(case, csv_path=Path(tmp) / f"{name}.csv", keep=False)
                loops[name].append((time.process_time() - cpu, time.perf_counter() - wall))
            calls["python"].append(per_call(python_kernel, args.calls // 10))
            print(f"round {r + 1}: " + ", ".join(f"{n} {loops[n][-1][0]:.3f} s CPU" for n in loops),
                  flush=True)
        ckernel._loaded[:] = [ext]
        same = (Path(tmp) / "extension.csv").read_bytes() == (Path(tmp) / "ctypes.csv").read_bytes()

    best_calls = {n: {f: min(c[f] for c in rows) for f in rows[0]} for n, rows in calls.items()}
    result = {"python": platform.python_version(), "rounds": args.rounds, "calls_us": best_calls,
              "csv_identical": same, "sine_FLFC": {}}
    print("\nµs per call (best of the rounds)")
    print(f"{'function':<16}" + "".join(f"{n:>12}" for n in best_calls))
    for f in ("gammas", "rhs", "advance_outputs"):
        print(f"{f:<16}" + "".join(f"{best_calls[n].get(f, float('nan')):12.2f}" for n in best_calls))
    print("\nsine-FLFC, the FMU co-simulation (20 s simulated; CSV written)")
    print(f"{'binding':<10} {'CPU best':>9} {'CPU median':>11} {'wall best':>10} {'RTF best':>9}")
    for n, rows in loops.items():
        cpu = [c for c, _ in rows]
        wall = [w for _, w in rows]
        result["sine_FLFC"][n] = {"cpu_best_s": min(cpu), "cpu_median_s": statistics.median(cpu),
                                  "wall_best_s": min(wall), "rtf_best": 20.0 / min(wall)}
        print(f"{n:<10} {min(cpu):9.3f} {statistics.median(cpu):11.3f} {min(wall):10.3f} "
              f"{20.0 / min(wall):9.1f}")
    ratios = [c / e for (e, _), (c, _) in zip(loops["extension"], loops["ctypes"])]
    result["sine_FLFC"]["ctypes_over_extension_cpu"] = ratios
    print(f"ctypes / extension (CPU, per round): {', '.join(f'{x:.2f}' for x in ratios)}; "
          f"the two CSVs {'identical' if same else 'DIFFER'}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    code = main()
    from scenarios.cosim.master import quick_exit
    quick_exit(code)
