"""Physics core of the pneumatic servo plant: pure numba-compiled functions.

This module is the single source of truth for the plant's physics. It is used,
unchanged, by the FMU slave (``PneumaticCylinder``), by the in-process fast path
(:func:`simulate`), and by the controllers' predictors (Algorithm 1 of the paper
calls :func:`valve_mass_flows`, :func:`pressure_rates` and :func:`acceleration`).

Everything is in SI units: Pa absolute, m, m^2, m^3, kg, s, K, N, kg/s.
Equation numbers refer to "Position Control of Pneumatic Actuators Using
Three-Mode Discrete-Valued Model Predictive Control" (Section 2).

The module must stay self-contained (only numpy and numba): the FMU build copies
it into the FMU's resources, where the rest of the project is not installed.

Parameters travel as one flat ``float64`` vector whose layout is given by the
``P_*`` indices below (the frozen dataclasses in :mod:`plant_fmu.params` build
it); the state is ``x = [y, ydot, pa, pb]``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# IEEE semantics (no fastmath: the FMU and the in-process path must agree bit for
# bit); numpy's error model drops Python's zero-division checks from the hot path.
_jit = njit(cache=True, error_model="numpy")
# The same, inlined by numba into each caller (the arithmetic is unchanged). For the
# physics the controllers' Euler predictor calls every step (controller.predict):
# as separate calls, the atomic reference counting of ``prm`` around each took about
# 40 % of a DVMPC2 solve.
_jit_inline = njit(cache=True, error_model="numpy", inline="always")

# --- parameter vector layout -------------------------------------------------
P_AREA_A = 0  # m^2, chamber A piston area A_a
P_AREA_B = 1  # m^2, chamber B piston area A_b
P_STROKE = 2  # m, stroke L
P_TEMPERATURE = 3  # K, air temperature T
P_SUPPLY = 4  # Pa abs, supply pressure P_s
P_ATM = 5  # Pa abs, atmospheric pressure P_0
P_MASS = 6  # kg, total moving mass M
P_TAU_OPEN = 7  # s, energizing delay tau_d,open
P_TAU_CLOSE = 8  # s, de-energizing delay tau_d,close
P_C_FILL = 9  # (m kg)^0.5, filling coefficient c_fill
P_C_DIS = 10  # m s, discharging coefficient c_dis
P_C_CHOKED = 11  # m s, choked flow coefficient c_choked
P_FS_POS = 12  # N, static friction F_s,p
P_FS_NEG = 13  # N, static friction F_s,n
P_FC_POS = 14  # N, Coulomb friction F_c,p
P_FC_NEG = 15  # N, Coulomb friction F_c,n
P_CV_POS = 16  # N s/m, viscous coefficient C_v,p
P_CV_NEG = 17  # N s/m, viscous coefficient C_v,n
P_VS_POS = 18  # m/s, Stribeck velocity v_s,p
P_VS_NEG = 19  # m/s, Stribeck velocity v_s,n
P_GAMMA = 20  # -, ratio of specific heats
P_GAS_CONSTANT = 21  # J/(kg K), specific gas constant of air
P_DEAD_VOLUME_A = 22  # m^3, dead volume of chamber A (not in the paper)
P_DEAD_VOLUME_B = 23  # m^3, dead volume of chamber B (not in the paper)
P_CRITICAL_RATIO = 24  # -, choked/subsonic pressure ratio (0.53 in (16)-(17))
P_SUBSTEP = 25  # s, largest internal integration sub-step
N_PARAMS = 26

# --- state vector layout -----------------------------------------------------
X_Y = 0
X_YDOT = 1
X_PA = 2
X_PB = 3
N_STATE = 4

# --- auxiliary outputs of advance() ------------------------------------------
AUX_OPEN_1 = 0  # 1.0 if valve 1 flows at the end of the step
AUX_OPEN_2 = 1
AUX_OPEN_3 = 2
AUX_OPEN_4 = 3
AUX_MDOT_1 = 4  # kg/s through valve 1 (into chamber A), eq. (12)
AUX_MDOT_2 = 5  # kg/s through valve 2 (out of chamber A), eq. (13)
AUX_MDOT_3 = 6  # kg/s through valve 3 (into chamber B), eq. (14)
AUX_MDOT_4 = 7  # kg/s through valve 4 (out of chamber B), eq. (15)
AUX_F_FRICTION = 8  # N, friction force F_f, eq. (19)
AUX_F_PNEUMATIC = 9  # N, pneumatic force F_p = pa A_a - pb A_b
N_AUX = 10

# --- valve command history ---------------------------------------------------
N_VALVES = 4
HISTORY_LEN = 256  # events kept per valve; see push_commands
_NEG_INF_TIME = -1.0e300
_TIME_EPS = 1.0e-12  # s; breakpoints closer than this to a step end are merged

# --- scratch rows of the float workspace (see new_workspace) ---------------
W_K1 = 0
W_XS = 4  # rows W_K1..W_XS: RK4 stages and stage state
W_X0 = 5
W_Q = 6
W_OPEN = 7
W_BREAKPOINTS = 8
_N_BREAKPOINTS = 2 * N_VALVES * HISTORY_LEN + 2

# --- status codes ------------------------------------------------------------
OK = 0
ERR_NONFINITE = 1  # the state became NaN or infinite
ERR_HISTORY_FULL = 2  # more than HISTORY_LEN command changes within tau_max
ERR_BAD_STEP = 3  # step size not positive and finite, or time went backwards
ERR_PHYSICS = 4  # the state left physics (see state_is_physical)
ERR_TOO_MUCH_WORK = 5  # one call would need more than MAX_SUBSTEPS_PER_CALL sub-steps

# --- bounds of a physical state and of the work per call --------------------
#: A chamber pressure above P_MAX_FACTOR * p_supply (Pa abs) is refused: an external
#: force of up to 10 times the largest air force (see plant_fmu.model) can hold a chamber
#: at about 11 p_supply; 20 leaves room for dynamic overshoot and is above the burst
#: pressure of any pneumatic cylinder rated for that supply.
P_MAX_FACTOR = 20.0
#: RK4 sub-steps one call of advance may take (3.2 us each measured here, so ~3 s of
#: CPU); checked before any work, so that a huge communication step cannot hang the host.
MAX_SUBSTEPS_PER_CALL = 1_000_000


# ============================================================================
# Valve flow, eqs. (12)-(17)
# ============================================================================
# Each valve's flow law has three branches: a smooth middle (subsonic) branch and a
# choked branch on each side. The integrator freezes the branch over a sub-step and
# locates the switch (see _substep), because Table 1's coefficients make the flow
# jump by an order of magnitude at the choked/subsonic boundary (docs/plant.md).
REGIME_LOW = -1  # choked, chamber pressure on the low side
REGIME_MID = 0  # subsonic
REGIME_HIGH = 1  # choked, chamber pressure on the high side


@_jit
def fill_regime(p: float, p_supply: float, ratio: float) -> int:
    """Branch of eq. (16) for chamber pressure ``p`` (REGIME_LOW/MID/HIGH)."""
    if p < ratio * p_supply:
        return REGIME_LOW
    if p_supply < ratio * p:
        return REGIME_HIGH
    return REGIME_MID


@_jit
def fill_branch(p: float, regime: int, p_supply: float, c_fill: float, c_choked: float) -> float:
    """Eq. (16) evaluated on a given branch (defined for any ``p``)."""
    if regime == REGIME_LOW:
        return c_choked * p_supply
    if regime == REGIME_HIGH:
        return -c_choked * p
    d = p_supply - p
    if d >= 0.0:
        return c_fill * math.sqrt(d)
    return -c_fill * math.sqrt(-d)


@_jit
def lambda_fill(p: float, p_supply: float, c_fill: float, c_choked: float, ratio: float) -> float:
    """Mass flow into a chamber at pressure ``p`` through an open fill valve, eq. (16).

    Within the written range (``p <= p_supply``) this is eq. (16) as printed:
    choked flow ``c_choked * P_s`` when ``P_s > P / 0.53`` (i.e. ``p < 0.53 P_s``),
    otherwise subsonic flow ``c_fill * sqrt(P_s - P)``.

    Outside it (a chamber above supply pressure) the same law is applied with the
    roles of upstream and downstream swapped, so the air flows back into the supply
    line and the flow is negative: ``-c_choked * p`` if ``P_s < 0.53 p``, else
    ``-c_fill * sqrt(p - P_s)``. The flow is then continuous through ``p = P_s``.

    Returns kg/s (positive into the chamber).
    """
    return fill_branch(p, fill_regime(p, p_supply, ratio), p_supply, c_fill, c_choked)


@_jit
def dis_regime(p: float, p_atm: float, ratio: float) -> int:
    """Branch of eq. (17) for chamber pressure ``p`` (REGIME_LOW/MID/HIGH)."""
    if p * ratio > p_atm:
        return REGIME_HIGH
    if p < ratio * p_atm:
        return REGIME_LOW
    return REGIME_MID


@_jit
def dis_branch(p: float, regime: int, p_atm: float, c_dis: float, c_choked: float) -> float:
    """Eq. (17) evaluated on a given branch (defined for any ``p``)."""
    if regime == REGIME_HIGH:
        return c_choked * p
    if regime == REGIME_LOW:
        return -c_choked * p_atm
    return c_dis * (p - p_atm)


@_jit
def lambda_dis(p: float, p_atm: float, c_dis: float, c_choked: float, ratio: float) -> float:
    """Mass flow out of a chamber at pressure ``p`` through an open exhaust valve, eq. (17).

    Within the written range (``p >= P_0``) this is eq. (17) as printed: choked flow
    ``c_choked * P`` when ``P > P_0 / 0.53``, otherwise ``c_dis * (P - P_0)``.

    Below atmospheric pressure the air flows in from the atmosphere: the linear
    subsonic branch ``c_dis * (p - P_0)`` already gives that (negative) flow, and the
    choked branch mirrors eq. (17) with the atmosphere upstream: ``-c_choked * P_0``
    when ``p < 0.53 P_0``.

    Returns kg/s (positive out of the chamber).
    """
    return dis_branch(p, dis_regime(p, p_atm, ratio), p_atm, c_dis, c_choked)


@_jit_inline
def valve_mass_flows(pa: float, pb: float, open1: float, open2: float, open3: float,
                     open4: float, prm: np.ndarray) -> tuple:
    """Mass flows through the four valves, eqs. (12)-(15).

    ``open1..open4`` are 1.0 for a valve that flows (after its delays) and 0.0 for
    one that does not. V1 fills A, V2 exhausts A, V3 fills B, V4 exhausts B.
    Returns ``(m1, m2, m3, m4)`` in kg/s, each positive in its valve's nominal
    direction (m1, m3 into the chamber; m2, m4 out of it).
    """
    ps = prm[P_SUPPLY]
    p0 = prm[P_ATM]
    cf = prm[P_C_FILL]
    cd = prm[P_C_DIS]
    cc = prm[P_C_CHOKED]
    r = prm[P_CRITICAL_RATIO]
    m1 = lambda_fill(pa, ps, cf, cc, r) if open1 != 0.0 else 0.0
    m2 = lambda_dis(pa, p0, cd, cc, r) if open2 != 0.0 else 0.0
    m3 = lambda_fill(pb, ps, cf, cc, r) if open3 != 0.0 else 0.0
    m4 = lambda_dis(pb, p0, cd, cc, r) if open4 != 0.0 else 0.0
    return m1, m2, m3, m4


# ============================================================================
# Chambers, eqs. (2)-(11)
# ============================================================================
@_jit
def chamber_volumes(y: float, prm: np.ndarray) -> tuple:
    """Chamber volumes (m^3), eqs. (4)-(5) plus a dead volume on each side.

    The paper's ``V_a = A_a y`` and ``V_b = A_b (L - y)`` vanish at the stroke ends;
    the dead volumes (ports, end caps, tubing) keep them positive.
    """
    va = prm[P_DEAD_VOLUME_A] + prm[P_AREA_A] * y
    vb = prm[P_DEAD_VOLUME_B] + prm[P_AREA_B] * (prm[P_STROKE] - y)
    return va, vb


@_jit_inline
def pressure_rates(y: float, ydot: float, pa: float, pb: float, mdot_a: float,
                   mdot_b: float, prm: np.ndarray) -> tuple:
    """Adiabatic chamber pressure derivatives (Pa/s), eqs. (8)-(9).

    ``gamma R T mdot_a = gamma A_a ydot P_a + V_a dP_a/dt`` and
    ``gamma R T mdot_b = -gamma A_b ydot P_b + V_b dP_b/dt`` with the volumes of
    :func:`chamber_volumes`; ``mdot_a = m1 - m2`` (10), ``mdot_b = m3 - m4`` (11).
    """
    grt = prm[P_GAMMA] * prm[P_GAS_CONSTANT] * prm[P_TEMPERATURE]
    g = prm[P_GAMMA]
    va, vb = chamber_volumes(y, prm)
    dpa = (grt * mdot_a - g * prm[P_AREA_A] * ydot * pa) / va
    dpb = (grt * mdot_b + g * prm[P_AREA_B] * ydot * pb) / vb
    return dpa, dpb


# ============================================================================
# Friction and motion, eqs. (18)-(19)
# ============================================================================
@_jit
def sliding_friction(ydot: float, direction: int, prm: np.ndarray) -> float:
    """The sliding branches of eq. (19) for ``direction`` +1 or -1 (any ``ydot``).

    ``+1``: ``F_c,p + (F_s,p - F_c,p) exp(-(ydot/v_s,p)^2) + C_v,p ydot``;
    ``-1``: ``-[F_c,n + (F_s,n - F_c,n) exp(-(ydot/v_s,n)^2)] + C_v,n ydot``.
    """
    if direction > 0:
        fc = prm[P_FC_POS]
        s = ydot / prm[P_VS_POS]
        return fc + (prm[P_FS_POS] - fc) * math.exp(-s * s) + prm[P_CV_POS] * ydot
    fc = prm[P_FC_NEG]
    s = ydot / prm[P_VS_NEG]
    return -(fc + (prm[P_FS_NEG] - fc) * math.exp(-s * s)) + prm[P_CV_NEG] * ydot


@_jit_inline
def static_band(y: float, prm: np.ndarray) -> tuple:
    """The applied-force band ``(lo, hi)`` in which a piston at rest stays at rest.

    ``(-F_s,n, F_s,p)`` from eq. (19); at an end stop (not in the paper) the stop
    also holds any force pushing the piston further out, so that side is unbounded.
    """
    lo = -prm[P_FS_NEG]
    hi = prm[P_FS_POS]
    if y <= 0.0:
        lo = -math.inf
    if y >= prm[P_STROKE]:
        hi = math.inf
    return lo, hi


@_jit
def friction_force(ydot: float, f_applied: float, prm: np.ndarray) -> float:
    """Friction force F_f (N), eq. (19).

    Sliding (``ydot != 0``): direction-dependent Stribeck, Coulomb and viscous terms.
    At rest (``ydot == 0`` exactly): the static friction balances the applied force
    ``f_applied = F_p + F_ext`` while it lies inside ``(-F_s,n, F_s,p)``, and is
    ``F_s,p`` or ``-F_s,n`` at and beyond the band, as in the last four cases of (19).
    """
    if ydot > 0.0:
        return sliding_friction(ydot, 1, prm)
    if ydot < 0.0:
        return sliding_friction(ydot, -1, prm)
    if f_applied >= prm[P_FS_POS]:
        return prm[P_FS_POS]
    if f_applied <= -prm[P_FS_NEG]:
        return -prm[P_FS_NEG]
    return f_applied


@_jit_inline
def acceleration(y: float, ydot: float, pa: float, pb: float, f_ext: float,
                 prm: np.ndarray) -> float:
    """Piston acceleration (m/s^2) from Newton's law, eq. (18): M yddot = F_p - F_f + F_ext.

    With F_f from eq. (19). At a stroke end (an end stop, not in the paper) the stop
    supplies whatever reaction keeps the piston from moving further out.
    """
    f_applied = pa * prm[P_AREA_A] - pb * prm[P_AREA_B] + f_ext
    if ydot == 0.0:
        lo, hi = static_band(y, prm)
        if lo < f_applied < hi:
            return 0.0
    a = (f_applied - friction_force(ydot, f_applied, prm)) / prm[P_MASS]
    if y <= 0.0 and ydot <= 0.0 and a < 0.0:
        return 0.0
    if y >= prm[P_STROKE] and ydot >= 0.0 and a > 0.0:
        return 0.0
    return a


# ============================================================================
# Integration with frozen regimes and located events
# ============================================================================
# A sub-step integrates a smooth ODE: the friction direction (+1 sliding up, -1
# sliding down, 0 at rest) and each open valve's flow branch are fixed for its
# duration. If the end state falls in another regime, the crossing instant is found
# by one secant (linear interpolation of the switching function) and the sub-step is
# redone in two pieces: up to the event with the old regimes, then the rest with the
# new ones. This keeps RK4 from straddling the discontinuities of (16), (17) and (19).
#
# With Table 1's coefficients the flow of (16)-(17) drops by an order of magnitude
# across the choked/subsonic boundary, so a moving piston can hold a chamber exactly
# on the boundary: below it the choked flow raises the pressure, above it the
# subsonic flow cannot keep up with the volume change. That is a sliding mode in
# Filippov's sense; the chamber pressure then stays on the boundary and the valve
# passes the flow that keeps it there (REGIME_SLIDE_*), until that flow leaves the
# interval spanned by the two branches. The state alone (a pressure exactly on a
# boundary) identifies the mode, so the FMU state needs nothing extra.
REGIME_SLIDE_LOW = -2  # held on the LOW|MID boundary
REGIME_SLIDE_HIGH = 2  # held on the MID|HIGH boundary


@_jit
def _boundary(valve: int, side: int, prm: np.ndarray) -> float:
    """Pressure of the LOW|MID (``side < 0``) or MID|HIGH (``side > 0``) boundary."""
    r = prm[P_CRITICAL_RATIO]
    ref = prm[P_SUPPLY] if valve % 2 == 0 else prm[P_ATM]
    return r * ref if side < 0 else ref / r


@_jit
def _inflow(valve: int, p: float, regime: int, prm: np.ndarray) -> float:
    """Valve ``valve``'s contribution to its chamber's net inflow (kg/s) on a branch."""
    if valve % 2 == 0:
        return fill_branch(p, regime, prm[P_SUPPLY], prm[P_C_FILL], prm[P_C_CHOKED])
    return -dis_branch(p, regime, prm[P_ATM], prm[P_C_DIS], prm[P_C_CHOKED])


@_jit
def _plain_regime(valve: int, p: float, prm: np.ndarray) -> int:
    if valve % 2 == 0:
        return fill_regime(p, prm[P_SUPPLY], prm[P_CRITICAL_RATIO])
    return dis_regime(p, prm[P_ATM], prm[P_CRITICAL_RATIO])


@_jit
def _hold_inflow(x: np.ndarray, chamber: int, prm: np.ndarray) -> float:
    """Net inflow (kg/s) that keeps chamber ``chamber``'s pressure constant, from (8)-(9)."""
    rt = prm[P_GAS_CONSTANT] * prm[P_TEMPERATURE]
    if chamber == 0:
        return prm[P_AREA_A] * x[X_YDOT] * x[X_PA] / rt
    return -prm[P_AREA_B] * x[X_YDOT] * x[X_PB] / rt


@_jit
def _regimes(x: np.ndarray, open_: np.ndarray, prm: np.ndarray, reg: np.ndarray) -> None:
    """Each valve's flow regime at state ``x``, sliding modes included."""
    for i in range(N_VALVES):
        p = x[X_PA] if i < 2 else x[X_PB]
        reg[i] = _plain_regime(i, p, prm)
    for i in range(N_VALVES):
        if open_[i] == 0.0:
            continue
        p = x[X_PA] if i < 2 else x[X_PB]
        for side in (-1, 1):
            if p != _boundary(i, side, prm):
                continue
            other = i + 1 if i % 2 == 0 else i - 1
            q_other = _inflow(other, p, reg[other], prm) if open_[other] != 0.0 else 0.0
            need = _hold_inflow(x, i // 2, prm) - q_other
            below = REGIME_LOW if side < 0 else REGIME_MID
            above = REGIME_MID if side < 0 else REGIME_HIGH
            q_below = _inflow(i, p, below, prm)
            q_above = _inflow(i, p, above, prm)
            if q_above < need < q_below:
                reg[i] = 2 * side
            elif need <= q_above:
                reg[i] = above
            else:
                reg[i] = below


@_jit
def _chamber_inflows(x: np.ndarray, open_: np.ndarray, reg: np.ndarray, prm: np.ndarray,
                     q: np.ndarray) -> tuple:
    """Per-valve inflow contributions into ``q``; returns which chambers slide."""
    slide_a = False
    slide_b = False
    for i in range(N_VALVES):
        q[i] = 0.0
    for i in range(N_VALVES):
        if open_[i] == 0.0 or reg[i] == REGIME_SLIDE_LOW or reg[i] == REGIME_SLIDE_HIGH:
            continue
        p = x[X_PA] if i < 2 else x[X_PB]
        q[i] = _inflow(i, p, reg[i], prm)
    for i in range(N_VALVES):
        if open_[i] != 0.0 and (reg[i] == REGIME_SLIDE_LOW or reg[i] == REGIME_SLIDE_HIGH):
            other = i + 1 if i % 2 == 0 else i - 1
            q[i] = _hold_inflow(x, i // 2, prm) - q[other]
            if i < 2:
                slide_a = True
            else:
                slide_b = True
    return slide_a, slide_b


@_jit
def _frozen_rhs(x: np.ndarray, open_: np.ndarray, reg: np.ndarray, direction: int,
                f_ext: float, prm: np.ndarray, dx: np.ndarray, q: np.ndarray) -> None:
    y = x[X_Y]
    v = x[X_YDOT]
    pa = x[X_PA]
    pb = x[X_PB]
    slide_a, slide_b = _chamber_inflows(x, open_, reg, prm, q)
    dpa, dpb = pressure_rates(y, v, pa, pb, q[0] + q[1], q[2] + q[3], prm)
    dx[X_PA] = 0.0 if slide_a else dpa
    dx[X_PB] = 0.0 if slide_b else dpb
    if direction == 0:
        dx[X_Y] = 0.0
        dx[X_YDOT] = 0.0
    else:
        f_applied = pa * prm[P_AREA_A] - pb * prm[P_AREA_B] + f_ext
        dx[X_Y] = v
        dx[X_YDOT] = (f_applied - sliding_friction(v, direction, prm)) / prm[P_MASS]


@_jit
def _rk4(x: np.ndarray, open_: np.ndarray, reg: np.ndarray, direction: int, f_ext: float,
         prm: np.ndarray, h: float, work: np.ndarray, q: np.ndarray) -> None:
    """Classical Runge-Kutta step of size ``h`` in place, regimes frozen."""
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    xs = work[4]
    _frozen_rhs(x, open_, reg, direction, f_ext, prm, k1, q)
    for i in range(N_STATE):
        xs[i] = x[i] + 0.5 * h * k1[i]
    _frozen_rhs(xs, open_, reg, direction, f_ext, prm, k2, q)
    for i in range(N_STATE):
        xs[i] = x[i] + 0.5 * h * k2[i]
    _frozen_rhs(xs, open_, reg, direction, f_ext, prm, k3, q)
    for i in range(N_STATE):
        xs[i] = x[i] + h * k3[i]
    _frozen_rhs(xs, open_, reg, direction, f_ext, prm, k4, q)
    for i in range(N_STATE):
        x[i] = x[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@_jit
def motion_direction(x: np.ndarray, f_ext: float, prm: np.ndarray) -> int:
    """Friction regime at state ``x``: sign of the velocity, or at rest 0 while the
    applied force stays in the static band, else the breakaway direction."""
    v = x[X_YDOT]
    if v > 0.0:
        return 1
    if v < 0.0:
        return -1
    f_applied = x[X_PA] * prm[P_AREA_A] - x[X_PB] * prm[P_AREA_B] + f_ext
    lo, hi = static_band(x[X_Y], prm)
    if f_applied >= hi:
        return 1
    if f_applied <= lo:
        return -1
    return 0


@_jit
def _f_applied(x: np.ndarray, f_ext: float, prm: np.ndarray) -> float:
    return x[X_PA] * prm[P_AREA_A] - x[X_PB] * prm[P_AREA_B] + f_ext


@_jit
def _slide_margin(x: np.ndarray, valve: int, reg: np.ndarray, open_: np.ndarray,
                  prm: np.ndarray) -> tuple:
    """For a sliding valve: (need - q_above, q_below - need); both > 0 while sliding."""
    p = x[X_PA] if valve < 2 else x[X_PB]
    side = -1 if reg[valve] == REGIME_SLIDE_LOW else 1
    other = valve + 1 if valve % 2 == 0 else valve - 1
    q_other = _inflow(other, p, reg[other], prm) if open_[other] != 0.0 else 0.0
    need = _hold_inflow(x, valve // 2, prm) - q_other
    below = REGIME_LOW if side < 0 else REGIME_MID
    above = REGIME_MID if side < 0 else REGIME_HIGH
    return need - _inflow(valve, p, above, prm), _inflow(valve, p, below, prm) - need


@_jit
def _substep(x: np.ndarray, open_: np.ndarray, f_ext: float, prm: np.ndarray, h: float,
             work: np.ndarray, reg: np.ndarray, reg_end: np.ndarray, x0: np.ndarray,
             q: np.ndarray) -> None:
    """Advance ``x`` by ``h`` with located regime switches (see the section comment)."""
    for i in range(N_STATE):
        x0[i] = x[i]
    _regimes(x, open_, prm, reg)
    direction = motion_direction(x, f_ext, prm)
    _rk4(x, open_, reg, direction, f_ext, prm, h, work, q)

    # --- find the earliest regime switch inside the step -------------------
    theta = 2.0
    kind = -1  # 0..3 valve branch, 4 velocity zero, 5 breakaway, 6 end stop
    exit_above = False
    kind_to = REGIME_MID  # for a branch crossing: the branch at the end of the step
    for i in range(N_VALVES):
        if open_[i] == 0.0:
            continue
        p_start = x0[X_PA] if i < 2 else x0[X_PB]
        p_end = x[X_PA] if i < 2 else x[X_PB]
        if reg[i] == REGIME_SLIDE_LOW or reg[i] == REGIME_SLIDE_HIGH:
            a0, b0 = _slide_margin(x0, i, reg, open_, prm)
            a1, b1 = _slide_margin(x, i, reg, open_, prm)
            if a1 <= 0.0 and a0 != a1:
                th = a0 / (a0 - a1)
                if th < theta:
                    theta = th
                    kind = i
                    exit_above = True
            if b1 <= 0.0 and b0 != b1:
                th = b0 / (b0 - b1)
                if th < theta:
                    theta = th
                    kind = i
                    exit_above = False
            continue
        r_end = _plain_regime(i, p_end, prm)
        if r_end != reg[i] and p_end != p_start:
            side = -1 if (reg[i] == REGIME_LOW or r_end == REGIME_LOW) else 1
            th = (_boundary(i, side, prm) - p_start) / (p_end - p_start)
            if th < theta:
                theta = th
                kind = i
                kind_to = r_end
    v0 = x0[X_YDOT]
    v1 = x[X_YDOT]
    if direction != 0 and (v1 == 0.0 or (v1 > 0.0) != (direction > 0)):
        th = v0 / (v0 - v1) if v0 != v1 else 0.0
        if th < theta:
            theta = th
            kind = 4
    elif direction == 0:
        f0 = _f_applied(x0, f_ext, prm)
        f1 = _f_applied(x, f_ext, prm)
        lo, hi = static_band(x[X_Y], prm)
        if (f1 >= hi or f1 <= lo) and f1 != f0:
            thr = hi if f1 >= hi else lo
            th = (thr - f0) / (f1 - f0)
            if th < theta:
                theta = th
                kind = 5
    stroke = prm[P_STROKE]
    if x[X_Y] < 0.0 or x[X_Y] > stroke:
        y0 = x0[X_Y]
        wall = 0.0 if x[X_Y] < 0.0 else stroke
        th = (wall - y0) / (x[X_Y] - y0)
        if th < theta:
            theta = th
            kind = 6
    if kind < 0:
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
        _rk4(x, open_, reg, direction, f_ext, prm, h1, work, q)
    new_direction = direction
    if kind < 4:
        if reg[kind] == REGIME_SLIDE_LOW or reg[kind] == REGIME_SLIDE_HIGH:
            side = -1 if reg[kind] == REGIME_SLIDE_LOW else 1
            if exit_above:
                reg[kind] = REGIME_MID if side < 0 else REGIME_HIGH
            else:
                reg[kind] = REGIME_LOW if side < 0 else REGIME_MID
        else:
            r_to = kind_to
            r_from = reg[kind]
            # put the pressure exactly on the boundary and let _regimes decide
            # between crossing and sliding
            side = -1 if (r_from == REGIME_LOW or r_to == REGIME_LOW) else 1
            x[X_PA if kind < 2 else X_PB] = _boundary(kind, side, prm)
            _regimes(x, open_, prm, reg_end)
            for i in range(N_VALVES):
                if i // 2 == kind // 2:
                    reg[i] = reg_end[i]
            if reg[kind] == r_from:  # numerically ambiguous: take the far side
                reg[kind] = r_to
        new_direction = motion_direction(x, f_ext, prm) if x[X_YDOT] == 0.0 else direction
    elif kind == 4:
        f_applied = _f_applied(x, f_ext, prm)
        lo, hi = static_band(x[X_Y], prm)
        x[X_YDOT] = 0.0
        if lo < f_applied < hi:
            new_direction = 0
        else:
            new_direction = 1 if f_applied >= hi else -1
    elif kind == 5:
        x[X_YDOT] = 0.0
        new_direction = 1 if _f_applied(x, f_ext, prm) > 0.0 else -1
    else:  # end stop: inelastic contact
        x[X_Y] = 0.0 if x[X_Y] < 0.5 * stroke else stroke
        x[X_YDOT] = 0.0
        new_direction = motion_direction(x, f_ext, prm)
    h2 = h - h1
    if h2 > 0.0:
        _rk4(x, open_, reg, new_direction, f_ext, prm, h2, work, q)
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


@_jit
def _flows_and_forces(x: np.ndarray, open_: np.ndarray, f_ext: float, prm: np.ndarray,
                      aux: np.ndarray, reg: np.ndarray, q: np.ndarray) -> None:
    _regimes(x, open_, prm, reg)
    _chamber_inflows(x, open_, reg, prm, q)
    for i in range(N_VALVES):
        aux[AUX_OPEN_1 + i] = open_[i]
    aux[AUX_MDOT_1] = q[0]
    aux[AUX_MDOT_2] = -q[1]
    aux[AUX_MDOT_3] = q[2]
    aux[AUX_MDOT_4] = -q[3]
    f_p = x[X_PA] * prm[P_AREA_A] - x[X_PB] * prm[P_AREA_B]
    aux[AUX_F_PNEUMATIC] = f_p
    aux[AUX_F_FRICTION] = friction_force(x[X_YDOT], f_p + f_ext, prm)


@_jit
def flows_and_forces(x: np.ndarray, open_: np.ndarray, f_ext: float, prm: np.ndarray,
                     aux: np.ndarray) -> None:
    """Fill ``aux`` (``AUX_*``) at state ``x``: valve states, flows (sliding modes
    included), friction and pneumatic force."""
    _flows_and_forces(x, open_, f_ext, prm, aux, np.empty(N_VALVES, dtype=np.int64),
                      np.empty(N_VALVES))


# ============================================================================
# Valve delays: command history
# ============================================================================
@_jit
def init_history(hist_t: np.ndarray, hist_v: np.ndarray, hist_n: np.ndarray) -> None:
    """Reset the command history: every valve de-energized since the beginning of time."""
    for i in range(N_VALVES):
        hist_t[i, 0] = _NEG_INF_TIME
        hist_v[i, 0] = 0
        hist_n[i] = 1


@_jit
def push_commands(hist_t: np.ndarray, hist_v: np.ndarray, hist_n: np.ndarray, t: float,
                  cmd: np.ndarray, tau_max: float) -> int:
    """Record the valve commands ``cmd`` (0/1 each) applied from time ``t`` on.

    Only changes are stored. Events that can no longer be looked up (superseded
    before ``t - tau_max``, the oldest time a delay query can reach) are dropped.
    All or nothing: if any valve's history is full, no command is recorded.
    Returns ``OK`` or ``ERR_HISTORY_FULL``.
    """
    oldest = t - tau_max
    full = False
    for i in range(N_VALVES):
        n = hist_n[i]
        # drop events superseded before the oldest query time (no change of meaning)
        drop = 0
        while drop + 1 < n and hist_t[i, drop + 1] <= oldest:
            drop += 1
        if drop > 0:
            for j in range(n - drop):
                hist_t[i, j] = hist_t[i, j + drop]
                hist_v[i, j] = hist_v[i, j + drop]
            n -= drop
            hist_n[i] = n
        c = 1 if cmd[i] != 0 else 0
        if hist_v[i, n - 1] != c and n >= hist_t.shape[1]:
            full = True
    if full:
        return ERR_HISTORY_FULL
    for i in range(N_VALVES):
        n = hist_n[i]
        c = 1 if cmd[i] != 0 else 0
        if hist_v[i, n - 1] != c:
            hist_t[i, n] = t
            hist_v[i, n] = c
            hist_n[i] = n + 1
    return OK


@_jit
def commanded_at(hist_t: np.ndarray, hist_v: np.ndarray, hist_n: np.ndarray, i: int,
                 s: float) -> int:
    """The command of valve ``i`` in force at time ``s`` (0 or 1)."""
    for j in range(hist_n[i] - 1, -1, -1):
        if hist_t[i, j] <= s:
            return hist_v[i, j]
    return hist_v[i, 0]


@_jit
def valve_flowing(hist_t: np.ndarray, hist_v: np.ndarray, hist_n: np.ndarray, i: int,
                  s: float, tau_open: float, tau_close: float) -> float:
    """1.0 if valve ``i`` flows at time ``s``, else 0.0 (the delays of (12)-(15)).

    A valve flows at ``s`` iff it was commanded on both at ``s - tau_open`` and at
    ``s - tau_close``: it opens ``tau_open`` after an energize command and closes
    ``tau_close`` after a de-energize command, and a pulse shorter than
    ``tau_open - tau_close`` never opens it.
    """
    if commanded_at(hist_t, hist_v, hist_n, i, s - tau_open) == 0:
        return 0.0
    if commanded_at(hist_t, hist_v, hist_n, i, s - tau_close) == 0:
        return 0.0
    return 1.0


# ============================================================================
# One communication step
# ============================================================================
@_jit
def max_speed(prm: np.ndarray) -> float:
    """m/s; the speed of sound sqrt(gamma R T) of the plant's gas, the bound on |ydot|.

    Air pushing the piston cannot move it faster than the gas itself expands.
    """
    return math.sqrt(prm[P_GAMMA] * prm[P_GAS_CONSTANT] * prm[P_TEMPERATURE])


@_jit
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


@_jit
def substeps_needed(t0: float, step: float, prm: np.ndarray) -> float:
    """Upper bound of the RK4 sub-steps :func:`advance` takes for one ``step`` (s).

    Each valve event inside the step can add one sub-step to the pieces' count.
    """
    return math.ceil(step / prm[P_SUBSTEP]) + 2.0 * N_VALVES * HISTORY_LEN


@_jit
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
            _substep(x, open_, f_ext, prm, h, rk, reg, reg_end, x0, q)

    for i in range(N_STATE):
        if not math.isfinite(x[i]):
            return ERR_NONFINITE
    if not state_is_physical(x, prm):
        return ERR_PHYSICS

    # outputs at the end of the step, with the valve states of the last piece
    _flows_and_forces(x, open_, f_ext, prm, aux, reg_end, q)
    return OK


@_jit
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


@_jit
def new_workspace() -> tuple:
    """Scratch arrays for :func:`advance`: ``(work, iwork)``; allocate once per plant."""
    work = np.zeros((W_BREAKPOINTS + 1, _N_BREAKPOINTS))
    iwork = np.zeros((2, N_VALVES), dtype=np.int64)
    return work, iwork


@_jit
def new_history() -> tuple:
    """An empty valve command history ``(hist_t, hist_v, hist_n)``."""
    hist_t = np.empty((N_VALVES, HISTORY_LEN))
    hist_v = np.empty((N_VALVES, HISTORY_LEN), dtype=np.int64)
    hist_n = np.empty(N_VALVES, dtype=np.int64)
    init_history(hist_t, hist_v, hist_n)
    return hist_t, hist_v, hist_n


@_jit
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
