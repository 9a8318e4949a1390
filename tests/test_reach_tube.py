"""The reach tube holds every prediction of every valve sequence (controller.search.bounds)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from controller import search
from controller.modes import SEVEN_MODES
from controller.search import bounds
from plant_fmu import layout
from plant_fmu.params import PlantParams

PRM = PlantParams().vector()
TS = 1.0e-3
N_OPEN, N_CLOSE = 4, 1


def _predict_all(x0: np.ndarray, past: np.ndarray, modes: np.ndarray, nm: int,
                 nd: int) -> np.ndarray:
    """Every predicted state of every mode sequence: (sequences, nm * nd, 4)."""
    np_ = nm * nd
    out = []
    for seq in itertools.product(range(modes.shape[0]), repeat=nm):
        cmd = np.vstack([past] + [np.repeat(modes[c][None, :], nd, axis=0) for c in seq])
        h = past.shape[0]
        y, v, pa, pb = x0
        traj = np.empty((np_, 4))
        for p in range(np_):
            f = [1.0 if cmd[h + p - N_OPEN, i] and cmd[h + p - N_CLOSE, i] else 0.0
                 for i in range(4)]
            y, v, pa, pb = search.euler_step(y, v, pa, pb, *f, PRM, TS)
            traj[p] = (y, v, pa, pb)
        out.append(traj)
    return np.array(out)


def _random_state(rng: np.random.Generator) -> np.ndarray:
    kind = rng.integers(0, 4)
    y = rng.uniform(0.0, 0.6) if kind else rng.choice([0.0, 0.002, 0.598, 0.6])
    v = 0.0 if rng.random() < 0.3 else rng.uniform(-1.5, 1.5)
    if kind == 0:  # at or next to an end stop, moving into it
        v = -abs(v) if y < 0.3 else abs(v)
    return np.array([y, v, rng.uniform(1.0, 6.0e5) if rng.random() < 0.2
                     else rng.uniform(0.9e5, 6.0e5), rng.uniform(0.9e5, 6.0e5)])


@pytest.mark.parametrize("seed", range(4))
def test_tube_encloses_every_prediction(seed: int) -> None:
    """From random states (stops, rest, extreme pressures) and random commands already
    sent, the box of :func:`reach.tube_step` holds the predictor's state after every
    step of all 49 two-block sequences of the seven modes, and :func:`reach.root_tube`'s
    positions agree with it."""
    rng = np.random.default_rng(seed)
    modes = SEVEN_MODES.table()
    nm, nd = 2, 20
    np_ = nm * nd
    assert bounds.tube_sound(PRM, TS, search.V_CAP)
    for _ in range(25):
        x0 = _random_state(rng)
        past = modes[rng.integers(0, modes.shape[0], N_OPEN)]
        traj = _predict_all(x0, past, modes, nm, nd)
        flags = np.empty((N_OPEN, 4))
        bounds.valve_flags(np.ascontiguousarray(past), past.shape[0], 0, 0, modes[0], N_OPEN,
                          N_CLOSE, flags)
        box = [x0[0], x0[0], x0[1], x0[1], x0[2], x0[2], x0[3], x0[3]]
        ab = np.empty((np_, 4))
        ylo = np.empty(np_ + 1)
        yhi = np.empty(np_ + 1)
        vlo = np.empty(np_ + 1)
        vhi = np.empty(np_ + 1)
        bounds.root_tube(x0, np_, PRM, TS, search.V_CAP, 2.0, flags, ab, ylo, yhi, vlo, vhi)
        for p in range(np_):
            o = flags[p] if p < N_OPEN else np.ones(4)
            box = list(bounds.tube_step(*box, *o, PRM, TS, search.V_CAP))
            lo = traj[:, p].min(axis=0)
            hi = traj[:, p].max(axis=0)
            tol = np.array([1e-12, 1e-12, 1e-6, 1e-6])
            assert np.all(np.array(box[0::2]) <= lo + tol), (x0, p, box, lo)
            assert np.all(np.array(box[1::2]) >= hi - tol), (x0, p, box, hi)
            assert ylo[p + 1] <= lo[0] and yhi[p + 1] >= hi[0]
            assert vlo[p + 1] <= lo[1] and vhi[p + 1] >= hi[1]
        # the tube is a bound worth having: narrower than the stroke after the horizon
        assert yhi[np_] - ylo[np_] < PRM[layout.P_STROKE]


def test_tube_bound_is_a_lower_bound_on_the_tracking_cost() -> None:
    """tube_bound's cost bound is at most the tracking cost of every sequence, sample by
    sample too, and its end interval and per-sample positions hold every prediction;
    the speed profiles built on the bounds it keeps for the node (what the search uses
    below a node) hold every end position and bound the cost as well."""
    rng = np.random.default_rng(7)
    modes = SEVEN_MODES.table()
    nm, nd = 2, 16
    np_ = nm * nd
    for _ in range(20):
        x0 = _random_state(rng)
        past = modes[rng.integers(0, modes.shape[0], N_OPEN)]
        traj = _predict_all(x0, past, modes, nm, nd)
        yd = np.full(np_ + 1, np.clip(x0[0] + rng.uniform(-0.1, 0.1), 0.0, 0.6))
        lam1 = 0.0269
        t = np.arange(1, np_ + 1) * TS
        e = (yd[1:][None, :] - traj[:, :, 0]) * 1000.0
        costs = (e * e + lam1 * t[None, :] * np.abs(e)).sum(axis=1)
        flags = np.empty((N_OPEN, 4))
        bounds.valve_flags(np.ascontiguousarray(past), past.shape[0], 0, 0, modes[0], N_OPEN,
                          N_CLOSE, flags)
        terms = np.full(np_ + 2, np.nan)
        ab = np.full((1, np_, 4), np.nan)
        ylo = np.full((1, np_ + 1), np.nan)
        yhi = np.full((1, np_ + 1), np.nan)
        vlo = np.full((1, np_ + 1), np.nan)
        vhi = np.full((1, np_ + 1), np.nan)
        ylo[0, 0] = yhi[0, 0] = x0[0]
        vlo[0, 0] = vhi[0, 0] = x0[1]
        vb = max(search.V_CAP, abs(x0[1]))
        lb, lo, hi, n = bounds.tube_bound(*x0, 0, np_, yd, lam1, PRM, TS, search.V_CAP, flags,
                                         np.inf, terms, vb, ab[0], ylo[0], yhi[0], vlo[0],
                                         vhi[0])
        assert n == np_
        assert lb <= costs.min() + 1e-9
        assert lo <= traj[:, -1, 0].min() and hi >= traj[:, -1, 0].max()
        per_sample = e * e + lam1 * t[None, :] * np.abs(e)
        assert np.all(terms[1:np_ + 1] <= per_sample.min(axis=0) + 1e-9)
        assert np.isclose(terms[1:np_ + 1].sum(), lb, rtol=1e-12, atol=1e-9)
        assert np.all(ylo[0, 1:] <= traj[:, :, 0].min(axis=0))
        assert np.all(yhi[0, 1:] >= traj[:, :, 0].max(axis=0))
        assert np.all(vlo[0, 1:] <= traj[:, :, 1].min(axis=0))
        assert np.all(vhi[0, 1:] >= traj[:, :, 1].max(axis=0))
        node = bounds.Reach(vb, ab, ylo, yhi, vlo, vhi)
        scratch = np.zeros(np_ + 2)
        slb = bounds.tail_bound(x0[0], x0[1], 0, np_, yd, node, 0, lam1, TS,
                                 PRM[layout.P_STROKE], np.inf, scratch)
        assert slb <= costs.min() + 1e-9
        slo, shi = bounds.reach_interval(x0[0], x0[1], 0, np_, node, 0, TS,
                                          PRM[layout.P_STROKE])
        assert slo <= traj[:, -1, 0].min() and shi >= traj[:, -1, 0].max()


@pytest.mark.parametrize("kind", ["plain", "root tube"])
def test_speed_profiles_hold_every_prediction(kind: str) -> None:
    """The extreme speed profiles (:func:`bounds.tail_bound`, :func:`bounds.reach_interval`)
    on the whole-range acceleration bounds or on the root tube's: from random states
    (at and next to the stops, moving into them) the cost bound is at most every
    sequence's tracking cost against a wandering reference and the end interval holds
    every end position. (Found a profile left below the lower stop: its error against a
    reference at the stop was counted though the predictor sits there.)"""
    rng = np.random.default_rng(11)
    modes = SEVEN_MODES.table()
    nm, nd = 2, 16
    np_ = nm * nd
    stroke = PRM[layout.P_STROKE]
    lam1 = 0.0269
    t = np.arange(1, np_ + 1) * TS
    for _ in range(60):
        x0 = _random_state(rng)
        past = modes[rng.integers(0, modes.shape[0], N_OPEN)]
        traj = _predict_all(x0, past, modes, nm, nd)
        yd = np.clip(x0[0] + np.cumsum(rng.uniform(-0.01, 0.01, np_ + 1)), 0.0, stroke)
        e = (yd[1:][None, :] - traj[:, :, 0]) * 1000.0
        costs = (e * e + lam1 * t[None, :] * np.abs(e)).sum(axis=1)
        vb = max(search.V_CAP, abs(x0[1]))
        ab = np.empty((1, np_, 4))
        ylo = np.zeros((1, np_ + 1))
        yhi = np.full((1, np_ + 1), stroke)
        vlo = np.full((1, np_ + 1), -vb)
        vhi = np.full((1, np_ + 1), vb)
        if kind == "plain":
            ab[0] = bounds.accel_bounds(PRM, vb)
        else:
            flags = np.empty((N_OPEN, 4))
            bounds.valve_flags(np.ascontiguousarray(past), past.shape[0], 0, 0, modes[0],
                              N_OPEN, N_CLOSE, flags)
            bounds.root_tube(x0, np_, PRM, TS, search.V_CAP, vb, flags, ab[0], ylo[0], yhi[0],
                            vlo[0], vhi[0])
        rows = bounds.Reach(vb, ab, ylo, yhi, vlo, vhi)
        lb = bounds.tail_bound(x0[0], x0[1], 0, np_, yd, rows, 0, lam1, TS, stroke, np.inf,
                                np.zeros(np_ + 2))
        assert lb <= costs.min() + 1e-9, (x0, lb, costs.min())
        lo, hi = bounds.reach_interval(x0[0], x0[1], 0, np_, rows, 0, TS, stroke)
        assert lo <= traj[:, -1, 0].min() and hi >= traj[:, -1, 0].max(), (x0, lo, hi)


def test_tube_sound_refuses_what_breaks_its_monotonicity() -> None:
    """A parameter set outside the conditions (a tiny mass: one Euler step overturns the
    friction law) is refused, and make_problem then falls back to the speed bound."""
    p = PRM.copy()
    p[layout.P_MASS] = 1.0e-3
    assert not bounds.tube_sound(p, TS, search.V_CAP)
    ms = SEVEN_MODES
    prob = search.make_problem(modes=ms.table(), switches=ms.switch_matrix(), n_moves=2,
                                n_delta=8, n_open=N_OPEN, n_close=N_CLOSE, lambda1=0.0,
                                lambda2=0.0, constrained=True, v_threshold_mm2=1.0, d_s2=1e-5,
                                prm=p, ts=TS)
    assert prob.tube is False
    with pytest.raises(ValueError, match="tube"):
        search.make_problem(modes=ms.table(), switches=ms.switch_matrix(), n_moves=2,
                             n_delta=8, n_open=N_OPEN, n_close=N_CLOSE, lambda1=0.0,
                             lambda2=0.0, constrained=True, v_threshold_mm2=1.0, d_s2=1e-5,
                             prm=PRM, ts=TS, tube="yes")
