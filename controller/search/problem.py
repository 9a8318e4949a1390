"""What one DVMPC search is asked: the problem, the start and the statistics it returns.

:class:`SearchProblem` holds what stays fixed between solves (modes, horizon, delays,
the weights of (30), the constraint (38), the prediction model, the work budget and
deadline), built and checked by :func:`make_problem`; :class:`SearchStart` what
changes every solve (state, commands sent, reference). A solve writes its counts into
a ``stats`` vector read by the ``STAT_*`` indices.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from controller.search.bounds import tube_sound
from controller.search.predictor import V_CAP
from plant_fmu import layout

#: ``stats`` entries of a solve (float64; read them by these indices only): nodes
#: expanded (one block prediction of one child), Euler steps, 1 if (38) was satisfiable
#: else 0, leaves reached; 1 if the step budget cut this solve short, and then its proven
#: optimality gap (the returned cost minus the best proven lower bound on the optimum of
#: the problem it answered; 0 when not cut); box steps of the reach tubes
#: (:mod:`controller.search.bounds`).
STAT_NODES = 0
STAT_STEPS = 1
STAT_FEASIBLE = 2
STAT_LEAVES = 3
STAT_BUDGET_CUT = 4
STAT_GAP = 5
STAT_BOX_STEPS = 6
N_STATS = 7

#: Default step budget of :func:`make_problem`: none (the search runs to its proof).
NO_BUDGET = 2**62
#: Euler steps one box step of the reach tube counts as in the budget: since the box step
#: reads its constants once per tube (:class:`controller.search.bounds.BoxConstants`) it costs
#: about as much as an Euler step of the search (least-squares fit of solve time on both
#: counts over the Section 4 grid's solves, printed by ``benchmarks/bench_ctrl_dvmpc.py``;
#: 2.2-2.4 before).
BOX_STEP_WORK = 1


def new_stats() -> np.ndarray:
    """A ``stats`` array (:data:`N_STATS` float64 entries, read by ``STAT_*``), zeroed."""
    return np.zeros(N_STATS, dtype=np.float64)


class SearchProblem(NamedTuple):
    """What a DVMPC search keeps between solves: modes, horizon, delays, cost, model.

    Build it with :func:`make_problem` (keywords only, types checked); the searches
    read its fields by name, so two fields cannot be swapped unnoticed.
    """

    modes: np.ndarray  #: (M, 4) valve states of each mode (0/1), any number M of modes
    switches: np.ndarray  #: (M, M) valve switches between modes, eq. (32)
    n_moves: int  #: N_m, number of moves
    n_delta: int  #: N_delta, samples per move; Np = n_moves * n_delta (29)
    n_open: int  #: tau_open / Ts (samples)
    n_close: int  #: tau_close / Ts (samples)
    lambda1: float  #: PITAE weight of (30)
    lambda2: float  #: PSPS weight of (30)
    constrained: bool  #: impose (38)
    v_threshold_mm2: float  #: V_threshold of (38) (mm^2)
    d_s2: float  #: weight d of V in (38) (s^2)
    prm: np.ndarray  #: plant-core parameter vector of the prediction model (layout P_*)
    ts: float  #: sampling period (s)
    #: work one SDFS solve may spend (Euler steps; a box step of the reach tube counts
    #: :data:`BOX_STEP_WORK`); when the next block expansion or tube would pass it, the
    #: solve returns its best incumbent (:data:`NO_BUDGET`: never)
    budget_steps: int = NO_BUDGET
    #: bound the rest of the horizon with the reach tube of :mod:`controller.search.bounds`
    #: (only where :func:`controller.search.bounds.tube_sound` holds for ``prm`` and ``ts``)
    tube: bool = False
    #: with ``tube``: the work (as the budget counts it) after which the tubes start. 0:
    #: from the root, the solve's own tube included; above 0 the solve starts on the speed
    #: profiles and bounds children with their own tubes once its work has passed this
    #: (the easy solves never pay for a tube, the hard ones get it)
    tube_after: int = 0
    #: wall-clock deadline of one SDFS solve (ns of ``CLOCK_MONOTONIC`` from its start;
    #: 0: none): past it, before the next expansion or tube, the solve returns its best
    #: incumbent, counted like a budget cut
    deadline_ns: int = 0


class SearchStart(NamedTuple):
    """What changes every solve: the state, the commands sent, the reference."""

    x0: np.ndarray  #: (4,) [y, ydot, pa, pb] at t_k (m, m/s, Pa, Pa)
    past: np.ndarray  #: (H, 4) commands already sent, oldest first; H >= max(n_open, n_close)
    prev_mode: int  #: 0-based mode applied at t_{k-1}; -1 if none of the set
    yd: np.ndarray  #: (Np + 1,) y_d(t_j) (m), j = 0..Np
    vd: np.ndarray  #: (Np + 1,) dy_d/dt (m/s), j = 0..Np



def _as_int(name: str, value: object, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise ValueError(f"SearchProblem.{name} = {value!r}: expected an integer >= {lo}")
    return int(value)


def _deadline_ns(value: object) -> int:
    us = _as_float("deadline_us", value)
    if us <= 0.0 or us > 1.0e6:
        raise ValueError(f"SearchProblem.deadline_us = {value!r}: expected a time in "
                         "(0, 1e6] us")
    return max(1, int(round(us * 1000.0)))


def _as_bool(name: str, value: object) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"SearchProblem.{name} = {value!r}: expected true or false")
    return bool(value)


def _as_float(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
            or not math.isfinite(value) or value < 0:
        raise ValueError(f"SearchProblem.{name} = {value!r}: expected a finite number >= 0")
    return float(value)


def make_problem(*, modes: np.ndarray, switches: np.ndarray, n_moves: int, n_delta: int,
                 n_open: int, n_close: int, lambda1: float, lambda2: float,
                 constrained: bool, v_threshold_mm2: float, d_s2: float, prm: np.ndarray,
                 ts: float, budget_steps: int | None = None,
                 tube: bool = True, deadline_us: float | None = None,
                 tube_after: int = 0) -> SearchProblem:
    """A :class:`SearchProblem` with every field checked and in the compiled types.

    ``budget_steps``: work one SDFS solve may spend, in Euler steps, a box step of the
    reach tube counting as :data:`BOX_STEP_WORK` (None: no budget). ``tube``: bound the
    search with the reach tube of :mod:`controller.search.bounds` where
    :func:`controller.search.bounds.tube_sound` holds (else the speed profiles alone), from the
    root (``tube_after`` = 0) or once the solve's work passes ``tube_after``.
    ``deadline_us``: wall-clock time one SDFS solve may take (None: none), a guard for
    real time on top of the (machine-independent) budget. The exhaustive search ignores
    all three.
    """
    modes = np.ascontiguousarray(modes, dtype=np.float64)
    switches = np.ascontiguousarray(switches, dtype=np.float64)
    prm = np.ascontiguousarray(prm, dtype=np.float64)
    if modes.ndim != 2 or modes.shape[1] != 4 or modes.shape[0] < 1:
        raise ValueError(f"SearchProblem.modes: shape {modes.shape}, expected (M, 4), M >= 1")
    m = modes.shape[0]
    if switches.shape != (m, m):
        raise ValueError(f"SearchProblem.switches: shape {switches.shape}, expected ({m}, {m})")
    if prm.shape != (layout.N_PARAMS,):
        raise ValueError(f"SearchProblem.prm: shape {prm.shape}, expected ({layout.N_PARAMS},)")
    if not isinstance(constrained, (bool, np.bool_)):
        raise ValueError(f"SearchProblem.constrained = {constrained!r}: expected true or false")
    ts = _as_float("ts", ts)
    if ts <= 0:
        raise ValueError(f"SearchProblem.ts = {ts!r}: expected a sampling period > 0 s")
    return SearchProblem(
        modes=modes, switches=switches, n_moves=_as_int("n_moves", n_moves, 1),
        n_delta=_as_int("n_delta", n_delta, 1), n_open=_as_int("n_open", n_open, 0),
        n_close=_as_int("n_close", n_close, 0), lambda1=_as_float("lambda1", lambda1),
        lambda2=_as_float("lambda2", lambda2), constrained=bool(constrained),
        v_threshold_mm2=_as_float("v_threshold_mm2", v_threshold_mm2),
        d_s2=_as_float("d_s2", d_s2), prm=prm, ts=ts,
        budget_steps=NO_BUDGET if budget_steps is None else _as_int("budget_steps",
                                                                     budget_steps, 1),
        tube=_as_bool("tube", tube) and tube_sound(prm, ts, V_CAP),
        tube_after=_as_int("tube_after", tube_after, 0),
        deadline_ns=0 if deadline_us is None else _deadline_ns(deadline_us))
