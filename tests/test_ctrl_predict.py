"""Algorithm 1 predictor: the plant core's physics, valve delays, stiction."""

from __future__ import annotations

import numpy as np

from controller import predict
from controller.modes import PAPER_THREE_MODES
from plant_fmu import core
from plant_fmu.params import PlantParams

PRM = PlantParams().vector()


def test_euler_step_is_algorithm_1_on_the_core() -> None:
    y, v, pa, pb = 0.3, 0.2, 3.0e5, 2.0e5
    o = (1.0, 0.0, 0.0, 1.0)
    m1, m2, m3, m4 = core.valve_mass_flows(pa, pb, *o, PRM)
    dpa, dpb = core.pressure_rates(y, v, pa, pb, m1 - m2, m3 - m4, PRM)
    a = core.acceleration(y, v, pa, pb, 0.0, PRM)
    out = predict.euler_step(y, v, pa, pb, *o, PRM, 1e-3)
    assert out == (y + 1e-3 * v, v + 1e-3 * a, pa + 1e-3 * dpa, pb + 1e-3 * dpb)


def test_stiction_stops_the_prediction() -> None:
    # sliding slowly with balanced pressures: friction stops the piston, exactly
    y, v, pa, pb = predict.euler_step(0.3, 1e-3, 2e5, 2e5, 0.0, 0.0, 0.0, 0.0, PRM, 1e-3)
    assert v == 0.0
    y2, v2, _, _ = predict.euler_step(y, v, pa, pb, 0.0, 0.0, 0.0, 0.0, PRM, 1e-3)
    assert (y2, v2) == (y, 0.0)


def test_mass_changes_the_prediction() -> None:
    heavy = PlantParams(mass=3.36).vector()
    a = predict.euler_step(0.3, 0.2, 4e5, 1e5, 0.0, 0.0, 0.0, 0.0, PRM, 1e-3)
    b = predict.euler_step(0.3, 0.2, 4e5, 1e5, 0.0, 0.0, 0.0, 0.0, heavy, 1e-3)
    assert b[1] < a[1]


def test_lag_flows_follow_the_sent_commands() -> None:
    modes = PAPER_THREE_MODES.table()
    lag = np.zeros((3, 4, 4))
    # nothing sent yet: mode 1 opens only after tau_open = 4 steps
    buf = np.zeros((4 + 128, 4))
    predict._lag_flows(buf, 4, 0, 4, 4, 1, modes, lag)
    assert lag.sum() == 0.0
    # mode 1 sent for the last 4 samples; the candidate all-off closes after tau_close
    buf[:4] = modes[0]
    predict._lag_flows(buf, 4, 0, 4, 4, 1, modes, lag)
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
            y, v, pa, pb = predict.euler_step(y, v, pa, pb, o, 0.0, 0.0, o, PRM, 1e-3)
        return y

    for n, tol_mm in ((30, 0.5), (61, 3.0)):
        out = simulate(PlantParams(), InitialState(y0=0.2), np.tile([1.0, 0, 0, 1.0], (n, 1)))
        assert abs(predicted(n) - out[-1, 0]) * 1e3 < tol_mm
        assert out[-1, 0] - 0.2 > 0.003  # and the piston did move
