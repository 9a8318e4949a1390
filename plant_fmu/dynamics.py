"""Adiabatic chambers, eqs. (2)-(11), and Newton's law, eq. (18).

The right-hand side of the plant, shared by the plant's integrator
(:mod:`plant_fmu.integrator`, regimes frozen over a sub-step) and by the controllers'
Euler predictor (:mod:`controller.search`, regimes taken from the state):

* :func:`pressure_rates` (8)-(9) with the net inflows of
  :func:`plant_fmu.flow.chamber_inflows` (10)-(17);
* :func:`acceleration_in_regime` (18) with the friction (19) of a given regime.

SI units: Pa absolute, m, m^3, kg, s, K, N, kg/s.
"""

from __future__ import annotations

import numpy as np

from .friction import friction_regime, sliding_friction
from .jit import jit, jit_inline
from .layout import (
    P_AREA_A,
    P_AREA_B,
    P_DEAD_VOLUME_A,
    P_DEAD_VOLUME_B,
    P_GAMMA,
    P_GAS_CONSTANT,
    P_MASS,
    P_STROKE,
    P_TEMPERATURE,
)

__all__ = [
    "acceleration",
    "acceleration_in_regime",
    "applied_force",
    "chamber_volumes",
    "hold_inflow",
    "pneumatic_force",
    "pressure_rates",
]


@jit_inline
def chamber_volumes(y: float, prm: np.ndarray) -> tuple:
    """Chamber volumes (m^3), eqs. (4)-(5) plus a dead volume on each side.

    The paper's ``V_a = A_a y`` and ``V_b = A_b (L - y)`` vanish at the stroke ends;
    the dead volumes (ports, end caps, tubing) keep them positive.
    """
    va = prm[P_DEAD_VOLUME_A] + prm[P_AREA_A] * y
    vb = prm[P_DEAD_VOLUME_B] + prm[P_AREA_B] * (prm[P_STROKE] - y)
    return va, vb


@jit_inline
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


@jit_inline
def hold_inflow(chamber: int, ydot: float, p: float, prm: np.ndarray) -> float:
    """Net inflow (kg/s) that keeps chamber ``chamber``'s (0: A, 1: B) pressure ``p``
    constant while the piston moves at ``ydot``, from (8)-(9)."""
    rt = prm[P_GAS_CONSTANT] * prm[P_TEMPERATURE]
    if chamber == 0:
        return prm[P_AREA_A] * ydot * p / rt
    return -prm[P_AREA_B] * ydot * p / rt


@jit_inline
def pneumatic_force(pa: float, pb: float, prm: np.ndarray) -> float:
    """The pneumatic force F_p = P_a A_a - P_b A_b (N) of (18)."""
    return pa * prm[P_AREA_A] - pb * prm[P_AREA_B]


@jit_inline
def applied_force(pa: float, pb: float, f_ext: float, prm: np.ndarray) -> float:
    """The force the friction resists, F_p + F_ext (N), as (18)-(19) use it."""
    return pneumatic_force(pa, pb, prm) + f_ext


# Not inlined: the predictor steps three Euler chains side by side (controller.search.predictor),
# and this friction law inlined into each made a DVMPC2 solve twice as slow.
@jit
def acceleration_in_regime(ydot: float, f_applied: float, direction: int,
                           prm: np.ndarray) -> float:
    """Newton's law, eq. (18): ``M yddot = F_p + F_ext - F_f`` in friction regime
    ``direction`` (m/s^2).

    ``direction`` +1 or -1: sliding, F_f from the sliding branches of (19); 0: stuck,
    the static friction balances ``f_applied`` and the piston does not accelerate.
    """
    if direction == 0:
        return 0.0
    return (f_applied - sliding_friction(ydot, direction, prm)) / prm[P_MASS]


@jit_inline
def acceleration(y: float, ydot: float, pa: float, pb: float, f_ext: float,
                 prm: np.ndarray) -> float:
    """Piston acceleration (m/s^2) at a state, eqs. (18)-(19), with end stops.

    :func:`acceleration_in_regime` in the friction regime of the state
    (:func:`plant_fmu.friction.friction_regime`). At a stroke end (an end stop, not in
    the paper) the stop supplies whatever reaction keeps the piston from moving
    further out; the plant's integrator handles that as a located event instead.
    """
    f_applied = applied_force(pa, pb, f_ext, prm)
    a = acceleration_in_regime(ydot, f_applied, friction_regime(y, ydot, f_applied, prm), prm)
    if y <= 0.0 and ydot <= 0.0 and a < 0.0:
        return 0.0
    if y >= prm[P_STROKE] and ydot >= 0.0 and a > 0.0:
        return 0.0
    return a
