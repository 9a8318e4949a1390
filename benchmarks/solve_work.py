"""Cost of one Euler step of the DVMPC prediction, behind ``MAX_EULER_STEPS_PER_SOLVE``.

``controller.dvmpc`` refuses a configuration whose worst-case solve needs more than
:data:`controller.dvmpc.MAX_EULER_STEPS_PER_SOLVE` Euler steps. This script times
exhaustive solves (whose Euler-step count is exact: ``M^Nm Nm N_delta``, the solver's
own ``stats[1]``) and SDFS solves (at most the worst case ``(M + ... + M^Nm) N_delta``;
the script asserts both) from random states for a few sizes, and prints the time per
Euler step (median / p99 / max over the solves) and what the bound costs per solve.

Run: ``python benchmarks/solve_work.py [--solves 200]``
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import time

import numpy as np

from controller.dvmpc import DVMPC2_DEFAULT, MAX_EULER_STEPS_PER_SOLVE, make_dvmpc2, worst_case_work


def _time(search: str, nm: int, nd: int, solves: int,
          rng: np.random.Generator) -> tuple[np.ndarray, int]:
    cfg = dataclasses.replace(DVMPC2_DEFAULT, n_moves=nm, n_delta=nd, search=search)
    ctl = make_dvmpc2(cfg)
    c = ctl.config
    fn = search.exhaustive_solve if search == "exhaustive" else search.sdfs_solve
    seq = np.full(nm, -1, dtype=np.int64)
    stats = search.new_stats()
    problem = ctl._problem._replace(budget_steps=search.NO_BUDGET)  # the exact solve
    np_ = c.horizon
    per_step = []
    most = 0
    gc.disable()
    for _ in range(solves):
        x0 = np.array([rng.uniform(0.05, 0.55), rng.uniform(-0.5, 0.5),
                       rng.uniform(1.5e5, 6e5), rng.uniform(1.5e5, 6e5)])
        yd = np.full(np_ + 1, rng.uniform(0.05, 0.55))
        vd = np.zeros(np_ + 1)
        seq[:] = -1
        t0 = time.perf_counter_ns()
        start = search.SearchStart(x0=x0, past=ctl.state.past, prev_mode=0, yd=yd, vd=vd)
        fn(problem, start, seq, stats)
        dt = time.perf_counter_ns() - t0
        bound = worst_case_work(nm, nd, 3, search)[1]
        assert stats[1] <= bound and (search != "exhaustive" or stats[1] == bound)
        per_step.append(dt / stats[1])
        most = max(most, int(stats[1]))
    gc.enable()
    return np.array(per_step), most


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--solves", type=int, default=200)
    args = ap.parse_args()
    rng = np.random.default_rng(1)
    print(f"{'search':<11} {'N_m':>4} {'N_delta':>8} {'worst case':>11} {'most seen':>10} "
          f"{'ns/step p50':>12} {'p99':>8} {'max':>8}")
    med = {}
    for search in ("sdfs", "exhaustive"):
        every = []
        for nm, nd in ((1, 61), (4, 32), (6, 15), (6, 64)):
            a, most = _time(search, nm, nd, args.solves, rng)
            every.extend(a)
            print(f"{search:<11} {nm:>4} {nd:>8} {worst_case_work(nm, nd, 3, search)[1]:>11} "
                  f"{most:>10} {np.median(a):>12.1f} {np.percentile(a, 99):>8.1f} "
                  f"{a.max():>8.1f}")
        med[search] = float(np.median(every))
    for search, m in med.items():
        print(f"bound {MAX_EULER_STEPS_PER_SOLVE:.0e} Euler steps per solve, {search}: "
              f"{MAX_EULER_STEPS_PER_SOLVE * m / 1e6:.0f} ms at its median {m:.1f} ns/step")


if __name__ == "__main__":
    main()
