"""Each per-sample law as a pure compiled function: sensors, SMC3, DVMPC.

A law is an update function of its state arrays, in the manner of python-control's
``update(t, x, u, params)``: ``*_step(params, state, measurement..., reference
arrays, k_ref) -> mode`` reads and writes only the arrays it is given. The classes
:class:`controller.sensors.SensorLayer`, :class:`controller.smc.Smc3` and
:class:`controller.dvmpc.Dvmpc` keep the arrays and call these functions (the FMU
and HIL paths); :mod:`controller.loop` calls them from one compiled closed loop (the
in-process path). Both run the same machine code on the same numbers, so they agree
bit for bit.

Layout of the state and parameter vectors: the ``S_*``, ``SMC_*`` and ``DV_*``
indices below. Float and integer entries are kept in separate arrays (``f``/``i``)
so that every integer stays exact.

The laws are compiled with :data:`plant_fmu.jit.jit_inline`: numba inlines them into
the compiled loop, where as separate calls the reference counting of their array
arguments cost more than the laws themselves (the arithmetic is unchanged).

Solve times: :func:`now_ns` reads ``CLOCK_MONOTONIC`` (the clock of
``time.perf_counter_ns`` on Linux) by calling the C library's ``clock_gettime``
from compiled code, so the solve inside the compiled loop is timed exactly as the
wrapper's would be, without leaving nopython mode (and the functions stay cacheable:
the symbol is bound by name when the cache is loaded).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from plant_fmu import layout
from plant_fmu.jit import jit_inline as _jit_inline
from plant_fmu.jit import stamp_with_physics

from . import search
from .clock import now_ns

# before any function is compiled: the cache follows the physics and the search
stamp_with_physics(__file__, *search.FILES)

__all__ = ["now_ns"]  # re-exported: the compiled loop and the tests read it from here

# ---------------------------------------------------------------------------
# the sample clock shared by every law
# ---------------------------------------------------------------------------
@_jit_inline
def samples_since(k: int, k_prev: int) -> int:
    """Samples between the previous measurement (index ``k_prev``, -1 for none) and
    this one (index ``k``): 1 normally, more after samples a rig skipped, and 1 for the
    first call or an index that did not advance."""
    return k - k_prev if k_prev >= 0 and k > k_prev else 1


#: :func:`backward_difference` state: ``f[0]`` previous position (m); ``i[0]`` 1 once a
#: position was seen, ``i[1]`` sample index of the previous measurement (-1: none).
BD_Y_PREV = 0
BD_STARTED = 0
BD_K_PREV = 1


@_jit_inline
def backward_difference(f: np.ndarray, i: np.ndarray, y: float, t: float,
                        ts: float) -> tuple:
    """One measurement ``y`` (m) at ``t`` (s): ``(k, gap, (y - y_prev) / (gap Ts))``.

    ``k = round(t / Ts)``; ``gap`` is :func:`samples_since` (more than 1 after samples
    a rig skipped); the first call differences ``y`` with itself (0 m/s). Updates
    ``f[BD_Y_PREV]``, ``i[BD_STARTED]``, ``i[BD_K_PREV]``.
    """
    k = round(t / ts)
    gap = samples_since(k, i[BD_K_PREV])
    i[BD_K_PREV] = k
    if i[BD_STARTED] == 0:
        f[BD_Y_PREV] = y
        i[BD_STARTED] = 1
    v = (y - f[BD_Y_PREV]) / (gap * ts)
    f[BD_Y_PREV] = y
    return k, gap, v


@_jit_inline
def shift_past(past: np.ndarray, gap: int) -> None:
    """The commands already sent (oldest first) after ``gap - 1`` skipped samples: the
    valves kept the last command over them, so it is repeated ``gap - 1`` times."""
    h = past.shape[0]
    g = min(gap - 1, h)
    if g <= 0:
        return
    last = past[h - 1].copy()
    for r in range(h - g):
        for j in range(4):
            past[r, j] = past[r + g, j]
    for r in range(h - g, h):
        for j in range(4):
            past[r, j] = last[j]


@_jit_inline
def push_past(past: np.ndarray, cmd: np.ndarray) -> None:
    """Append the command just sent (``past`` oldest first, fixed length)."""
    h = past.shape[0]
    for r in range(h - 1):
        for j in range(4):
            past[r, j] = past[r + 1, j]
    for j in range(4):
        past[h - 1, j] = cmd[j]


@_jit_inline
def ref_index(k_ref: int, n: int) -> int:
    """The reference sample of index ``k_ref`` clamped into ``0..n-1``."""
    return min(max(k_ref, 0), n - 1)


# ---------------------------------------------------------------------------
# sensors (controller.sensors)
# ---------------------------------------------------------------------------
#: sensor parameters (float vector)
S_QUANTISE = 0  #: 1.0 = round the position to the encoder resolution
S_RESOLUTION = 1  #: encoder resolution (m)
S_NOISE = 2  #: 1.0 = add the given noise to the three pressures
S_FILTER = 3  #: 1.0 = first-order low-pass on the three pressures
S_ALPHA = 4  #: filter gain 1 - exp(-2 pi f_c Ts)
N_SENSOR_PARAMS = 5
#: sensor state (float vector): filter outputs pa, pb, p_supply, then 1.0 once started
S_Z = 0
S_STARTED = 3
N_SENSOR_STATE = 4


def new_sensor_state() -> np.ndarray:
    return np.zeros(N_SENSOR_STATE)


@_jit_inline
def quantise(y: float, q: float) -> float:
    """The encoder reading of position ``y`` (m) at resolution ``q`` (m): the nearest
    count (ties to even)."""
    return q * round(y / q)


@_jit_inline
def sensors_measure(sp: np.ndarray, z: np.ndarray, y: float, pa: float, pb: float,
                    p_supply: float, noise: np.ndarray, out: np.ndarray) -> None:
    """The sensed ``out = [y, pa, pb, p_supply]`` for the true values (controller.sensors).

    ``noise`` (3,) is this sample's draw (Pa), added to the three pressures if
    ``sp[S_NOISE]``; the filter state ``z`` starts at the first sample.
    """
    if sp[S_QUANTISE] != 0.0:
        y = quantise(y, sp[S_RESOLUTION])
    p0 = pa
    p1 = pb
    p2 = p_supply
    if sp[S_NOISE] != 0.0:
        p0 = p0 + noise[0]
        p1 = p1 + noise[1]
        p2 = p2 + noise[2]
    if sp[S_FILTER] != 0.0:
        if z[S_STARTED] == 0.0:
            z[S_Z] = p0
            z[S_Z + 1] = p1
            z[S_Z + 2] = p2
            z[S_STARTED] = 1.0
        else:
            a = sp[S_ALPHA]
            z[S_Z] = z[S_Z] + a * (p0 - z[S_Z])
            z[S_Z + 1] = z[S_Z + 1] + a * (p1 - z[S_Z + 1])
            z[S_Z + 2] = z[S_Z + 2] + a * (p2 - z[S_Z + 2])
        p0 = z[S_Z]
        p1 = z[S_Z + 1]
        p2 = z[S_Z + 2]
    out[0] = y
    out[1] = p0
    out[2] = p1
    out[3] = p2


# ---------------------------------------------------------------------------
# SMC3, eqs. (20)-(21) (controller.smc)
# ---------------------------------------------------------------------------
#: SMC3 parameters, float vector
SMC_OMEGA = 0  #: rad/s
SMC_XI = 1  #: -
SMC_EPS = 2  #: dead band (m)
SMC_AV = 3  #: velocity filter gain
SMC_AA = 4  #: acceleration filter gain
SMC_TS = 5  #: s
N_SMC_PF = 6
#: SMC3 parameters, integer vector
SMC_HOLD_SAMPLES = 0
SMC_PUSH_POS = 1  #: 1-based modes of the roles of (21)
SMC_PUSH_NEG = 2
SMC_HOLD = 3
N_SMC_PI = 4
#: SMC3 state, float vector (BD_Y_PREV first)
SMC_V = 1  #: filtered velocity (m/s)
SMC_A = 2  #: filtered acceleration (m/s^2)
SMC_S = 3  #: last sliding surface value (m)
N_SMC_F = 4
#: SMC3 state, integer vector (BD_STARTED, BD_K_PREV first)
SMC_K_SOLVE = 2  #: sample index of the last evaluation of (20)-(21), -1: none
SMC_MODE = 3  #: 1-based mode in force
SMC_SOLVED = 4  #: 1 if the last step evaluated (20)-(21)
SMC_N_SOLVES = 5
N_SMC_I = 6


class SmcState(NamedTuple):
    """SMC3's state: floats ``f`` (SMC_*) and integers ``i`` (SMC_*)."""

    f: np.ndarray
    i: np.ndarray


def new_smc_state(hold_mode: int) -> SmcState:
    """The state after ``reset()``: no measurement yet, mode ``hold_mode``."""
    f = np.zeros(N_SMC_F)
    i = np.zeros(N_SMC_I, dtype=np.int64)
    i[BD_K_PREV] = -1
    i[SMC_K_SOLVE] = -1
    i[SMC_MODE] = hold_mode
    return SmcState(f, i)


@_jit_inline
def sliding_surface(e: float, e_dot: float, e_ddot: float, omega: float, xi: float) -> float:
    """Eq. (20): ``s = e_ddot / omega^2 + 2 xi e_dot / omega + e`` (units of e)."""
    return e_ddot / (omega * omega) + 2.0 * xi * e_dot / omega + e


@_jit_inline
def smc3_mode(s: float, epsilon: float, push_pos: int, push_neg: int, hold: int) -> int:
    """Eq. (21): the 1-based mode for surface value ``s`` and dead band ``epsilon``."""
    if s > epsilon:
        return push_pos
    if s < -epsilon:
        return push_neg
    return hold


@_jit_inline
def smc3_step(pf: np.ndarray, pi: np.ndarray, st: SmcState, y: float, t: float,
              ref_pos: np.ndarray, ref_vel: np.ndarray, k_ref: int) -> int:
    """One SMC3 sample: derivative filters, (20), (21) every ``hold_samples``.

    ``y`` is the sensed position (m) at ``t`` (s); ``ref_pos``/``ref_vel`` the
    sampled reference, ``k_ref`` the reference index of ``t``. Returns the 1-based mode.
    """
    f = st.f
    i = st.i
    ts = pf[SMC_TS]
    k_now, gap, v_raw = backward_difference(f, i, y, t, ts)
    dt = gap * ts
    v_old = f[SMC_V]
    av = pf[SMC_AV]
    aa = pf[SMC_AA]
    if gap != 1:  # the same filter over dt
        av = 1.0 - (1.0 - av) ** float(gap)
        aa = 1.0 - (1.0 - aa) ** float(gap)
    f[SMC_V] += av * (v_raw - f[SMC_V])
    f[SMC_A] += aa * ((f[SMC_V] - v_old) / dt - f[SMC_A])
    k = ref_index(k_ref, ref_pos.size)
    yd = ref_pos[k]
    vd = ref_vel[k]
    ad = (ref_vel[k] - ref_vel[k - 1]) / ts if k > 0 else 0.0
    solved = i[SMC_K_SOLVE] < 0 or k_now - i[SMC_K_SOLVE] >= pi[SMC_HOLD_SAMPLES]
    i[SMC_SOLVED] = 1 if solved else 0
    if solved:
        i[SMC_K_SOLVE] = k_now
        s = sliding_surface(yd - y, vd - f[SMC_V], ad - f[SMC_A], pf[SMC_OMEGA], pf[SMC_XI])
        f[SMC_S] = s
        i[SMC_MODE] = smc3_mode(s, pf[SMC_EPS], pi[SMC_PUSH_POS], pi[SMC_PUSH_NEG],
                                pi[SMC_HOLD])
        i[SMC_N_SOLVES] += 1
    return i[SMC_MODE]


# ---------------------------------------------------------------------------
# DVMPC1 / DVMPC2 (controller.dvmpc)
# ---------------------------------------------------------------------------
#: DVMPC parameters, integer vector
DV_HOLD = 0  #: samples between solves
DV_PREVIEW = 1  #: 1 = the cost uses the future reference
DV_TERMINAL = 2  #: 1 = lyapunov_reference "terminal"
DV_WARM = 3  #: 1 = warm_start
DV_SDFS = 4  #: 1 = sorted depth-first search, 0 = exhaustive
N_DV_PI = 5
#: DVMPC state, float vector (BD_Y_PREV first)
DV_COST = 1  #: optimal cost of the last solve
N_DV_F = 2
#: DVMPC state, integer vector (BD_STARTED, BD_K_PREV first)
DV_K_SOLVE = 2  #: sample index of the last solve, -1: none
DV_MODE = 3  #: 1-based mode in force
DV_SOLVED = 4  #: 1 if the last step solved
DV_FEASIBLE = 5  #: 1 if (38) was satisfiable in the last solve
DV_SOLVE_NS = 6  #: duration of the last solve (ns)
N_DV_I = 7


class DvmpcState(NamedTuple):
    """DVMPC's state: scalars, the commands sent, the last optimum and the solve inputs."""

    f: np.ndarray  #: (N_DV_F,) floats
    i: np.ndarray  #: (N_DV_I,) integers
    past: np.ndarray  #: (H, 4) commands already sent, oldest first
    seq: np.ndarray  #: (N_m,) last optimum (0-based modes), -1 = none
    stats: np.ndarray  #: the last solve's stats (search.new_stats())
    x0: np.ndarray  #: (4,) start state of the last solve
    yd: np.ndarray  #: (Np + 1,) reference over the horizon (m)
    vd: np.ndarray  #: (Np + 1,) its derivative (m/s)
    work: search.SearchWork  #: the search's scratch arrays (search.new_work)


def new_dvmpc_state(h: int, n_moves: int, horizon: int, first_mode: int,
                    problem: search.SearchProblem) -> DvmpcState:
    """The state after ``reset()``: nothing sent, no optimum, mode ``first_mode``; the
    search's arrays for ``problem`` (allocated here, once, not in every solve)."""
    i = np.zeros(N_DV_I, dtype=np.int64)
    i[BD_K_PREV] = -1
    i[DV_K_SOLVE] = -1
    i[DV_MODE] = first_mode
    i[DV_FEASIBLE] = 1
    return DvmpcState(np.zeros(N_DV_F), i, np.zeros((h, 4)),
                      np.full(n_moves, -1, dtype=np.int64), search.new_stats(), np.empty(4),
                      np.empty(horizon + 1), np.empty(horizon + 1),
                      search.new_work(problem, h))


@_jit_inline
def dvmpc_prepare(problem: search.SearchProblem, pi: np.ndarray, st: DvmpcState, y: float,
                  pa: float, pb: float, t: float, ref_pos: np.ndarray, ref_vel: np.ndarray,
                  k_ref: int) -> bool:
    """Everything of a DVMPC sample before the search; True if this sample solves.

    The backward-difference velocity (Algorithm 1, step 1), the skipped-sample shift
    of ``past``, the hold, and for a solve: the reference over the horizon (preview
    or not, the ``terminal`` Lyapunov reference), ``x0`` with the sensed pressures
    clamped into ``[P_FLOOR, P_s]`` like every predicted one (the search's exact
    bounds assume it), and the warm start shifted by one hold.
    """
    i = st.i
    ts = problem.ts
    k, gap, v_est = backward_difference(st.f, i, y, t, ts)
    if gap > 1:  # the valves kept the last command over the skipped samples
        shift_past(st.past, gap)
    solved = i[DV_K_SOLVE] < 0 or k - i[DV_K_SOLVE] >= pi[DV_HOLD]
    i[DV_SOLVED] = 1 if solved else 0
    if not solved:
        return False
    i[DV_K_SOLVE] = k
    np_ = problem.n_moves * problem.n_delta
    n_ref = ref_pos.size
    k0 = ref_index(k_ref, n_ref)
    yd = st.yd
    vd = st.vd
    for j in range(np_ + 1):
        q = k0 + j if pi[DV_PREVIEW] != 0 else k0
        if q < n_ref:
            yd[j] = ref_pos[q]
            vd[j] = ref_vel[q]
        else:  # past the end: the last position, at rest
            yd[j] = ref_pos[n_ref - 1]
            vd[j] = 0.0
    if pi[DV_TERMINAL] != 0:  # yd[0], vd[0] enter only V(t_k)
        yd[0] = yd[np_]
        vd[0] = vd[np_]
    p_s = problem.prm[layout.P_SUPPLY]
    x0 = st.x0
    x0[0] = y
    x0[1] = v_est
    x0[2] = min(max(pa, search.P_FLOOR), p_s)
    x0[3] = min(max(pb, search.P_FLOOR), p_s)
    seq = st.seq
    if pi[DV_WARM] != 0 and seq[0] >= 0:
        # previous optimum shifted by one hold: a candidate incumbent
        shift = pi[DV_HOLD] // problem.n_delta
        if shift > 0:
            nm = seq.shape[0]
            for q in range(nm - shift):
                seq[q] = seq[q + shift]
    return True


@_jit_inline
def dvmpc_solve(problem: search.SearchProblem, pi: np.ndarray, st: DvmpcState,
                prev_mode: int) -> int:
    """One optimisation from ``st.x0``, ``st.yd``, ``st.vd`` and ``st.past`` with
    ``prev_mode`` (1-based, 0 = none) in force; the search of
    :func:`controller.search.sdfs_solve` (in the arrays ``st.work``:
    :func:`~controller.search.sdfs_solve_in`) or :func:`~controller.search.exhaustive_solve`.

    Returns the 1-based mode; the cost goes to ``st.f[DV_COST]``, (38)'s
    satisfiability to ``st.i[DV_FEASIBLE]``, the solve's duration (ns) to
    ``st.i[DV_SOLVE_NS]`` and its counters to ``st.stats``.
    """
    seq = st.seq
    sdfs = pi[DV_SDFS] != 0
    if not (pi[DV_WARM] != 0 and sdfs):
        for q in range(seq.shape[0]):
            seq[q] = -1
    start = search.SearchStart(st.x0, st.past, prev_mode - 1, st.yd, st.vd)
    t0 = now_ns()
    if sdfs:
        cost = search.sdfs_solve_in(problem, start, seq, st.stats, st.work)
    else:
        cost = search.exhaustive_solve(problem, start, seq, st.stats)
    st.i[DV_SOLVE_NS] = now_ns() - t0
    st.f[DV_COST] = cost
    st.i[DV_FEASIBLE] = 1 if st.stats[search.STAT_FEASIBLE] != 0 else 0
    return seq[0] + 1


@_jit_inline
def dvmpc_finish(problem: search.SearchProblem, st: DvmpcState, mode: int) -> None:
    """Put ``mode`` in force and append its command to the commands sent."""
    st.i[DV_MODE] = mode
    push_past(st.past, problem.modes[mode - 1])


@_jit_inline
def dvmpc_step(problem: search.SearchProblem, pi: np.ndarray, st: DvmpcState, y: float,
               pa: float, pb: float, t: float, ref_pos: np.ndarray, ref_vel: np.ndarray,
               k_ref: int) -> int:
    """One DVMPC sample (:func:`dvmpc_prepare`, :func:`dvmpc_solve` every hold,
    :func:`dvmpc_finish`); returns the 1-based mode."""
    mode = st.i[DV_MODE]
    if dvmpc_prepare(problem, pi, st, y, pa, pb, t, ref_pos, ref_vel, k_ref):
        mode = dvmpc_solve(problem, pi, st, mode)
    dvmpc_finish(problem, st, mode)
    return mode
