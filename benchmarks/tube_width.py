"""How tight the reach tube is: its end-of-horizon position interval against the true reach.

From states of the Section 4 grid's seven-mode solves (those ``bench_ctrl_dvmpc.py``
replays), every one of the 7^4 mode sequences of the paper's horizon (N_m = 4,
N_delta = 32) is predicted, and the spread of their end positions (the true reach of
the predictor) is set against the position interval of the solve's tube
(:func:`controller.search.bounds.root_tube`) and of the speed profiles alone
(:func:`controller.search.reach_interval` without the tube). Prints the median and
max of both ratios, and checks that both intervals hold every end position.

Run: ``python benchmarks/tube_width.py [--states 40]``
"""

from __future__ import annotations

import argparse

import numpy as np
from bench_ctrl_dvmpc import grid_problems

from controller import search
from controller.modes import SEVEN_MODES
from controller.search import bounds
from plant_fmu.jit import jit


@jit
def _end_positions(problem: search.SearchProblem, x0: np.ndarray, past: np.ndarray,
                   out: np.ndarray) -> None:
    """End position of every mode sequence (index in base M, first move most significant)."""
    modes = problem.modes
    m_count = modes.shape[0]
    nm = problem.n_moves
    nd = problem.n_delta
    h = past.shape[0]
    np_ = nm * nd
    cmd = np.empty((h + np_, 4))
    for r in range(h):
        for i in range(4):
            cmd[r, i] = past[r, i]
    for idx in range(out.shape[0]):
        r = idx
        for q in range(nm - 1, -1, -1):
            c = r % m_count
            r //= m_count
            for s in range(nd):
                for i in range(4):
                    cmd[h + q * nd + s, i] = modes[c, i]
        y, v, pa, pb = x0[0], x0[1], x0[2], x0[3]
        for p in range(np_):
            qo = h + p - problem.n_open
            qc = h + p - problem.n_close
            f0 = 1.0 if cmd[qo, 0] != 0.0 and cmd[qc, 0] != 0.0 else 0.0
            f1 = 1.0 if cmd[qo, 1] != 0.0 and cmd[qc, 1] != 0.0 else 0.0
            f2 = 1.0 if cmd[qo, 2] != 0.0 and cmd[qc, 2] != 0.0 else 0.0
            f3 = 1.0 if cmd[qo, 3] != 0.0 and cmd[qc, 3] != 0.0 else 0.0
            y, v, pa, pb = search.euler_step(y, v, pa, pb, f0, f1, f2, f3, problem.prm,
                                              problem.ts)
        out[idx] = y


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=40)
    args = ap.parse_args()
    ctl, starts = grid_problems(SEVEN_MODES, seeds=1)
    prob = ctl._problem
    np_ = prob.n_moves * prob.n_delta
    rng = np.random.default_rng(0)
    picks = rng.choice(len(starts), size=min(args.states, len(starts)), replace=False)
    ends = np.empty(prob.modes.shape[0] ** prob.n_moves)
    tube_ratio = []
    speed_ratio = []
    ab = np.empty((np_, 4))
    ylo = np.empty(np_ + 1)
    yhi = np.empty(np_ + 1)
    vlo = np.empty(np_ + 1)
    vhi = np.empty(np_ + 1)
    flags = np.empty((max(prob.n_open, prob.n_close), 4))
    vb = search.V_CAP
    for i in picks:
        st = starts[i]
        _end_positions(prob, st.x0, st.past, ends)
        true_w = ends.max() - ends.min()
        bounds.valve_flags(np.ascontiguousarray(st.past), st.past.shape[0], 0, 0,
                          prob.modes[0], prob.n_open, prob.n_close, flags)
        bounds.root_tube(st.x0, np_, prob.prm, prob.ts, search.V_CAP, vb, flags, ab, ylo, yhi,
                        vlo, vhi)
        plain = bounds.Reach(vb, np.tile(bounds.accel_bounds(prob.prm, vb), (1, np_, 1)),
                               np.zeros((1, np_ + 1)), np.full((1, np_ + 1), prob.prm[2]),
                               np.full((1, np_ + 1), -vb), np.full((1, np_ + 1), vb))
        lo, hi = bounds.reach_interval(st.x0[0], st.x0[1], 0, np_, plain, 0, prob.ts,
                                        prob.prm[2])
        assert ylo[np_] <= ends.min() and yhi[np_] >= ends.max(), "the tube lost a sequence"
        assert lo <= ends.min() and hi >= ends.max(), "the speed profiles lost a sequence"
        tube_ratio.append((yhi[np_] - ylo[np_]) / true_w)
        speed_ratio.append((hi - lo) / true_w)
    t = np.array(tube_ratio)
    s = np.array(speed_ratio)
    print(f"{len(picks)} states of the grid's seven-mode solves, {ends.size} sequences each, "
          f"Np = {np_}: end-position interval / true reach")
    print(f"  reach tube      median {np.median(t):.2f}  max {t.max():.2f}")
    print(f"  speed profiles  median {np.median(s):.2f}  max {s.max():.2f} (clipped to the "
          "stroke)")


if __name__ == "__main__":
    main()
