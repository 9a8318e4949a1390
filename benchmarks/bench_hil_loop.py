"""The 1 kHz loop on the virtual rig: lateness and missed deadlines over 10 s.

    python benchmarks/bench_hil_loop.py [--controller smc3] [--duration 10] [--runs 1]
                                        [--plant inprocess|fmu] [--no-realtime] [--cpu N]
                                        [--cpu-latency-us N] [--ab]

Runs the whole bridge (virtual rig with noise and the 95 Hz filters, raw-to-SI
conversion, arming, safety checks, the streamed log) under a controller through
:func:`controller.experiment.run_closed_loop`, paced in real time, with the Linux
tuning of the rig config (SCHED_FIFO, mlockall, no GC) as far as permitted. Prints
the median, p99 and max of the lateness (sample taken after its deadline) and of
the compute time (sample to command), and the missed deadlines.

The trip limits on timing are loosened (max_lateness and the software watchdog 1 s):
this measures the loop on this machine, a stall should be counted, not end the run.
A pacer-only baseline under the same tuning follows, to tell the machine's own
noise from the bridge's. ``--ab`` alternates runs with and without the CPU latency
request (``/dev/cpu_dma_latency`` held at 0 us, the rig config's default), so host
noise that drifts over minutes hits both arms alike. Targets of issue 5:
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

from controller.compare import make_controller
from controller.config import ExperimentConfig
from controller.experiment import run_closed_loop
from controller.plant import Measurement
from controller.references import sinusoid
from controller.sensors import SensorConfig, SensorLayer
from hil.bridge import RigPlant
from hil.config import RigConfig
from hil.virtual import VirtualDaq
from plant_fmu.params import InitialState


def one_run(controller: str, duration: float, plant: str, realtime: bool,
            out: Path, cpu: int = -1, cpu_latency_us: int = 0) -> dict[str, object]:
    cfg = RigConfig()
    cfg = cfg.replace(
        virtual=dataclasses.replace(cfg.virtual, plant=plant),
        loop=dataclasses.replace(cfg.loop, realtime=realtime, cpu=cpu,
                                 cpu_latency_us=cpu_latency_us),
        safety=dataclasses.replace(cfg.safety, max_lateness_s=1.0,
                                   max_consecutive_overruns=100_000,
                                   watchdog_timeout_s=1.0))
    ref = sinusoid(offset=0.3, amplitude=0.1, frequency_hz=0.5, duration=duration)
    ctrl = make_controller(controller, ExperimentConfig())
    ctrl.reset()
    for _ in range(3):  # numba loads the predictor on first use
        ctrl.step(Measurement(0.0, ref.y_start, 1e5, 1e5, 6e5), ref)
    daq = VirtualDaq(cfg)
    rig = RigPlant(daq, cfg, reference=ref, mode_set=ctrl.mode_set,
                   log_path=out / "timeseries.csv", arm_after_reset=True)
    t0 = time.perf_counter()
    with rig:
        res = run_closed_loop(rig, ctrl, ref, SensorLayer(SensorConfig(quantise=False)),
                              InitialState(y0=ref.y_start))
    wall = time.perf_counter() - t0
    tm = rig.timing()
    tm["wall_s"] = wall
    tm["rmse_mm"] = res.metrics.rmse_mm
    tm["lateness_ns"] = rig.lateness_ns()
    tm["overrun_flags"] = rig.overrun_flags()
    return tm


def baseline(duration: float, realtime: bool, cpu: int,
             cpu_latency_us: int = 0) -> dict[str, object]:
    """The pacer alone (no plant, controller, log or threads), same tuning: what the
    machine itself allows; the bridge cannot do better than this."""
    from hil import rt

    cfg = RigConfig().loop
    lat_us = None if cpu_latency_us < 0 else cpu_latency_us
    rep = (rt.apply_tuning(cfg.priority, cfg.mlock, cfg.disable_gc, cpu, lat_us)
           if realtime else None)
    try:
        p = rt.Pacer(1e-3, cfg.spin_s)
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
    return {"lateness_us": rt.percentiles_us(lat), "skipped": skipped, "overruns": overruns,
            "cycles": n, "late100": int((lat > 1e5).sum())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="smc3", choices=("smc3", "dvmpc1", "dvmpc2"))
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--plant", default="inprocess", choices=("inprocess", "fmu"))
    ap.add_argument("--no-realtime", action="store_true")
    ap.add_argument("--cpu", type=int, default=-1, help="pin the loop to this CPU")
    ap.add_argument("--cpu-latency-us", type=int, default=RigConfig().loop.cpu_latency_us,
                    help="CPU latency request held during the run (us); -1 = none")
    ap.add_argument("--ab", action="store_true",
                    help="alternate runs with the latency request (0 us) and without (-1)")
    ap.add_argument("--no-baseline", action="store_true",
                    help="skip the pacer-only baseline run")
    args = ap.parse_args()
    if args.cpu_latency_us < -1:
        ap.error(f"--cpu-latency-us {args.cpu_latency_us}: expected an integer >= -1")
    out = Path(tempfile.mkdtemp(prefix="bench_hil_"))
    with open("/proc/loadavg") as fh:
        load = fh.read().split()[0]
    print(f"virtual rig, {args.controller}, {args.duration:g} s at 1 kHz, plant "
          f"{args.plant}, realtime tuning {'off' if args.no_realtime else 'on'}, "
          f"load average {load} on {len(os.sched_getaffinity(0))} CPUs")
    ok_all = True
    arms: dict[int, list[tuple[float, float]]] = {}
    for r in range(args.runs * (2 if args.ab else 1)):
        lat_req = (0 if r % 2 == 0 else -1) if args.ab else args.cpu_latency_us
        tm = one_run(args.controller, args.duration, args.plant, not args.no_realtime, out,
                     args.cpu, lat_req)
        lat = tm["lateness_us"]
        comp = tm["compute_us"]
        cyc = int(tm["cycles"])
        missed = int(tm["missed_deadlines"])
        frac = 100.0 * missed / cyc
        tun = tm.get("tuning", {})
        late = np.asarray(tm["lateness_ns"])
        ok = frac <= 0.1 and lat["p99"] <= 200.0
        arms.setdefault(lat_req, []).append((frac, lat["p99"]))
        req = "none" if lat_req < 0 else f"{lat_req} us"
        print(f"run {r + 1}: {cyc} cycles in {tm['wall_s']:.2f} s wall, CPU latency request "
              f"{req}")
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
                  f"CPU latency held {tun.get('cpu_latency_us')} us"
                  + (f"; {'; '.join(tun['notes'])}" if tun.get("notes") else ""))
        print(f"  targets (missed <= 0.1 %, p99 <= 200 us): {'met' if ok else 'NOT met'}")
        ok_all &= ok or (args.ab and lat_req < 0)  # the reference arm is not held to them
    if args.ab:
        for lat_req, vals in sorted(arms.items(), reverse=True):
            v = np.asarray(vals)
            req = "none" if lat_req < 0 else f"{lat_req} us"
            print(f"CPU latency request {req}: missed % median {np.median(v[:, 0]):.3f} "
                  f"max {v[:, 0].max():.3f}; lateness p99 us median {np.median(v[:, 1]):.2f} "
                  f"max {v[:, 1].max():.2f} ({len(v)} runs)")
    if args.runs > 1 or args.ab:
        print(f"all runs{' with the request' if args.ab else ''} met the targets: {ok_all}")
    if not args.no_baseline:
        b = baseline(args.duration, not args.no_realtime, args.cpu,
                     0 if args.ab else args.cpu_latency_us)
        lat = b["lateness_us"]
        print(f"baseline, the pacer alone for {args.duration:g} s (same tuning, nothing else):")
        print(f"  lateness  median {lat['p50']:8.2f} us   p99 {lat['p99']:8.2f} us   "
              f"max {lat['max']:9.1f} us   (> 100 us: {b['late100']} cycles)")
        print(f"  overrun cycles {b['overruns']} of {b['cycles']}, sample clocks skipped "
              f"{b['skipped']}")


if __name__ == "__main__":
    main()
