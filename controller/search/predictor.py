"""The DVMPC prediction model: Algorithm 1 of the paper, compiled.

Explicit Euler at ``Ts`` from the sensed position and pressures and a
backward-difference velocity, on the plant's own right-hand side
(:func:`euler_step`): :func:`plant_fmu.flow.chamber_inflows` for (10)-(17),
:func:`plant_fmu.dynamics.pressure_rates` for (8)-(9) and
:func:`plant_fmu.dynamics.acceleration_in_regime` for (18)-(19), the functions the
plant's integrator (:mod:`plant_fmu.integrator`) calls with its frozen regimes. The
predictor passes the regimes the state is in (:func:`plant_fmu.flow.plain_regimes`,
:func:`plant_fmu.friction.friction_regime`). ``prm`` is the plant core's parameter
vector with the controller's model mass.

Two additions to Algorithm 1, both needed because Euler steps a discontinuous
friction law (docs/controllers.md):

* stiction: when an Euler step would carry the velocity through zero while the
  pneumatic force lies inside the static band ``(-F_s,n, F_s,p)`` of (19), the
  velocity is set to exactly 0 (then (19)'s static branches hold the piston);
  otherwise Euler chatters around v = 0 with +-M^-1 F_c Ts;
* end stops: the predicted position is clipped to ``[0, L]``.

Valve delays, (12)-(15) discretised at Ts: with ``n_open = tau_open / Ts`` and
``n_close = tau_close / Ts`` (rounded), valve i flows during prediction step p
(from ``t_k + p Ts`` to ``t_k + (p+1) Ts``) iff it was commanded on both at step
``p - n_open`` and at step ``p - n_close`` (:func:`flowing`). Negative steps are the
commands already sent (``past``), so during the first ``n_open`` steps the valves
follow what was sent before ``t_k``; this is the same rule the plant core applies.
"""

from __future__ import annotations

import numpy as np

from controller.search._stamp import search_files as _search_files
from plant_fmu import dynamics, flow, friction, layout
from plant_fmu.jit import jit as _jit
from plant_fmu.jit import jit_inline as _jit_inline
from plant_fmu.jit import stamp_with_physics

# before any function is compiled: the search's compiled code inlines and calls across
# its modules, so each is stamped with all of them (and the physics)
stamp_with_physics(__file__, *_search_files(__file__))

P_FLOOR = 1.0  # Pa; keeps an Euler-predicted pressure positive
_P_FLOOR = P_FLOOR
#: m/s; predicted speeds are clamped to this. It does not bind for the Table 1 plant
#: (the Section 4 runs peak at 1.05 m/s; mode 1 over the whole stroke reaches 1.23 m/s
#: at 2.14 kg and 1.55 m/s at 0.95 kg) but makes |y_j - y_P| <= V_CAP (j - P) Ts hold
#: by construction, which the SDFS uses as an exact lower bound on the rest of the
#: horizon.
V_CAP = 2.0


@_jit_inline
def euler_step(y: float, v: float, pa: float, pb: float, o1: float, o2: float, o3: float,
               o4: float, prm: np.ndarray, ts: float) -> tuple:
    """One step of Algorithm 1 (steps 3-8): Euler at ``ts`` with valves ``o1..o4``.

    Returns the predicted ``(y, ydot, pa, pb)`` one sample later (m, m/s, Pa, Pa).
    """
    # the plant's own right-hand side, on the regimes the state is in; inline="always"
    # (plant_fmu.jit.jit_inline) but for Newton's law (see plant_fmu.dynamics): as
    # separate calls the reference counting of prm cost about 40 % of a solve
    mdot_a, mdot_b = flow.plain_chamber_inflows(pa, pb, o1, o2, o3, o4, prm)  # (10)-(17)
    dpa, dpb = dynamics.pressure_rates(y, v, pa, pb, mdot_a, mdot_b, prm)  # (8)-(9)
    a = dynamics.acceleration(y, v, pa, pb, 0.0, prm)  # (18)-(19)
    y1 = y + ts * v
    v1 = v + ts * a
    if v != 0.0 and (v1 == 0.0 or (v1 > 0.0) != (v > 0.0)):
        f_p = dynamics.pneumatic_force(pa, pb, prm)
        lo, hi = friction.static_band(y, prm)
        if lo < f_p < hi:
            v1 = 0.0
    if v1 > V_CAP:
        v1 = V_CAP
    elif v1 < -V_CAP:
        v1 = -V_CAP
    stroke = prm[layout.P_STROKE]
    if y1 <= 0.0:
        y1 = 0.0
        if v1 < 0.0:
            v1 = 0.0
    elif y1 >= stroke:
        y1 = stroke
        if v1 > 0.0:
            v1 = 0.0
    pa1 = pa + ts * dpa
    pb1 = pb + ts * dpb
    ps = prm[layout.P_SUPPLY]
    if pa1 < _P_FLOOR:
        pa1 = _P_FLOOR
    elif pa1 > ps:  # an Euler overshoot; (16) would push it back below P_s
        pa1 = ps
    if pb1 < _P_FLOOR:
        pb1 = _P_FLOOR
    elif pb1 > ps:
        pb1 = ps
    return y1, v1, pa1, pb1


@_jit
def flowing(cmdbuf: np.ndarray, h: int, p: int, i: int, n_open: int, n_close: int) -> float:
    if cmdbuf[h + p - n_open, i] != 0.0 and cmdbuf[h + p - n_close, i] != 0.0:
        return 1.0
    return 0.0


@_jit
def lyapunov(y: float, v: float, yd: float, vd: float, d: float) -> float:
    """V = (y_d - y)^2 + d (dy_d - dy)^2 of (38), in mm^2 (d in s^2)."""
    e = (yd - y) * 1000.0
    ed = (vd - v) * 1000.0
    return e * e + d * ed * ed


@_jit_inline
def fill_block(cmdbuf: np.ndarray, h: int, p0: int, nd: int, modes: np.ndarray, c: int) -> None:
    for s in range(nd):
        for i in range(4):
            cmdbuf[h + p0 + s, i] = modes[c, i]


@_jit_inline
def lag_flows(cmdbuf: np.ndarray, h: int, p0: int, lag: int, n_open: int, n_close: int,
               modes: np.ndarray, lagbuf: np.ndarray) -> None:
    """Valve flowing states of every child for the first ``lag`` steps of a block.

    While ``p - n_open`` or ``p - n_close`` reaches back before the block, the valves
    follow the parent chain or the commands already sent; afterwards a child's valves
    follow its own mode.
    """
    m_count = modes.shape[0]
    for s in range(lag):
        qo = p0 + s - n_open
        qc = p0 + s - n_close
        for i in range(4):
            po = cmdbuf[h + qo, i] if qo < p0 else -1.0
            pc = cmdbuf[h + qc, i] if qc < p0 else -1.0
            for c in range(m_count):
                a = po if po >= 0.0 else modes[c, i]
                b = pc if pc >= 0.0 else modes[c, i]
                lagbuf[c, s, i] = 1.0 if (a != 0.0 and b != 0.0) else 0.0
