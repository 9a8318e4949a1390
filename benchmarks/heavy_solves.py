"""Where the SDFS's heavy solves come from, on the Section 4 grid (counts, no timing).

The same recorded solves as ``bench_ctrl_dvmpc.py`` (every DVMPC2 solve of the grid's
cells, three and seven modes, the controller's warm start), replayed without a budget.
Each solve is classed by two facts about its problem:

* *step in the horizon*: the reference ``y_d`` jumps by more than 1 mm somewhere in
  ``t_k .. t_k + Np Ts`` (the metrics' own definition of a step);
* *(38) infeasible*: no sequence satisfies (38), so the fallback (the unconstrained
  optimum) is applied.

Printed per mode set: how many solves fall in each class and their work (Euler steps
plus ``BOX_STEP_WORK`` x box steps, what the budget counts) for each of the three
bounds (``DvmpcConfig.bound``: tube from the root, hybrid, speed profiles alone); what
the heaviest 1 % of solves are made of; and, for a few step budgets below the
default, how many solves a budget cuts and how many of those still return the exact
optimum (the same cost as the un-budgeted solve from the same warm start). Every
figure is a count, the same on any machine.

Run: ``python benchmarks/heavy_solves.py [--seeds 5] [--budgets 1500,2000,6000,8000,10000]``
"""

from __future__ import annotations

import argparse

import numpy as np
from bench_ctrl_dvmpc import grid_problems

from controller import search
from controller.dvmpc import TUBE_AFTER_WORK, first_incumbent_work
from controller.modes import PAPER_THREE_MODES, SEVEN_MODES

STEP_M = 1.0e-3  # a jump of the reference above this counts as a step (metrics)


def _replay(problem: search.SearchProblem, starts: list[search.SearchStart],
            warms: list[np.ndarray] | None = None) -> tuple[np.ndarray, list[np.ndarray]]:
    """Solve every start in order, warm-started as the controller is (each from the
    previous optimum), or from ``warms[i]``; rows ``(cost, work, feasible, cut)`` and
    the warm start each solve was given."""
    work = search.new_work(problem, starts[0].past.shape[0])
    seq = np.full(problem.n_moves, -1, dtype=np.int64)
    stats = search.new_stats()
    rows = np.zeros((len(starts), 4))
    given = []
    for i, start in enumerate(starts):
        if warms is not None:
            seq[:] = warms[i]
        given.append(seq.copy())
        cost = search.sdfs_solve_in(problem, start, seq, stats, work)
        rows[i] = (cost, stats[search.STAT_STEPS]
                   + search.BOX_STEP_WORK * stats[search.STAT_BOX_STEPS],
                   stats[search.STAT_FEASIBLE], stats[search.STAT_BUDGET_CUT])
    return rows, given


def _line(name: str, w: np.ndarray) -> str:
    if w.size == 0:
        return f"    {name:<38} n     0"
    return (f"    {name:<38} n {w.size:5d}  work mean {w.mean():6.0f}  p99 "
            f"{np.percentile(w, 99):6.0f}  max {w.max():6.0f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="noise seeds per mass (grid: 5)")
    ap.add_argument("--budgets", default="1500,2000,6000,8000,10000",
                    help="step budgets to try on the controller's bound, comma-separated")
    args = ap.parse_args()
    try:
        budgets = [int(b) for b in args.budgets.split(",")]
    except ValueError:
        ap.error(f"--budgets {args.budgets!r}: expected step budgets as integers, "
                 "comma-separated")
    if args.seeds < 1 or any(b < 1 for b in budgets):
        ap.error(f"--seeds {args.seeds} and --budgets {args.budgets!r}: expected integers >= 1")
    for label, ms in (("three modes", PAPER_THREE_MODES), ("seven modes", SEVEN_MODES)):
        ctl, starts = grid_problems(ms, args.seeds, warm_start=None)
        exact = ctl._problem._replace(budget_steps=search.NO_BUDGET)
        variants = (("tube from the root", exact._replace(tube=True, tube_after=0)),
                    (f"hybrid (tubes after {TUBE_AFTER_WORK})",
                     exact._replace(tube=True, tube_after=TUBE_AFTER_WORK)),
                    ("speed profiles alone", exact._replace(tube=False)))
        step = np.array([np.abs(np.diff(s.yd)).max() > STEP_M for s in starts])
        own, warms = _replay(exact, starts)
        infeasible = own[:, 2] == 0
        print(f"{label}: {len(starts)} solves, warm start "
              f"{'on' if ctl.config.warm_start else 'off'}; {int(step.sum())} with a step of "
              f"the reference in the horizon, {int(infeasible.sum())} with (38) infeasible "
              f"({int((infeasible & step).sum())} of them with a step in the horizon)")
        by_bound = []
        for name, prob in variants:
            rows = _replay(prob, starts)[0]
            w = rows[:, 1]
            by_bound.append(w)
            print(f"  {name}:")
            print(_line("all", w))
            print(_line("step in the horizon, (38) infeasible", w[step & infeasible]))
            print(_line("step in the horizon, feasible", w[step & ~infeasible]))
            print(_line("no step in the horizon", w[~step]))
        # the tube from the root only where a step is in the horizon, else hybrid (each
        # solve's work from its own replay above)
        mixed = np.where(step, by_bound[0], by_bound[1])
        print(f"  the tube from the root only with a step in the horizon, else hybrid: work "
              f"mean {mixed.mean():.0f} against {by_bound[1].mean():.0f} (hybrid throughout)")
        w = own[:, 1]
        top = np.argsort(-w, kind="stable")[:max(1, len(w) // 100)]
        np_ = exact.n_moves * exact.n_delta
        # the sample of the horizon where the reference's (first) step enters
        enters = np.array([int(np.argmax(np.abs(np.diff(s.yd)) > STEP_M)) + 1 for s in starts])
        late = step & (enters > np_ - exact.n_delta // 2)
        print(f"  heaviest 1 % ({top.size} solves, work {w[top].min():.0f} to "
              f"{w[top].max():.0f}), the controller's bound: {int(infeasible[top].sum())} with "
              f"(38) infeasible, {int(step[top].sum())} with a step in the horizon, "
              f"{int(late[top].sum())} of them in its last {exact.n_delta // 2} samples")
        first = first_incumbent_work(exact.n_moves, exact.n_delta, ms.n_modes, exact.tube,
                                     exact.tube_after == 0)
        for budget in budgets:
            if budget < first:
                print(f"  budget {budget:6d}: below the first incumbent's {first} (the "
                      "configuration refuses it)")
                continue
            prob = ctl._problem._replace(budget_steps=budget)
            # a solve whose exact work leaves room for the largest single expansion or
            # tube cannot be cut: replay only the others
            room = ms.n_modes * exact.n_delta + exact.n_moves * exact.n_delta
            sel = np.nonzero(w > budget - room)[0]
            rows = (_replay(prob, [starts[i] for i in sel], [warms[i] for i in sel])[0]
                    if sel.size else np.zeros((0, 4)))
            cut = rows[:, 3] != 0
            same = np.abs(rows[:, 0] - own[sel, 0]) <= 1e-9 * np.abs(own[sel, 0])
            excess = (rows[cut, 0] - own[sel[cut], 0]) / own[sel[cut], 0]
            print(f"  budget {budget:6d}: {int(cut.sum()):4d} solves cut "
                  f"({100 * cut.sum() / len(starts):.2f} %), {int((cut & same).sum())} of them "
                  f"still return the optimum; cost above the optimum: max "
                  f"{100 * excess.max() if excess.size else 0.0:.0f} %")


if __name__ == "__main__":
    main()
