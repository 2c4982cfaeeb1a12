"""The ``eha`` command line: a thin argparse front, each branch calls one library function."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

DEFAULT_FMU_DIR = Path("fmus") / "dist"


def _cmd_build(args: argparse.Namespace) -> int:
    from fmus.build import build_all

    for path in build_all(Path(args.out), names=args.only or None, progress=print):
        pass
    return 0


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="eha",
        description="FMI co-simulation of an electro-hydraulic actuator (EHA): build the FMUs, "
                    "run scenarios, compare controllers.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("build", help="build every project FMU into fmus/dist/",
                       description="Build every FMU the project defines (plant, controllers, "
                                   "reference) from the current source into a folder.")
    p.add_argument("--out", default=str(DEFAULT_FMU_DIR), help="output folder (default: %(default)s)")
    p.add_argument("--only", nargs="+", metavar="MODEL", help="build only these models")
    p.set_defaults(func=_cmd_build)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = make_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
