"""SMC3: the law (20)-(21) and its derivative estimator."""

from __future__ import annotations

import math

import pytest

from controller.modes import PAPER_THREE_MODES, SEVEN_MODES
from controller.plant import Measurement
from controller.references import multistep
from controller.smc import Smc3, Smc3Config, sliding_surface, smc3_mode


def test_sliding_surface_eq_20() -> None:
    w, xi = 86.9, 1.77
    s = sliding_surface(0.001, 0.01, 1.0, w, xi)
    assert s == pytest.approx(1.0 / w**2 + 2 * xi * 0.01 / w + 0.001, rel=1e-14)


@pytest.mark.parametrize(("s", "mode"), [(0.6e-3, 1), (-0.6e-3, 2), (0.5e-3, 3),
                                         (-0.52e-3, 3), (0.52e-3, 3), (0.0, 3)])
def test_mode_eq_21(s: float, mode: int) -> None:
    assert smc3_mode(s, 0.52e-3) == mode


def test_seven_mode_roles() -> None:
    assert smc3_mode(1.0, 0.1, SEVEN_MODES) == 7 - 6  # push_pos = mode 1
    assert SEVEN_MODES.command(smc3_mode(-1.0, 0.1, SEVEN_MODES)) == (False, True, True, False)
    assert SEVEN_MODES.command(smc3_mode(0.0, 0.1, SEVEN_MODES)) == (False,) * 4


def _meas(t: float, y: float) -> Measurement:
    return Measurement(t, y, 2e5, 2e5, 6e5)


def test_controller_commands_by_error_sign() -> None:
    ref = multistep(0.2, (100.0,), 1.0)  # y_d = 0.3 m
    for y, expected in ((0.29, 1), (0.31, 2), (0.3, 3)):
        c = Smc3()
        cmd = None
        for k in range(50):  # at rest: the derivative estimates stay 0
            cmd = c.step(_meas(k * 1e-3, y), ref)
        assert c.mode == expected
        assert cmd == PAPER_THREE_MODES.command(expected)


def test_velocity_and_acceleration_estimates_on_a_ramp() -> None:
    ref = multistep(0.2, (100.0,), 1.0)
    c = Smc3(Smc3Config())
    v = 0.25  # m/s
    for k in range(300):
        c.step(_meas(k * 1e-3, 0.1 + v * k * 1e-3), ref)
    assert c.velocity == pytest.approx(v, rel=1e-6)
    assert abs(c.acceleration) < 1e-6
    # with the ramp below the target, s = e - 2 xi v / omega (e_dot = -v)
    e = 0.3 - (0.1 + v * 0.299)
    assert c.s == pytest.approx(e - 2 * 1.77 * v / 86.9, abs=1e-6)


def test_filter_cutoffs_shape_the_response() -> None:
    ref = multistep(0.2, (100.0,), 1.0)
    fast = Smc3(Smc3Config(f_vel_hz=400.0))
    slow = Smc3(Smc3Config(f_vel_hz=20.0))
    for c in (fast, slow):
        for k in range(6):
            c.step(_meas(k * 1e-3, 0.2 + 0.1 * k * 1e-3), ref)
    assert slow.velocity < fast.velocity < 0.1
    assert fast.velocity == pytest.approx(
        0.1 * (1 - math.exp(-2 * math.pi * 400 * 1e-3)) * sum(
            math.exp(-2 * math.pi * 400 * 1e-3) ** i for i in range(5)), rel=1e-9)


def test_bad_config() -> None:
    with pytest.raises(ValueError, match="omega"):
        Smc3Config(omega=-1.0)
    with pytest.raises(ValueError, match="hold_samples"):
        Smc3Config(hold_samples=0)


@pytest.mark.parametrize("field, value, said", [
    ("omega", float("nan"), "expected a finite number \\(rad/s\\), got not finite"),
    ("xi", 0.0, "expected a finite number > 0 \\(-\\)"),
    ("epsilon_mm", "0.5", "got a string"),
    ("f_vel_hz", True, "got a bool"),
    ("hold_samples", 2.5, "expected an integer"),
])
def test_bad_config_names_field_and_value(field: str, value: object, said: str) -> None:
    with pytest.raises(ValueError, match=f"Smc3Config.{field} = .*{said}"):
        Smc3Config(**{field: value})


def test_config_takes_numpy_numbers() -> None:
    import numpy as np

    from controller import kernels

    c = Smc3Config(omega=np.float64(80.0), hold_samples=np.int64(2))
    assert c.hold_samples == 2 and type(c.hold_samples) is int
    assert Smc3(c).pi[kernels.SMC_HOLD_SAMPLES] == 2


def test_controller_ts_is_checked() -> None:
    with pytest.raises(ValueError, match=r"Smc3.ts = 0.0: expected a finite number > 0 \(s\)"):
        Smc3(ts=0.0)
