"""The plant's integrator: RK4 with frozen regimes and located events, and one
communication step (:func:`advance`, :func:`step_with_commands`, :func:`simulate`).

A sub-step integrates a smooth ODE: the friction direction (+1 sliding up, -1
sliding down, 0 at rest) and each open valve's flow branch are fixed for its
duration. If the end state falls in another regime, the crossing instant is found
by one secant (linear interpolation of the switching function) and the sub-step is
redone in two pieces: up to the event with the old regimes, then the rest with the
new ones. This keeps RK4 from straddling the discontinuities of (16), (17) and (19).

With Table 1's coefficients the flow of (16)-(17) drops by an order of magnitude
across the choked/subsonic boundary, so a moving piston can hold a chamber exactly
on the boundary: below it the choked flow raises the pressure, above it the
subsonic flow cannot keep up with the volume change. That is a sliding mode in
Filippov's sense; the chamber pressure then stays on the boundary and the valve
passes the flow that keeps it there (REGIME_SLIDE_*), until that flow leaves the
interval spanned by the two branches. The state alone (a pressure exactly on a
boundary) identifies the mode, so the FMU state needs nothing extra.

The right-hand side is the shared physics: :func:`plant_fmu.flow.chamber_inflows`,
:func:`plant_fmu.dynamics.pressure_rates` and
:func:`plant_fmu.dynamics.acceleration_in_regime`, the functions the controllers'
predictor calls too.
"""

from __future__ import annotations

import math

import numpy as np

from .dynamics import (
    acceleration_in_regime,
    applied_force,
    hold_inflow,
    pneumatic_force,
    pressure_rates,
)
from .flow import (
    REGIME_HIGH,
    REGIME_LOW,
    REGIME_MID,
    chamber_inflows,
    plain_regime,
    regime_boundary,
    valve_inflow,
)
from .friction import friction_force, friction_regime, static_band
from .jit import jit, jit_inline
from .layout import (
    AUX_F_FRICTION,
    AUX_F_PNEUMATIC,
    AUX_MDOT_1,
    AUX_MDOT_2,
    AUX_MDOT_3,
    AUX_MDOT_4,
    AUX_OPEN_1,
    ERR_BAD_STEP,
    ERR_NONFINITE,
    ERR_PHYSICS,
    ERR_TOO_MUCH_WORK,
    N_AUX,
    N_STATE,
    N_VALVES,
    OK,
    P_GAMMA,
    P_GAS_CONSTANT,
    P_STROKE,
    P_SUBSTEP,
    P_SUPPLY,
    P_TAU_CLOSE,
    P_TAU_OPEN,
    P_TEMPERATURE,
    X_PA,
    X_PB,
    X_Y,
    X_YDOT,
)
from .valves import HISTORY_LEN, new_history, push_commands, valve_flowing

__all__ = [
    "EVENT_BREAKAWAY",
    "EVENT_END_STOP",
    "EVENT_FLOW_BRANCH",
    "EVENT_NONE",
    "EVENT_SLIDE_EXIT",
    "EVENT_VELOCITY_ZERO",
    "MAX_SUBSTEPS_PER_CALL",
    "P_MAX_FACTOR",
    "REGIME_SLIDE_HIGH",
    "REGIME_SLIDE_LOW",
    "W_BREAKPOINTS",
    "W_K1",
    "W_OPEN",
    "W_Q",
    "W_X0",
    "W_XS",
    "advance",
    "flows_and_forces",
    "max_speed",
    "motion_direction",
    "new_workspace",
    "simulate",
    "state_derivative",
    "state_is_physical",
    "step_with_commands",
    "substeps_needed",
]

REGIME_SLIDE_LOW = -2  # held on the LOW|MID boundary
REGIME_SLIDE_HIGH = 2  # held on the MID|HIGH boundary

# --- the events _substep locates (the earliest one in a sub-step is handled) ---
EVENT_NONE = 0
EVENT_FLOW_BRANCH = 1  # an open valve's pressure crosses a branch boundary of (16)/(17)
EVENT_SLIDE_EXIT = 2  # a valve's hold flow leaves the interval of its two branches
EVENT_VELOCITY_ZERO = 3  # a sliding piston's velocity reaches zero
EVENT_BREAKAWAY = 4  # the applied force on a piston at rest reaches the static band
EVENT_END_STOP = 5  # the piston reaches y = 0 or y = L

_TIME_EPS = 1.0e-12  # s; breakpoints closer than this to a step end are merged

# --- scratch rows of the float workspace (see new_workspace) ---------------
W_K1 = 0
W_XS = 4  # rows W_K1..W_XS: RK4 stages and stage state
W_X0 = 5
W_Q = 6
W_OPEN = 7
W_BREAKPOINTS = 8
_N_BREAKPOINTS = 2 * N_VALVES * HISTORY_LEN + 2

# --- bounds of a physical state and of the work per call --------------------
#: A chamber pressure above P_MAX_FACTOR * p_supply (Pa abs) is refused: an external
#: force of up to 10 times the largest air force (see plant_fmu.model) can hold a chamber
#: at about 11 p_supply; 20 leaves room for dynamic overshoot and is above the burst
#: pressure of any pneumatic cylinder rated for that supply.
P_MAX_FACTOR = 20.0
#: RK4 sub-steps one call of advance may take (3.2 us each measured here, so ~3 s of
#: CPU); checked before any work, so that a huge communication step cannot hang the host.
MAX_SUBSTEPS_PER_CALL = 1_000_000


@jit_inline
def _pressure(x: np.ndarray, valve: int) -> float:
    """The pressure of valve ``valve``'s chamber (V1, V2: A; V3, V4: B)."""
    return x[X_PA] if valve < 2 else x[X_PB]


@jit_inline
def _is_sliding(regime: int) -> bool:
    slide_low = regime == REGIME_SLIDE_LOW
    return slide_low or regime == REGIME_SLIDE_HIGH


@jit_inline
def _f_applied(x: np.ndarray, f_ext: float, prm: np.ndarray) -> float:
    return applied_force(x[X_PA], x[X_PB], f_ext, prm)


@jit
def _regimes(x: np.ndarray, open_: np.ndarray, prm: np.ndarray, reg: np.ndarray) -> None:
    """Each valve's flow regime at state ``x``, sliding modes included."""
    for i in range(N_VALVES):
        reg[i] = plain_regime(i, _pressure(x, i), prm)
    for i in range(N_VALVES):
        if open_[i] == 0.0:
            continue
        p = _pressure(x, i)
        for side in (-1, 1):
            if p != regime_boundary(i, side, prm):
                continue
            other = i + 1 if i % 2 == 0 else i - 1
            q_other = valve_inflow(other, p, reg[other], prm) if open_[other] != 0.0 else 0.0
            need = hold_inflow(i // 2, x[X_YDOT], p, prm) - q_other
            below = REGIME_LOW if side < 0 else REGIME_MID
            above = REGIME_MID if side < 0 else REGIME_HIGH
            q_below = valve_inflow(i, p, below, prm)
            q_above = valve_inflow(i, p, above, prm)
            if q_above < need < q_below:
                reg[i] = 2 * side
            elif need <= q_above:
                reg[i] = above
            else:
                reg[i] = below


@jit
def _valve_inflows(x: np.ndarray, open_: np.ndarray, reg: np.ndarray, prm: np.ndarray,
                   q: np.ndarray) -> None:
    """Per-valve inflow contributions into ``q``, a sliding valve's being the flow that
    holds its chamber's pressure (the outputs ``mdot_*``)."""
    for i in range(N_VALVES):
        q[i] = 0.0
    for i in range(N_VALVES):
        if open_[i] == 0.0 or _is_sliding(reg[i]):
            continue
        q[i] = valve_inflow(i, _pressure(x, i), reg[i], prm)
    for i in range(N_VALVES):
        if open_[i] != 0.0 and _is_sliding(reg[i]):
            other = i + 1 if i % 2 == 0 else i - 1
            q[i] = hold_inflow(i // 2, x[X_YDOT], _pressure(x, i), prm) - q[other]


@jit
def _frozen_rhs(x: np.ndarray, open_: np.ndarray, reg: np.ndarray, direction: int,
                f_ext: float, prm: np.ndarray, dx: np.ndarray) -> None:
    """``dx = f(x)`` with the valve branches ``reg`` and friction regime ``direction``
    frozen; a chamber held in a sliding mode keeps its pressure."""
    y = x[X_Y]
    v = x[X_YDOT]
    pa = x[X_PA]
    pb = x[X_PB]
    # a sliding valve's flow is whatever holds its chamber: leave it out of (10)-(11)
    s1 = open_[0] != 0.0 and _is_sliding(reg[0])
    s2 = open_[1] != 0.0 and _is_sliding(reg[1])
    s3 = open_[2] != 0.0 and _is_sliding(reg[2])
    s4 = open_[3] != 0.0 and _is_sliding(reg[3])
    mdot_a, mdot_b = chamber_inflows(
        pa, pb, 0.0 if s1 else open_[0], 0.0 if s2 else open_[1], 0.0 if s3 else open_[2],
        0.0 if s4 else open_[3], reg[0], reg[1], reg[2], reg[3], prm)
    dpa, dpb = pressure_rates(y, v, pa, pb, mdot_a, mdot_b, prm)
    dx[X_PA] = 0.0 if (s1 or s2) else dpa
    dx[X_PB] = 0.0 if (s3 or s4) else dpb
    dx[X_Y] = 0.0 if direction == 0 else v
    dx[X_YDOT] = acceleration_in_regime(v, applied_force(pa, pb, f_ext, prm), direction, prm)


@jit
def state_derivative(x: np.ndarray, open_: np.ndarray, f_ext: float, prm: np.ndarray,
                     dx: np.ndarray) -> None:
    """``dx = f(x)``: the plant's right-hand side with the regimes of the state ``x``
    (sliding modes included) and valves ``open_`` (1.0 flowing, 0.0 not)."""
    reg = np.empty(N_VALVES, dtype=np.int64)
    _regimes(x, open_, prm, reg)
    _frozen_rhs(x, open_, reg, motion_direction(x, f_ext, prm), f_ext, prm, dx)


@jit
def _rk4(x: np.ndarray, open_: np.ndarray, reg: np.ndarray, direction: int, f_ext: float,
         prm: np.ndarray, h: float, work: np.ndarray) -> None:
    """Classical Runge-Kutta step of size ``h`` in place, regimes frozen."""
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    xs = work[4]
    _frozen_rhs(x, open_, reg, direction, f_ext, prm, k1)
    for i in range(N_STATE):
        xs[i] = x[i] + 0.5 * h * k1[i]
    _frozen_rhs(xs, open_, reg, direction, f_ext, prm, k2)
    for i in range(N_STATE):
        xs[i] = x[i] + 0.5 * h * k2[i]
    _frozen_rhs(xs, open_, reg, direction, f_ext, prm, k3)
    for i in range(N_STATE):
        xs[i] = x[i] + h * k3[i]
    _frozen_rhs(xs, open_, reg, direction, f_ext, prm, k4)
    for i in range(N_STATE):
        x[i] = x[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@jit
def motion_direction(x: np.ndarray, f_ext: float, prm: np.ndarray) -> int:
    """Friction regime at state ``x`` (:func:`plant_fmu.friction.friction_regime`)."""
    return friction_regime(x[X_Y], x[X_YDOT], _f_applied(x, f_ext, prm), prm)


@jit
def _slide_margin(x: np.ndarray, valve: int, reg: np.ndarray, open_: np.ndarray,
                  prm: np.ndarray) -> tuple:
    """For a sliding valve: (need - q_above, q_below - need); both > 0 while sliding."""
    p = _pressure(x, valve)
    side = -1 if reg[valve] == REGIME_SLIDE_LOW else 1
    other = valve + 1 if valve % 2 == 0 else valve - 1
    q_other = valve_inflow(other, p, reg[other], prm) if open_[other] != 0.0 else 0.0
    need = hold_inflow(valve // 2, x[X_YDOT], p, prm) - q_other
    below = REGIME_LOW if side < 0 else REGIME_MID
    above = REGIME_MID if side < 0 else REGIME_HIGH
    return need - valve_inflow(valve, p, above, prm), valve_inflow(valve, p, below, prm) - need


@jit
def _substep(x: np.ndarray, open_: np.ndarray, f_ext: float, prm: np.ndarray, h: float,
             work: np.ndarray, reg: np.ndarray, reg_end: np.ndarray, x0: np.ndarray) -> None:
    """Advance ``x`` by ``h`` with located regime switches (see the module docstring)."""
    for i in range(N_STATE):
        x0[i] = x[i]
    _regimes(x, open_, prm, reg)
    direction = motion_direction(x, f_ext, prm)
    _rk4(x, open_, reg, direction, f_ext, prm, h, work)

    # --- find the earliest regime switch inside the step -------------------
    theta = 2.0
    event = EVENT_NONE
    valve = -1  # for EVENT_FLOW_BRANCH and EVENT_SLIDE_EXIT: which valve
    exit_above = False  # for EVENT_SLIDE_EXIT: through the upper branch
    kind_to = REGIME_MID  # for EVENT_FLOW_BRANCH: the branch at the end of the step
    for i in range(N_VALVES):
        if open_[i] == 0.0:
            continue
        p_start = _pressure(x0, i)
        p_end = _pressure(x, i)
        if _is_sliding(reg[i]):
            a0, b0 = _slide_margin(x0, i, reg, open_, prm)
            a1, b1 = _slide_margin(x, i, reg, open_, prm)
            for above, m0, m1 in ((True, a0, a1), (False, b0, b1)):
                if m1 <= 0.0 and m0 != m1:
                    th = m0 / (m0 - m1)
                    if th < theta:
                        theta = th
                        event = EVENT_SLIDE_EXIT
                        valve = i
                        exit_above = above
            continue
        r_end = plain_regime(i, p_end, prm)
        if r_end != reg[i] and p_end != p_start:
            side = -1 if (reg[i] == REGIME_LOW or r_end == REGIME_LOW) else 1
            th = (regime_boundary(i, side, prm) - p_start) / (p_end - p_start)
            if th < theta:
                theta = th
                event = EVENT_FLOW_BRANCH
                valve = i
                kind_to = r_end
    v0 = x0[X_YDOT]
    v1 = x[X_YDOT]
    if direction != 0 and (v1 == 0.0 or (v1 > 0.0) != (direction > 0)):
        th = v0 / (v0 - v1) if v0 != v1 else 0.0
        if th < theta:
            theta = th
            event = EVENT_VELOCITY_ZERO
    elif direction == 0:
        f0 = _f_applied(x0, f_ext, prm)
        f1 = _f_applied(x, f_ext, prm)
        lo, hi = static_band(x[X_Y], prm)
        if (f1 >= hi or f1 <= lo) and f1 != f0:
            thr = hi if f1 >= hi else lo
            th = (thr - f0) / (f1 - f0)
            if th < theta:
                theta = th
                event = EVENT_BREAKAWAY
    stroke = prm[P_STROKE]
    if x[X_Y] < 0.0 or x[X_Y] > stroke:
        y0 = x0[X_Y]
        wall = 0.0 if x[X_Y] < 0.0 else stroke
        th = (wall - y0) / (x[X_Y] - y0)
        if th < theta:
            theta = th
            event = EVENT_END_STOP
    if event == EVENT_NONE:
        return
    if theta < 0.0:
        theta = 0.0
    elif theta > 1.0:
        theta = 1.0

    # --- redo: up to the event with the old regimes, then the rest ---------
    for i in range(N_STATE):
        x[i] = x0[i]
    h1 = theta * h
    if h1 > 0.0:
        _rk4(x, open_, reg, direction, f_ext, prm, h1, work)
    new_direction = direction
    if event == EVENT_SLIDE_EXIT:
        side = -1 if reg[valve] == REGIME_SLIDE_LOW else 1
        if exit_above:
            reg[valve] = REGIME_MID if side < 0 else REGIME_HIGH
        else:
            reg[valve] = REGIME_LOW if side < 0 else REGIME_MID
        new_direction = motion_direction(x, f_ext, prm) if x[X_YDOT] == 0.0 else direction
    elif event == EVENT_FLOW_BRANCH:
        r_to = kind_to
        r_from = reg[valve]
        # put the pressure exactly on the boundary and let _regimes decide
        # between crossing and sliding
        side = -1 if (r_from == REGIME_LOW or r_to == REGIME_LOW) else 1
        x[X_PA if valve < 2 else X_PB] = regime_boundary(valve, side, prm)
        _regimes(x, open_, prm, reg_end)
        for i in range(N_VALVES):
            if i // 2 == valve // 2:
                reg[i] = reg_end[i]
        if reg[valve] == r_from:  # numerically ambiguous: take the far side
            reg[valve] = r_to
        new_direction = motion_direction(x, f_ext, prm) if x[X_YDOT] == 0.0 else direction
    elif event == EVENT_VELOCITY_ZERO:
        f_applied = _f_applied(x, f_ext, prm)
        lo, hi = static_band(x[X_Y], prm)
        x[X_YDOT] = 0.0
        if lo < f_applied < hi:
            new_direction = 0
        else:
            new_direction = 1 if f_applied >= hi else -1
    elif event == EVENT_BREAKAWAY:
        x[X_YDOT] = 0.0
        new_direction = 1 if _f_applied(x, f_ext, prm) > 0.0 else -1
    else:  # EVENT_END_STOP: inelastic contact
        x[X_Y] = 0.0 if x[X_Y] < 0.5 * stroke else stroke
        x[X_YDOT] = 0.0
        new_direction = motion_direction(x, f_ext, prm)
    h2 = h - h1
    if h2 > 0.0:
        _rk4(x, open_, reg, new_direction, f_ext, prm, h2, work)
    # a second event in the same sub-step is settled here or by the next
    # sub-step's classification
    if new_direction == 0:
        x[X_YDOT] = 0.0
    elif (x[X_YDOT] > 0.0) != (new_direction > 0):
        lo, hi = static_band(x[X_Y], prm)
        if lo < _f_applied(x, f_ext, prm) < hi:
            x[X_YDOT] = 0.0
    if x[X_Y] < 0.0:
        x[X_Y] = 0.0
        if x[X_YDOT] < 0.0:
            x[X_YDOT] = 0.0
    elif x[X_Y] > stroke:
        x[X_Y] = stroke
        if x[X_YDOT] > 0.0:
            x[X_YDOT] = 0.0


@jit
def _flows_and_forces(x: np.ndarray, open_: np.ndarray, f_ext: float, prm: np.ndarray,
                      aux: np.ndarray, reg: np.ndarray, q: np.ndarray) -> None:
    _regimes(x, open_, prm, reg)
    _valve_inflows(x, open_, reg, prm, q)
    for i in range(N_VALVES):
        aux[AUX_OPEN_1 + i] = open_[i]
    aux[AUX_MDOT_1] = q[0]
    aux[AUX_MDOT_2] = -q[1]
    aux[AUX_MDOT_3] = q[2]
    aux[AUX_MDOT_4] = -q[3]
    f_p = pneumatic_force(x[X_PA], x[X_PB], prm)
    aux[AUX_F_PNEUMATIC] = f_p
    aux[AUX_F_FRICTION] = friction_force(x[X_YDOT], f_p + f_ext, prm)


@jit
def flows_and_forces(x: np.ndarray, open_: np.ndarray, f_ext: float, prm: np.ndarray,
                     aux: np.ndarray) -> None:
    """Fill ``aux`` (``AUX_*``) at state ``x``: valve states, flows (sliding modes
    included), friction and pneumatic force."""
    _flows_and_forces(x, open_, f_ext, prm, aux, np.empty(N_VALVES, dtype=np.int64),
                      np.empty(N_VALVES))


@jit
def max_speed(prm: np.ndarray) -> float:
    """m/s; the speed of sound sqrt(gamma R T) of the plant's gas, the bound on |ydot|.

    Air pushing the piston cannot move it faster than the gas itself expands.
    """
    return math.sqrt(prm[P_GAMMA] * prm[P_GAS_CONSTANT] * prm[P_TEMPERATURE])


@jit
def state_is_physical(x: np.ndarray, prm: np.ndarray) -> bool:
    """True if ``x`` is finite, within the stroke, below the speed of sound and both
    absolute pressures are in (0, P_MAX_FACTOR * p_supply]."""
    for i in range(N_STATE):
        if not math.isfinite(x[i]):
            return False
    if x[X_Y] < 0.0 or x[X_Y] > prm[P_STROKE]:
        return False
    if abs(x[X_YDOT]) > max_speed(prm):
        return False
    p_max = P_MAX_FACTOR * prm[P_SUPPLY]
    return 0.0 < x[X_PA] <= p_max and 0.0 < x[X_PB] <= p_max


@jit
def substeps_needed(t0: float, step: float, prm: np.ndarray) -> float:
    """Upper bound of the RK4 sub-steps :func:`advance` takes for one ``step`` (s).

    Each valve event inside the step can add one sub-step to the pieces' count.
    """
    return math.ceil(step / prm[P_SUBSTEP]) + 2.0 * N_VALVES * HISTORY_LEN


@jit
def advance(x: np.ndarray, hist_t: np.ndarray, hist_v: np.ndarray, hist_n: np.ndarray,
            t0: float, step: float, f_ext: float, prm: np.ndarray, aux: np.ndarray,
            work: np.ndarray, iwork: np.ndarray) -> int:
    """Advance the state ``x`` in place from ``t0`` to ``t0 + step``.

    The valve commands must already be in the history (:func:`push_commands` at
    ``t0``). The interval is cut at every instant where a valve's flowing state can
    change (each command change plus ``tau_open`` and plus ``tau_close``), so delays
    that are not multiples of the step or sub-step are exact. Each piece is
    integrated with equal RK4 sub-steps no longer than ``prm[P_SUBSTEP]``.

    ``aux`` receives the valves' flowing states, their mass flows and the forces at
    the end of the step (see ``AUX_*``). ``work`` and ``iwork`` are scratch space
    from :func:`new_workspace` (no allocation on this hot path).
    Returns a status code (``OK``, ``ERR_NONFINITE``, ``ERR_BAD_STEP``).
    """
    if not (step > 0.0) or not math.isfinite(step) or not math.isfinite(t0):
        return ERR_BAD_STEP
    if substeps_needed(t0, step, prm) > MAX_SUBSTEPS_PER_CALL:
        return ERR_TOO_MUCH_WORK
    t1 = t0 + step
    tau_o = prm[P_TAU_OPEN]
    tau_c = prm[P_TAU_CLOSE]
    hmax = prm[P_SUBSTEP]

    # collect breakpoints strictly inside (t0, t1)
    bps = work[W_BREAKPOINTS]
    nb = 0
    bps[nb] = t0
    nb += 1
    for i in range(N_VALVES):
        for j in range(1, hist_n[i]):
            for tau in (tau_o, tau_c):
                b = hist_t[i, j] + tau
                if t0 + _TIME_EPS < b < t1 - _TIME_EPS:
                    bps[nb] = b
                    nb += 1
    bps[nb] = t1
    nb += 1
    # insertion sort of the interior points (few of them)
    for a in range(2, nb - 1):
        key = bps[a]
        b = a - 1
        while b >= 1 and bps[b] > key:
            bps[b + 1] = bps[b]
            b -= 1
        bps[b + 1] = key

    open_ = work[W_OPEN, :N_VALVES]
    x0 = work[W_X0, :N_STATE]
    q = work[W_Q, :N_VALVES]
    rk = work[W_K1:W_XS + 1, :N_STATE]
    reg = iwork[0]
    reg_end = iwork[1]
    for seg in range(nb - 1):
        a = bps[seg]
        b = bps[seg + 1]
        length = b - a
        if length <= _TIME_EPS:
            continue
        mid = 0.5 * (a + b)
        for i in range(N_VALVES):
            open_[i] = valve_flowing(hist_t, hist_v, hist_n, i, mid, tau_o, tau_c)
        n_sub = int(math.ceil(length / hmax - 1e-9))
        if n_sub < 1:
            n_sub = 1
        h = length / n_sub
        for _ in range(n_sub):
            _substep(x, open_, f_ext, prm, h, rk, reg, reg_end, x0)

    for i in range(N_STATE):
        if not math.isfinite(x[i]):
            return ERR_NONFINITE
    if not state_is_physical(x, prm):
        return ERR_PHYSICS

    # outputs at the end of the step, with the valve states of the last piece
    _flows_and_forces(x, open_, f_ext, prm, aux, reg_end, q)
    return OK


@jit
def step_with_commands(x: np.ndarray, hist_t: np.ndarray, hist_v: np.ndarray,
                       hist_n: np.ndarray, t0: float, step: float, cmd: np.ndarray,
                       f_ext: float, prm: np.ndarray, aux: np.ndarray,
                       work: np.ndarray, iwork: np.ndarray) -> int:
    """Apply the valve commands ``cmd`` at ``t0``, then :func:`advance` by ``step``.

    This is the one step used by every backend (FMU, in-process, virtual rig).
    """
    tau_max = max(prm[P_TAU_OPEN], prm[P_TAU_CLOSE])
    status = push_commands(hist_t, hist_v, hist_n, t0, cmd, tau_max)
    if status != OK:
        return status
    return advance(x, hist_t, hist_v, hist_n, t0, step, f_ext, prm, aux, work, iwork)


@jit
def new_workspace() -> tuple:
    """Scratch arrays for :func:`advance`: ``(work, iwork)``; allocate once per plant."""
    work = np.zeros((W_BREAKPOINTS + 1, _N_BREAKPOINTS))
    iwork = np.zeros((2, N_VALVES), dtype=np.int64)
    return work, iwork


@jit
def simulate(x0: np.ndarray, commands: np.ndarray, f_ext: np.ndarray, t_start: float,
             step: float, prm: np.ndarray, out: np.ndarray) -> tuple:
    """In-process fast path: run ``n`` communication steps of a valve sequence.

    ``commands`` has shape (n, 4) (0/1 per valve, applied at ``t_start + k*step``),
    ``f_ext`` shape (n,). ``out`` (shape (n + 1, 4 + N_AUX)) receives the state at
    every communication point (row 0 is ``x0``) followed by the aux outputs of the
    step that ended there. Time is ``t_start + k * step`` (no accumulated drift),
    exactly as the FMU backends pass it. Returns ``(status, k)``: a status code and
    the index of the failing step (``n`` on success). On error, row ``k + 1`` holds
    the state the failing step reached (for the message) and later rows are left
    untouched.
    """
    n = commands.shape[0]
    x = x0.copy()
    hist_t, hist_v, hist_n = new_history()
    aux = np.zeros(N_AUX)
    work, iwork = new_workspace()
    for i in range(N_STATE):
        out[0, i] = x[i]
    for i in range(N_AUX):
        out[0, N_STATE + i] = 0.0
    for k in range(n):
        t0 = t_start + k * step
        status = step_with_commands(x, hist_t, hist_v, hist_n, t0, step, commands[k],
                                    f_ext[k], prm, aux, work, iwork)
        for i in range(N_STATE):
            out[k + 1, i] = x[i]
        if status != OK:
            return status, k
        for i in range(N_AUX):
            out[k + 1, N_STATE + i] = aux[i]
    return OK, n
