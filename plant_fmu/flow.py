"""Valve flow laws, eqs. (12)-(17), and the net inflow of each chamber, (10)-(11).

Each valve's flow law has three branches: a smooth middle (subsonic) branch and a
choked branch on each side. The plant's integrator freezes the branch over a sub-step
and locates the switch (:mod:`plant_fmu.integrator`), because Table 1's coefficients
make the flow jump by an order of magnitude at the choked/subsonic boundary
(docs/plant.md); the controllers' predictor takes the branch the pressure is on
(:func:`plain_regime`). Both get the flows from :func:`chamber_inflows`.

SI units: Pa absolute, kg/s.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import jit, jit_inline
from .layout import P_ATM, P_C_CHOKED, P_C_DIS, P_C_FILL, P_CRITICAL_RATIO, P_SUPPLY

__all__ = [
    "REGIME_HIGH",
    "REGIME_LOW",
    "REGIME_MID",
    "chamber_inflows",
    "choke_regime",
    "choked_inflow",
    "dis_branch",
    "fill_branch",
    "lambda_dis",
    "lambda_fill",
    "plain_chamber_inflows",
    "plain_regime",
    "plain_regimes",
    "regime_boundary",
    "reservoir",
    "valve_inflow",
    "valve_inflows",
    "valve_mass_flows",
]

REGIME_LOW = -1  # choked, chamber pressure on the low side
REGIME_MID = 0  # subsonic
REGIME_HIGH = 1  # choked, chamber pressure on the high side


@jit
def choke_regime(p: float, p_reservoir: float, ratio: float) -> int:
    """Branch of (16) or (17) for chamber pressure ``p`` against the reservoir the
    valve connects it to (the supply for a fill valve, the atmosphere for an exhaust
    valve): REGIME_LOW (choked, the chamber far below the reservoir), REGIME_HIGH
    (choked, far above it) or REGIME_MID (subsonic). The boundaries are
    :func:`regime_boundary`."""
    if p < ratio * p_reservoir:
        return REGIME_LOW
    if p_reservoir < ratio * p:
        return REGIME_HIGH
    return REGIME_MID


@jit_inline
def is_choked(regime: int) -> bool:
    """Whether ``regime`` is one of the two choked branches."""
    low = regime == REGIME_LOW
    return low or regime == REGIME_HIGH


@jit_inline
def choked_inflow(p: float, regime: int, p_reservoir: float, c_choked: float) -> float:
    """Choked flow into the chamber (kg/s) on branch REGIME_LOW or REGIME_HIGH:
    ``c_choked`` times the upstream pressure, the reservoir's on the low side (air
    flows in) and the chamber's on the high side (air flows out). Any other branch
    (a subsonic or sliding one) is the caller's."""
    if regime == REGIME_LOW:
        return c_choked * p_reservoir
    return -c_choked * p


@jit
def fill_branch(p: float, regime: int, p_supply: float, c_fill: float, c_choked: float) -> float:
    """Eq. (16) evaluated on a given branch (defined for any ``p``)."""
    if is_choked(regime):
        return choked_inflow(p, regime, p_supply, c_choked)
    d = p_supply - p
    if d >= 0.0:
        return c_fill * math.sqrt(d)
    return -c_fill * math.sqrt(-d)


@jit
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
    return fill_branch(p, choke_regime(p, p_supply, ratio), p_supply, c_fill, c_choked)


@jit
def dis_branch(p: float, regime: int, p_atm: float, c_dis: float, c_choked: float) -> float:
    """Eq. (17) evaluated on a given branch (defined for any ``p``)."""
    if is_choked(regime):
        return -choked_inflow(p, regime, p_atm, c_choked)
    return c_dis * (p - p_atm)


@jit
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
    return dis_branch(p, choke_regime(p, p_atm, ratio), p_atm, c_dis, c_choked)


# --- per valve: V1, V3 fill (even index), V2, V4 exhaust (odd index) ---------
@jit_inline
def reservoir(valve: int, prm: np.ndarray) -> float:
    """The pressure (Pa) valve ``valve`` connects its chamber to: the supply for a fill
    valve, the atmosphere for an exhaust valve."""
    return prm[P_SUPPLY] if valve % 2 == 0 else prm[P_ATM]


@jit_inline
def plain_regime(valve: int, p: float, prm: np.ndarray) -> int:
    """The branch of valve ``valve``'s law, (16) or (17), at chamber pressure ``p``."""
    return choke_regime(p, reservoir(valve, prm), prm[P_CRITICAL_RATIO])


@jit_inline
def regime_boundary(valve: int, side: int, prm: np.ndarray) -> float:
    """Pressure of the LOW|MID (``side < 0``) or MID|HIGH (``side > 0``) boundary."""
    r = prm[P_CRITICAL_RATIO]
    ref = reservoir(valve, prm)
    return r * ref if side < 0 else ref / r


@jit_inline
def valve_inflow(valve: int, p: float, regime: int, prm: np.ndarray) -> float:
    """Valve ``valve``'s contribution to its chamber's net inflow (kg/s) on a branch:
    (16) for a fill valve, minus (17) for an exhaust valve."""
    if valve % 2 == 0:
        return fill_branch(p, regime, prm[P_SUPPLY], prm[P_C_FILL], prm[P_C_CHOKED])
    return -dis_branch(p, regime, prm[P_ATM], prm[P_C_DIS], prm[P_C_CHOKED])


@jit_inline
def valve_inflows(pa: float, pb: float, o1: float, o2: float, o3: float, o4: float, r1: int,
                  r2: int, r3: int, r4: int, prm: np.ndarray) -> tuple:
    """Each valve's contribution to its chamber's inflow (kg/s), eqs. (12)-(17).

    ``o1..o4`` are 1.0 for a valve that flows (after its delays), 0.0 for one that
    does not; ``r1..r4`` the branch of each valve's law. Returns ``(q1, q2, q3, q4)``,
    each positive into the chamber (so ``q2``, ``q4`` are minus the exhaust flows),
    from the same branch laws as :func:`valve_inflow`.
    """
    ps = prm[P_SUPPLY]
    p0 = prm[P_ATM]
    cf = prm[P_C_FILL]
    cd = prm[P_C_DIS]
    cc = prm[P_C_CHOKED]
    q1 = fill_branch(pa, r1, ps, cf, cc) if o1 != 0.0 else 0.0
    q2 = -dis_branch(pa, r2, p0, cd, cc) if o2 != 0.0 else 0.0
    q3 = fill_branch(pb, r3, ps, cf, cc) if o3 != 0.0 else 0.0
    q4 = -dis_branch(pb, r4, p0, cd, cc) if o4 != 0.0 else 0.0
    return q1, q2, q3, q4


@jit_inline
def chamber_inflows(pa: float, pb: float, o1: float, o2: float, o3: float, o4: float,
                    r1: int, r2: int, r3: int, r4: int, prm: np.ndarray) -> tuple:
    """Net mass flow into chambers A and B (kg/s), eqs. (10)-(11) with (12)-(17).

    ``mdot_a = m1 - m2``, ``mdot_b = m3 - m4`` with each open valve's law on the given
    branch (see :func:`valve_inflows`). The plant's integrator passes its frozen
    branches; the predictor passes :func:`plain_regimes`.
    """
    q1, q2, q3, q4 = valve_inflows(pa, pb, o1, o2, o3, o4, r1, r2, r3, r4, prm)
    return q1 + q2, q3 + q4


@jit_inline
def plain_regimes(pa: float, pb: float, prm: np.ndarray) -> tuple:
    """The branch each valve's law is on at chamber pressures ``pa``, ``pb``:
    ``(r1, r2, r3, r4)`` for V1 (fill A), V2 (exhaust A), V3 (fill B), V4 (exhaust B)."""
    ps = prm[P_SUPPLY]
    p0 = prm[P_ATM]
    r = prm[P_CRITICAL_RATIO]
    return (choke_regime(pa, ps, r), choke_regime(pa, p0, r), choke_regime(pb, ps, r),
            choke_regime(pb, p0, r))


@jit_inline
def plain_chamber_inflows(pa: float, pb: float, o1: float, o2: float, o3: float, o4: float,
                          prm: np.ndarray) -> tuple:
    """:func:`chamber_inflows` with every valve on the branch its pressure is on."""
    r1, r2, r3, r4 = plain_regimes(pa, pb, prm)
    return chamber_inflows(pa, pb, o1, o2, o3, o4, r1, r2, r3, r4, prm)


@jit_inline
def valve_mass_flows(pa: float, pb: float, open1: float, open2: float, open3: float,
                     open4: float, prm: np.ndarray) -> tuple:
    """Mass flows through the four valves, eqs. (12)-(15), on their plain branches.

    ``open1..open4`` are 1.0 for a valve that flows (after its delays) and 0.0 for
    one that does not. V1 fills A, V2 exhausts A, V3 fills B, V4 exhausts B.
    Returns ``(m1, m2, m3, m4)`` in kg/s, each positive in its valve's nominal
    direction (m1, m3 into the chamber; m2, m4 out of it).
    """
    r1, r2, r3, r4 = plain_regimes(pa, pb, prm)
    q1, q2, q3, q4 = valve_inflows(pa, pb, open1, open2, open3, open4, r1, r2, r3, r4, prm)
    return q1, -q2, q3, -q4
