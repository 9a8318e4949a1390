"""Rig configuration: testbed defaults, the TOML file, sensor and encoder scaling."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from hil.config import (
    PSI_PA,
    TESTBED_TOML,
    PressureSensorConfig,
    RigConfig,
    RigConfigError,
    config_from_dict,
    load_rig_config,
)


def test_testbed_toml_equals_the_defaults() -> None:
    assert load_rig_config(TESTBED_TOML) == RigConfig()
    assert load_rig_config(None) == RigConfig()


def test_defaults_are_the_papers_testbed() -> None:
    c = RigConfig()
    assert c.device.rate_hz == 1000.0 and c.device.ts == pytest.approx(1e-3)
    assert c.encoder.decoding == "X4" and c.encoder.resolution_m == 1e-5
    # X4: four counts per A/B period, so nidaqmx's distance per pulse is 4 counts
    assert c.encoder.dist_per_pulse_m == pytest.approx(4e-5)
    assert [s.channel for s in c.sensors.all()] == ["Dev1/ai0", "Dev1/ai1", "Dev1/ai2"]
    assert len(c.valves.lines) == 4
    assert c.valves.safe_command == (False, False, False, False)
    assert c.virtual.filter_hz == 95.0


def test_p51_scaling_by_hand() -> None:
    s = PressureSensorConfig()
    # 0 psig = atmosphere (1e5 Pa abs, the plant's P_0) at 0.5 V
    assert s.to_pa(0.5) == pytest.approx(1.0e5)
    # full scale: 100 psi gauge at 4.5 V
    assert s.to_pa(4.5) == pytest.approx(1.0e5 + 100 * 6894.757293168361)
    # 0.6 MPa absolute supply = 5 bar gauge = 72.52 psig -> 0.5 + 4 * 72.52/100 V
    assert s.to_volts(6.0e5) == pytest.approx(0.5 + 4.0 * (5.0e5 / PSI_PA) / 100.0)
    assert s.to_volts(6.0e5) == pytest.approx(3.4008, abs=1e-4)
    for p in (1.0e5, 3.3e5, 6.0e5):
        assert s.to_pa(s.to_volts(p)) == pytest.approx(p)
    assert s.in_range(0.5) and s.in_range(4.5)
    assert not s.in_range(0.0)  # disconnected
    assert not s.in_range(4.9)  # beyond the range (saturated output)


def test_absolute_variant() -> None:
    s = PressureSensorConfig(reference="absolute", range_psi=150.0, v_at_zero=1.0,
                             v_at_full=5.0, fault_low_v=0.8, fault_high_v=5.2)
    assert s.to_pa(1.0) == 0.0
    assert s.to_pa(5.0) == pytest.approx(150 * PSI_PA)


@pytest.mark.parametrize(("data", "words"), [
    ({"device": {"rate_hz": -1.0}}, ["device", "rate_hz", "-1.0"]),
    ({"encoder": {"decoding": "X3"}}, ["decoding", "X3"]),
    ({"sensors": {"pa": {"v_at_full": 0.5}}}, ["sensors.pa", "v_at_full"]),
    ({"sensors": {"pa": {"fault_high_v": 4.0}}}, ["fault band", "4.0"]),
    ({"sensors": {"pc": {}}}, ["unknown sensor", "pc"]),
    ({"valves": {"lines": ["a", "b", "c"]}}, ["[valves]", "lines", "an array of 4 strings"]),
    ({"valves": {"lines": ["a", "a", "b", "c"]}}, ["used twice"]),
    ({"valves": {"safe_state": "open"}}, ["safe_state", "open"]),
    ({"safety": {"stroke_min_m": 0.5, "stroke_max_m": 0.4}}, ["stroke_max_m", "0.4"]),
    ({"safety": {"max_consecutive_overruns": 1.5}}, ["max_consecutive_overruns", "1.5"]),
    ({"loop": {"priority": 120}}, ["[loop]", "priority = 120", "[1, 99]"]),
    ({"loop": {"idle_poll": "cpu0"}}, ["[loop]", "idle_poll = 'cpu0'", "expected one of"]),
    ({"encoder": {"direction": 2}}, ["[encoder]", "direction = 2", "(1, -1)"]),
    ({"log": {"flush_interval_s": 0.5}}, ["flush_interval_s", "0.5"]),
    ({"device": {"sample_rate": 1000}}, ["unknown key", "sample_rate"]),
    ({"daq": {}}, ["unknown table", "daq"]),
])
def test_bad_values_name_the_key_and_value(data: dict, words: list[str]) -> None:
    with pytest.raises(RigConfigError) as exc:
        config_from_dict(data)
    for w in words:
        assert w in str(exc.value)


def test_choices_are_declared_once_and_hold_for_values_built_in_code() -> None:
    """A choice is field metadata checked by the one rule (plant_fmu.checks), from a
    file and from code alike; no hand-written check is left beside it."""
    from hil.config import EncoderConfig, LoopConfig, ValvesConfig

    for cls, kw, words in ((LoopConfig, {"idle_poll": "cpu0"}, "loop.idle_poll = 'cpu0'"),
                           (EncoderConfig, {"direction": -2}, "encoder.direction = -2"),
                           (ValvesConfig, {"safe_state": "open"}, "valves.safe_state"),
                           (PressureSensorConfig, {"reference": "sealed"}, "reference")):
        with pytest.raises(RigConfigError, match="expected one of") as exc:
            cls(**kw)
        assert words in str(exc.value)
    assert "_choice" not in Path(__file__).resolve().parents[1].joinpath(
        "hil", "config.py").read_text()


def test_the_gauge_offset_is_the_plant_atmospheric_pressure() -> None:
    from hil import config
    from plant_fmu.params import SupplyParams

    assert SupplyParams().p_atm == config.P_ATM_PA
    assert PressureSensorConfig().offset_pa == SupplyParams().p_atm
    assert PressureSensorConfig(reference="absolute").offset_pa == 0.0


def test_partial_sensor_table_keeps_its_channel(tmp_path) -> None:
    p = tmp_path / "rig.toml"
    p.write_text('[sensors.pb]\nrange_psi = 150.0\n[device]\nread_timeout_s = 0.2\n')
    c = load_rig_config(p)
    assert c.sensors.pb.channel == "Dev1/ai1" and c.sensors.pb.range_psi == 150.0
    assert c.sensors.pa == RigConfig().sensors.pa
    assert c.device.read_timeout_s == 0.2


def test_file_errors(tmp_path) -> None:
    with pytest.raises(RigConfigError, match="no such file"):
        load_rig_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[device\n")
    with pytest.raises(RigConfigError, match="not valid TOML"):
        load_rig_config(bad)


def test_line_levels_follow_polarity() -> None:
    v = RigConfig().valves
    assert v.line_levels((True, False, False, True)) == (True, False, False, True)
    low = dataclasses.replace(v, active_high=False)
    assert low.line_levels((True, False, False, True)) == (False, True, True, False)
    vent = dataclasses.replace(v, safe_state="vent")
    assert vent.safe_command == (False, True, False, True)


def test_sensor_scales_are_computed_once_not_every_sample(monkeypatch) -> None:
    import functools

    from hil.config import PressureSensorConfig, RigConfig
    from hil.daq import RawSample
    from hil.scaling import Scaling

    calls: list[str] = []
    for name in ("offset_pa", "pa_per_v"):
        fn = PressureSensorConfig.__dict__[name].func

        def counted(self, fn=fn, name=name):
            calls.append(name)
            return fn(self)

        cp = functools.cached_property(counted)
        cp.__set_name__(PressureSensorConfig, name)
        monkeypatch.setattr(PressureSensorConfig, name, cp)
    scaling = Scaling(RigConfig())
    first = scaling.to_measurement(RawSample(0, (2.0, 1.5, 3.5)), 0.0)
    for k in range(1, 500):
        m = scaling.to_measurement(RawSample(k, (2.0, 1.5, 3.5)), k * 1e-3)
    assert (m.pa, m.pb, m.p_supply) == (first.pa, first.pb, first.p_supply)
    assert sorted(calls) == ["offset_pa"] * 3 + ["pa_per_v"] * 3  # once per sensor
