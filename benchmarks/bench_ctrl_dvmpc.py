"""DVMPC2 solve time and SDFS work, three and seven modes, on the Section 4 grid's solves.

The problems are every solve of DVMPC2's cells of the Section 4 grid (what
``pneumatic-servo compare`` runs): the multi-step trajectory at total masses 2.14,
3.36 and 0.95 kg, the model at 2.14 kg, paper parameters (N_m = 4, N_delta = 32),
the testbed's sensors (noise on) with ``--seeds`` noise seeds per mass, in-process
plant. They are recorded once per mode set (three modes: the paper's; seven: the
seven-mode set) and replayed ``--repeats`` times each through
:func:`controller.search.sdfs_solve_in` in the arrays of one
:func:`~controller.search.new_work`, as the controller calls it: from compiled code,
each solve timed alone with ``CLOCK_MONOTONIC`` around the call (how the controller
times its solves; no Python call in the timing), with the step budget of the
configuration (``budget_steps``) and without it, without it with each of the three
bounds (``DvmpcConfig.bound``: the reach tube of :mod:`controller.search.bounds` from the root,
the speed profiles first and the tubes after ``TUBE_AFTER_WORK``, the speed profiles
alone); the exhaustive search is timed on the same problems (every
``--exhaustive-every``-th one for seven modes, 30 ms each). Printed: median / p99 / max
solve time, mean / max Euler steps and box steps (of the tube) per solve, the work the
budget counts (Euler steps + BOX_STEP_WORK x box steps), the budget-cut count and
largest gap, and a least-squares fit of the solve time on the two counts (what
``search.BOX_STEP_WORK`` rests on).

Run: ``python benchmarks/bench_ctrl_dvmpc.py [--repeats 3] [--seeds 5] [--warm on|off]``
"""

from __future__ import annotations

import argparse
import dataclasses
import gc

import numpy as np

from controller import search
from controller.clock import now_ns
from controller.config import ExperimentConfig
from controller.dvmpc import DVMPC2_DEFAULT, DVMPC7_DEFAULT, TUBE_AFTER_WORK, Dvmpc
from controller.experiment import run_closed_loop
from controller.modes import PAPER_THREE_MODES, SEVEN_MODES, ModeSet
from controller.plant import InProcessPlant
from controller.sensors import SensorConfig, SensorLayer
from plant_fmu.jit import jit, stamp_with_physics

# the replay's compiled cache follows the search's sources (plant_fmu.jit)
stamp_with_physics(__file__, *search.FILES)

MASSES = (2.14, 3.36, 0.95)


class _Recording(Dvmpc):
    """DVMPC2 that keeps a copy of every problem it solves."""

    problems: list[search.SearchStart] = []  # noqa: RUF012 (replaced per run)

    def solve(self, x0, yd, vd, prev_mode):
        self.problems.append(search.SearchStart(x0=x0.copy(), past=self.state.past.copy(),
                                                 prev_mode=prev_mode - 1, yd=yd.copy(),
                                                 vd=vd.copy()))
        return super().solve(x0, yd, vd, prev_mode)


def grid_problems(mode_set: ModeSet, seeds: int = 1, masses: tuple[float, ...] = MASSES,
                  warm_start: bool | None = False) -> tuple[Dvmpc, list[search.SearchStart]]:
    """Every solve of DVMPC2 (over ``mode_set``) in the Section 4 grid's cells: each mass
    with the testbed's sensors, noise seeds ``0 .. seeds-1``; the controller too.
    ``warm_start`` None: the default of the controller of that mode set (DVMPC7's for
    seven modes)."""
    cfg = ExperimentConfig()
    base = DVMPC7_DEFAULT if mode_set.n_modes == SEVEN_MODES.n_modes else DVMPC2_DEFAULT
    warm = base.warm_start if warm_start is None else warm_start
    dv = dataclasses.replace(DVMPC2_DEFAULT, warm_start=warm)
    ctl = _Recording(dv, mode_set, cfg.model, 1.0e-3, name="dvmpc2")
    problems: list[search.SearchStart] = []
    for mass in masses:
        for seed in range(seeds):
            ctl.problems = []
            reference = cfg.trajectory.build(1.0e-3, cfg.plant.cylinder.stroke)
            with InProcessPlant(cfg.plant.with_values(mass=mass)) as plant:
                run_closed_loop(plant, ctl, reference,
                                SensorLayer(SensorConfig.testbed(seed=seed), 1.0e-3),
                                cfg.initial, mass=mass)
            problems += ctl.problems
    return ctl, problems


@jit
def _replay(problem: search.SearchProblem, work: search.SearchWork, x0: np.ndarray,
            past: np.ndarray, prev: np.ndarray, yd: np.ndarray, vd: np.ndarray, warm: bool,
            sdfs: bool, times: np.ndarray, stats: np.ndarray) -> None:
    """Solve every recorded problem in order, each timed alone (ns) as
    ``controller.kernels.dvmpc_solve`` times it; ``stats[i]``: solve i's stats."""
    seq = np.full(problem.n_moves, -1, dtype=np.int64)
    for i in range(x0.shape[0]):
        if not warm:
            seq[:] = -1
        start = search.SearchStart(x0[i], past[i], prev[i], yd[i], vd[i])
        t0 = now_ns()
        if sdfs:
            search.sdfs_solve_in(problem, start, seq, stats[i], work)
        else:
            search.exhaustive_solve(problem, start, seq, stats[i])
        times[i] = now_ns() - t0


def time_solves(problem: search.SearchProblem, starts: list[search.SearchStart],
                repeats: int, sdfs: bool = True, warm: bool = False) -> dict[str, float]:
    """Time the SDFS (or the exhaustive search) on every start ``repeats`` times; work
    figures from the first pass.

    ``warm``: pass each solve the previous problem's optimum (as the controller does
    with ``warm_start``)."""
    x0 = np.array([s.x0 for s in starts])
    past = np.array([s.past for s in starts])
    prev = np.array([s.prev_mode for s in starts], dtype=np.int64)
    yd = np.array([s.yd for s in starts])
    vd = np.array([s.vd for s in starts])
    work = search.new_work(problem, past.shape[1])
    n = len(starts)
    times = np.empty((repeats, n), dtype=np.int64)
    stats = np.zeros((n, search.N_STATS))
    gc.disable()
    try:
        for rep in range(repeats):
            _replay(problem, work, x0, past, prev, yd, vd, warm, sdfs, times[rep], stats)
            if rep == 0:
                first = stats.copy()
    finally:
        gc.enable()
    t = times.ravel().astype(float) / 1e3
    e = first[:, search.STAT_STEPS]
    b = first[:, search.STAT_BOX_STEPS]
    work = e + search.BOX_STEP_WORK * b
    cut = first[:, search.STAT_BUDGET_CUT] != 0
    # time ~ a Euler + b box (+ c), on each solve's fastest repeat
    best = times.min(axis=0).astype(float) / 1e3
    x = np.c_[e, b, np.ones_like(e)]
    fit = np.linalg.lstsq(x, best * 1e3, rcond=None)[0] if b.any() else np.zeros(3)
    return {"median_us": float(np.median(t)), "p99_us": float(np.percentile(t, 99)),
            "max_us": float(t.max()), "steps_mean": float(np.mean(e)),
            "steps_max": float(np.max(e)), "box_mean": float(np.mean(b)),
            "box_max": float(np.max(b)), "work_max": float(np.max(work)),
            "infeasible": int(np.sum(first[:, search.STAT_FEASIBLE] == 0)),
            "cuts": float(np.sum(cut)),
            "gap_max": float(first[cut, search.STAT_GAP].max()) if cut.any() else 0.0,
            "ns_euler": float(fit[0]), "ns_box": float(fit[1])}


def _bound_name(problem: search.SearchProblem) -> str:
    """``DvmpcConfig.bound`` as the problem carries it: tube, hybrid or speed."""
    if not problem.tube:
        return "speed"
    return "tube" if problem.tube_after == 0 else "hybrid"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seeds", type=int, default=5, help="noise seeds per mass (grid: 5)")
    ap.add_argument("--warm", choices=("on", "off", "auto"), default="auto",
                    help="pass the previous optimum as warm start (DvmpcConfig.warm_start); "
                         "auto: each controller's default (DVMPC2 off, DVMPC7 on)")
    ap.add_argument("--exhaustive-every", type=int, default=20,
                    help="seven modes: time the exhaustive search on every n-th problem")
    args = ap.parse_args()
    for label, ms in (("three modes", PAPER_THREE_MODES), ("seven modes", SEVEN_MODES)):
        ctl, starts = grid_problems(ms, args.seeds, warm_start=None if args.warm == "auto"
                                    else args.warm == "on")
        warm = bool(ctl.config.warm_start)
        budget = ctl._problem.budget_steps
        exact = ctl._problem._replace(budget_steps=search.NO_BUDGET)
        own = _bound_name(ctl._problem)
        variants = (("tube", exact._replace(tube=True, tube_after=0)),
                    ("hybrid", exact._replace(tube=True, tube_after=TUBE_AFTER_WORK)),
                    ("speed", exact._replace(tube=False)))
        for _, prob in variants:  # warm-up (compiled code, caches)
            time_solves(prob, starts[:50], 1)
        print(f"{label}: {len(starts)} solves ({len(MASSES)} masses x {args.seeds} noise "
              f"seeds), N_m = 4, N_delta = 32, warm start {'on' if warm else 'off'}, x "
              f"{args.repeats}; "
              f"the controller's bound (DvmpcConfig.bound = \"auto\"): {own}")
        rows = ((f"SDFS, {own}, budget {budget}", ctl._problem),
                *((f"SDFS, {name}, no budget", prob) for name, prob in variants))
        for name, prob in rows:
            r = time_solves(prob, starts, args.repeats, warm=warm)
            fit = (f" | fit {r['ns_euler']:.0f} ns/Euler step, {r['ns_box']:.0f} ns/box step"
                   if r["box_mean"] else "")
            print(f"  {name:<30} median {r['median_us']:7.1f} us  p99 {r['p99_us']:7.1f} us  "
                  f"max {r['max_us']:7.1f} us | Euler steps mean {r['steps_mean']:6.0f} max "
                  f"{r['steps_max']:6.0f} | box steps mean {r['box_mean']:5.0f} max "
                  f"{r['box_max']:6.0f} | work max {r['work_max']:6.0f} | infeasible (38) "
                  f"{r['infeasible']} | budget-cut {r['cuts']:.0f} (largest gap "
                  f"{r['gap_max']:.4g}){fit}")
        every = 1 if ms.n_modes <= 3 else args.exhaustive_every
        sub = starts[::every]
        time_solves(exact, sub[:2], 1, sdfs=False)
        r = time_solves(exact, sub, 1, sdfs=False)
        rs = time_solves(exact, sub, 1)
        print(f"  exhaustive on {len(sub)} of them  median {r['median_us']:7.1f} us  p99 "
              f"{r['p99_us']:7.1f} us  max {r['max_us']:7.1f} us | Euler steps "
              f"{r['steps_mean']:.0f} (SDFS, {own}, no budget, on these: median "
              f"{rs['median_us']:.1f} us, p99 {rs['p99_us']:.1f} us)")

if __name__ == "__main__":
    main()
