"""Stribeck friction with stiction, eq. (19), and its regimes.

The friction regime (``direction``) is +1 sliding up, -1 sliding down, 0 at rest
(stuck). The plant's integrator freezes it over a sub-step and locates its switches;
the controllers' predictor takes it from the state (:func:`friction_regime`). Both
evaluate Newton's law in that regime with :func:`plant_fmu.dynamics.acceleration_in_regime`.

SI units: N, m, m/s.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import jit, jit_inline
from .layout import (
    P_CV_NEG,
    P_CV_POS,
    P_FC_NEG,
    P_FC_POS,
    P_FS_NEG,
    P_FS_POS,
    P_STROKE,
    P_VS_NEG,
    P_VS_POS,
)

__all__ = [
    "friction_force",
    "friction_regime",
    "sliding_friction",
    "static_band",
]


@jit_inline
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


@jit_inline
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


@jit_inline
def friction_regime(y: float, ydot: float, f_applied: float, prm: np.ndarray) -> int:
    """Friction regime at a state: the sign of the velocity, or at rest 0 while the
    applied force ``F_p + F_ext`` stays in the static band, else the breakaway
    direction (the last four cases of (19))."""
    if ydot > 0.0:
        return 1
    if ydot < 0.0:
        return -1
    lo, hi = static_band(y, prm)
    if f_applied >= hi:
        return 1
    if f_applied <= lo:
        return -1
    return 0


@jit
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
