"""``pneumatic-servo tune`` and ``pneumatic-servo sweep``.

Hook-up (in ``controller/cli.py``)::

    from .tuning.cli import add_sweep_parser, add_tune_parser
    ...
    add_tune_parser(sub)
    add_sweep_parser(sub)
    ...
    if hasattr(args, "tuning_func"):
        return args.tuning_func(args)

Each ``tuning_func`` handles and prints its own errors and returns the exit code:
0 success, 2 bad input or an output that cannot be claimed or written (one line
naming the path; ``tune --out``/``--history`` and ``sweep --out`` are checked and
held before anything is evaluated), 3 no feasible point, 4 the optimizer or the
evaluation back end failed. Until then: ``python -m controller.tuning.cli tune|sweep ...``.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from controller.config import TRAJECTORY_GRAMMAR
from controller.references import MAX_TOTAL_SAMPLES
from plant_fmu.argtypes import int_in, positive_float, seed_int
from plant_fmu.checks import InputError
from plant_fmu.fileio import path_arg

from ..lifeline import STOP_SIGNALS, defer_stop
from ..outputs import message
from .space import CONTROLLERS, SPACES, TuningInputError, parse_assignment, parse_bound

EXIT_INPUT, EXIT_INFEASIBLE, EXIT_FAILED = InputError.EXIT_STATUS, 3, 4

#: Worker processes at most per core: each is a Python process with numba and the
#: plant loaded (about 200 MB), and more than a few per core only adds memory.
WORKERS_PER_CORE = 4
#: NOMAD restarts at most: each is a new NOMAD child process that re-reads the history.
MAX_RESTARTS = 100
#: Largest N of --random (each point is one run per controller).
MAX_RANDOM = 100_000


def once(option: str, pairs: Sequence[tuple[str, Any]]) -> dict[str, Any]:
    """``dict(pairs)``, but a name given twice is a TuningInputError naming ``option``
    (the later one silently replaced the earlier)."""
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise TuningInputError(f"{option} {k}: given more than once; give each name once")
        out[k] = v
    return out


def _cores() -> int:
    return os.cpu_count() or 1


def _budget(runs: int, samples: int, option: str) -> None:
    """TuningInputError if ``runs`` simulations of ``samples`` samples exceed the budget."""
    if runs * samples > MAX_TOTAL_SAMPLES:
        raise TuningInputError(
            f"{option}: {runs} runs x {samples} samples = {runs * samples:.3g} simulated "
            f"samples; expected at most {MAX_TOTAL_SAMPLES:.0e} (10-100 us each: 20 min to "
            f"3 h), i.e. at most {MAX_TOTAL_SAMPLES // samples} runs of this trajectory")


def _bounds_table() -> str:
    lines = ["controller  parameter        symbol       unit      lower      upper   paper "
             "  search"]
    for name, sp in SPACES.items():
        for p in sp.params:
            kind = "integer" if p.integer else ("log10" if p.log else "linear")
            lines.append(f"{name:<11} {p.name:<16} {p.symbol:<12} {p.unit:<8} "
                         f"{p.lower:>9.4g} {p.upper:>10.4g} {p.paper:>7.4g}  {kind}")
    return "\n".join(lines)


def _add_backend(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("where evaluations run")
    g.add_argument("--workers", type=int_in(0, WORKERS_PER_CORE * _cores(),
                                            f"{WORKERS_PER_CORE} per core, each a process "
                                            "of about 200 MB"),
                   default=None, metavar="N",
                   help=f"worker processes (default: all cores, here {os.cpu_count()}); 0 = "
                        "in this process")
    g.add_argument("--dask", metavar="ADDRESS",
                   help="run evaluations on this Dask scheduler (e.g. tcp://host:8786) "
                        "instead of local processes")
    g.add_argument("--dask-timeout", type=positive_float, default=10.0, metavar="S",
                   help="seconds to try connecting to the Dask scheduler (default 10)")


def _add_plant(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trajectory", default="multistep", metavar="SPEC",
                   help=f"{TRAJECTORY_GRAMMAR}; default 'multistep' (Section 4). It must "
                        "stay within the plant's stroke (Table 1: [0, 0.6 m])")


def add_tune_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``tune`` command to an ``argparse`` sub-parsers object."""
    p = subparsers.add_parser(
        "tune", help="tune a controller with NOMAD (Section 4)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Minimise ITAE subject to SPS <= SPS_max and the parameter bounds "
                    "(Section 4, (41)-(43)) with NOMAD's MADS (PyNomad), SPS as a "
                    "progressive-barrier constraint. Evaluations use the in-process plant; "
                    "the best point is re-run through the FMU. Every evaluation is appended "
                    "to a history file; if NOMAD crashes it is restarted from the best "
                    "point so far, nothing is recomputed.",
        epilog="bounds (override with --bound NAME=LO:HI):\n" + _bounds_table())
    p.add_argument("--controller", required=True, choices=CONTROLLERS)
    p.add_argument("--sps-max", type=positive_float, default=15.0, metavar="PER_S",
                   help="SPS_max of (42), valve switches per second per valve (default 15)")
    p.add_argument("--max-evals", type=int_in(1, MAX_TOTAL_SAMPLES, "see the sample budget"),
                   default=500, metavar="N",
                   help="simulations to run (default 500; at most "
                        f"{MAX_TOTAL_SAMPLES:.0e} simulated samples in all)")
    p.add_argument("--seed", type=int_in(0, 2**31 - 1 - MAX_RESTARTS,
                                         "NOMAD's SEED is an int32 and each restart adds 1"),
                   default=0, help="NOMAD seed (an integer >= 0, default 0)")
    _add_plant(p)
    p.add_argument("--out", type=path_arg, metavar="FILE",
                   help="result parameters file (TOML, for run/compare --params; default "
                        "out/tune/<controller>.toml) and a .json sidecar")
    p.add_argument("--history", type=path_arg, metavar="FILE",
                   help="evaluation history, JSON lines (default: --out with .history.jsonl)")
    p.add_argument("--resume", action="store_true",
                   help="continue an existing history of the same problem")
    p.add_argument("--bound", action="append", default=[], metavar="NAME=LO:HI",
                   help="override a parameter's bounds (repeatable)")
    p.add_argument("--params", type=path_arg, metavar="FILE",
                   help="start from the [controller] table of this parameters file or "
                        "preset (e.g. sim-sps15); --x0 overrides single values")
    p.add_argument("--x0", action="append", default=[], metavar="NAME=VALUE",
                   help="starting value (default: the paper's optimum; repeatable)")
    p.add_argument("--plant", action="append", default=[], metavar="NAME=VALUE",
                   help="plant condition to tune on, e.g. mass=3.36, friction_scale=1.2, "
                        "or FILE.toml for its [plant] table, e.g. fit's fitted.toml "
                        "(repeatable, later ones win; default Table 1)")
    p.add_argument("--max-restarts", type=int_in(0, MAX_RESTARTS), default=3, metavar="N",
                   help=f"NOMAD restarts after crashes (default 3, at most {MAX_RESTARTS})")
    p.add_argument("--no-fmu-check", action="store_true",
                   help="skip re-running the best point through the FMU")
    p.add_argument("--nomad", action="append", default=[], metavar="'NAME VALUE'",
                   help="extra NOMAD parameter line (repeatable)")
    _add_backend(p)
    p.set_defaults(tuning_func=run_tune)
    return p


def add_sweep_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``sweep`` command to an ``argparse`` sub-parsers object."""
    from .objective import CONDITION_KEYS

    factors = "\n".join(f"  {k:<18} {v}" for k, v in CONDITION_KEYS.items())
    p = subparsers.add_parser(
        "sweep", help="robustness sweep over plant conditions",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run controllers with fixed parameters over a grid or a random "
                    "sample of plant conditions; write results.csv and one figure per "
                    "metric against each swept factor.",
        epilog="factors: mass (kg), p_supply (Pa abs), any flat plant parameter, and\n"
               + factors + "\nwithout --grid/--random: mass=0.95,2.14,3.36 (the paper's)")
    p.add_argument("--controller", default=",".join(CONTROLLERS), metavar="C1,C2",
                   help=f"comma-separated controllers (default all: {','.join(CONTROLLERS)})")
    p.add_argument("--params", type=path_arg, metavar="FILE",
                   help="controller parameters (TOML with [smc3]/[dvmpc1]/[dvmpc2]/[dvmpc7], or a "
                        "preset name such as sim-sps15); default Section 4. Its [plant] "
                        "table (e.g. fit's fitted.toml) is the plant every point starts "
                        "from")
    p.add_argument("--grid", action="append", default=[], metavar="NAME=V1,V2|LO:HI:N",
                   help="grid factor (repeatable; full factorial)")
    p.add_argument("--random", type=int_in(1, MAX_RANDOM), metavar="N",
                   help="N random points over the --range factors instead of a grid")
    p.add_argument("--range", action="append", default=[], metavar="NAME=LO:HI",
                   help="random-sampling factor range (repeatable)")
    p.add_argument("--sample-seed", type=seed_int, default=0,
                   help="seed of --random (default 0)")
    p.add_argument("--noise-seeds", type=int_in(0, 10_000), default=0, metavar="N",
                   help="cross every point with sensor-noise seeds 0..N-1 (default 0: no "
                        "noise)")
    _add_plant(p)
    p.add_argument("--out", type=path_arg, default=Path("out/sweep"), metavar="DIR",
                   help="output directory (default out/sweep)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    _add_backend(p)
    p.set_defaults(tuning_func=run_sweep)
    return p


def _evaluator(args: argparse.Namespace) -> Any:
    from .evaluators import make_evaluator

    return make_evaluator(args.workers, args.dask, args.dask_timeout)


def plant_table(path: str | Path, option: str) -> dict[str, float]:
    """The ``[plant]`` table of a parameters file (e.g. ``pneumatic-plant fit``'s
    ``fitted.toml``) as plant conditions; {} if it has none."""
    from .paramfile import read

    table = read(path).get("plant", {})
    if not isinstance(table, dict):
        raise TuningInputError(f"{option} {str(path)!r}: [plant] must be a table")
    out = {}
    for k, v in table.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise TuningInputError(f"{option} {str(path)!r} [plant] {k} = {v!r}: expected a "
                                   "number")
        out[k] = float(v)
    return out


def _plant(items: Sequence[str]) -> dict[str, float]:
    out = {}
    for it in items:
        if "=" not in it and it.endswith(".toml"):  # a file's [plant] table
            out.update(plant_table(it, "--plant"))
            continue
        k, v = parse_assignment(it, "--plant")
        out[k] = v
    return out


_NOMAD_PROBE = """
import json, sys
from controller.lifeline import die_with_parent
die_with_parent(int(sys.argv[2]))  # a killed tune leaves no probe behind
import PyNomad
def bb(x):
    x.setBBO(str(x.get_coord(0) ** 2).encode())
    return 1
r = PyNomad.optimize(bb, [0.5], [-1.0], [1.0], ["BB_OUTPUT_TYPE OBJ", "MAX_BB_EVAL 3",
                     "DISPLAY_DEGREE 0", *json.loads(sys.argv[1])])
print("NOMAD-PROBE-OK" if r.get("nb_evals", 0) > 0 else "NOMAD-PROBE-NO-EVAL")
"""

#: Parameters the tuner sets itself (a --nomad line may not override them).
_NOMAD_OWN = ("BB_OUTPUT_TYPE", "BB_INPUT_TYPE", "MAX_BB_EVAL", "SEED", "BB_MAX_BLOCK_SIZE",
              "DIMENSION", "LOWER_BOUND", "UPPER_BOUND", "X0", "BB_EXE")


def check_nomad_lines(lines: Sequence[str]) -> None:
    """TuningInputError unless NOMAD accepts every ``--nomad`` line.

    PyNomad reports a bad parameter as an exception on its console (or segfaults),
    which would otherwise look like a NOMAD crash and be restarted: each line is tried
    on a three-evaluation toy problem in a child process first (about 1 s).
    """
    import json
    import subprocess

    for line in lines:
        words = line.split()
        if len(words) < 2 or not words[0].replace("_", "").isalnum():
            raise TuningInputError(f"--nomad {line!r}: expected 'NAME VALUE', e.g. "
                                   "'DIRECTION_TYPE ORTHO 2N'")
        if words[0].upper() in _NOMAD_OWN:
            raise TuningInputError(f"--nomad {line!r}: {words[0]} is set by the tuner (use "
                                   "its own option, e.g. --max-evals, --seed, --bound)")
        try:
            res = subprocess.run([sys.executable, "-c", _NOMAD_PROBE, json.dumps([line]),
                                  str(os.getpid())],
                                 capture_output=True, text=True, timeout=60)
        except subprocess.TimeoutExpired:
            raise TuningInputError(f"--nomad {line!r}: NOMAD did not finish a 3-evaluation "
                                   "problem with it in 60 s") from None
        if res.returncode != 0 or "NOMAD-PROBE-OK" not in res.stdout:
            why = [ln for ln in (res.stdout + res.stderr).splitlines() if ln.strip()]
            raise TuningInputError(f"--nomad {line!r}: NOMAD refuses it ("
                                   f"{why[-1] if why else f'exit status {res.returncode}'})")


def _start_from_params(args: argparse.Namespace) -> dict[str, float]:
    """``--params``: the tuned parameters of the file's [controller] table as the start.

    A key the tuner does not tune must equal its fixed setting (or be absent): it would
    otherwise be silently dropped from the result.
    """
    if not getattr(args, "params", None):
        return {}
    from .paramfile import check_file, load_controller_params

    check_file(args.params)
    from controller.config import ConfigError
    from controller.factory import controller_config

    sp = SPACES[args.controller]
    table = load_controller_params(args.params, args.controller)
    fixed = dict(sp.fixed)

    # what the tuner runs with, against what the file asks for: both normalised by the
    # config itself (a mode set written as rows equals its name, 4.0 equals 4)
    def setting(conf: Any, k: str) -> object:
        return conf.mode_set().valves if k == "modes" else getattr(conf, k)

    base = controller_config(args.controller, params=fixed)
    for k, v in table.items():
        if k in sp.names:
            continue
        try:
            asked = setting(controller_config(args.controller, params={**fixed, k: v}), k)
        except ConfigError as exc:
            raise TuningInputError(f"--params {str(args.params)!r} [{args.controller}]: "
                                   f"{exc}") from None
        if asked != setting(base, k):
            shown = _setting(getattr(base, k))
            keep = f"keeps it at {shown}" if k in fixed else f"uses its default, {shown}"
            raise TuningInputError(f"--params {str(args.params)!r} [{args.controller}]: {k} = "
                                   f"{_setting(v)} is not tuned (the tuner {keep}); tuned: "
                                   f"{list(sp.names)}")
    start = {k: float(v) for k, v in table.items() if k in sp.names}
    bounds = once("--bound", [parse_bound(b) for b in getattr(args, "bound", None) or ()])
    for p in sp.with_bounds(bounds).params:
        if p.name in start and not p.contains(start[p.name]):
            raise TuningInputError(
                f"--params {str(args.params)!r} [{args.controller}]: {p.name} = "
                f"{_setting(table[p.name])} is outside the tuner's search bounds "
                f"[{_setting(p.lower)}, {_setting(p.upper)}] for {p.name}, so it cannot "
                f"be the start; widen them with --bound {p.name}=LO:HI")
    return start


def _setting(v: object) -> str:
    """A setting as a parameters file writes it (a mode set as its rows or name, an
    integral float without its '.0')."""
    from controller.modes import modes_value

    from .space import number_text

    if isinstance(v, tuple) and v and all(isinstance(r, tuple) for r in v):
        return repr(modes_value(v))
    return number_text(v)


def _check_search_bounds(args: argparse.Namespace) -> None:
    """The largest search NOMAD may propose within the (--bound) bounds must fit the
    DVMPC work bound; otherwise every point past it would fail as an evaluation."""
    from controller.config import ExperimentConfig
    from controller.dvmpc import MAX_MOVES, check_work

    if args.controller == "smc3":
        return
    sp = SPACES[args.controller].with_bounds(once("--bound", [parse_bound(b) for b in args.bound]))
    base = getattr(ExperimentConfig(), args.controller)
    n_modes = base.mode_set().n_modes
    if "modes" in dict(sp.fixed):
        from controller.modes import mode_set_of

        n_modes = mode_set_of(dict(sp.fixed)["modes"]).n_modes  # type: ignore[arg-type]
    corner: dict[str, Any] = {"n_moves": base.n_moves, "n_delta": base.n_delta,
                              "search": base.search, **dict(sp.fixed)}
    for p in sp.params:
        if p.name in ("n_moves", "n_delta"):
            corner[p.name] = int(p.upper)
            if p.lower < 1:
                raise TuningInputError(f"--bound {p.name}={p.lower:g}:{p.upper:g}: expected "
                                       f"{p.name} >= 1")
    if corner["n_moves"] > MAX_MOVES:
        raise TuningInputError(f"--bound n_moves: upper bound {corner['n_moves']} is above "
                               f"{MAX_MOVES} (the search grows as M^n_moves over M modes)")
    try:
        check_work(int(corner["n_moves"]), int(corner["n_delta"]), n_modes,
                   str(corner["search"]),
                   owner=f"--bound: the largest {args.controller} in the bounds")
    except ValueError as exc:
        raise TuningInputError(str(exc)) from None


def _check_tune_inputs(args: argparse.Namespace, plant: dict[str, float]) -> None:
    """The plant values, the trajectory (within the plant's stroke) and the budget, all
    checked before NOMAD starts (a bad plant would otherwise fail every evaluation and
    look like an SPS bound too tight)."""
    from .objective import check_plant_values, make_reference

    _check_search_bounds(args)
    params = check_plant_values(plant)
    ref = make_reference(args.trajectory, params.cylinder.stroke)
    _budget(args.max_evals, ref.n, f"--max-evals {args.max_evals}")
    check_nomad_lines(args.nomad)


def _fmt(v: float) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


class Stopped(BaseException):
    """A stop signal, raised where the main thread is so that every cleanup runs (not
    an Exception: nothing that catches errors catches it)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


#: What each way of being stopped is called in the one line that says so.
_STOPPED: dict[int, str] = {
    signal.SIGINT: "interrupted (SIGINT)", signal.SIGTERM: "terminated (SIGTERM)",
    signal.SIGHUP: "hung up (SIGHUP)", signal.SIGPIPE: "its output was closed (broken pipe)"}


def _stop(signum: int, frame: Any) -> None:
    if defer_stop(signum):  # inside a library's locks: raised when they are released
        return
    # a second signal ends the process at once: CPython can drop an exception raised in
    # a weakref callback, so the first one may be lost (the children die with it)
    for s in STOP_SIGNALS:
        if signal.getsignal(s) is _stop:
            signal.signal(s, signal.SIG_DFL)
    raise Stopped(signum)


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[None]:
    """SIGINT, SIGTERM and SIGHUP raise :class:`Stopped` in the block (main thread).

    A signal this process was started with ignored stays ignored: ``nohup`` ignores
    SIGHUP so that the run outlives its terminal, a shell script's ``cmd &`` ignores
    SIGINT."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, _stop) for s in STOP_SIGNALS
           if signal.getsignal(s) is not signal.SIG_IGN}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)


def _say(line: str) -> None:
    """One line on stderr; a closed stderr (a broken pipe, a hung-up terminal) is not
    an error then."""
    try:
        print(line, file=sys.stderr, flush=True)
    except (OSError, ValueError):
        _to_devnull(sys.stderr)


def _to_devnull(stream: Any) -> None:
    """Point a closed standard stream at /dev/null, so that the interpreter's last
    flush at exit does not report the broken pipe again."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, stream.fileno())
        os.close(fd)
    except (OSError, ValueError):
        pass


def _stopped_exit(command: str, signum: int, kept: str) -> int:
    """The one line and the exit status (128 + the signal, as every command) of a run
    stopped by ``signum``."""
    if signum == signal.SIGPIPE:
        _to_devnull(sys.stdout)
    _say(f"pneumatic-servo {command}: {_STOPPED.get(signum, signal.Signals(signum).name)}; "
         f"{kept}")
    return 128 + int(signum)


def _signalled(command: str, run: Callable[[], int], kept: Callable[[], str]) -> int:
    """``run()`` with the stop signals handled: a signal, a Ctrl-C or a closed output
    pipe ends it with one line saying what happened and what was kept (``kept()``)."""
    try:
        with _stop_on_signals():
            return run()
    except Stopped as exc:
        return _stopped_exit(command, exc.signum, kept())
    except KeyboardInterrupt:  # before the handler was installed
        return _stopped_exit(command, signal.SIGINT, kept())
    except BrokenPipeError:
        return _stopped_exit(command, signal.SIGPIPE, kept())


def run_tune(args: argparse.Namespace) -> int:
    """The ``tune`` command (returns the exit code): 128 + N on signal N (SIGINT 130,
    SIGTERM 143, SIGHUP 129, a closed output pipe 141), the finished evaluations kept
    in the history."""
    out = args.out or Path("out/tune") / f"{args.controller}.toml"
    history = args.history or out.with_suffix(".history.jsonl")
    started = [math.inf]

    def kept() -> str:
        from .history import read_history

        if started[0] == math.inf or not Path(history).is_file():
            return "nothing was evaluated"
        try:  # the history is the tuner's (or it was refused before anything ran)
            n = len(read_history(history)[1])
        except (OSError, TuningInputError):
            return "nothing was evaluated"
        done = out.is_file() and out.stat().st_mtime >= started[0]
        return (f"{n} evaluation(s) are kept in {str(history)!r}"
                + (f" and the result in {str(out)!r}" if done else
                   " (add --resume to continue)"))

    return _signalled("tune", lambda: _run_tune(args, out, history, started), kept)


def _run_tune(args: argparse.Namespace, out: Path, history: Path, started: list[float]) -> int:
    from .evaluators import EvaluatorError
    from .tuner import NoFeasiblePointError, OptimizerCrashError, tune

    try:
        bounds = once("--bound", [parse_bound(b) for b in args.bound])
        x0 = {**_start_from_params(args), **dict(parse_assignment(a) for a in args.x0)}
        plant = _plant(args.plant)
        _check_tune_inputs(args, plant)
        # an input is never an output (--out naming the --params file it starts from)
        inputs = [("--params", args.params)] if args.params and Path(args.params).is_file() \
            else []
        inputs += [("--plant", it) for it in args.plant if "=" not in it]
        from .owned import check_distinct

        for what, path in inputs:
            check_distinct({what: path, "--out": out,
                            "the JSON sidecar of --out": out.with_suffix(".json"),
                            "--history": history})
        ev = _evaluator(args)
    except (InputError, EvaluatorError) as exc:
        print(f"pneumatic-servo tune: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    started[0] = time.time() - 1.0  # mtimes have a coarse clock on some file systems
    try:
        res = tune(args.controller, sps_max=args.sps_max, max_evals=args.max_evals,
                   seed=args.seed, trajectory=args.trajectory, plant=plant, bounds=bounds,
                   x0=x0, evaluator=ev, history_path=history, resume=args.resume,
                   max_restarts=args.max_restarts, fmu_check=not args.no_fmu_check,
                   out=out, extra_nomad=args.nomad)
    except InputError as exc:
        print(f"pneumatic-servo tune: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except NoFeasiblePointError as exc:
        print(f"pneumatic-servo tune: no feasible point: {exc}", file=sys.stderr)
        return EXIT_INFEASIBLE
    except (OptimizerCrashError, EvaluatorError) as exc:
        print(f"pneumatic-servo tune: failed: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except BrokenPipeError:
        raise
    except OSError as exc:  # --out / --history refused or not writable (names the path)
        print(f"pneumatic-servo tune: error: {message(exc)}", file=sys.stderr)
        return EXIT_INPUT
    except BaseException:  # a signal: the running evaluations are not waited for
        ev.abort()
        raise
    finally:
        ev.close()
    sp = SPACES[args.controller]
    print(f"\n{args.controller}: {res.evaluations} evaluations in {res.wall_s:.1f} s "
          f"({res.evaluations / res.wall_s:.2f}/s on {res.evaluator}), "
          f"{len(res.attempts) - 1} restart(s); stop: {res.stop_reason}")
    print(f"{'parameter':<18}{'unit':<10}{'tuned':>12}{'paper':>12}")
    for p in sp.params:
        print(f"{p.name:<18}{p.unit:<10}{_fmt(res.tuned[p.name]):>12}{_fmt(p.paper):>12}")
    print(f"{'':<18}{'':<10}{'tuned':>12}{'paper':>12}")
    for lbl, a, b in (("ITAE in-process", res.itae_s_mm, res.paper_itae_s_mm),
                      ("ITAE FMU", res.fmu_itae_s_mm, res.paper_fmu_itae_s_mm),
                      ("SPS in-process", res.sps_per_s, res.paper_sps_per_s),
                      ("SPS FMU", res.fmu_sps_per_s, res.paper_fmu_sps_per_s)):
        unit = "s mm" if lbl.startswith("ITAE") else "1/s"
        print(f"{lbl:<18}{unit:<10}{_fmt(a):>12}{_fmt(b):>12}")
    if res.fmu_error:
        print(f"FMU re-run failed: {res.fmu_error}", file=sys.stderr)
    feas = "meets" if res.sps_per_s <= args.sps_max else "VIOLATES"
    print(f"SPS {res.sps_per_s:.4g} 1/s {feas} SPS_max = {args.sps_max:g} 1/s")
    print(f"wrote {out} (use: pneumatic-servo run --controller {args.controller} --params "
          f"{out}), {out.with_suffix('.json')} and the history {history}")
    return 0


def parse_controllers(text: str) -> list[str]:
    """``--controller`` of ``sweep``: comma-separated names of :data:`CONTROLLERS`, each
    once (spaces around a name are dropped); TuningInputError says what is wrong."""
    expected = f"expected a comma-separated subset of {list(CONTROLLERS)}, each named once"
    names = [c.strip() for c in text.split(",")]
    if any(not c for c in names):
        what = "no name" if not any(names) else "an empty name between commas"
        raise TuningInputError(f"--controller {text!r}: {what}; {expected}")
    bad = [c for c in names if c not in CONTROLLERS]
    if bad:
        raise TuningInputError(f"--controller {text!r}: unknown {bad}; {expected}")
    twice = sorted({c for c in names if names.count(c) > 1})
    if twice:
        raise TuningInputError(f"--controller {text!r}: {twice} named more than once; "
                               f"{expected}")
    return names


def run_sweep(args: argparse.Namespace) -> int:
    """The ``sweep`` command (returns the exit code): 128 + N on signal N, as tune, the
    finished runs kept in ``results.partial.csv``."""
    started = [math.inf]

    def kept() -> str:
        partial, whole = args.out / "results.partial.csv", args.out / "results.csv"
        if partial.is_file() and partial.stat().st_mtime >= started[0]:
            import csv

            try:
                with partial.open(newline="") as fh:
                    rows = max(0, sum(1 for _ in csv.reader(fh)) - 1)  # an error may span lines
            except (OSError, UnicodeDecodeError, csv.Error):
                return f"the finished runs are in {str(partial)!r}"
            return f"{rows} finished run(s) are kept in {str(partial)!r}"
        if whole.is_file() and whole.stat().st_mtime >= started[0]:
            return f"every run finished: {str(whole)!r} is written"
        return "nothing was run"

    return _signalled("sweep", lambda: _run_sweep(args, started), kept)


def _run_sweep(args: argparse.Namespace, started: list[float]) -> int:
    from .evaluators import EvaluatorError
    from .paramfile import check_file, load_controller_params, load_model, read
    from .sweep import (
        PAPER_MASSES,
        grid_points,
        parse_levels,
        parse_range,
        print_summary,
        random_points,
        sweep,
        with_noise_seeds,
    )

    try:
        controllers = parse_controllers(args.controller)
        params: dict[str, dict[str, Any]] = {}
        base_plant: dict[str, float] = {}
        model: dict[str, float] = {}
        if args.params:
            check_file(args.params)
            data = read(args.params)
            for c in controllers:
                if c in data:
                    params[c] = load_controller_params(args.params, c)
            base_plant = plant_table(args.params, "--params")
            model = load_model(args.params)
        from .objective import check_conditions, check_plant_values, make_reference

        if args.random is not None:
            if args.grid:
                raise TuningInputError("--random and --grid exclude each other")
            if not args.range:
                raise TuningInputError("--random needs at least one --range NAME=LO:HI")
            ranges = once("--range", [parse_range(r) for r in args.range])
            check_conditions(ranges)
            n_points = args.random
        else:
            if args.range:
                raise TuningInputError("--range needs --random N")
            levels = (once("--grid", [parse_levels(g) for g in args.grid])
                      or {"mass": list(PAPER_MASSES)})
            check_conditions(levels)
            n_points = math.prod(len(v) for v in levels.values())
        # every point's values are checked as its runs will use them (a factor over
        # the --params [plant], a scale on the value it scales there) by sweep() before
        # any run: a value checked alone against Table 1 says nothing about its run
        stroke = check_plant_values({}).cylinder.stroke
        ref = make_reference(args.trajectory, stroke)
        runs = n_points * max(1, args.noise_seeds) * len(controllers)
        _budget(runs, ref.n, f"{len(controllers)} controller(s) x {n_points} point(s) x "
                f"{max(1, args.noise_seeds)} noise seed(s)")
        if args.random is not None:
            points = random_points(ranges, args.random, args.sample_seed)
        else:
            points = grid_points(levels)
        points = with_noise_seeds(points, args.noise_seeds)
        ev = _evaluator(args)
    except (InputError, EvaluatorError) as exc:
        print(f"pneumatic-servo sweep: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    started[0] = time.time() - 1.0
    try:
        rows = sweep(controllers, points, params=params, base_plant=base_plant, model=model,
                     trajectory=args.trajectory,
                     evaluator=ev, out_dir=args.out, plots=not args.no_plots,
                     progress=lambda s: print(s, file=sys.stderr, flush=True),
                     origin="--grid" if args.random is None else "--random/--range")
    except TuningInputError as exc:
        print(f"pneumatic-servo sweep: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except EvaluatorError as exc:
        print(f"pneumatic-servo sweep: failed: {exc} (finished runs are in "
              f"{args.out / 'results.partial.csv'})", file=sys.stderr)
        return EXIT_FAILED
    except BrokenPipeError:
        raise
    except OSError as exc:  # --out refused or not writable (names the path)
        print(f"pneumatic-servo sweep: error: {message(exc)}", file=sys.stderr)
        return EXIT_INPUT
    except BaseException:  # a signal: the running runs are not waited for
        ev.abort()
        raise
    finally:
        ev.close()
    failed = [r for r in rows if not r.get("ok")]
    for f in list(points[0]):
        if f != "noise_seed":
            print_summary(rows, f)
            print()
    print(f"{len(rows)} runs, {len(failed)} failed; wrote {args.out / 'results.csv'}"
          + ("" if args.no_plots else f" and the figures in {args.out}"))
    for r in failed[:5]:
        print(f"  failed: {r['controller']} at "
              f"{ {k: r[k] for k in points[0]} }: {r.get('error')}", file=sys.stderr)
    if rows and len(failed) == len(rows):  # a result with nothing in it is no success
        print(f"pneumatic-servo sweep: failed: every one of the {len(rows)} runs failed "
              f"(the 'error' column of {args.out / 'results.csv'} says why)", file=sys.stderr)
        return EXIT_FAILED
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry: ``python -m controller.tuning.cli tune|sweep ...``."""
    ap = argparse.ArgumentParser(prog="pneumatic-servo")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_tune_parser(sub)
    add_sweep_parser(sub)
    args = ap.parse_args(argv)
    return int(args.tuning_func(args))


if __name__ == "__main__":
    sys.exit(main())
