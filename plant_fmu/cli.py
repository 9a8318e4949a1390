"""``pneumatic-plant``: build the plant FMU and run an open-loop demo through fmpy.

Exit status, as in every command of the toolkit: 0 done; 2 bad input or usage
(argparse's own refusals, and any ValueError or OSError a command raises: a missing
or unreadable file, an unknown key, a value out of range, an output that cannot be
written; one line naming the option or the file, :func:`plant_fmu.fileio.error_text`);
1 a failure that is not the input's (the FMU build tool failed); 130 on SIGINT
(Ctrl-C), 143 on SIGTERM and 129 on SIGHUP, with one line ``pneumatic-plant <command>:
interrupted`` / ``terminated`` / ``hung up``. SIGTERM and SIGHUP are raised as
:class:`plant_fmu.stops.Terminated` in the main thread, so the temporary files of the
atomic writes (:mod:`plant_fmu.fileio`) are removed on the way out, as on Ctrl-C; a
second signal ends the process at once. Every path option
goes through :func:`plant_fmu.fileio.path_arg` (an empty path is refused) and every
parameters file through :func:`plant_fmu.paramfile.read_params_file`.
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from .checks import InputError
from .fileio import error_text, path_arg
from .stops import Terminated, stop_signals_raise

#: Exit status of bad input or usage (argparse's, and pneumatic-servo's / -hil's).
EXIT_INPUT = InputError.EXIT_STATUS
#: Exit status of a failure that is not the input's (the build tool failed).
EXIT_FAILED = 1


def _cmd_build(args: argparse.Namespace) -> int:
    from .build import build_fmu

    baked = None
    if args.params is not None:
        from .paramfile import read_params_file

        baked = read_params_file(args.params, what="--params").plant
    path = build_fmu(args.out, params=baked)
    print(f"built {path}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    run_demo(args.fmu, args.out)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="pneumatic-plant",
        description="The pneumatic cylinder plant as an FMI 2.0 co-simulation FMU.")
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="build the FMU",
                       description="Build PneumaticCylinder.fmu with pythonfmu.")
    b.add_argument("--out", type=path_arg, default=Path("dist/PneumaticCylinder.fmu"),
                   help="FMU path or folder (default: %(default)s)")
    b.add_argument("--params", type=path_arg, metavar="FILE.toml",
                   help="bake the [plant] table of a parameters file (e.g. fit's "
                        "fitted.toml) into the FMU's parameter defaults; the file is read "
                        "as every command reads one (unknown tables or keys are refused)")
    b.set_defaults(func=_cmd_build)
    d = sub.add_parser("demo", help="open-loop demo through fmpy",
                       description="Build the FMU if needed, drive it open loop through "
                       "fmpy with a fixed valve sequence, print figures and save a plot.")
    d.add_argument("--fmu", type=path_arg, default=Path("dist/PneumaticCylinder.fmu"),
                   help="FMU to run (built if missing; default: %(default)s)")
    d.add_argument("--out", type=path_arg, default=Path("out/demo"),
                   help="output folder (default: %(default)s)")
    d.set_defaults(func=_cmd_demo)
    from .fitcli import add_fit_parser

    add_fit_parser(sub)
    args = parser.parse_args(argv)
    try:
        with stop_signals_raise():
            return int(args.func(args))
    except (OSError, ValueError) as exc:
        print(f"pneumatic-plant: error: {error_text(exc)}", file=sys.stderr)
        return EXIT_INPUT
    except RuntimeError as exc:
        print(f"pneumatic-plant: error: {error_text(exc)}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"pneumatic-plant {args.command}: interrupted", file=sys.stderr)
        return 128 + signal.SIGINT
    except Terminated as stop:
        what = "terminated" if stop.signum == signal.SIGTERM else "hung up"
        print(f"pneumatic-plant {args.command}: {what}", file=sys.stderr)
        return stop.exit_status


if __name__ == "__main__":
    sys.exit(main())
