"""DVMPC2 solve time (N_m = 4, N_delta = 32) and SDFS work against exhaustive search.

The problems are the solves of the Section 4 experiment (multi-step trajectory,
nominal mass, in-process plant), recorded once and then replayed through
:func:`controller.predict.sdfs_solve` several times each; every call is timed
alone with ``perf_counter_ns`` (the garbage collector off). All calls give the
median / p99 / max; the best of the repeats per solve gives the same figures
without the preemptions of a shared machine. Random states are timed as a second,
harsher distribution.

Run: ``python benchmarks/bench_ctrl_dvmpc.py [--repeats 5] [--preview on|off|both]``
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import time

import numpy as np

from controller import predict
from controller.dvmpc import DVMPC2_DEFAULT, Dvmpc, make_dvmpc2
from controller.experiment import run_closed_loop
from controller.plant import InProcessPlant
from controller.references import multistep


class _Recording(Dvmpc):
    """DVMPC2 that keeps a copy of every problem it solves."""

    problems: list[tuple]

    def solve(self, x0, yd, vd, prev_mode):
        if not hasattr(self, "problems"):
            self.problems = []
        self.problems.append((x0.copy(), self._past.copy(), prev_mode - 1, yd.copy(),
                              vd.copy()))
        return super().solve(x0, yd, vd, prev_mode)


def record(preview: bool, lyap: str = "time") -> tuple[Dvmpc, list[tuple]]:
    cfg = dataclasses.replace(DVMPC2_DEFAULT, preview=preview, lyapunov_reference=lyap)
    base = make_dvmpc2(cfg)
    ctl = _Recording(cfg, base.mode_set, base.model, base.ts, name="dvmpc2")
    ctl.problems = []  # drop the warm-up solve
    with InProcessPlant() as plant:
        run_closed_loop(plant, ctl, multistep(), mass=2.14)
    return ctl, ctl.problems


def time_problems(ctl: Dvmpc, problems: list[tuple], repeats: int) -> dict[str, float]:
    c = ctl.config
    seq = np.full(c.n_moves, -1, dtype=np.int64)
    stats = predict.new_stats()
    problem = ctl._problem
    starts = [predict.SearchStart(x0=x0, past=past, prev_mode=prev, yd=yd, vd=vd)
              for x0, past, prev, yd, vd in problems]
    times = []
    nodes = []
    steps = []
    infeasible = 0
    gc.disable()
    try:
        for rep in range(repeats):
            for start in starts:
                seq[:] = -1
                t0 = time.perf_counter_ns()
                predict.sdfs_solve(problem, start, seq, stats)
                times.append(time.perf_counter_ns() - t0)
                if rep == 0:
                    nodes.append(stats[predict.STAT_NODES])
                    steps.append(stats[predict.STAT_STEPS])
                    infeasible += int(stats[predict.STAT_FEASIBLE] == 0)
    finally:
        gc.enable()
    t = np.asarray(times, dtype=float) / 1e3
    # per problem, the fastest of the repeats: the solve's own cost without the
    # preemptions of a shared machine
    tmin = t.reshape(repeats, len(problems)).min(axis=0)
    return {"n": t.size, "median_us": float(np.median(t)), "p99_us": float(np.percentile(t, 99)),
            "max_us": float(t.max()), "best_median_us": float(np.median(tmin)),
            "best_p99_us": float(np.percentile(tmin, 99)), "best_max_us": float(tmin.max()),
            "nodes_mean": float(np.mean(nodes)),
            "steps_mean": float(np.mean(steps)), "steps_total": int(np.sum(steps)),
            "infeasible": infeasible,
            "solves": len(problems)}


def random_problems(n: int, seed: int = 1) -> list[tuple]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        x0 = np.array([rng.uniform(0.05, 0.55), rng.uniform(-0.5, 0.5), rng.uniform(1e5, 6e5),
                       rng.uniform(1e5, 6e5)])
        yd = np.full(129, rng.uniform(0.05, 0.55))
        out.append((x0, np.zeros((4, 4)), 2, yd, np.zeros(129)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--preview", choices=("on", "off", "both"), default="both")
    args = ap.parse_args()
    tree = sum(3 ** m for m in range(1, 5))
    print(f"DVMPC2, N_m = 4, N_delta = 32 (Np = 128), 3 modes; exhaustive: {tree} nodes = "
          f"{tree * 32} Euler steps with shared prefixes, {81 * 128} from scratch")
    previews = {"on": [True], "off": [False], "both": [True, False]}[args.preview]
    cases = [(p, "time") for p in previews] + ([(True, "terminal")] if True in previews else [])
    for preview, lyap in cases:
        ctl, problems = record(preview, lyap)
        time_problems(ctl, problems[:20], 1)  # warm-up (compiled code, caches)
        r = time_problems(ctl, problems, args.repeats)
        print(f"closed loop, Section 4 run, preview {'on ' if preview else 'off'}, (38) with "
              f"V about y_d({'t' if lyap == 'time' else 't_k+Np'}): "
              f"{r['solves']} solves x {args.repeats}: median {r['median_us']:.1f} us, "
              f"p99 {r['p99_us']:.1f} us, max {r['max_us']:.1f} us; nodes {r['nodes_mean']:.1f}"
              f"/{tree}, Euler steps {r['steps_mean']:.0f}/{tree * 32} (total {r['steps_total']}); "
              f"infeasible (38): "
              f"{r['infeasible']}")
        print(f"    best of {args.repeats} per solve: median {r['best_median_us']:.1f} us, "
              f"p99 {r['best_p99_us']:.1f} us, max {r['best_max_us']:.1f} us")
    ctl = make_dvmpc2()
    r = time_problems(ctl, random_problems(1000), args.repeats)
    print(f"random states (y, v, pa, pb uniform, constant y_d): median {r['median_us']:.1f} us, "
          f"p99 {r['p99_us']:.1f} us, max {r['max_us']:.1f} us; nodes {r['nodes_mean']:.1f}/"
          f"{tree}, Euler steps {r['steps_mean']:.0f}/{tree * 32} (total {r['steps_total']})")
    print(f"    best of {args.repeats} per solve: median {r['best_median_us']:.1f} us, "
          f"p99 {r['best_p99_us']:.1f} us, max {r['best_max_us']:.1f} us")


if __name__ == "__main__":
    main()
