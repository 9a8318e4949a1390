"""``pneumatic-hil``: run a controller on the rig (real or virtual) at 1 kHz.

``pneumatic-hil run --rig {virtual,nidaq} --controller C [--config rig.toml]
[--params FILE] [--trajectory SPEC] [--duration S] [--out DIR]`` runs one closed-loop
experiment through :func:`controller.experiment.run_closed_loop` on a
:class:`hil.bridge.RigPlant`, streams ``timeseries.csv`` (the columns of
``pneumatic-servo run`` first), writes ``metrics.json`` and prints the metrics and
the timing figures.

Exit status (both commands, :mod:`hil.session`): 0 done; 2 bad arguments or
configuration (checked before the rig is touched, the rig config against the plant
too), an ``--out`` that cannot be used (a file, not writable, or held by another live
run), or a virtual plant whose parameters leave physics during the run; 3 the safety
logic ended the run in the safe state; 4 rig error (driver, card) or an output that
could not be written (one line naming the file); 128 + N when signal N ended the run
(SIGINT 130, SIGTERM 143, SIGHUP 129; SIGTSTP 148 and SIGQUIT 131 during the run) and
141 when standard output was closed (a broken
pipe): the valves in the safe state, the log closed and the summary written first.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from controller.base import Controller
from controller.config import (
    CONTROLLERS,
    TRAJECTORY_GRAMMAR,
    ConfigError,
    ExperimentConfig,
    list_presets,
    trajectory_from_spec,
)
from controller.metrics import compute_metrics
from controller.outputs import OutputError, claim_dir, message, write_json
from controller.references import (
    MAX_SAMPLES,
    PAD,
    Reference,
    ReferenceError,
    check_range,
    check_samples,
)
from controller.sensors import SensorConfig, SensorLayer
from plant_fmu.argtypes import positive_float
from plant_fmu.checks import InputError
from plant_fmu.fileio import path_arg
from plant_fmu.params import InitialState

from .config import MAX_LATENESS_S, RigConfig, load_rig_config
from .daq import RigError
from .session import (
    EXIT_RIG,
    EXIT_TRIP,
    end_status,
    make_daq,
    max_lateness,
    plant_where,
    rig_inputs,
    rig_where,
)
from .signals import SIGPIPE, CommandSignals, Interrupted, guarded_stdout, signal_name

__all__ = ["EXIT_RIG", "EXIT_TRIP", "check_fits_sample", "main",
           "rig_controller", "with_duration"]


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="pneumatic-hil",
        description="Hardware-in-the-loop: the pneumatic-servo controllers on the NI DAQ "
                    "rig or on the virtual rig, at the sample rate, with the same signals "
                    "and logs.")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    r = sub.add_parser(
        "run", help="one closed-loop run on a rig",
        description="Run one controller on the rig in real time; stream timeseries.csv, "
                    "write metrics.json, print the metrics and the loop timing.")
    r.add_argument("--rig", required=True, choices=("virtual", "nidaq"),
                   help="virtual: the plant behind simulated raw signals; nidaq: the NI card")
    r.add_argument("--controller", required=True, choices=CONTROLLERS)
    r.add_argument("--config", type=path_arg, metavar="RIG.TOML",
                   help="rig configuration (channels, scaling, limits, loop; default: the "
                        "paper's testbed, hil/testbed.toml)")
    r.add_argument("--params", type=path_arg, metavar="FILE",
                   help="pneumatic-servo parameters file or preset name "
                        f"({', '.join(list_presets())}): controller gains, model, "
                        "trajectory; [plant] applies to the virtual rig only")
    r.add_argument("--trajectory", metavar="SPEC",
                   help=f"{TRAJECTORY_GRAMMAR}; default 'multistep'. It must stay within "
                        "the rig's soft limits [safety] stroke_min_m..stroke_max_m "
                        "(0.01..0.59 m on the testbed)")
    r.add_argument("--duration", type=positive_float, metavar="S",
                   help="run length (s); a trajectory shorter than this holds its last "
                        f"value; at most {MAX_SAMPLES} samples (600 s at 1 kHz)")
    r.add_argument("--out", type=path_arg, default=Path("out/hil"), metavar="DIR",
                   help="output directory (default out/hil)")
    r.add_argument("--mass", type=positive_float, metavar="KG",
                   help="virtual rig: total moving mass of the plant (kg)")
    r.add_argument("--noise", choices=("on", "off"),
                   help="virtual rig: sensor noise (default from the rig config: on)")
    r.add_argument("--plant", choices=("inprocess", "fmu"),
                   help="virtual rig: plant backend (default from the rig config: inprocess)")
    r.add_argument("--arm", action="store_true",
                   help="nidaq rig: arm the valves after the pre-run checks (without it the "
                        "valves stay in the safe state: a dry run). The virtual rig arms "
                        "itself.")
    r.add_argument("--no-realtime", action="store_true",
                   help="skip SCHED_FIFO, mlockall, pinning, idle polling and the GC "
                        "freeze")
    r.add_argument("--max-lateness", type=max_lateness, metavar="S",
                   help="override safety.max_lateness_s (a sample later than this after its "
                        "deadline trips the run; e.g. 1.0 for long virtual runs on a shared "
                        f"VM whose host steals the CPU for milliseconds; at most "
                        f"{MAX_LATENESS_S:g} s)")
    from .identify import add_identify_parser

    add_identify_parser(sub)
    return ap


def with_duration(ref: Reference, duration: float) -> Reference:
    """``ref`` cut or extended (holding its last value) to ``duration`` (s)."""
    n = check_samples(duration, ref.ts, "--duration")
    total = n + 1 + PAD
    pos = ref.pos[: min(ref.n + 1, total)]
    vel = ref.vel[: min(ref.n + 1, total)]
    if pos.size < total:
        pos = np.concatenate([pos, np.full(total - pos.size, pos[-1])])
        vel = np.concatenate([vel, np.zeros(total - vel.size)])
    steps = tuple(s for s in ref.step_times if s < n * ref.ts) or (0.0,)
    return Reference(ref.name, ref.ts, n, pos, vel, steps, ref.y_start)


def _reference(args: argparse.Namespace, exp: ExperimentConfig, rig_cfg: Any,
               stroke: float, ts: float) -> Reference:
    """The reference of the run, checked before the rig is touched: its grammar, its
    length (``--duration`` included) and that it stays within the soft limits."""
    opt = " ".join(f"{o} {v!r}" for o, v in (("--trajectory", args.trajectory),
                                             ("--duration", args.duration)) if v is not None)
    if args.duration is not None:
        check_samples(args.duration, ts, "--duration")
    spec = trajectory_from_spec(args.trajectory, exp.trajectory)
    if args.duration is not None and spec.kind == "sine":
        spec = dataclasses.replace(spec, duration=args.duration)
    try:
        ref = spec.build(ts, stroke)
        if args.duration is not None:
            ref = with_duration(ref, args.duration)
        s = rig_cfg.safety
        check_range(ref, s.stroke_min_m, s.stroke_max_m,
                    "the soft limits [safety] stroke_min_m..stroke_max_m")
    except ReferenceError as exc:
        if args.trajectory is None and args.params is not None:
            opt = f"parameters file {str(args.params)!r} [trajectory] {opt}".rstrip()
        raise ReferenceError(f"{opt or 'the default trajectory'}: {exc}") from None
    return ref


def _clean(d: object) -> object:
    if isinstance(d, dict):
        return {k: _clean(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [_clean(v) for v in d]
    if isinstance(d, float) and not math.isfinite(d):
        return None
    return d


def _print_timing(tm: dict[str, object]) -> None:
    lat = tm["lateness_us"]
    comp = tm["compute_us"]
    assert isinstance(lat, dict) and isinstance(comp, dict)
    cyc = int(tm["cycles"])  # type: ignore[call-overload]
    missed = int(tm["missed_deadlines"])  # type: ignore[call-overload]
    frac = 100.0 * missed / cyc if cyc else 0.0
    print(f"  loop: {cyc} cycles, missed deadlines {missed} ({frac:.3f} %), "
          f"overrun cycles {tm['overrun_cycles']}")
    if tm.get("hardware_clock"):
        print("  lateness: not measurable with nidaqmx 1.7 (no WaitForNextSampleClock); "
              "late reads counted as missed deadlines")
    else:
        print(f"  lateness  p50 {lat['p50']:.2f} us  p99 {lat['p99']:.2f} us  "
              f"max {lat['max']:.1f} us")
    print(f"  compute   p50 {comp['p50']:.1f} us  p99 {comp['p99']:.1f} us  "
          f"max {comp['max']:.1f} us  (controller + conversion + log, per sample)")
    tun = tm.get("tuning")
    if isinstance(tun, dict):
        fifo = f"prio {tun['priority']}" if tun["sched_fifo"] else "no"
        poll = tun.get("idle_poll")
        pin = f"CPU {tun['cpu']}" if tun.get("cpu", -1) >= 0 else "not pinned"
        print(f"  tuning: SCHED_FIFO {fifo}, mlockall {'yes' if tun['mlock'] else 'no'}, GC "
              f"{'off' if tun['gc_disabled'] else 'on'}, {pin}, idle poll "
              f"{'off' if poll is None else poll}")
    else:
        print("  tuning: off (--no-realtime or loop.realtime = false)")


def rig_controller(name: str, exp: ExperimentConfig, rig_cfg: RigConfig, *,
                   params_where: str = "", rig_where: str = "the rig's") -> Controller:
    """Controller ``name`` of ``exp`` at the rig's sample time; a DVMPC whose table sets
    no ``deadline_us`` gets the rig's ``[loop] solve_deadline_us``. ``params_where`` and
    ``rig_where`` name the parameters file and the rig config in a refusal."""
    from controller import factory
    from controller.dvmpc import DvmpcConfig
    from controller.factory import make_controller

    conf = factory.controller_config(name, exp)
    params = None
    if isinstance(conf, DvmpcConfig):
        check_fits_sample(name, conf, rig_cfg, params_where=params_where,
                          rig_where=rig_where)
        if conf.deadline_us is None and conf.search == "sdfs":
            params = {"deadline_us": rig_cfg.loop.solve_deadline_us}
    return make_controller(name, exp, rig_cfg.device.ts, params=params)


def check_fits_sample(name: str, conf: Any, rig_cfg: RigConfig, *, params_where: str = "",
                      rig_where: str = "the rig's") -> None:
    """ConfigError unless a solve of DVMPC config ``conf`` is bounded below the rig's
    sample period: its deadline (``[name] deadline_us``, else the rig's ``[loop]
    solve_deadline_us``) must be shorter than the period, and an exhaustive search,
    which no deadline can cut, must fit that deadline in its worst case."""
    from controller.dvmpc import exhaustive_fits

    period_us = rig_cfg.device.ts * 1e6
    own = conf.deadline_us is not None
    deadline = conf.deadline_us if own else rig_cfg.loop.solve_deadline_us
    table = f"{params_where} [{name}]".lstrip()
    rig_key = f"{rig_where} [loop] solve_deadline_us"
    key = f"{table} deadline_us" if own else rig_key
    if conf.search == "sdfs" and deadline >= period_us:
        raise ConfigError(f"{key} = {deadline:g} us: expected less than the sample period, "
                          f"{period_us:g} us at [device] rate_hz = "
                          f"{rig_cfg.device.rate_hz:g} (the sample also reads the sensors, "
                          f"runs the safety checks and writes the valves)")
    try:
        exhaustive_fits(conf, min(rig_cfg.loop.solve_deadline_us, period_us), table)
    except ValueError as exc:
        raise ConfigError(f"{exc} ({rig_key} = "
                          f"{rig_cfg.loop.solve_deadline_us:g} us, sample period "
                          f"{period_us:g} us)") from None


def _checked_inputs(args: argparse.Namespace) -> tuple[Any, ...]:
    """The rig config, the parameters, the plant, the reference and the controller of
    ``run``, each checked (ConfigError and friends) before the rig is touched."""
    rig_cfg, exp, plant_params = rig_inputs(args, load_rig_config)
    ts = rig_cfg.device.ts
    ref = _reference(args, exp, rig_cfg, plant_params.cylinder.stroke, ts)
    params_where = (f"parameters file {str(args.params)!r}" if args.params is not None
                    else "")
    controller = rig_controller(args.controller, exp, rig_cfg, params_where=params_where,
                                rig_where=rig_where(args))
    return rig_cfg, exp, plant_params, ref, controller


def _remove_empty(path: Path) -> None:
    """Remove the output folder a refused run made: its lock file, then the folder if
    nothing else is in it."""
    from plant_fmu.fileio import LOCK_NAME

    with contextlib.suppress(OSError):
        (path / LOCK_NAME).unlink()
        path.rmdir()


def _cmd_run(args: argparse.Namespace, stops: CommandSignals) -> int:
    made = not Path(args.out).exists()
    try:  # before the rig is touched; held to the end
        claim = claim_dir(args.out, files=("timeseries.csv", "timeseries.partial.csv",
                                           "metrics.json"))
    except OutputError as exc:  # bad input: exit status 2
        raise ConfigError(message(exc)) from None
    ran = False
    try:
        ran, status = _run(args, stops, claim.path)
        return status
    finally:
        claim.release()
        if made and not ran:  # refused or interrupted before the run: leave no folder
            _remove_empty(claim.path)


def _run(args: argparse.Namespace, stops: CommandSignals, out: Path) -> tuple[bool, int]:
    """``run`` once its ``--out`` is held: ``(whether the rig ran, exit status)``."""
    from controller.experiment import run_closed_loop, warm_up
    from controller.plant import PlantError

    from .bridge import ArmingError, RigPlant, SafetyTrip
    from .log import on_sample_grid, read_log
    from .session import plant_left_physics

    rig_cfg, exp, plant_params, ref, controller = _checked_inputs(args)
    ts = rig_cfg.device.ts
    # warm-up outside the loop: numba loads (or compiles) each kernel on first use
    from controller.progress import announce_compilation

    announce_compilation()
    sensors = SensorLayer(SensorConfig(quantise=False), ts=ts)
    warm_up(controller, sensors, ref, plant_params.supply.p_atm, plant_params.supply.p_supply)
    daq, arm = make_daq(args.rig, rig_cfg, plant_params, args.arm)
    if args.rig == "nidaq" and not arm:
        print("nidaq rig NOT armed (no --arm): the valves stay in the safe state, "
              "sensors are logged (dry run)")
    initial = exp.initial if exp.initial is not None else InitialState(y0=ref.y_start)
    rig = RigPlant(daq, rig_cfg, reference=ref, mode_set=controller.mode_set,
                   log_path=out / "timeseries.csv", arm_after_reset=arm)
    print(f"{args.controller} on the {args.rig} rig, {ref.n} samples at "
          f"{rig_cfg.device.rate_hz:g} Hz ({ref.duration:g} s), trajectory {ref.name}",
          flush=True)
    result = None
    ended: BaseException | None = None
    stops.defer(rig.signals)  # a first signal now stops the run; the outputs are written
    try:
        with rig:
            result = run_closed_loop(rig, controller, ref, sensors=sensors, initial=initial,
                                     mass=plant_params.mass)
    except (SafetyTrip, ArmingError) as exc:
        ended = exc
    except PlantError as exc:
        if not plant_left_physics(exc):
            raise
        ended = exc
    signum = rig.signals.signum if rig.signals.signum is not None else stops.signum
    status = end_status(ended, signum)
    stopped: str | None = None
    if isinstance(ended, SafetyTrip):
        stopped = ended.reason
    elif ended is not None:
        stopped = str(ended)
    timing = rig.timing()
    summary: dict[str, object] = {"controller": args.controller, "rig": args.rig,
                                  "samples": ref.n, "rate_hz": rig_cfg.device.rate_hz}
    if result is not None:
        summary.update(result.summary())  # solve times and counters
    # metrics from the log on the sample grid: run_closed_loop's own arrays are per
    # iteration and shift after a skipped sample; the log has the true sample times
    m = None
    try:
        grid = on_sample_grid(read_log(out / "timeseries.csv"), commanded_only=result is not None,
                              n=ref.n)
    except ValueError:
        grid = None
    if grid is not None and grid["t"].size:
        m = compute_metrics(grid["k"] * ts, grid["y_ref"], grid["y"],
                            np.stack([grid[f"v{i}"] for i in range(1, 5)], axis=1), ts,
                            ref.step_times)
        summary.update(m.table())
        summary["itae_t0"] = m.itae_t0_s_mm
        summary["segments"] = {"os_mm": list(m.os_segments_mm),
                               "sse_mm": list(m.sse_segments_mm)}
        summary["metric_samples"] = int(grid["t"].size)
    summary["timing"] = timing
    # the rig's filter in front of pa, pb (None: unknown), as in every row of the log
    summary["sensor_filter_hz"] = rig.daq.pressure_filter_hz
    summary["safe_state"] = rig_cfg.valves.safe_state
    summary["stopped_by"] = stopped
    summary["stop_signal"] = None if signum is None else signal_name(signum)
    summary["exit_status"] = status
    summary["warnings"] = list(rig.warnings)
    write_json(out / "metrics.json", _clean(summary))
    if m is not None:
        print(f"  ITAE {m.itae_s_mm:.3f} s mm  RMSE {m.rmse_mm:.2f} mm  OS {m.os_mm:.3f} mm  "
              f"SSE {m.sse_mm:.3f} mm  SPS {m.sps_per_s:.2f} 1/s")
    _print_timing(timing)
    for w in rig.warnings:
        print(f"  warning: {w}")
    if stopped:
        print(f"  STOPPED in the safe state ({rig_cfg.valves.safe_state}): {stopped}")
    print(f"  wrote {out / 'timeseries.csv'}, {out / 'metrics.json'}")
    if ended is not None and plant_left_physics(ended):
        print(f"pneumatic-hil: error: {plant_where(args)}: the virtual rig's plant left "
              f"physics, the run stopped in the safe state: {ended}", file=sys.stderr)
    return True, status


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``pneumatic-hil`` console script.

    Standard output and error never raise (a closed pipe or a hung-up terminal:
    :class:`hil.signals.GuardedOutput`); SIGINT, SIGTERM and SIGHUP end the command
    in one line before the rig runs, and stop the run in the safe state while it runs
    (:mod:`hil.signals`)."""
    args = _parser().parse_args(argv)
    out_guard = guarded_stdout()
    err_guard = guarded_stdout(error=True)
    try:
        with CommandSignals() as stops:
            status = _main(args, stops)
    finally:
        out_guard.restore()
        err_guard.restore()
    if status == 0 and out_guard.broken_pipe:
        return 128 + SIGPIPE  # the run completed, but its report could not be read
    failed = out_guard.failed
    if status == 0 and failed is not None:  # e.g. > /dev/full: the report is lost
        print(f"pneumatic-hil: I/O error: standard output: {failed.strerror or failed} "
              "(the report was not written; the run's files were)", file=sys.stderr)
        return EXIT_RIG
    return status


def _main(args: argparse.Namespace, stops: CommandSignals) -> int:
    try:
        if args.command == "run":
            return _cmd_run(args, stops)
        if args.command == "identify":
            from .identify import cmd_identify

            return cmd_identify(args, stops)
    except Interrupted as exc:
        if exc.after_run:  # the rig is in the safe state and closed; outputs were written
            print(f"pneumatic-hil: {signal_name(exc.signum)} received again while the "
                  "outputs were written: stopped (the rig was closed in the safe state)",
                  file=sys.stderr)
        else:
            print(f"pneumatic-hil: {signal_name(exc.signum)} received before the rig ran: "
                  "stopped, nothing was run", file=sys.stderr)
        return 128 + exc.signum
    except ValueError as exc:  # InputError (every refused input) and the plant's refusals
        print(f"pneumatic-hil: error: {exc}", file=sys.stderr)
        return InputError.EXIT_STATUS
    except RigError as exc:
        print(f"pneumatic-hil: rig error: {exc}", file=sys.stderr)
        return EXIT_RIG
    except OSError as exc:  # the sample log or an output file could not be written
        print(f"pneumatic-hil: I/O error: {message(exc)}", file=sys.stderr)
        return EXIT_RIG
    return 2


if __name__ == "__main__":
    sys.exit(main())
