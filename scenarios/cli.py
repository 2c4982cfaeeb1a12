"""The ``eha`` command line: a thin argparse front, each branch calls one library function.

    eha build                      build every project FMU into fmus/dist/
    eha run scenarios/paper.toml   run a scenario (builds missing or stale FMUs first)
    eha check SCENARIO             check a scenario file without running it

Exit codes: 0 success, 1 a case of the run failed (the others still ran),
2 a bad scenario file or bad command line (the message names file and key).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

EXIT_OK, EXIT_RUN_FAILED, EXIT_BAD_SCENARIO = 0, 1, 2


def _default_fmu_dir() -> Path:
    from .loader import project_fmu_dir
    try:
        return project_fmu_dir()
    except Exception:
        return Path("fmus") / "dist"


def _cmd_build(args: argparse.Namespace) -> int:
    from fmus.build import build_all

    out = Path(args.out) if args.out else _default_fmu_dir()
    paths = build_all(out, names=args.only or None, progress=print,
                      only_stale=args.stale)
    if not paths:
        print(f"all FMUs in {out} are up to date")
    return EXIT_OK


def _load(args: argparse.Namespace, build: bool):
    """Load and check the scenario; build missing/stale project FMUs it uses if ``build``."""
    from .loader import ScenarioError, load_scenario

    fmu_dir = Path(args.fmu_dir) if args.fmu_dir else _default_fmu_dir()

    def prepare(names: list[str]) -> None:
        if not build:
            return
        from fmus.build import build_all, stale
        todo = stale(fmu_dir, names)
        if todo:
            print(f"Building {len(todo)} FMU{'s' if len(todo) != 1 else ''} "
                  f"({', '.join(todo)}) into {fmu_dir}/ ...", file=sys.stderr)
            build_all(fmu_dir, names=todo, progress=lambda m: print("  " + m, file=sys.stderr))

    try:
        return load_scenario(args.scenario, fmu_dir=fmu_dir, prepare=prepare)
    except ScenarioError as exc:
        print(f"eha: bad scenario {args.scenario}", file=sys.stderr)
        print(str(exc), file=sys.stderr)
        return None


def _cmd_check(args: argparse.Namespace) -> int:
    scenario = _load(args, build=not args.no_build)
    if scenario is None:
        return EXIT_BAD_SCENARIO
    print(f"{scenario.path}: ok, {len(scenario.cases)} case"
          f"{'s' if len(scenario.cases) != 1 else ''}:")
    for c in scenario.cases:
        e = c.experiment
        comps = ", ".join(f"{n}={comp.fmu.model_name}" for n, comp in c.components.items())
        print(f"  {c.name}: {e.start:g}..{e.stop:g} s, step {e.step:g} s, {c.algorithm} "
              f"{' -> '.join(c.order)}; {comps}")
    return EXIT_OK


def _cmd_run(args: argparse.Namespace) -> int:
    from .runner import run_study

    scenario = _load(args, build=not args.no_build)
    if scenario is None:
        return EXIT_BAD_SCENARIO
    names = [c.name for c in scenario.cases]
    if args.case:
        unknown = [c for c in args.case if c not in names]
        if unknown:
            print(f"eha: unknown case(s) {', '.join(unknown)} in {args.scenario} "
                  f"(cases: {', '.join(names)})", file=sys.stderr)
            return EXIT_BAD_SCENARIO
    out = Path(args.out) if args.out else Path("results") / scenario.name
    try:
        run = run_study(scenario, out, algorithm=args.master, stream=sys.stderr,
                        plots=not args.no_plots, only=args.case or None, keep=True)
    except KeyboardInterrupt:
        print("\neha: interrupted; the CSV files hold the rows written so far", file=sys.stderr)
        return 130
    print(run.tables)
    print(f"Results in {out}/: summary.json, summary.md, one CSV per case"
          + (f", {len(run.figures)} plots" if run.figures else ""))
    if run.failed:
        print(f"eha: {len(run.failed)} case(s) failed: {', '.join(run.failed)} "
              f"(see {out / 'summary.json'})", file=sys.stderr)
        return EXIT_RUN_FAILED
    return EXIT_OK


class _Parser(argparse.ArgumentParser):
    def error(self, message):                  # usage errors: exit 2, no traceback
        self.print_usage(sys.stderr)
        self.exit(EXIT_BAD_SCENARIO, f"{self.prog}: error: {message}\n")


def make_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="eha",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="FMI co-simulation of an electro-hydraulic actuator (EHA): build the FMUs, "
                    "run scenarios, compare controllers.",
        epilog="Start here:\n"
               "  eha run scenarios/paper.toml     the paper's study: 4 controllers x step and "
               "sine;\n"
               "                                   table on the terminal, results/paper/ holds "
               "the CSVs,\n"
               "                                   summary.json, summary.md and the plots\n"
               "  eha run --help                   options of a run\n"
               "  eha check SCENARIO               check a scenario file without running it\n")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    p = sub.add_parser("build", help="build every project FMU into fmus/dist/",
                       description="Build every FMU the project defines (plant, controllers, "
                                   "reference) from the current source into a folder. "
                                   "`eha run` does this by itself for missing or stale FMUs.")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default: fmus/dist/ of the project)")
    p.add_argument("--only", nargs="+", metavar="MODEL", help="build only these models")
    p.add_argument("--stale", action="store_true",
                   help="build only FMUs that are missing or older than their source")
    p.set_defaults(func=_cmd_build)

    fmt = ("Scenario files are TOML; see scenarios/paper.toml for a commented example and "
           "the README section 'Scenario files'.")
    p = sub.add_parser(
        "run", help="run a scenario: every case, then summary, table and plots",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run every case of a scenario through the fmpy co-simulation master.\n\n"
                    "Missing or stale project FMUs are built first. Each case writes\n"
                    "OUT/<case>.csv (time and the recorded variables, SI units) while it runs;\n"
                    "then OUT/summary.json (metrics, eta ratios, metadata), OUT/summary.md\n"
                    "(the table printed on the terminal) and the PNG plots are written.\n"
                    "A failing case is reported and the others still run (exit code 1);\n"
                    "a bad scenario file stops before anything runs (exit code 2).",
        epilog="Examples:\n"
               "  eha run scenarios/paper.toml\n"
               "  eha run scenarios/paper.toml --master jacobi --out results/paper-jacobi\n"
               "  eha run scenarios/load_steps.toml --case step2kN-LFC step2kN-FLFC\n\n" + fmt)
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file (.toml)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output folder (default: results/<scenario name>/)")
    p.add_argument("--master", choices=("gauss-seidel", "jacobi"), default=None,
                   help="master algorithm for every case, overriding the scenario's "
                        "(gauss-seidel: each component sees the outputs of those before it "
                        "in the order; jacobi: all see the previous step's outputs, one "
                        "sample more delay)")
    p.add_argument("--case", nargs="+", metavar="NAME", help="run only these cases")
    p.add_argument("--fmu-dir", metavar="DIR", default=None,
                   help="folder of the project FMUs (default: fmus/dist/ of the project)")
    p.add_argument("--no-build", action="store_true",
                   help="do not build missing or stale project FMUs")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("check", help="check a scenario file without running it",
                       description="Read a scenario, expand its study and check everything "
                                   "(keys, times, FMUs, variables, connections); print the "
                                   "cases. Exit code 2 and every problem if it is bad. " + fmt)
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file (.toml)")
    p.add_argument("--fmu-dir", metavar="DIR", default=None,
                   help="folder of the project FMUs (default: fmus/dist/ of the project)")
    p.add_argument("--no-build", action="store_true",
                   help="do not build missing or stale project FMUs")
    p.set_defaults(func=_cmd_check)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = make_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return EXIT_BAD_SCENARIO
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
