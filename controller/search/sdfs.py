"""The DVMPC mode-sequence search: sorted depth-first search and the exhaustive reference.

Search over mode sequences with move blocking, (29)-(38): ``Nm`` blocks of ``Nd``
samples, one mode per block, cost (30)-(32) with errors in mm and time in s, terminal
constraint (38). :func:`sdfs_solve` is the sorted depth-first search (children
ordered by partial cost, with the bounds of :mod:`controller.search.bounds`; branches
cut when partial cost plus that bound reaches the best feasible cost found);
:func:`exhaustive_solve` enumerates every sequence from scratch and is the reference
the tests compare against. Both take a :class:`~controller.search.problem.SearchProblem`
and a :class:`~controller.search.problem.SearchStart`; the mode set is a table of any
number of rows.

Infeasibility of (38): if no sequence satisfies (38), both searches return the
unconstrained optimum and report ``feasible = False`` (the controller counts these
solves). The SDFS keeps both incumbents in one traversal: before a leaf that satisfies
(38) is known, a subtree is skipped only once it is proved to hold no such leaf and it
cannot beat the best leaf of all, so its answer is exact either way.

A node on the search path keeps its tube (acceleration bounds and positions per
sample, intersected with its parent's), so the speed profiles of its children start
from that instead of the solve's; and its per-sample bounds, summed from the end, cut
a child inside its block as soon as the partial cost plus the bound on the samples
left reaches the incumbent.

Work saved without changing the answer: while the valve delays last, a child's valves
follow commands already given, so children whose flows agree are predicted once
(:func:`_lag_phase`); only the children not yet cut are grouped for prediction; a leaf
found inside the last block's expansion lowers the bound for the children predicted
after it; and the warm-start sequence's blocks, predicted once for its incumbent, are
reused while the search's path follows it.
"""

from __future__ import annotations

import math

import numpy as np

from controller.clock import now_ns
from controller.search._stamp import search_files as _search_files
from controller.search.bounds import (
    Reach,
    accel_bound_values,
    reach_interval,
    root_tube,
    suffix_sums,
    tail_bound,
    tube_bound,
    valve_flags,
)
from controller.search.predictor import (
    V_CAP,
    euler_step,
    fill_block,
    flowing,
    lag_flows,
    lyapunov,
)
from controller.search.problem import (
    BOX_STEP_WORK,
    STAT_BOX_STEPS,
    STAT_BUDGET_CUT,
    STAT_FEASIBLE,
    STAT_GAP,
    STAT_LEAVES,
    STAT_NODES,
    STAT_STEPS,
    SearchProblem,
    SearchStart,
)
from controller.search.work import SearchWork, Work, carve, check_work_types, new_work, work_sizes
from plant_fmu import layout
from plant_fmu.jit import jit as _jit
from plant_fmu.jit import jit_borrowed as _jit_borrowed
from plant_fmu.jit import jit_inline as _jit_inline
from plant_fmu.jit import stamp_with_physics

# before any function is compiled: the search's compiled code inlines and calls across
# its modules, so each is stamped with all of them (and the physics)
stamp_with_physics(__file__, *_search_files(__file__))

# _expand_group, _lag_phase, lag_flows and fill_block are inlined into _expand: as calls,
# the reference counting of their many array arguments (the NamedTuples' arrays
# included) made a three-mode solve about 20 % slower (measured side by side)
@_jit_inline
def _expand_group(problem: SearchProblem, yd: np.ndarray, reach: Reach, row: int,
                  p0: int, lag: int, lagstate: np.ndarray, live: np.ndarray, g: int,
                  nc: int, base: np.ndarray,
                  bound: float, rest: np.ndarray, costs: np.ndarray, states: np.ndarray,
                  scratch: np.ndarray) -> int:
    """Predict the block from sample ``p0`` for ``nc`` (1 to 3) children side by side,
    ``live[g .. g+nc-1]``.

    The children's Euler chains are independent; keeping them in registers and
    stepping them in one loop lets the CPU overlap their latencies. Child ``c``
    continues from its state after the valve delays (``lagstate``, :func:`_lag_phase`)
    with cost ``base[c]`` plus its tracking terms so far; it is cut once its partial
    cost plus ``rest[j + 1]`` (the node's bound on samples ``j+1 .. Np``) reaches
    ``bound`` after sample ``j``, or (every 4 samples of the last block) its partial
    cost plus :func:`tail_bound` from its own state, and its cost is then reported as
    ``inf`` (it is at least ``bound``). The block stops when every child is cut.
    ``row``: the row of ``reach`` that holds the node's bounds. Returns the number of
    Euler steps done.
    """
    modes = problem.modes
    nd = problem.n_delta
    np_ = problem.n_moves * nd
    lam1 = problem.lambda1
    prm = problem.prm
    ts = problem.ts
    stroke = prm[layout.P_STROKE]
    k0 = live[g]
    k1 = live[g + 1] if nc > 1 else k0
    k2 = live[g + 2] if nc > 2 else k0
    y0, v0, a0, b0 = lagstate[k0, lag, 0], lagstate[k0, lag, 1], lagstate[k0, lag, 2], \
        lagstate[k0, lag, 3]
    y1, v1, a1, b1 = lagstate[k1, lag, 0], lagstate[k1, lag, 1], lagstate[k1, lag, 2], \
        lagstate[k1, lag, 3]
    y2, v2, a2, b2 = lagstate[k2, lag, 0], lagstate[k2, lag, 1], lagstate[k2, lag, 2], \
        lagstate[k2, lag, 3]
    j0 = bound if lagstate[k0, lag + 1, 1] != 0.0 else _lag_cost(lagstate, k0, lag, base[k0])
    j1 = bound if lagstate[k1, lag + 1, 1] != 0.0 else _lag_cost(lagstate, k1, lag, base[k1])
    j2 = bound if lagstate[k2, lag + 1, 1] != 0.0 else _lag_cost(lagstate, k2, lag, base[k2])
    act0 = j0 < bound
    act1 = nc > 1 and j1 < bound
    act2 = nc > 2 and j2 < bound
    # valve flags of each slot after the delays have passed (loop invariants)
    p00, p01, p02, p03 = modes[k0, 0], modes[k0, 1], modes[k0, 2], modes[k0, 3]
    p10, p11, p12, p13 = modes[k1, 0], modes[k1, 1], modes[k1, 2], modes[k1, 3]
    p20, p21, p22, p23 = modes[k2, 0], modes[k2, 1], modes[k2, 2], modes[k2, 3]
    steps = 0
    for s in range(lag, nd):
        if not (act0 or act1 or act2):
            break
        j = p0 + s + 1
        tj = j * ts
        ydj = yd[j]
        q00, q01, q02, q03 = p00, p01, p02, p03
        q10, q11, q12, q13 = p10, p11, p12, p13
        q20, q21, q22, q23 = p20, p21, p22, p23
        # all slots are stepped unconditionally: one basic block lets the compiler
        # interleave the three chains; a slot past the bound only wastes its work
        # (its cost only grows, so it stays cut)
        y0, v0, a0, b0 = euler_step(y0, v0, a0, b0, q00, q01, q02, q03, prm, ts)
        y1, v1, a1, b1 = euler_step(y1, v1, a1, b1, q10, q11, q12, q13, prm, ts)
        y2, v2, a2, b2 = euler_step(y2, v2, a2, b2, q20, q21, q22, q23, prm, ts)
        e0 = (ydj - y0) * 1000.0  # mm
        e1 = (ydj - y1) * 1000.0
        e2 = (ydj - y2) * 1000.0
        w = lam1 * tj
        j0 += e0 * e0 + w * abs(e0)  # (30), PITAE with time in s
        j1 += e1 * e1 + w * abs(e1)
        j2 += e2 * e2 + w * abs(e2)
        steps += nc
        rj = rest[j + 1]  # bound on the rest of the horizon below this node
        if j0 + rj >= bound:
            j0 = bound
        if j1 + rj >= bound:
            j1 = bound
        if j2 + rj >= bound:
            j2 = bound
        if (s & 3) == 3 and s + 1 < nd and bound < math.inf and p0 + nd == np_:
            # last block, every 4 samples: partial cost + the tail bound from here
            # (exact cut; in earlier blocks the check costs more time than it saves)
            j = p0 + s + 1
            if j0 < bound and j0 + tail_bound(y0, v0, j, np_, yd, reach, row, lam1, ts, stroke,
                                              bound - j0, scratch) >= bound:
                j0 = bound
            if nc > 1 and j1 < bound and j1 + tail_bound(y1, v1, j, np_, yd, reach, row, lam1, ts,
                                                         stroke, bound - j1, scratch) >= bound:
                j1 = bound
            if nc > 2 and j2 < bound and j2 + tail_bound(y2, v2, j, np_, yd, reach, row, lam1, ts,
                                                         stroke, bound - j2, scratch) >= bound:
                j2 = bound
        act0 = j0 < bound
        act1 = nc > 1 and j1 < bound
        act2 = nc > 2 and j2 < bound
    costs[k0] = j0 if j0 < bound else math.inf  # cut: at least bound
    states[k0, 0] = y0
    states[k0, 1] = v0
    states[k0, 2] = a0
    states[k0, 3] = b0
    if nc > 1:
        costs[k1] = j1 if j1 < bound else math.inf
        states[k1, 0] = y1
        states[k1, 1] = v1
        states[k1, 2] = a1
        states[k1, 3] = b1
    if nc > 2:
        costs[k2] = j2 if j2 < bound else math.inf
        states[k2, 0] = y2
        states[k2, 1] = v2
        states[k2, 2] = a2
        states[k2, 3] = b2
    return steps


# without reference counting, like _search (plant_fmu.jit.jit_borrowed)
@_jit_borrowed
def _expand(problem: SearchProblem, yd: np.ndarray, reach: Reach, row: int, node: np.ndarray,
            cmdbuf: np.ndarray, h: int, p0: int, base: np.ndarray, bound: float,
            rest: np.ndarray, costs: np.ndarray, states: np.ndarray, lagbuf: np.ndarray,
            lagstate: np.ndarray, scratch: np.ndarray, leaf_mode: int, vd_end: float,
            d: float, thr: float, known: int, live: np.ndarray) -> int:
    """Predict the block ``p0 .. p0+nd-1`` for every child mode (in groups of three).

    ``cmdbuf`` holds the commands sent (rows ``0..h-1``) and the parent chain's;
    writes each child's partial cost to ``costs`` (``inf`` if cut: at least ``bound``)
    and end state to ``states``; returns the Euler steps done. ``leaf_mode`` (last
    block only, else 0): a finished child is an incumbent that lowers ``bound`` for
    the groups after it, any child (1) or one that satisfies (38),
    ``V(y, ydot; y_d(t_k + Np Ts), vd_end) < thr`` (2). ``known``: a child whose cost
    and end state are already in ``costs`` and ``states`` (not predicted again; -1:
    none). ``live``: scratch for the indices of the children predicted.
    """
    modes = problem.modes
    m_count = modes.shape[0]
    lag = max(problem.n_open, problem.n_close)
    if lag > problem.n_delta:
        lag = problem.n_delta
    lag_flows(cmdbuf, h, p0, lag, problem.n_open, problem.n_close, modes, lagbuf)
    steps = _lag_phase(problem, yd, node, p0, lag, lagbuf, base, bound, rest, lagstate, known)
    # the children still to predict, in groups of three; the others are cut (or known)
    n_live = 0
    for c in range(m_count):
        if lagstate[c, lag + 1, 2] != 0.0:
            continue
        if lagstate[c, lag + 1, 1] != 0.0:
            costs[c] = math.inf
            for i in range(4):
                states[c, i] = lagstate[c, lag, i]
            continue
        live[n_live] = c
        n_live += 1
    for g in range(0, n_live, 3):
        nc = min(3, n_live - g)
        steps += _expand_group(problem, yd, reach, row, p0, lag, lagstate, live, g, nc, base,
                               bound, rest, costs, states, scratch)
        if leaf_mode != 0:
            # leaves: a finished child that counts as an incumbent lowers the bound the
            # later groups are cut against
            for q in range(g, g + nc):
                c = live[q]
                if costs[c] < bound and (leaf_mode == 1 or lyapunov(
                        states[c, 0], states[c, 1], yd[p0 + problem.n_delta], vd_end,
                        d) < thr):
                    bound = costs[c]
    return steps


@_jit_inline
def _lag_cost(lagstate: np.ndarray, c: int, lag: int, base: float) -> float:
    """``base`` plus child ``c``'s terms of (30) over the lag, in step order: the same
    sum, to the last bit, as when the child is predicted alone."""
    j = base
    for s in range(1, lag + 1):
        j += lagstate[c, s, 4]
    return j



@_jit
def predict_block(problem: SearchProblem, yd: np.ndarray, cmdbuf: np.ndarray, h: int, p0: int,
                   node: np.ndarray, cost: float) -> float:
    """One child's block alone: advance ``node`` (in place) over samples ``p0+1 ..
    p0+nd`` with the commands in ``cmdbuf`` (the child's block filled in) and return
    ``cost`` plus its tracking terms, as :func:`_expand_group` sums them."""
    prm = problem.prm
    ts = problem.ts
    lam1 = problem.lambda1
    y, v, a, b = node[0], node[1], node[2], node[3]
    for s in range(problem.n_delta):
        p = p0 + s
        y, v, a, b = euler_step(y, v, a, b,
                                flowing(cmdbuf, h, p, 0, problem.n_open, problem.n_close),
                                flowing(cmdbuf, h, p, 1, problem.n_open, problem.n_close),
                                flowing(cmdbuf, h, p, 2, problem.n_open, problem.n_close),
                                flowing(cmdbuf, h, p, 3, problem.n_open, problem.n_close),
                                prm, ts)
        j = p + 1
        e = (yd[j] - y) * 1000.0  # mm
        cost += e * e + lam1 * (j * ts) * abs(e)  # (30)
    node[0], node[1], node[2], node[3] = y, v, a, b
    return cost


@_jit_inline
def _lag_phase(problem: SearchProblem, yd: np.ndarray, node: np.ndarray, p0: int, lag: int,
               lagbuf: np.ndarray, base: np.ndarray, bound: float, rest: np.ndarray,
               lagstate: np.ndarray, known: int) -> int:
    """The first ``lag`` steps of every child's block, each distinct one predicted once.

    While the valve delays last, a child's valves follow the commands already given
    (``lagbuf``), so children whose flows agree up to a step share their prediction up
    to it: child ``c`` continues from the earlier child with the longest such common
    prefix. ``lagstate[c, s]`` receives ``[y, ydot, pa, pb, term]`` after ``s`` steps
    (``s = 0..lag``; ``term``: that step's term of (30), added to the child's cost in
    step order by :func:`_lag_cost`); ``lagstate[c, lag + 1]`` holds three flags: 1.0
    if the child was predicted; 1.0 if it is cut (its cost ``base[c]`` plus its terms
    plus ``rest`` on the samples left reaches ``bound`` at the block's start or after
    the lag); 1.0 if it is ``known`` (left alone). Returns the Euler steps done.
    """
    modes = problem.modes
    m_count = modes.shape[0]
    prm = problem.prm
    ts = problem.ts
    lam1 = problem.lambda1
    steps = 0
    for c in range(m_count):
        lagstate[c, 0, 0] = node[0]
        lagstate[c, 0, 1] = node[1]
        lagstate[c, 0, 2] = node[2]
        lagstate[c, 0, 3] = node[3]
        lagstate[c, 0, 4] = 0.0
        lagstate[c, lag + 1, 0] = 0.0  # predicted
        lagstate[c, lag + 1, 1] = 1.0  # cut
        skip = c == known  # its cost and end state are given

        lagstate[c, lag + 1, 2] = 1.0 if skip else 0.0
        if skip or base[c] + rest[p0 + 1] >= bound:
            for q in range(5):
                lagstate[c, lag, q] = lagstate[c, 0, q]  # (stepped unused by the groups)
            continue
        lagstate[c, lag + 1, 0] = 1.0
        # the earlier predicted child sharing the longest prefix of flows
        src = -1
        common = 0
        for c2 in range(c):
            if lagstate[c2, lag + 1, 0] == 0.0:
                continue
            k = 0
            while k < lag and lagbuf[c2, k, 0] == lagbuf[c, k, 0] and \
                    lagbuf[c2, k, 1] == lagbuf[c, k, 1] and \
                    lagbuf[c2, k, 2] == lagbuf[c, k, 2] and lagbuf[c2, k, 3] == lagbuf[c, k, 3]:
                k += 1
            if k > common:
                common = k
                src = c2
        for s in range(1, common + 1):
            for q in range(5):
                lagstate[c, s, q] = lagstate[src, s, q]
        y = lagstate[c, common, 0]
        v = lagstate[c, common, 1]
        a = lagstate[c, common, 2]
        b = lagstate[c, common, 3]
        for s in range(common, lag):
            y, v, a, b = euler_step(y, v, a, b, lagbuf[c, s, 0], lagbuf[c, s, 1],
                                    lagbuf[c, s, 2], lagbuf[c, s, 3], prm, ts)
            steps += 1
            j = p0 + s + 1
            e = (yd[j] - y) * 1000.0  # mm
            lagstate[c, s + 1, 0] = y
            lagstate[c, s + 1, 1] = v
            lagstate[c, s + 1, 2] = a
            lagstate[c, s + 1, 3] = b
            lagstate[c, s + 1, 4] = e * e + lam1 * (j * ts) * abs(e)  # (30)
        jc = _lag_cost(lagstate, c, lag, base[c])
        lagstate[c, lag + 1, 1] = 1.0 if jc + rest[p0 + lag + 1] >= bound else 0.0
    return steps



@_jit
def sdfs_solve(problem: SearchProblem, start: SearchStart, seq_out: np.ndarray,
               stats: np.ndarray) -> float:
    """Sorted depth-first search for (33)-(38); exact (same optimum as exhaustive)
    unless ``problem.budget_steps`` cuts it short.

    Parameters
    ----------
    problem : SearchProblem
        Modes and switch matrix (any number of modes), horizon ``N_m`` x ``N_delta``,
        valve delays in samples, weights of (30), constraint (38), prediction model,
        step budget.
    start : SearchStart
        ``x0 = [y, ydot, pa, pb]`` at ``t_k`` (sensed position and pressures,
        backward-difference velocity); ``past``, the valve commands already sent,
        oldest first (row ``H-1`` applied at ``t_{k-1}``); ``prev_mode``, the 0-based
        mode of that command (for the first switch of (32); -1 if not a mode of the
        set: no switch); ``yd``, ``vd``: y_d(t_j) (m) and dy_d/dt (m/s) for
        ``j = 0..Np``. The cost uses ``j = 1..Np``; ``yd[0]``, ``vd[0]`` enter only
        V(t_k) of (38).
    seq_out : ndarray (nm,) int
        In: a warm-start sequence (e.g. the previous optimum), tried first as an
        incumbent if its entries are valid modes; out: the optimum (0-based).
    stats : ndarray (N_STATS,) float
        From :func:`new_stats`; receives ``STAT_NODES``, ``STAT_STEPS`` (Euler steps of
        the predictor), ``STAT_FEASIBLE`` (1/0),
        ``STAT_LEAVES``, ``STAT_BUDGET_CUT`` (1/0), ``STAT_GAP`` and ``STAT_BOX_STEPS``
        (box steps of the reach tubes) of this solve (a run's counts are sums over its
        solves' rows: ``controller.dvmpc.solve_stats``).

    Returns
    -------
    float
        The optimal cost J (the best incumbent's if the budget cut the solve).

    This allocates the search's arrays for the call (:func:`new_work`); a controller
    builds them once and calls :func:`sdfs_solve_in`, the same search.
    """
    return sdfs_solve_in(problem, start, seq_out, stats, new_work(problem, start.past.shape[0]))



@_jit
def sdfs_solve_in(problem: SearchProblem, start: SearchStart, seq_out: np.ndarray,
                  stats: np.ndarray, work: SearchWork) -> float:
    """:func:`sdfs_solve` in the arrays ``work`` (:func:`new_work` of this problem and
    history length), allocating nothing."""
    check_work_types(work)
    h = start.past.shape[0]
    n_f, n_i, n_b = work_sizes(problem, h)
    d = work.dims
    if d.shape[0] != 6 or d[0] != h or d[1] != problem.n_moves or \
            d[2] != problem.modes.shape[0] or d[3] != problem.n_delta or \
            d[4] != problem.n_open or d[5] != problem.n_close or work.f.shape[0] != n_f or \
            work.i.shape[0] != n_i or work.b.shape[0] != n_b:
        raise ValueError("sdfs_solve_in: the SearchWork was built for another problem or "
                         "another number of commands sent; expected new_work(problem, H)")
    return _solve_in(problem, start, seq_out, stats, work)


# without reference counting (plant_fmu.jit.jit_borrowed): it allocates nothing, and its
# views of ``work`` would otherwise cost two atomic updates each per solve
@_jit_borrowed
def _solve_in(problem: SearchProblem, start: SearchStart, seq_out: np.ndarray,
              stats: np.ndarray, work: SearchWork) -> float:
    """:func:`sdfs_solve_in` once ``work`` is checked: the solve's bounds (the root tube
    or the speed bound's rows) in the arrays of ``work``; :func:`_search` does the
    search."""
    x0 = start.x0
    past = start.past
    modes = problem.modes
    nm = problem.n_moves
    prm = problem.prm
    ts = problem.ts
    t_start = now_ns() if problem.deadline_ns > 0 else 0
    h = past.shape[0]
    np_ = nm * problem.n_delta
    w, ab, ylo, yhi, vlo, vhi, _, _, _ = carve(problem, h, work.f, work.i, work.b)
    cmdbuf = w.cmdbuf
    for r in range(h):
        for i in range(4):
            cmdbuf[r, i] = past[r, i]
    # rest[d, j]: lower bound on the tracking terms of samples j..Np of every leaf below
    # the current node at depth d (suffix sums of per-sample bounds); 0 past Np, and 0
    # throughout with the speed bound alone
    rest = w.rest
    root = problem.tube and problem.tube_after == 0  # the solve's own tube, row 0
    for d in range(nm + 1):
        rest[d, np_ + 1] = 0.0
        if not root:
            for j in range(np_ + 1):
                rest[d, j] = 0.0
    for q in range(nm):
        w.pos[q] = 0
        w.path[q] = 0
        w.best_seq[q] = 0
        w.unc_seq[q] = 0
        w.warm[q] = -1
    for q in range(nm + 1):
        w.rrow[q] = 0
        w.on_warm[q] = False
        w.sub_inf[q] = False
    vb = max(V_CAP, abs(x0[1]))  # no predicted speed exceeds this
    # reach rows: row 0 the solve's (root tube or stroke); row d the tube of the node at
    # depth d on the current path where one was computed (rrow[d] says which row holds
    # node d's bounds)
    root_box_steps = 0
    if root:
        valve_flags(cmdbuf, h, 0, 0, modes[0], problem.n_open, problem.n_close, w.tflags)
        root_box_steps = root_tube(x0, np_, prm, ts, V_CAP, vb, w.tflags, ab[0], ylo[0],
                                   yhi[0], vlo[0], vhi[0])
    else:
        a0, a1, a2, a3 = accel_bound_values(prm, vb)
        stroke = prm[layout.P_STROKE]
        for j in range(np_ + 1):
            if j < np_:
                ab[0, j, 0] = a0
                ab[0, j, 1] = a1
                ab[0, j, 2] = a2
                ab[0, j, 3] = a3
            ylo[0, j] = 0.0
            yhi[0, j] = stroke
            vlo[0, j] = -vb
            vhi[0, j] = vb
    reach = Reach(vb, ab, ylo, yhi, vlo, vhi)
    return _search(problem, start, seq_out, stats, reach, w, t_start, root_box_steps)


# Compiled without reference counting (plant_fmu.jit.jit_borrowed): it allocates nothing
# and only reads and writes the arrays of the solve's SearchWork. numba's atomic reference-count
# updates around every array argument and view took about a sixth of a seven-mode solve.
@_jit_borrowed
def _search(problem: SearchProblem, start: SearchStart, seq_out: np.ndarray, stats: np.ndarray,
            reach: Reach, work: Work, t_start: int, box_steps: int) -> float:
    """The search of :func:`sdfs_solve` over its allocated ``work`` arrays, from the solve's
    bounds ``reach`` (row 0 filled in); ``t_start``: the solve's start (ns), for its
    deadline; ``box_steps``: those the root tube took."""
    x0 = start.x0
    past = start.past
    prev_mode = start.prev_mode
    yd = start.yd
    vd = start.vd
    modes = problem.modes
    switches = problem.switches
    nm = problem.n_moves
    nd = problem.n_delta
    lam1 = problem.lambda1
    lam2 = problem.lambda2
    constrained = problem.constrained
    d = problem.d_s2
    prm = problem.prm
    ts = problem.ts
    budget = problem.budget_steps
    deadline = problem.deadline_ns
    m_count = modes.shape[0]
    h = past.shape[0]
    np_ = nm * nd
    psps = lam2 / (4.0 * np_ * ts)  # lam2 * N_psps per valve switch, (31)
    (cmdbuf, states, costs, rest, sterms, keys, lbs, tterms, scratch, base, live, order, pos,
     path, node, lagbuf, lagstate, rrow, tflags, best_seq, unc_seq, warm, warm_cost, warm_state,
     on_warm, sub_inf) = work
    ab, ylo, yhi, vlo, vhi = reach.ab, reach.ylo, reach.yhi, reach.vlo, reach.vhi
    v0 = lyapunov(x0[0], x0[1], yd[0], vd[0], d)
    thr = max(v0, problem.v_threshold_mm2)  # (38) holds iff V(t_k + Np Ts) < thr
    vb = reach.vb
    stroke = prm[layout.P_STROKE]
    if problem.tube and problem.tube_after == 0:  # row 0 is the solve's tube
        tail_bound(x0[0], x0[1], 0, np_, yd, reach, 0, lam1, ts, stroke, math.inf, scratch)
        suffix_sums(scratch, 0, np_, rest[0])
    # two incumbents in one traversal: the best sequence satisfying (38) and the best of
    # all (the fallback when none satisfies it)
    best = math.inf
    best_unc = math.inf
    nodes = 0
    steps = 0
    leaves = 0

    # an incumbent from the warm start (shifted by one block it did not pay: measured);
    # its blocks are kept, and reused while the search's path follows it
    warm_ok = True
    for q in range(nm):
        if seq_out[q] < 0 or seq_out[q] >= m_count:
            warm_ok = False
    if warm_ok:
        for i in range(4):
            node[i] = x0[i]
        parent = prev_mode
        cost_here = 0.0
        for q in range(nm):
            c = seq_out[q]
            fill_block(cmdbuf, h, q * nd, nd, modes, c)
            cost_here += psps * (switches[parent, c] if parent >= 0 else 0.0)
            cost_here = predict_block(problem, yd, cmdbuf, h, q * nd, node, cost_here)
            steps += nd
            for i in range(4):
                warm_state[q, i] = node[i]
            warm_cost[q] = cost_here
            parent = c
            warm[q] = c
        vn = lyapunov(node[0], node[1], yd[np_], vd[np_], d)
        best_unc = cost_here
        for q in range(nm):
            unc_seq[q] = seq_out[q]
        if (not constrained) or vn < thr:
            best = cost_here
            for q in range(nm):
                best_seq[q] = seq_out[q]
    # on_warm[m]: the current node at depth m lies on the warm sequence's path
    on_warm[0] = warm_ok

    # sub_inf[m]: no leaf below the current node at depth m can satisfy (38)
    # the cheap certificate (position reach only): V >= e^2, so a leaf whose end position
    # is e_max (m) or more from y_d(t_k + Np Ts) cannot satisfy (38)
    e_max = math.sqrt(thr) * 1.0e-3
    if constrained:
        lo = ylo[0, np_]
        hi = yhi[0, np_]
        sub_inf[0] = yd[np_] - hi >= e_max or lo - yd[np_] >= e_max
    for i in range(4):
        node[i] = x0[i]
    m = 0
    parent = prev_mode
    cost_here = 0.0
    cut = False
    pending = 0.0  # partial cost of the subtree left unexplored by a budget cut
    open_depth = 0  # depths 0 .. open_depth-1 hold unvisited siblings at a cut
    while True:
        # --- budget: stop before an expansion that would pass it, once an incumbent
        # exists (the first dive always reaches a leaf: nothing is cut before one)
        if (best < math.inf or best_unc < math.inf) and (
                steps + BOX_STEP_WORK * box_steps + m_count * nd > budget
                or (deadline > 0 and now_ns() - t_start >= deadline)):
            cut = True
            pending = cost_here
            open_depth = m
            break
        # the tubes, from the root or once the work has passed tube_after (rest rows
        # written before stay valid bounds: zero, or a tube's)
        tube_on = problem.tube and steps + BOX_STEP_WORK * box_steps >= problem.tube_after
        # --- expand depth m: all children of the current node. Before a feasible
        # leaf is known a child's exact cost is needed unless its subtree is
        # certified infeasible; then only the fallback's bound matters.
        for c in range(m_count):
            sw = switches[parent, c] if parent >= 0 else 0.0
            base[c] = cost_here + psps * sw
        bnd = best if best < math.inf else (best_unc if sub_inf[m] else math.inf)
        # leaves (see _expand): with (38) settled for this subtree any finished leaf is an
        # incumbent (1); else one that satisfies (38) (2)
        leaf_mode = 0
        if m == nm - 1:
            if sub_inf[m]:
                leaf_mode = 1 if best == math.inf else 0
            else:
                leaf_mode = 2 if constrained else 1
        known = -1
        if on_warm[m]:  # the warm sequence's block from here is predicted already
            known = warm[m]
            costs[m, known] = warm_cost[m]
            for i in range(4):
                states[m, known, i] = warm_state[m, i]
        steps += _expand(problem, yd, reach, rrow[m], node, cmdbuf, h, m * nd, base, bnd,
                         rest[m], costs[m], states[m], lagbuf, lagstate, scratch, leaf_mode,
                         vd[np_], d, thr, known, live)
        nodes += m_count
        # sort keys: the partial cost; with the tube, plus the speed profiles' bound on the
        # rest (then computed for every child here: a better-informed dive, so a budget
        # cut returns a better incumbent) except where no leaf below can satisfy (38)
        # (there the bound's order made the fallback's worst solve 15 % longer)
        p_end = (m + 1) * nd
        for c in range(m_count):
            order[m, c] = c
            keys[m, c] = costs[m, c]
            lbs[m, c] = -1.0  # not computed
            if tube_on and m < nm - 1 and costs[m, c] < bnd:
                lbs[m, c] = tail_bound(states[m, c, 0], states[m, c, 1], p_end, np_, yd,
                                       reach, rrow[m], lam1, ts, stroke, math.inf,
                                       sterms[m, c])
                if not sub_inf[m]:
                    keys[m, c] += lbs[m, c]
        for a in range(1, m_count):  # insertion sort by key (M is small)
            key = order[m, a]
            b = a - 1
            while b >= 0 and keys[m, order[m, b]] > keys[m, key]:
                order[m, b + 1] = order[m, b]
                b -= 1
            order[m, b + 1] = key
        pos[m] = 0
        # --- walk to the next child worth descending into
        descended = False
        while m >= 0 and not descended:
            if pos[m] >= m_count:
                m -= 1
                continue
            c = order[m, pos[m]]
            pos[m] += 1
            cost = costs[m, c]
            tube_rest = False  # rest[m + 1] holds this child's bounds (tube and speed)
            have_sterms = False  # sterms[m, c] holds its speed profiles' terms
            if keys[m, c] >= best:
                pos[m] = m_count  # sorted: every later sibling's key is at least as high
                continue
            cert = sub_inf[m]
            if cert and best < math.inf:
                continue  # no leaf here satisfies (38), and one that does is known
            if m < nm - 1 and (best < math.inf or constrained):
                # Once a feasible leaf is known: cut when the partial cost plus a lower
                # bound on the rest of the horizon reaches it. Before that the subtree is
                # needed for the constrained optimum unless none of its leaves can
                # satisfy (38) (the position reach proves it), and for the fallback (the
                # unconstrained optimum) unless it cannot beat the best leaf so far.
                p_end = (m + 1) * nd
                sy = states[m, c, 0]
                sv = states[m, c, 1]
                inc = best if best < math.inf else best_unc
                need_reach = best == math.inf and not cert
                limit = inc - cost if (best < math.inf or cert) else math.inf
                # the speed profiles first (cheap), then the child's own tube
                if lbs[m, c] >= 0.0:  # computed for the sort, to the end
                    lb = lbs[m, c]
                    have_sterms = True
                else:
                    lb = tail_bound(sy, sv, p_end, np_, yd, reach, rrow[m], lam1, ts, stroke,
                                    limit, sterms[m, c])
                    have_sterms = lb < limit  # it stops once the bound reaches limit
                if tube_on and (need_reach or cost + lb < inc):
                    if inc < math.inf and (
                            steps + BOX_STEP_WORK * (box_steps + np_ - p_end) > budget
                            or (deadline > 0 and now_ns() - t_start >= deadline)):
                        cut = True
                        pending = cost
                        open_depth = m + 1
                        break
                    valve_flags(cmdbuf, h, p_end, m * nd, modes[c], problem.n_open,
                                problem.n_close, tflags)
                    lb2, lo, hi, n_box = tube_bound(sy, sv, states[m, c, 2], states[m, c, 3],
                                                    p_end, np_, yd, lam1, prm, ts, V_CAP,
                                                    tflags, math.inf if need_reach else limit,
                                                    tterms, vb, ab[m + 1], ylo[m + 1],
                                                    yhi[m + 1], vlo[m + 1], vhi[m + 1])
                    box_steps += n_box
                    if n_box == np_ - p_end:  # ran to the end: per-sample max of both
                        for j in range(p_end + 1, np_ + 1):
                            tterms[j] = max(tterms[j], sterms[m, c, j])
                        suffix_sums(tterms, p_end, np_, rest[m + 1])
                        lb = max(lb, lb2, rest[m + 1, p_end + 1])
                        tube_rest = True
                    else:
                        lb = max(lb, lb2)
                elif need_reach:
                    lo, hi = reach_interval(sy, sv, p_end, np_, reach, rrow[m], ts, stroke)
                if need_reach:
                    cert = yd[np_] - hi >= e_max or lo - yd[np_] >= e_max
                if best < math.inf:
                    if cost + lb >= best:
                        continue
                elif cert and best_unc < math.inf and cost + lb >= best_unc:
                    continue
            path[m] = c
            if m == nm - 1:
                leaves += 1
                if cost < best_unc:
                    best_unc = cost
                    for q in range(nm):
                        unc_seq[q] = path[q]
                ok = not cert  # (a cut child's end state is not its prediction)
                if ok and constrained:
                    vn = lyapunov(states[m, c, 0], states[m, c, 1], yd[np_], vd[np_], d)
                    ok = vn < thr  # (38)
                if ok:
                    best = cost
                    for q in range(nm):
                        best_seq[q] = path[q]
                continue
            if tube_rest:
                # the child's tube, intersected with its parent's bounds
                pr = rrow[m]
                for j in range((m + 1) * nd, np_):
                    for q in range(4):
                        ab[m + 1, j, q] = min(ab[m + 1, j, q], ab[pr, j, q])
                    ylo[m + 1, j + 1] = max(ylo[m + 1, j + 1], ylo[pr, j + 1])
                    yhi[m + 1, j + 1] = min(yhi[m + 1, j + 1], yhi[pr, j + 1])
                    vlo[m + 1, j + 1] = max(vlo[m + 1, j + 1], vlo[pr, j + 1])
                    vhi[m + 1, j + 1] = min(vhi[m + 1, j + 1], vhi[pr, j + 1])
                rrow[m + 1] = m + 1
            else:
                rrow[m + 1] = rrow[m]
            if tube_on and not tube_rest:
                # (with the speed bound alone rest stays 0: building it cost a three-mode
                # solve more time than its cuts saved, measured)
                p_end = (m + 1) * nd
                if not have_sterms:
                    tail_bound(states[m, c, 0], states[m, c, 1], p_end, np_, yd, reach,
                               rrow[m], lam1, ts, stroke, math.inf, sterms[m, c])
                suffix_sums(sterms[m, c], p_end, np_, rest[m + 1])
            fill_block(cmdbuf, h, m * nd, nd, modes, c)
            for i in range(4):
                node[i] = states[m, c, i]
            cost_here = cost
            parent = c
            sub_inf[m + 1] = cert
            on_warm[m + 1] = on_warm[m] and c == warm[m]
            m += 1
            descended = True
        if cut or not descended:
            break
    inc = best if best < math.inf else best_unc
    gap = 0.0
    if cut:
        # what is left open: the subtree about to be expanded or bounded (its partial
        # cost is a lower bound on it) and, at each depth, the cheapest unvisited sibling
        # (sorted); the subtrees closed so far cannot hold anything better than ``inc``
        lb = min(inc, pending)
        for q in range(open_depth):
            if pos[q] < m_count:
                lb = min(lb, costs[q, order[q, pos[q]]])
        gap = inc - lb
    stats[STAT_NODES] = nodes
    stats[STAT_STEPS] = steps
    stats[STAT_LEAVES] = leaves
    stats[STAT_BUDGET_CUT] = 1.0 if cut else 0.0
    stats[STAT_GAP] = gap
    stats[STAT_BOX_STEPS] = box_steps
    if best < math.inf:
        stats[STAT_FEASIBLE] = 1
        for q in range(nm):
            seq_out[q] = best_seq[q]
        return best
    stats[STAT_FEASIBLE] = 0
    for q in range(nm):
        seq_out[q] = unc_seq[q]
    return best_unc


@_jit
def sequence_cost(problem: SearchProblem, start: SearchStart, seq: np.ndarray) -> tuple:
    """Cost (30) of one mode sequence ``seq`` (0-based modes, one per move), predicted
    from scratch over the whole horizon.

    Returns ``(J, V(t_k + Np Ts), V(t_k))`` (V in mm^2).
    """
    nm = seq.shape[0]
    nd = problem.n_delta
    ts = problem.ts
    past = start.past
    h = past.shape[0]
    np_ = nm * nd
    cmdbuf = np.empty((h + np_, 4))
    for r in range(h):
        for i in range(4):
            cmdbuf[r, i] = past[r, i]
    nsw = 0.0
    prev = start.prev_mode
    for q in range(nm):
        fill_block(cmdbuf, h, q * nd, nd, problem.modes, seq[q])
        if prev >= 0:
            nsw += problem.switches[prev, seq[q]]
        prev = seq[q]
    flows = np.empty((np_, 4))
    for p in range(np_):
        for i in range(4):
            flows[p, i] = flowing(cmdbuf, h, p, i, problem.n_open, problem.n_close)
    x0 = start.x0
    yd = start.yd
    y = x0[0]
    v = x0[1]
    pa = x0[2]
    pb = x0[3]
    j_err = 0.0
    j_itae = 0.0
    for p in range(np_):
        y, v, pa, pb = euler_step(y, v, pa, pb, flows[p, 0], flows[p, 1], flows[p, 2],
                                  flows[p, 3], problem.prm, ts)
        j = p + 1
        e = (yd[j] - y) * 1000.0
        j_err += e * e
        j_itae += (j * ts) * abs(e)
    n_psps = nsw / (4.0 * np_ * ts)  # (31)
    cost = j_err + problem.lambda1 * j_itae + problem.lambda2 * n_psps  # (30)
    vd = start.vd
    vn = lyapunov(y, v, yd[np_], vd[np_], problem.d_s2)
    v0 = lyapunov(x0[0], x0[1], yd[0], vd[0], problem.d_s2)
    return cost, vn, v0


@_jit
def exhaustive_solve(problem: SearchProblem, start: SearchStart, seq_out: np.ndarray,
                     stats: np.ndarray) -> float:
    """Exhaustive search over all ``M^nm`` sequences (same arguments as :func:`sdfs_solve`).

    Each sequence is predicted from scratch over the whole horizon (no shared
    prefixes), so this is an independent reference for the SDFS. Ties go to the
    first sequence in lexicographic order. ``stats`` = ``[sequences, Euler steps,
    feasible, sequences]`` (``STAT_*``).
    """
    nm = problem.n_moves
    nd = problem.n_delta
    constrained = problem.constrained
    v_threshold = problem.v_threshold_mm2
    m_count = problem.modes.shape[0]
    total = 1
    for _ in range(nm):
        total *= m_count
    seq = np.zeros(nm, dtype=np.int64)
    best = math.inf
    best_unc = math.inf
    best_seq = np.zeros(nm, dtype=np.int64)
    unc_seq = np.zeros(nm, dtype=np.int64)
    for idx in range(total):
        r = idx
        for q in range(nm - 1, -1, -1):
            seq[q] = r % m_count
            r //= m_count
        cost, vn, v0 = sequence_cost(problem, start, seq)
        if cost < best_unc:
            best_unc = cost
            unc_seq[:] = seq
        if (not constrained or vn < v0 or vn < v_threshold) and cost < best:
            best = cost
            best_seq[:] = seq
    stats[STAT_NODES] = total
    stats[STAT_STEPS] = total * nm * nd
    stats[STAT_LEAVES] = total
    stats[STAT_BUDGET_CUT] = 0
    stats[STAT_GAP] = 0
    stats[STAT_BOX_STEPS] = 0
    if best < math.inf:
        stats[STAT_FEASIBLE] = 1
        seq_out[:] = best_seq
        return best
    stats[STAT_FEASIBLE] = 0
    seq_out[:] = unc_seq
    return best_unc
