"""Lower bounds for the DVMPC search: where the predictor can be from a node.

The sorted depth-first search (:mod:`controller.search.sdfs`) cuts a child when its
partial cost plus a lower bound on the tracking terms of the rest of the horizon
reaches the incumbent, and proves a subtree holds no leaf that satisfies (38) when its
reachable end positions lie at least ``sqrt(V_thr)`` from ``y_d(t_k + Np Ts)``. Both
come from where the predictor (:func:`controller.search.predictor.euler_step`) can be
under *any* valve commands. Two bounds, in this module:

* the extreme speed profiles (:func:`tail_bound`, :func:`reach_interval`): per-sample
  acceleration bounds from (18)-(19) (:func:`accel_bounds`), clipped to a tube's
  positions and the end stops;
* the reach tube (:func:`root_tube`, :func:`tube_bound`): interval arithmetic on the
  predictor's own Euler step. A box ``[y] x [ydot] x [P_a] x [P_b]`` is advanced one
  sample at a time to a box that holds every successor of every point of it, for every
  valve state.

Why a box on the pressures and not only on the speed: with Table 1's valve
coefficients a chamber fills fast only while the flow is choked (below ``0.53 P_s``,
eq. (16)); above that the subsonic fill ``c_fill sqrt(P_s - P)`` is about 17 times
slower, and the exhaust's time constant is 50-200 ms. Over a 128 ms horizon the
chamber pressures, and so the force, stay far from the extremes ``P_s A`` that a
speed-only bound has to assume. Measured on the Section 4 grid's states, the box's
end-of-horizon position interval is 2.7 times as wide as the true reach of all 7^4
sequences (median; 3.0 at most), the speed-only bound's 5.5 times
(``python benchmarks/tube_width.py``).

Each box bound follows the mixed-monotone rule: a successor coordinate is increasing in
its own coordinate (between the known jumps of the flow laws, where the box is also
evaluated), so its supremum over the box is taken at the box's upper end of that
coordinate (or at a jump's left limit) with the other coordinates at their worst.
:func:`tube_sound` checks the conditions that make this hold for a parameter set (the
Table 1 plant meets them with a wide margin); where they fail the search falls back to
the speed profiles alone.

The speed profiles compile with IEEE semantics (:mod:`plant_fmu.jit`); the box
arithmetic with the relaxed flags of :data:`_FASTMATH` (``_box_jit``).

SI units: m, m/s, Pa absolute.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from controller.search._stamp import search_files as _search_files
from plant_fmu import layout
from plant_fmu.jit import jit as _jit
from plant_fmu.jit import jit_inline as _jit_inline
from plant_fmu.jit import stamp_with_physics

#: The box arithmetic is a bound, not a prediction: it may reassociate and contract
#: (no ``nnan``/``ninf``: the limits passed in may be infinite); ROUNDING_MARGIN
#: covers the difference from the predictor's rounding.
_FASTMATH = frozenset({"contract", "arcp", "nsz", "reassoc"})
_box_jit = njit(cache=True, error_model="numpy", fastmath=set(_FASTMATH))
_box_jit_inline = njit(cache=True, error_model="numpy", fastmath=set(_FASTMATH),
                       inline="always")

# before any function is compiled: the search's compiled code inlines and calls across
# its modules, so each is stamped with all of them (and the physics)
stamp_with_physics(__file__, *_search_files(__file__))

class Reach(NamedTuple):
    """Per solve: the speed bound, per-sample acceleration bounds and the tube's
    positions, one row per depth: row 0 the solve's (:func:`root_tube`,
    or :func:`accel_bounds` and the stroke without the tube), row ``d`` the tube of the
    node at depth ``d`` on the search path, where one was computed."""

    vb: float
    ab: np.ndarray  #: (rows, Np, 4) acceleration bounds of the step from sample j
    ylo: np.ndarray  #: (rows, Np + 1) lowest position at sample j (m)
    yhi: np.ndarray  #: (rows, Np + 1) highest position at sample j (m)
    vlo: np.ndarray  #: (rows, Np + 1) lowest speed at sample j (m/s)
    vhi: np.ndarray  #: (rows, Np + 1) highest speed at sample j (m/s)



@_jit_inline
def accel_bound_values(prm: np.ndarray, vb: float) -> tuple:
    """:func:`accel_bounds` as a tuple (allocates nothing)."""
    m = prm[layout.P_MASS]
    ps = prm[layout.P_SUPPLY]
    return (max(0.0, ps * prm[layout.P_AREA_A]
                - min(prm[layout.P_FS_POS], prm[layout.P_FC_POS])) / m,
            (ps * prm[layout.P_AREA_A] + max(prm[layout.P_FS_NEG], prm[layout.P_FC_NEG])
             + prm[layout.P_CV_NEG] * vb) / m,
            max(0.0, ps * prm[layout.P_AREA_B]
                - min(prm[layout.P_FS_NEG], prm[layout.P_FC_NEG])) / m,
            (ps * prm[layout.P_AREA_B] + max(prm[layout.P_FS_POS], prm[layout.P_FC_POS])
             + prm[layout.P_CV_POS] * vb) / m)


@_jit
def accel_bounds(prm: np.ndarray, vb: float) -> np.ndarray:
    """Bounds on the predictor's acceleration (m/s^2) from (18)-(19), by direction.

    Predicted pressures stay in ``[_P_FLOOR, P_s]`` (so ``-P_s A_b < F_p < P_s A_a``)
    and speeds within ``vb``. While the piston moves (or breaks away) in +y the
    friction opposes it with at least ``min(F_s,p, F_c,p)``; while it moves in -y
    the friction pushes +y with at most ``max(F_s,n, F_c,n) + C_v,n vb``. Returns
    ``[up | v >= 0, up | v < 0, down | v <= 0, down | v > 0]`` (all >= 0): the
    largest increase and decrease of the speed per second in each case. Without the
    reach tube these bound every step of :func:`tail_bound`; with it,
    :func:`accel_bounds_box` gives the same four per sample.
    """
    out = np.empty(4)
    out[0], out[1], out[2], out[3] = accel_bound_values(prm, vb)
    return out


@_jit_inline
def _profile_step(v_hi: float, v_lo: float, up_pos: float, up_neg: float, dn_neg: float,
                  dn_pos: float, vb: float, ts: float) -> tuple:
    """Advance the extreme speed profiles by one Euler step with the acceleration
    bounds ``[up | v >= 0, up | v < 0, down | v <= 0, down | v > 0]`` of that step
    (see :func:`accel_bounds`)."""
    if v_hi < 0.0:
        v_hi = v_hi + ts * up_neg
    else:  # a speed just below 0 may gain up_neg Ts
        v_hi = max(v_hi + ts * up_pos, ts * up_neg)
    if v_lo > 0.0:
        v_lo = v_lo - ts * dn_pos
    else:
        v_lo = min(v_lo - ts * dn_neg, -ts * dn_pos)
    return min(vb, v_hi), max(-vb, v_lo)


@_jit_inline
def _profile_clip(y_hi: float, y_lo: float, v_hi: float, v_lo: float, ylo: float, yhi: float,
                  vlo: float, vhi: float, stroke: float) -> tuple:
    """Intersect the profiles' positions and speeds at a sample with a tube there
    (``[ylo, yhi]``, ``[vlo, vhi]``) and apply the end stops: a predicted position is clipped to
    ``[0, L]`` and its speed reset there, so once a profile reaches a stop the other
    profile's speed bound must allow the reset speed 0."""
    if y_hi > yhi:
        y_hi = yhi
    if y_lo < ylo:
        y_lo = ylo
    if v_hi > vhi:
        v_hi = vhi
    if v_lo < vlo:
        v_lo = vlo
    if y_hi >= stroke:
        y_hi = stroke
        if v_lo > 0.0:
            v_lo = 0.0
    if y_lo <= 0.0:
        y_lo = 0.0
        if v_hi < 0.0:
            v_hi = 0.0
    # the predictor's positions never leave [0, L]: a profile past a stop is clipped too
    if y_hi < 0.0:
        y_hi = 0.0
    if y_lo > stroke:
        y_lo = stroke
    return y_hi, y_lo, v_hi, v_lo


@_jit_inline
def suffix_sums(terms: np.ndarray, p_end: int, np_: int, out: np.ndarray) -> None:
    """``out[j] = terms[j] + ... + terms[np_]`` for ``j = p_end+1 .. np_``: a bound on the
    samples from ``j`` on, from per-sample bounds."""
    acc = 0.0
    for j in range(np_, p_end, -1):
        acc += terms[j]
        out[j] = acc


@_jit_inline
def profile_advance(y_hi: float, y_lo: float, v_hi: float, v_lo: float, reach: Reach,
                     row: int, j: int, ts: float, stroke: float) -> tuple:
    """The extreme speed profiles from sample ``j - 1`` to ``j``: positions by the
    speeds, speeds by the acceleration bounds of row ``row`` of ``reach``
    (:func:`_profile_step`), then clipped to that row's tube (:func:`_profile_clip`)."""
    y_hi += ts * v_hi
    y_lo += ts * v_lo
    ab = reach.ab
    v_hi, v_lo = _profile_step(v_hi, v_lo, ab[row, j - 1, 0], ab[row, j - 1, 1],
                               ab[row, j - 1, 2], ab[row, j - 1, 3], reach.vb, ts)
    return _profile_clip(y_hi, y_lo, v_hi, v_lo, reach.ylo[row, j], reach.yhi[row, j],
                         reach.vlo[row, j], reach.vhi[row, j], stroke)


@_jit
def tail_bound(y: float, v: float, p_end: int, np_: int, yd: np.ndarray, reach: Reach,
               row: int, lam1: float, ts: float, stroke: float, limit: float,
               terms: np.ndarray) -> float:
    """Lower bound on the tracking terms of (30) after sample ``p_end``.

    From ``(y, v)`` at ``p_end`` each Euler step changes the speed by at most the
    bounds ``reach.ab`` times Ts (and speeds stay within ``reach.vb``), so the
    predicted position lies between the two extreme speed profiles, and within the
    solve's tube (:func:`_profile_clip`); ``|e_j|`` is at least the distance from
    ``y_d(t_j)`` to that interval. Stops once the bound reaches ``limit``.
    ``row``: which row of ``reach`` bounds the subtree; ``terms[j]`` receives each
    sample's term (up to where it stopped).
    """
    lb = 0.0
    y_hi = y
    y_lo = y
    v_hi = v
    v_lo = v
    for j in range(p_end + 1, np_ + 1):
        y_hi, y_lo, v_hi, v_lo = profile_advance(y_hi, y_lo, v_hi, v_lo, reach, row, j, ts,
                                                  stroke)
        r = yd[j]
        e = (r - y_hi) if r > y_hi else ((y_lo - r) if r < y_lo else 0.0)
        e *= 1000.0
        term = 0.0
        if e > 0.0:
            term = e * e + lam1 * (j * ts) * e
            lb += term
        terms[j] = term
        if lb >= limit:
            return lb
    return lb


@_jit
def reach_interval(y: float, v: float, p_end: int, np_: int, reach: Reach, row: int,
                   ts: float, stroke: float) -> tuple:
    """Positions the predictor can reach at sample ``np_`` from ``(y, v)`` at sample
    ``p_end``: ``(lo, hi)`` (m), the extreme speed profiles of :func:`tail_bound` with the
    bounds of row ``row`` of ``reach``."""
    y_hi = y
    y_lo = y
    v_hi = v
    v_lo = v
    for j in range(p_end + 1, np_ + 1):
        y_hi, y_lo, v_hi, v_lo = profile_advance(y_hi, y_lo, v_hi, v_lo, reach, row, j, ts,
                                                  stroke)
    return y_lo, y_hi




#: Within this distance (Pa) of the supply pressure the subsonic fill law's Euler
#: step is not monotone in the pressure for small volumes; an upper pressure bound
#: that comes this close is set to ``P_s`` (the predictor's clamp).
NEAR_SUPPLY_PA = 2000.0
#: Relative widening of the final position interval and shrinking of the cost bound,
#: for the rounding differences between the box's arithmetic and the predictor's.
ROUNDING_MARGIN = 1.0e-9


def tube_sound(prm: np.ndarray, ts: float, v_cap: float) -> bool:
    """Whether the mixed-monotone conditions of this module hold for ``prm`` at ``ts``.

    (i) ``v + Ts a(v)`` is increasing in ``v`` on each sliding branch of (19):
    ``Ts / M (C_v + |F_s - F_c| sqrt(2/e) / v_s) < 1``; (ii) ``P + Ts dP/dt`` is
    increasing in ``P`` on every branch of (16)-(17) at the smallest chamber volume
    (the dead volume) and speeds up to ``v_cap``, except within
    :data:`NEAR_SUPPLY_PA` of the supply.
    """
    p = prm
    m = p[layout.P_MASS]
    stri = math.sqrt(2.0 / math.e)
    for fs, fc, cv, vs in ((p[layout.P_FS_POS], p[layout.P_FC_POS], p[layout.P_CV_POS],
                            p[layout.P_VS_POS]),
                           (p[layout.P_FS_NEG], p[layout.P_FC_NEG], p[layout.P_CV_NEG],
                            p[layout.P_VS_NEG])):
        if vs <= 0.0 or ts / m * (cv + abs(fs - fc) * stri / vs) >= 1.0:
            return False
    grt = p[layout.P_GAMMA] * p[layout.P_GAS_CONSTANT] * p[layout.P_TEMPERATURE]
    for area, dead in ((p[layout.P_AREA_A], p[layout.P_DEAD_VOLUME_A]),
                       (p[layout.P_AREA_B], p[layout.P_DEAD_VOLUME_B])):
        if dead <= 0.0:
            return False
        comp = ts * p[layout.P_GAMMA] * area * v_cap / dead
        if comp + ts * grt * max(p[layout.P_C_CHOKED], p[layout.P_C_DIS]) / dead >= 1.0:
            return False
        # subsonic fill: 1 - Ts grt c_fill / (2 V sqrt(P_s - P)) - comp > 0 off the band
        if comp >= 1.0 or ts * grt * p[layout.P_C_FILL] / (
                2.0 * dead * (1.0 - comp)) >= math.sqrt(NEAR_SUPPLY_PA):
            return False
    return True


class BoxConstants(NamedTuple):
    """What one box step reads of the plant's parameters, derived once per tube
    (:func:`box_constants`): products, quotients and reciprocals of Table 1's entries,
    so that the step itself divides only by the chamber volumes and the Stribeck
    bound's ``v_s^2 + v^2`` (rounding: :data:`ROUNDING_MARGIN`)."""

    ts: float  # s
    tsm: float  # Ts / M (s/kg)
    inv_m: float  # 1 / M (1/kg)
    stroke: float  # m
    area_a: float  # m^2
    area_b: float
    dead_a: float  # m^3
    dead_b: float
    ps: float  # supply, Pa
    p0: float  # atmosphere, Pa
    near_supply: float  # P_s - NEAR_SUPPLY_PA
    g: float  # gamma
    grt: float  # gamma R T
    cf: float  # (16) subsonic coefficient
    cd: float  # (17) subsonic coefficient
    cc: float  # choked coefficient
    b_fill: float  # 0.53 P_s: (16) choked below
    b_atm: float  # 0.53 P_0: air drawn in through (17) choked below
    b_exh: float  # P_0 / 0.53: (17) choked above
    choked_fill: float  # c_choked P_s
    choked_atm: float  # c_choked P_0
    fsp: float  # (19) F_s,p, F_c,p, v_s,p^2, C_v,p, 1 / (4 v_s,p^2)
    fcp: float
    vs2p: float
    cvp: float
    q4p: float
    fsn: float  # the same for the negative direction
    fcn: float
    vs2n: float
    cvn: float
    q4n: float


@_box_jit_inline
def box_constants(prm: np.ndarray, ts: float) -> BoxConstants:
    """The :class:`BoxConstants` of the parameter vector ``prm`` at sample time ``ts``."""
    m = prm[layout.P_MASS]
    ps = prm[layout.P_SUPPLY]
    p0 = prm[layout.P_ATM]
    r = prm[layout.P_CRITICAL_RATIO]
    cc = prm[layout.P_C_CHOKED]
    g = prm[layout.P_GAMMA]
    vsp = prm[layout.P_VS_POS]
    vsn = prm[layout.P_VS_NEG]
    return BoxConstants(
        ts=ts, tsm=ts / m, inv_m=1.0 / m, stroke=prm[layout.P_STROKE],
        area_a=prm[layout.P_AREA_A], area_b=prm[layout.P_AREA_B],
        dead_a=prm[layout.P_DEAD_VOLUME_A], dead_b=prm[layout.P_DEAD_VOLUME_B],
        ps=ps, p0=p0, near_supply=ps - NEAR_SUPPLY_PA, g=g,
        grt=g * prm[layout.P_GAS_CONSTANT] * prm[layout.P_TEMPERATURE],
        cf=prm[layout.P_C_FILL], cd=prm[layout.P_C_DIS], cc=cc,
        b_fill=r * ps, b_atm=r * p0, b_exh=p0 / r, choked_fill=cc * ps, choked_atm=cc * p0,
        fsp=prm[layout.P_FS_POS], fcp=prm[layout.P_FC_POS], vs2p=vsp * vsp,
        cvp=prm[layout.P_CV_POS], q4p=0.25 / (vsp * vsp),
        fsn=prm[layout.P_FS_NEG], fcn=prm[layout.P_FC_NEG], vs2n=vsn * vsn,
        cvn=prm[layout.P_CV_NEG], q4n=0.25 / (vsn * vsn))


@_box_jit_inline
def _step_to(p: float, inflow: float, vel: float, inv_small: float, inv_large: float,
             sign: float, area: float, k: BoxConstants) -> float:
    """``P + Ts dP/dt`` of (8)-(9) at net inflow ``inflow`` (kg/s) and speed ``vel``,
    with the volume that makes the step largest (``inv_small`` = 1/smallest volume
    where the rate is positive) or smallest: both ends of the volume range are given
    as inverses; the caller chooses the order."""
    num = k.grt * inflow - sign * k.g * area * vel * p
    return p + k.ts * num * (inv_small if num >= 0.0 else inv_large)


@_box_jit_inline
def _pressure_hi(lo: float, hi: float, vel: float, inv_small: float, inv_large: float,
                 sign: float, area: float, fill_on: float, exh_on: float,
                 k: BoxConstants) -> float:
    """Upper end of a chamber pressure box after one step: any valve state, the
    compression term ``-sign gamma A ydot P / V`` at speed ``vel`` (the speed that
    raises the pressure most), the volume that raises it most.

    Candidates: the box's top and the left limits of the two downward jumps of the
    inflow inside the box (fill (16) choked below ``0.53 P_s``; air drawn in through
    an exhaust valve (17) choked below ``0.53 P_0``); between them the step is
    increasing in ``P`` (:func:`tube_sound`). ``fill_on``, ``exh_on``: 0.0 if that
    valve cannot flow during this step (the valve delays), else 1.0."""
    ps = k.ps
    if hi >= k.near_supply:
        return ps
    p0 = k.p0
    b_fill = k.b_fill
    b_atm = k.b_atm
    choked_fill = k.choked_fill
    if fill_on == 0.0:
        choked_fill = 0.0
        fill = 0.0
    else:
        fill = choked_fill if hi < b_fill else k.cf * math.sqrt(ps - hi)
    if exh_on == 0.0 or hi >= p0:
        drawn = 0.0
    elif hi < b_atm:
        drawn = k.choked_atm
    else:
        drawn = k.cd * (p0 - hi)
    best = _step_to(hi, fill + drawn, vel, inv_small, inv_large, sign, area, k)
    if fill_on != 0.0 and lo < b_fill <= hi:
        drawn_b = 0.0 if exh_on == 0.0 else (k.choked_atm if b_fill < b_atm else (
            k.cd * (p0 - b_fill) if b_fill < p0 else 0.0))
        best = max(best, _step_to(b_fill, choked_fill + drawn_b, vel, inv_small, inv_large,
                                  sign, area, k))
    if exh_on != 0.0 and lo < b_atm <= hi:
        fill_b = 0.0 if fill_on == 0.0 else (
            choked_fill if b_atm < b_fill else k.cf * math.sqrt(max(0.0, ps - b_atm)))
        best = max(best, _step_to(b_atm, fill_b + k.choked_atm, vel, inv_small, inv_large,
                                  sign, area, k))
    return max(min(best, ps), 1.0)  # the predictor's clamps (see _pressure_lo)


@_box_jit_inline
def _pressure_lo(lo: float, hi: float, vel: float, inv_small: float, inv_large: float,
                 sign: float, area: float, exh_on: float, k: BoxConstants) -> float:
    """Lower end of a chamber pressure box after one step (see :func:`_pressure_hi`):
    an exhaust valve open while it lets air out, no fill; candidates the box's bottom
    and the right limit of the upward jump of the outflow (17) at ``P_0 / 0.53``."""
    b_exh = k.b_exh
    if exh_on == 0.0:
        out = 0.0
    elif lo > b_exh:
        out = k.cc * lo
    elif lo > k.p0:
        out = k.cd * (lo - k.p0)
    else:
        out = 0.0  # below P_0 an open exhaust valve lets air in: keep it shut
    worst = _step_to(lo, -out, vel, inv_large, inv_small, sign, area, k)
    if exh_on != 0.0 and lo <= b_exh < hi:
        worst = min(worst, _step_to(b_exh, -k.cc * b_exh, vel, inv_large, inv_small, sign,
                                    area, k))
    # the predictor's clamps: P_FLOOR = 1 Pa below, P_s above (an Euler overshoot)
    return min(max(worst, 1.0), k.ps)


@_box_jit_inline
def _stribeck(v: float, direction: int, k: BoxConstants) -> tuple:
    """The sliding branch ``direction`` of (19) as ``(F_c, F_s, v_s^2, C_v |v|,
    1 / (4 v_s^2))``."""
    if direction > 0:
        return k.fcp, k.fsp, k.vs2p, k.cvp * abs(v), k.q4p
    return k.fcn, k.fsn, k.vs2n, k.cvn * abs(v), k.q4n


@_box_jit_inline
def _resistance_lo(v: float, direction: int, k: BoxConstants) -> float:
    """A lower bound on how hard the sliding friction of (19) resists motion at speed
    ``v`` on branch ``direction``: on ``F_f`` for +1, on ``-F_f`` for -1. The friction's
    magnitude is ``F_c + (F_s - F_c) exp(-(v/v_s)^2) + C_v |v|``; without ``exp``:
    ``exp(-x) <= 1 / (1 + x)`` and ``exp(-x) >= 0`` for ``x >= 0``."""
    fc, fs, vs2, cv, _q4 = _stribeck(v, direction, k)
    if fs < fc:
        return fc - (fc - fs) * vs2 / (vs2 + v * v) + cv
    return fc + cv


@_box_jit_inline
def _resistance_hi(v: float, direction: int, k: BoxConstants) -> float:
    """An upper bound on the same (see :func:`_resistance_lo`):
    ``exp(-x) >= max(0, 1 - x/4)^4`` and ``exp(-x) <= 1`` for ``x >= 0``."""
    fc, fs, _vs2, cv, q4 = _stribeck(v, direction, k)
    if fs < fc:
        q = 1.0 - (v * v) * q4
        q = q * q if q > 0.0 else 0.0
        return fc - (fc - fs) * q * q + cv
    return fs + cv


@_box_jit_inline
def _motion_step(yl: float, yh: float, vl: float, vh: float, fl: float, fh: float,
                 k: BoxConstants, v_cap: float) -> tuple:
    """Position and speed boxes one Euler step on, while the pneumatic force (18) lies
    in ``[fl, fh]``: ``(yl, yh, vl, vh)``."""
    stroke = k.stroke
    ts = k.ts
    tsm = k.tsm
    fsp = k.fsp
    fcp = k.fcp
    fsn = k.fsn
    fcn = k.fcn
    vmag = max(abs(vl), abs(vh))
    # from a speed just below (above) 0 the sliding friction helps most
    dv_dn_sup = (fh + max(fsn, fcn) + k.cvn * vmag) * tsm
    dv_up_inf = (fl - max(fsp, fcp) - k.cvp * vmag) * tsm
    # speed: sup at vh on its sliding branch (increasing there, tube_sound), breakaway
    # from rest, and (if the box holds v < 0) the jump of (19) at v = 0
    if vh > 0.0:
        vh1 = max(vh + (fh - _resistance_lo(vh, 1, k)) * tsm, (fh - fsp) * tsm, 0.0)
    elif vh == 0.0:
        vh1 = max(0.0, (fh - fsp) * tsm)
    else:
        vh1 = vh + (fh + _resistance_hi(vh, -1, k)) * tsm
    if vl < 0.0 <= vh:
        vh1 = max(vh1, dv_dn_sup)
    if vl < 0.0:
        vl1 = min(vl + (fl + _resistance_lo(vl, -1, k)) * tsm, (fl + fsn) * tsm, 0.0)
    elif vl == 0.0:
        vl1 = min(0.0, (fl + fsn) * tsm)
    else:
        vl1 = vl + (fl - _resistance_hi(vl, 1, k)) * tsm
    if vh > 0.0 >= vl:
        vl1 = min(vl1, dv_up_inf)
    if yl <= 0.0:  # at the lower stop the predictor's acceleration may be 0
        vh1 = max(vh1, vh)
    if yh >= stroke:
        vl1 = min(vl1, vl)
    yl1 = min(max(yl + ts * vl, 0.0), stroke)
    yh1 = min(max(yh + ts * vh, 0.0), stroke)
    if yl1 <= 0.0:  # end stops reset the speed
        vh1 = max(vh1, 0.0)
    if yh1 >= stroke:
        vl1 = min(vl1, 0.0)
    vh1 = min(max(vh1, -v_cap), v_cap)
    vl1 = min(max(vl1, -v_cap), v_cap)
    return yl1, yh1, vl1, vh1


@_box_jit_inline
def box_step(yl: float, yh: float, vl: float, vh: float, al: float, ah: float, bl: float,
             bh: float, o1: float, o2: float, o3: float, o4: float, k: BoxConstants,
             v_cap: float) -> tuple:
    """:func:`tube_step` with the parameters' :class:`BoxConstants` derived already."""
    area_a = k.area_a
    area_b = k.area_b
    # (18): the pneumatic force's range over the box
    yl1, yh1, vl1, vh1 = _motion_step(yl, yh, vl, vh, al * area_a - bh * area_b,
                                      ah * area_a - bl * area_b, k, v_cap)
    # (8)-(9): chamber volumes over the box (A grows with y, B shrinks)
    ia_s = 1.0 / (k.dead_a + area_a * yl)
    ia_l = 1.0 / (k.dead_a + area_a * yh)
    ib_s = 1.0 / (k.dead_b + area_b * (k.stroke - yh))
    ib_l = 1.0 / (k.dead_b + area_b * (k.stroke - yl))
    ah1 = _pressure_hi(al, ah, vl, ia_s, ia_l, 1.0, area_a, o1, o2, k)
    al1 = _pressure_lo(al, ah, vh, ia_s, ia_l, 1.0, area_a, o2, k)
    bh1 = _pressure_hi(bl, bh, vh, ib_s, ib_l, -1.0, area_b, o3, o4, k)
    bl1 = _pressure_lo(bl, bh, vl, ib_s, ib_l, -1.0, area_b, o4, k)
    return yl1, yh1, vl1, vh1, al1, ah1, bl1, bh1


@_box_jit_inline
def tube_step(yl: float, yh: float, vl: float, vh: float, al: float, ah: float, bl: float,
              bh: float, o1: float, o2: float, o3: float, o4: float, prm: np.ndarray,
              ts: float, v_cap: float) -> tuple:
    """Advance the box ``[yl, yh] x [vl, vh] x [al, ah] x [bl, bh]`` one Euler step of
    :func:`controller.search.predictor.euler_step` under any valve state in which valve ``i``
    flows only if ``o_i`` is not 0.0; returns the new box in the same order."""
    return box_step(yl, yh, vl, vh, al, ah, bl, bh, o1, o2, o3, o4, box_constants(prm, ts),
                    v_cap)


@_box_jit_inline
def _may_flow(flags: np.ndarray, s: int) -> tuple:
    """Valves that may flow during step ``s`` of a tube: ``flags[s]`` while the valve
    delays still reach back to known commands (:func:`valve_flags`), else all four."""
    if s < flags.shape[0]:
        return flags[s, 0], flags[s, 1], flags[s, 2], flags[s, 3]
    return 1.0, 1.0, 1.0, 1.0


@_box_jit
def tube_bound(y: float, v: float, pa: float, pb: float, p_end: int, np_: int,
               yd: np.ndarray, lam1: float, prm: np.ndarray, ts: float, v_cap: float,
               flags: np.ndarray, limit: float, terms: np.ndarray, vb: float,
               ab_out: np.ndarray, ylo_out: np.ndarray, yhi_out: np.ndarray,
               vlo_out: np.ndarray, vhi_out: np.ndarray) -> tuple:
    """Lower bound on the tracking terms of (30) after sample ``p_end`` from the state
    ``(y, v, pa, pb)`` there, and the positions reachable at ``np_``.

    Returns ``(lb, lo, hi, n)``: ``|e_j| >= dist(y_d(t_j), [y_lo_j, y_hi_j])`` for
    every sample of the tube; ``n`` box steps were done. If the bound reaches
    ``limit`` it stops (``n < np_ - p_end``) and ``lo, hi`` are the whole stroke.
    ``flags`` (lag, 4): for the first ``lag`` steps, 0.0 where a valve cannot flow
    (its delayed command is known to be off, :func:`valve_flags`); later steps are free.
    Per sample ``j`` (up to where it stopped) it writes the bound's term to
    ``terms[j]``, the box's positions and speeds to ``ylo_out[j], yhi_out[j]`` and
    ``vlo_out[j], vhi_out[j]`` (widened by the rounding margin) and the acceleration
    bounds of the step from ``j - 1`` (:func:`accel_bounds_box`, speeds within ``vb``)
    to ``ab_out[j - 1]``: what the search keeps for the node's subtree.
    """
    yl = y
    yh = y
    vl = v
    vh = v
    al = pa
    ah = pa
    bl = pb
    bh = pb
    lb = 0.0
    n = 0
    k = box_constants(prm, ts)
    for j in range(p_end + 1, np_ + 1):
        o1, o2, o3, o4 = _may_flow(flags, j - 1 - p_end)
        u0, u1, u2, u3 = accel_bounds_box(al, ah, bl, bh, k, vb)
        ab_out[j - 1, 0] = u0
        ab_out[j - 1, 1] = u1
        ab_out[j - 1, 2] = u2
        ab_out[j - 1, 3] = u3
        yl, yh, vl, vh, al, ah, bl, bh = box_step(yl, yh, vl, vh, al, ah, bl, bh, o1, o2, o3,
                                                  o4, k, v_cap)
        w = ROUNDING_MARGIN * (1.0 + yh - yl)
        ylo_out[j] = yl - w
        yhi_out[j] = yh + w
        w = ROUNDING_MARGIN * (1.0 + abs(vl) + abs(vh))
        vlo_out[j] = vl - w
        vhi_out[j] = vh + w
        n += 1
        r = yd[j]
        e = (r - yh) if r > yh else ((yl - r) if r < yl else 0.0)
        term = 0.0
        if e > 0.0:
            e *= 1000.0 * (1.0 - ROUNDING_MARGIN)
            term = e * e + lam1 * (j * ts) * e
            lb += term
        terms[j] = term
        if lb >= limit:
            return lb, 0.0, prm[layout.P_STROKE], n
    w = ROUNDING_MARGIN * (1.0 + yh - yl)
    return lb, yl - w, yh + w, n


@_box_jit_inline
def accel_bounds_box(al: float, ah: float, bl: float, bh: float, k: BoxConstants,
                     vb: float) -> tuple:
    """Bounds on the predictor's acceleration (m/s^2) from (18)-(19) while the chamber
    pressures lie in ``[al, ah] x [bl, bh]`` and speeds within ``vb``:
    ``(up | v >= 0, up | v < 0, down | v <= 0, down | v > 0)``, the largest increase
    and decrease of the speed per second in each case (see
    :func:`accel_bounds`, the same bounds for the whole range
    ``[P_FLOOR, P_s]``)."""
    f_up = ah * k.area_a - bl * k.area_b  # largest F_p
    f_dn = bh * k.area_b - al * k.area_a  # largest -F_p
    return (max(0.0, f_up - min(k.fsp, k.fcp)) * k.inv_m,
            (f_up + max(k.fsn, k.fcn) + k.cvn * vb) * k.inv_m,
            max(0.0, f_dn - min(k.fsn, k.fcn)) * k.inv_m,
            (f_dn + max(k.fsp, k.fcp) + k.cvp * vb) * k.inv_m)


@_box_jit
def root_tube(x0: np.ndarray, np_: int, prm: np.ndarray, ts: float, v_cap: float, vb: float,
              flags: np.ndarray, ab: np.ndarray, ylo: np.ndarray, yhi: np.ndarray,
              vlo: np.ndarray, vhi: np.ndarray) -> int:
    """The tube from the solve's initial state ``x0`` over the whole horizon, for bounds
    shared by every node of the search: ``ylo[j], yhi[j]`` (m) hold every predicted
    position at sample ``j = 0..np_``, ``vlo[j], vhi[j]`` (m/s) every speed, and
    ``ab[j]`` (:func:`accel_bounds_box`) every acceleration from sample ``j`` to
    ``j + 1``. ``flags`` as for :func:`tube_bound`.
    Returns the box steps done (``np_``).
    """
    yl = x0[0]
    yh = x0[0]
    vl = x0[1]
    vh = x0[1]
    al = x0[2]
    ah = x0[2]
    bl = x0[3]
    bh = x0[3]
    ylo[0] = yl
    yhi[0] = yh
    vlo[0] = vl
    vhi[0] = vh
    k = box_constants(prm, ts)
    for j in range(np_):
        ab[j, 0], ab[j, 1], ab[j, 2], ab[j, 3] = accel_bounds_box(al, ah, bl, bh, k, vb)
        o1, o2, o3, o4 = _may_flow(flags, j)
        yl, yh, vl, vh, al, ah, bl, bh = box_step(yl, yh, vl, vh, al, ah, bl, bh, o1, o2, o3,
                                                  o4, k, v_cap)
        w = ROUNDING_MARGIN * (1.0 + yh - yl)
        ylo[j + 1] = yl - w
        yhi[j + 1] = yh + w
        w = ROUNDING_MARGIN * (1.0 + abs(vl) + abs(vh))
        vlo[j + 1] = vl - w
        vhi[j + 1] = vh + w
    return np_


@_box_jit
def valve_flags(cmdbuf: np.ndarray, h: int, p_end: int, block_start: int, mode: np.ndarray,
                n_open: int, n_close: int, flags: np.ndarray) -> None:
    """Which valves may flow in the first ``flags.shape[0]`` steps after sample ``p_end``.

    By the delay rule of :mod:`controller.search` valve ``i`` flows during step ``p``
    iff it was commanded on at ``p - n_open`` and at ``p - n_close``; the commands
    before ``p_end`` are known: rows ``h + q`` of ``cmdbuf`` for ``q < block_start``,
    ``mode`` (the node's block) for ``block_start <= q < p_end``. ``flags[s, i]`` is 0.0
    if one of the known commands of step ``p_end + s`` is off, else 1.0.
    """
    for s in range(flags.shape[0]):
        for i in range(4):
            ok = 1.0
            for q in (p_end + s - n_open, p_end + s - n_close):
                if q < p_end:
                    c = mode[i] if q >= block_start else cmdbuf[h + q, i]
                    if c == 0.0:
                        ok = 0.0
            flags[s, i] = ok
