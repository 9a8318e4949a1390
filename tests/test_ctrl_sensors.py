"""Sensor layer: encoder quantisation, seeded pressure noise, 95 Hz filter."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.plant import Measurement
from controller.sensors import SensorConfig, SensorLayer


def _m(y: float = 0.123456789, pa: float = 2.0e5, pb: float = 3.0e5) -> Measurement:
    return Measurement(0.0, y, pa, pb, 6.0e5)


@pytest.mark.parametrize(("y", "q"), [(0.123456789, 0.12346), (0.1234549, 0.12345),
                                      (0.0, 0.0), (0.6, 0.6), (0.000004, 0.0)])
def test_encoder_quantisation(y: float, q: float) -> None:
    out = SensorLayer(SensorConfig()).measure(_m(y))
    assert out.y == pytest.approx(q, abs=1e-12)
    assert round(out.y / 1e-5) * 1e-5 == pytest.approx(out.y, abs=1e-15)


def test_off_by_configuration() -> None:
    m = _m()
    assert SensorLayer(SensorConfig.ideal()).measure(m) == m


def test_noise_is_seeded() -> None:
    cfg = SensorConfig(pressure_noise_pa=1000.0, seed=3)
    a = [SensorLayer(cfg).measure(_m()).pa for _ in range(2)]
    assert a[0] == a[1]
    layer = SensorLayer(cfg)
    xs = np.array([layer.measure(_m()).pa for _ in range(4000)])
    assert xs.std() == pytest.approx(1000.0, rel=0.05)
    assert abs(xs.mean() - 2.0e5) < 100.0
    other = SensorLayer(cfg.with_seed(4)).measure(_m()).pa
    assert other != a[0]


def test_first_order_filter_step_response() -> None:
    layer = SensorLayer(SensorConfig(filter_pressures=True), ts=1e-3)
    alpha = 1 - math.exp(-2 * math.pi * 95.0 * 1e-3)
    layer.measure(_m(pa=1.0e5))
    for k in range(1, 6):
        z = layer.measure(_m(pa=2.0e5)).pa
        assert z == pytest.approx(2.0e5 - 1.0e5 * (1 - alpha) ** k, rel=1e-12)


@pytest.mark.parametrize("field, value, said", [
    ("pressure_noise_pa", True, "got a bool"),  # was taken as 1 Pa
    ("resolution_m", True, "got a bool"),  # was taken as a 1 m encoder
    ("seed", -1, ">= 0"),  # failed later, inside numpy, at the first run
    ("seed", 1.5, "an integer"),
    ("cutoff_hz", float("nan"), "not finite"),
    ("quantise", 1, "true or false"),
])
def test_bad_sensor_config_names_the_field(field: str, value: object, said: str) -> None:
    with pytest.raises(ValueError, match=f"SensorConfig.{field} = .*{said}"):
        SensorConfig(**{field: value})


def test_sensor_config_numbers_of_any_kind() -> None:
    cfg = SensorConfig(pressure_noise_pa=np.float32(500.0), seed=np.int64(3))
    assert cfg.pressure_noise_pa == 500.0 and type(cfg.pressure_noise_pa) is float
    assert cfg.seed == 3 and type(cfg.seed) is int
