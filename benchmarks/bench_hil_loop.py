"""The 1 kHz loop on the virtual rig: lateness and missed deadlines over 10 s.

    python benchmarks/bench_hil_loop.py [--controller smc3] [--duration 10] [--runs 1]
                                        [--plant inprocess|fmu] [--no-realtime] [--cpu N]
                                        [--idle-poll loop_cpu|all|none]
                                        [--arms loop_cpu,all,none]

Runs the whole bridge (virtual rig with noise and the 95 Hz filters, raw-to-SI
conversion, arming, safety checks, the streamed log) under a controller through
:func:`controller.experiment.run_closed_loop`, paced in real time, with the Linux
tuning of the rig config (SCHED_FIFO, mlockall, no GC) as far as permitted. Prints
the median, p99 and max of the lateness (sample taken after its deadline) and of
the compute time (sample to command), and the missed deadlines.

The trip limits on timing are loosened (max_lateness and the software watchdog 1 s):
this measures the loop on this machine, a stall should be counted, not end the run.
A pacer-only baseline under the same tuning follows, to tell the machine's own
noise from the bridge's. ``--arms`` interleaves runs with different idle-poll
settings (the loop's CPU polls when idle, every CPU does, none does; see
hil/rt.py), ``--runs`` of each, so host noise that drifts over minutes hits every
arm alike; only the first arm is held to the targets. Targets of issue 5:
missed deadlines <= 0.1 %, lateness p99 <= 200 us.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from controller.config import CONTROLLERS, ExperimentConfig
from controller.experiment import run_closed_loop, warm_up
from controller.references import sinusoid
from controller.sensors import SensorConfig, SensorLayer
from hil.bridge import RigPlant
from hil.cli import rig_controller
from hil.config import RigConfig
from hil.rt import IDLE_POLL_MODES
from hil.virtual import VirtualDaq
from plant_fmu.params import InitialState


def one_run(controller: str, duration: float, plant: str, realtime: bool,
            out: Path, cpu: int = -1, idle_poll: str = "loop_cpu") -> dict[str, object]:
    cfg = RigConfig()
    cfg = cfg.replace(
        virtual=dataclasses.replace(cfg.virtual, plant=plant),
        loop=dataclasses.replace(cfg.loop, realtime=realtime, cpu=cpu,
                                 idle_poll=idle_poll),
        safety=dataclasses.replace(cfg.safety, max_lateness_s=1.0,
                                   max_consecutive_overruns=100_000,
                                   watchdog_timeout_s=1.0))
    ref = sinusoid(offset=0.3, amplitude=0.1, frequency_hz=0.5, duration=duration)
    ctrl = rig_controller(controller, ExperimentConfig(), cfg)  # as pneumatic-hil run
    sensors = SensorLayer(SensorConfig(quantise=False))
    warm_up(ctrl, sensors, ref, 1e5, 6e5)  # as pneumatic-hil run: numba loads on first use
    daq = VirtualDaq(cfg)
    rig = RigPlant(daq, cfg, reference=ref, mode_set=ctrl.mode_set,
                   log_path=out / "timeseries.csv", arm_after_reset=True)
    t0 = time.perf_counter()
    with rig:
        res = run_closed_loop(rig, ctrl, ref, sensors, InitialState(y0=ref.y_start))
    wall = time.perf_counter() - t0
    tm = rig.timing()
    tm["wall_s"] = wall
    tm["rmse_mm"] = res.metrics.rmse_mm
    tm["lateness_ns"] = rig.lateness_ns()
    tm["overrun_flags"] = rig.overrun_flags()
    return tm


def baseline(duration: float, realtime: bool, cpu: int,
             idle_poll: str = "loop_cpu") -> dict[str, object]:
    """The pacer alone (no plant, controller, log or threads), same tuning: what the
    machine itself allows; the bridge cannot do better than this."""
    from hil import rt
    from hil.clock import Pacer
    from hil.timing import percentiles_us

    cfg = RigConfig().loop
    rep = (rt.apply_tuning(cfg.priority, cfg.mlock, cfg.disable_gc, cpu, idle_poll)
           if realtime else None)
    try:
        p = Pacer(1e-3, cfg.spin_s)
        n = int(round(duration * 1e3))
        lat = np.empty(n)
        skipped = 0
        overruns = 0
        p.start()
        for i in range(n):
            _, lat[i], s, o = p.wait()
            skipped += s
            overruns += o
    finally:
        if rep is not None:
            rt.restore_tuning(rep)
    return {"lateness_us": percentiles_us(lat), "skipped": skipped, "overruns": overruns,
            "cycles": n, "late100": int((lat > 1e5).sum())}


def arm_list(text: str) -> list[str]:
    """``loop_cpu,all,none`` -> the modes, each checked."""
    modes = [m.strip() for m in text.split(",") if m.strip()]
    bad = [m for m in modes if m not in IDLE_POLL_MODES]
    if not modes or bad:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a comma-separated list of "
                                         f"{', '.join(IDLE_POLL_MODES)}")
    return modes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="smc3", choices=CONTROLLERS)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--plant", default="inprocess", choices=("inprocess", "fmu"))
    ap.add_argument("--no-realtime", action="store_true")
    ap.add_argument("--cpu", type=int, default=-1, help="pin the loop to this CPU")
    ap.add_argument("--idle-poll", choices=IDLE_POLL_MODES, default=RigConfig().loop.idle_poll,
                    help="which CPUs poll while the loop sleeps (default: the rig config's)")
    ap.add_argument("--arms", type=arm_list, metavar="MODE,MODE,...",
                    help="interleave runs of these idle-poll modes, e.g. loop_cpu,all,none")
    ap.add_argument("--no-baseline", action="store_true",
                    help="skip the pacer-only baseline run")
    args = ap.parse_args()
    out = Path(tempfile.mkdtemp(prefix="bench_hil_"))
    with open("/proc/loadavg") as fh:
        load = fh.read().split()[0]
    print(f"virtual rig, {args.controller}, {args.duration:g} s at 1 kHz, plant "
          f"{args.plant}, realtime tuning {'off' if args.no_realtime else 'on'}, "
          f"load average {load} on {len(os.sched_getaffinity(0))} CPUs")
    ok_all = True
    modes = args.arms or [args.idle_poll]
    arms: dict[str, list[tuple[float, float]]] = {m: [] for m in modes}
    for r in range(args.runs * len(modes)):
        mode = modes[r % len(modes)]
        tm = one_run(args.controller, args.duration, args.plant, not args.no_realtime, out,
                     args.cpu, mode)
        lat = tm["lateness_us"]
        comp = tm["compute_us"]
        cyc = int(tm["cycles"])
        missed = int(tm["missed_deadlines"])
        frac = 100.0 * missed / cyc
        tun = tm.get("tuning", {})
        late = np.asarray(tm["lateness_ns"])
        ok = frac <= 0.1 and lat["p99"] <= 200.0
        arms[mode].append((frac, lat["p99"]))
        print(f"run {r + 1}: {cyc} cycles in {tm['wall_s']:.2f} s wall, idle poll {mode}")
        print(f"  lateness  median {lat['p50']:8.2f} us   p99 {lat['p99']:8.2f} us   "
              f"max {lat['max']:9.1f} us   (> 100 us: {int((late > 1e5).sum())} cycles)")
        print(f"  compute   median {comp['p50']:8.2f} us   p99 {comp['p99']:8.2f} us   "
              f"max {comp['max']:9.1f} us")
        print(f"  missed deadlines {missed} of {cyc} = {frac:.3f} %   overrun cycles "
              f"{tm['overrun_cycles']}   RMSE {tm['rmse_mm']:.2f} mm")
        over_k = np.nonzero(np.asarray(tm["overrun_flags"]))[0] + 1
        if over_k.size:
            print(f"  overruns by sample index mod 10: {np.bincount(over_k % 10, minlength=10)}"
                  " (a peak = a 10 ms periodic disturber, e.g. the host's tick)")
        if isinstance(tun, dict) and tun:
            print(f"  tuning: SCHED_FIFO {tun.get('sched_fifo')} (prio {tun.get('priority')}), "
                  f"mlockall {tun.get('mlock')}, GC disabled {tun.get('gc_disabled')}, "
                  f"CPU {tun.get('cpu')}, idle poll held: {tun.get('idle_poll')}"
                  + (f"; {'; '.join(tun['notes'])}" if tun.get("notes") else ""))
        print(f"  targets (missed <= 0.1 %, p99 <= 200 us): {'met' if ok else 'NOT met'}")
        ok_all &= ok or mode != modes[0]  # the other arms are references
    if len(modes) > 1:
        for mode, vals in arms.items():
            v = np.asarray(vals)
            print(f"idle poll {mode:8s}: missed % median {np.median(v[:, 0]):.3f} "
                  f"max {v[:, 0].max():.3f}; lateness p99 us median {np.median(v[:, 1]):.2f} "
                  f"max {v[:, 1].max():.2f} ({len(v)} runs)")
    if args.runs > 1 or len(modes) > 1:
        print(f"all runs{f' of {modes[0]}' if len(modes) > 1 else ''} met the targets: "
              f"{ok_all}")
    if not args.no_baseline:
        b = baseline(args.duration, not args.no_realtime, args.cpu, modes[0])
        lat = b["lateness_us"]
        print(f"baseline, the pacer alone for {args.duration:g} s (same tuning, nothing else):")
        print(f"  lateness  median {lat['p50']:8.2f} us   p99 {lat['p99']:8.2f} us   "
              f"max {lat['max']:9.1f} us   (> 100 us: {b['late100']} cycles)")
        print(f"  overrun cycles {b['overruns']} of {b['cycles']}, sample clocks skipped "
              f"{b['skipped']}")


if __name__ == "__main__":
    main()
