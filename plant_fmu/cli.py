"""``pneumatic-plant``: build the plant FMU and run an open-loop demo through fmpy."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _cmd_build(args: argparse.Namespace) -> int:
    from .build import build_fmu

    baked = None
    if args.params is not None:
        from .fit import read_start

        baked = read_start(args.params)
    path = build_fmu(args.out, params=baked)
    print(f"built {path}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    run_demo(Path(args.fmu), Path(args.out))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="pneumatic-plant",
        description="The pneumatic cylinder plant as an FMI 2.0 co-simulation FMU.")
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="build the FMU",
                       description="Build PneumaticCylinder.fmu with pythonfmu.")
    b.add_argument("--out", default="dist/PneumaticCylinder.fmu",
                   help="FMU path or folder (default: %(default)s)")
    b.add_argument("--params", type=Path, metavar="FILE.toml",
                   help="bake the [plant] table of a parameters file (e.g. fit's "
                        "fitted.toml) into the FMU's parameter defaults")
    b.set_defaults(func=_cmd_build)
    d = sub.add_parser("demo", help="open-loop demo through fmpy",
                       description="Build the FMU if needed, drive it open loop through "
                       "fmpy with a fixed valve sequence, print figures and save a plot.")
    d.add_argument("--fmu", default="dist/PneumaticCylinder.fmu", help="FMU to run "
                   "(built if missing; default: %(default)s)")
    d.add_argument("--out", default="out/demo", help="output folder (default: %(default)s)")
    d.set_defaults(func=_cmd_demo)
    from .fitcli import add_fit_parser

    add_fit_parser(sub)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (OSError, ValueError, RuntimeError) as exc:
        print(f"pneumatic-plant: error: {_describe(exc)}", file=sys.stderr)
        return 1


def _describe(exc: BaseException) -> str:
    """One line for an error: an OSError's text and path without the errno prefix."""
    if isinstance(exc, OSError) and exc.strerror:
        where = f": {exc.filename!r}" if exc.filename else ""
        return f"{exc.strerror}{where}"
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


if __name__ == "__main__":
    sys.exit(main())
