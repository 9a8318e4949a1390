"""Algorithm 1 predictor: the plant core's physics, valve delays, stiction."""

from __future__ import annotations

import numpy as np

from controller import search
from controller.modes import PAPER_THREE_MODES
from controller.search import predictor
from plant_fmu import core
from plant_fmu.params import PlantParams

PRM = PlantParams().vector()


def test_euler_step_is_algorithm_1_on_the_core() -> None:
    y, v, pa, pb = 0.3, 0.2, 3.0e5, 2.0e5
    o = (1.0, 0.0, 0.0, 1.0)
    m1, m2, m3, m4 = core.valve_mass_flows(pa, pb, *o, PRM)
    dpa, dpb = core.pressure_rates(y, v, pa, pb, m1 - m2, m3 - m4, PRM)
    a = core.acceleration(y, v, pa, pb, 0.0, PRM)
    out = search.euler_step(y, v, pa, pb, *o, PRM, 1e-3)
    assert out == (y + 1e-3 * v, v + 1e-3 * a, pa + 1e-3 * dpa, pb + 1e-3 * dpb)


def test_stiction_stops_the_prediction() -> None:
    # sliding slowly with balanced pressures: friction stops the piston, exactly
    y, v, pa, pb = search.euler_step(0.3, 1e-3, 2e5, 2e5, 0.0, 0.0, 0.0, 0.0, PRM, 1e-3)
    assert v == 0.0
    y2, v2, _, _ = search.euler_step(y, v, pa, pb, 0.0, 0.0, 0.0, 0.0, PRM, 1e-3)
    assert (y2, v2) == (y, 0.0)


def test_mass_changes_the_prediction() -> None:
    heavy = PlantParams(mass=3.36).vector()
    a = search.euler_step(0.3, 0.2, 4e5, 1e5, 0.0, 0.0, 0.0, 0.0, PRM, 1e-3)
    b = search.euler_step(0.3, 0.2, 4e5, 1e5, 0.0, 0.0, 0.0, 0.0, heavy, 1e-3)
    assert b[1] < a[1]


def test_lag_flows_follow_the_sent_commands() -> None:
    modes = PAPER_THREE_MODES.table()
    lag = np.zeros((3, 4, 4))
    # nothing sent yet: mode 1 opens only after tau_open = 4 steps
    buf = np.zeros((4 + 128, 4))
    predictor.lag_flows(buf, 4, 0, 4, 4, 1, modes, lag)
    assert lag.sum() == 0.0
    # mode 1 sent for the last 4 samples; the candidate all-off closes after tau_close
    buf[:4] = modes[0]
    predictor.lag_flows(buf, 4, 0, 4, 4, 1, modes, lag)
    assert lag[2, 0].tolist() == [1.0, 0.0, 0.0, 1.0]
    assert lag[2, 1:].sum() == 0.0
    assert lag[0].tolist() == [[1.0, 0.0, 0.0, 1.0]] * 4  # keeping mode 1: still flowing
    # switching to mode 2: V1/V4 close after tau_close = 1 step, V2/V3 wait tau_open
    assert lag[1, 0].tolist() == [1.0, 0.0, 0.0, 1.0]
    assert lag[1, 1:].sum() == 0.0


def test_prediction_error_against_the_plant() -> None:
    # Algorithm 1 (Euler at Ts) against the plant (RK4 sub-steps, located events) for a
    # mode-1 command from rest: close over DVMPC1's 61 ms horizon, drifting beyond
    from plant_fmu.model import simulate
    from plant_fmu.params import InitialState

    def predicted(n: int) -> float:
        y, v, pa, pb = 0.2, 0.0, 1e5, 1e5
        for k in range(n):
            o = 1.0 if k >= 4 else 0.0  # tau_open = 4 ms
            y, v, pa, pb = search.euler_step(y, v, pa, pb, o, 0.0, 0.0, o, PRM, 1e-3)
        return y

    for n, tol_mm in ((30, 0.5), (61, 3.0)):
        out = simulate(PlantParams(), InitialState(y0=0.2), np.tile([1.0, 0, 0, 1.0], (n, 1)))
        assert abs(predicted(n) - out[-1, 0]) * 1e3 < tol_mm
        assert out[-1, 0] - 0.2 > 0.003  # and the piston did move


def _random_params(rng: np.random.Generator) -> np.ndarray:
    """Table 1 with the friction and flow coefficients drawn anew (the friction forces
    far apart, so that no rounding coincidence can hide a second friction law)."""
    return PlantParams().with_values(
        mass=float(rng.uniform(0.5, 5.0)), f_static_pos=float(rng.uniform(1, 300)),
        f_static_neg=float(rng.uniform(1, 300)), f_coulomb_pos=float(rng.uniform(1, 300)),
        f_coulomb_neg=float(rng.uniform(1, 300)), c_viscous_pos=float(rng.uniform(0, 50)),
        c_viscous_neg=float(rng.uniform(0, 50)), c_fill=float(rng.uniform(1e-7, 1e-5)),
        c_dis=float(rng.uniform(1e-10, 1e-7)), c_choked=float(rng.uniform(1e-9, 1e-7)),
    ).vector()


def test_predictor_and_plant_evaluate_one_right_hand_side() -> None:
    # An Euler step of the predictor (Algorithm 1) is x + Ts f(x) with the plant
    # integrator's right-hand side f, bit for bit, wherever the two agree on the
    # regimes (off the branch boundaries and end stops) and no guard acts: sliding,
    # stuck and breaking away, for any valve combination and any parameters. A flow,
    # chamber or friction law changed on one path only shows here.
    rng = np.random.default_rng(7)
    dx = np.empty(4)
    ts = 1e-4
    kinds = {"sliding": 0, "stuck": 0, "breakaway": 0}
    for _ in range(3000):
        prm = _random_params(rng)
        o = rng.integers(0, 2, 4).astype(float)
        y = rng.uniform(0.001, 0.599)
        pa, pb = rng.uniform(1.5e5, 5.5e5, 2)
        v = 0.0 if rng.random() < 0.4 else rng.uniform(-1.5, 1.5)
        x = np.array([y, v, pa, pb])
        core.state_derivative(x, o, 0.0, prm, dx)
        want = tuple(float(x[i] + ts * dx[i]) for i in range(4))
        if v != 0.0 and (want[1] == 0.0 or (want[1] > 0.0) != (v > 0.0)):
            continue  # the stiction guard may act
        if not (1.0 < want[2] < prm[core.P_SUPPLY] and 1.0 < want[3] < prm[core.P_SUPPLY]):
            continue  # the pressure guard acts
        assert search.euler_step(y, v, pa, pb, *o, prm, ts) == want, (x, o)
        f = core.applied_force(pa, pb, 0.0, prm)
        if v != 0.0:
            kinds["sliding"] += 1
        elif -prm[core.P_FS_NEG] < f < prm[core.P_FS_POS]:
            kinds["stuck"] += 1
        else:
            kinds["breakaway"] += 1
    assert min(kinds.values()) > 100, kinds
