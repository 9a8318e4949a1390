"""The in-process 4 s closed loop against the plant's own 4 s open-loop simulation.

    python benchmarks/bench_closed_loop.py [--runs 30] [--python-runs 3]

Prints, in one run (median / p99 / max over ``--runs`` runs, ms):

* the plant's 4 s open-loop simulation (``plant_fmu.model.simulate`` of the demo valve
  sequence, as ``bench_plant.py``'s "4 s open-loop run"), and the same for the valve
  sequence each controller produced (the plant's share of that closed loop);
* the in-process 4 s closed loop (Section 4 trajectory, Table 1 plant, default
  sensors) of SMC3, DVMPC1, DVMPC2 and DVMPC7 through ``run_closed_loop`` (the compiled loop,
  :mod:`controller.loop`), with the sum of the controller's solve times per run
  (timed inside the compiled code);
* the same through the Python loop (``run_python_loop``, one sample at a time);
* the ratios against issue 12's targets: SMC3 <= 1.5 x open-loop plant; each DVMPC
  <= 1.2 x (open-loop plant + its solves), medians.
"""

from __future__ import annotations

import argparse
import gc
import os
import time

import numpy as np

from controller.config import CONTROLLERS
from controller.experiment import run_closed_loop, run_python_loop
from controller.factory import make_controller
from controller.plant import InProcessPlant
from controller.references import multistep
from plant_fmu.demo import demo_commands
from plant_fmu.model import simulate
from plant_fmu.params import InitialState, PlantParams

#: issue 12: SMC3 <= 1.5 x open-loop plant, each DVMPC <= 1.2 x (open-loop plant + solves)
TARGETS = {name: 1.5 if name == "smc3" else 1.2 for name in CONTROLLERS}


def fmt(name: str, a_ms: np.ndarray) -> str:
    return (f"{name:<46s} median {np.median(a_ms):8.2f} ms   p99 "
            f"{np.percentile(a_ms, 99):8.2f} ms   max {a_ms.max():8.2f} ms   (n={a_ms.size})")


def _open_loop_s(valves: np.ndarray) -> float:
    t0 = time.perf_counter()
    simulate(PlantParams(), InitialState(y0=0.2), valves)
    return time.perf_counter() - t0


def measure(name: str, demo: np.ndarray, runs: int) -> dict[str, np.ndarray]:
    """``runs`` rounds of: the open loop of the demo valves, the closed loop, the open
    loop of the closed loop's own valves. Interleaved, so that the three see the same
    load on a shared machine and their ratios can be taken round by round (ms)."""
    ref = multistep()
    ctl = make_controller(name, ts=ref.ts)
    out: dict[str, list[float]] = {"open": [], "closed": [], "solves": [], "own": []}
    with InProcessPlant() as plant:
        first = run_closed_loop(plant, ctl, ref, mass=2.14)  # numba cache load
        own = np.ascontiguousarray(first.valves, dtype=float)
        _open_loop_s(demo)
        _open_loop_s(own)
        for _ in range(runs):
            out["open"].append(_open_loop_s(demo))
            res = run_closed_loop(plant, ctl, ref, mass=2.14)
            out["closed"].append(res.wall_s)
            out["solves"].append(float(res.solve_times_us.sum()) * 1e-6)
            out["own"].append(_open_loop_s(own))
        n_solves = int(first.stats["solves"])
    got = {k: np.asarray(v) * 1e3 for k, v in out.items()}
    got["n_solves"] = np.array([n_solves])
    return got


def python_loop_ms(name: str, runs: int) -> np.ndarray:
    ref = multistep()
    ctl = make_controller(name, ts=ref.ts)
    out = []
    with InProcessPlant() as plant:
        run_python_loop(plant, ctl, ref, mass=2.14)
        for _ in range(runs):
            out.append(run_python_loop(plant, ctl, ref, mass=2.14).wall_s)
    return np.asarray(out) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--python-runs", type=int, default=3, help="0 = skip the Python loop")
    args = ap.parse_args()
    print(f"4 s runs, Table 1 plant, Section 4 trajectory; {os.cpu_count()} cores, load "
          f"average {os.getloadavg()[0]:.2f} at the start")
    _, demo = demo_commands(duration=4.0)
    demo = np.ascontiguousarray(demo, dtype=float)
    gc.disable()
    ratios = []
    for name in CONTROLLERS:
        m = measure(name, demo, args.runs)
        print(fmt("plant: 4 s open loop (simulate, demo valves)", m["open"]))
        print(fmt(f"{name}: 4 s closed loop, compiled", m["closed"]))
        dv = name != "smc3"
        if dv:
            print(fmt(f"{name}:   sum of its {int(m['n_solves'][0])} solves", m["solves"]))
        print(fmt(f"{name}:   plant replaying its valves (open loop)", m["own"]))
        if args.python_runs:
            print(fmt(f"{name}: 4 s closed loop, Python loop", python_loop_ms(name,
                                                                            args.python_runs)))
        budget = m["open"] + (m["solves"] if dv else 0.0)
        own = m["own"] + (m["solves"] if dv else 0.0)
        ratios.append((name, m["closed"] / budget, m["closed"] / own))
    gc.enable()
    print("ratios, round by round (median / p99 / max), against issue 12's targets:")
    for name, r, r_own in ratios:
        plus = "" if name == "smc3" else " + its solves"
        ok = "meets" if np.median(r) <= TARGETS[name] else "MISSES"
        print(f"  {name:<7s} closed loop / (open-loop plant{plus}): {np.median(r):5.2f} "
              f"{np.percentile(r, 99):5.2f} {r.max():5.2f}   target <= {TARGETS[name]}: {ok}")
        print(f"  {name:<7s} closed loop / (its own valves' plant{plus}): "
              f"{np.median(r_own):5.2f} {np.percentile(r_own, 99):5.2f} {r_own.max():5.2f}")
    print(f"load average {os.getloadavg()[0]:.2f} (1 min) at the end")


if __name__ == "__main__":
    main()
