"""The rig config checked across its fields and against the plant (issue 22, family 3).

Every case here was accepted before (exit 0, or a trip at run time with exit 3); each
must now be refused before anything runs, with exit status 2 and a message naming
the file, the table(s), the key(s), the value(s) and what was expected.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from hil.cli import main
from hil.config import RigConfig, RigConfigError, channels, config_from_dict

LINES = [f"Dev1/port0/line{i}" for i in range(4)]


@pytest.mark.parametrize(("data", "words"), [
    # every physical channel used once, after normalising case, spaces and ranges
    ({"sensors": {"pb": {"channel": "Dev1/ai0"}}},
     ["[sensors.pb] channel = 'Dev1/ai0'", "[sensors.pa] channel = 'Dev1/ai0'", "used once"]),
    ({"sensors": {"supply": {"channel": " dev1/AI1 "}}},
     ["[sensors.supply] channel = ' dev1/AI1 '", "[sensors.pb]", "dev1/ai1"]),
    ({"valves": {"lines": [LINES[0], "dev1/PORT0/line0 ", LINES[2], LINES[3]]}},
     ["[valves] lines[1]", "[valves] lines[0]", "used once"]),
    ({"valves": {"lines": ["Dev1/port0/line0:1", LINES[2], LINES[3], "Dev1/port0/line4"]}},
     ["[valves] lines[0]", "'Dev1/port0/line0:1'", "names 2 channels", "one channel"]),
    ({"valves": {"lines": ["Dev1/port0/line3:4", LINES[0], LINES[1], LINES[2]]}},
     ["[valves] lines[0]", "names 2 channels"]),
    ({"sensors": {"pa": {"channel": "Dev1/ai0, Dev1/ai5"}}},
     ["[sensors.pa] channel", "names 2 channels"]),
    # the card's terminals behind a name: a DIFF input's negative pin, an encoder's A/B
    ({"device": {"ai_terminal": "DIFF"}, "sensors": {"supply": {"channel": "Dev1/ai8"}}},
     ["[sensors.supply] channel = 'Dev1/ai8'", "DIFF", "negative input of ai0"]),
    ({"valves": {"lines": ["Dev1/port2/line0", LINES[1], LINES[2], LINES[3]]}},
     ["[valves] lines[0] (V1) = 'Dev1/port2/line0'", "[encoder] counter = 'Dev1/ctr0'",
      "PFI8", "A input"]),
    ({"encoder": {"counter": "Dev1/ctr2"},
      "valves": {"lines": ["Dev1/port1/line2", LINES[1], LINES[2], LINES[3]]}},
     ["[valves] lines[0]", "PFI2", "B input on ctr2"]),
    # an empty channel, counter or line
    ({"encoder": {"counter": ""}}, ["[encoder] counter = ''", "empty"]),
    ({"sensors": {"pa": {"channel": "  "}}}, ["[sensors.pa] channel = '  '", "empty"]),
    ({"valves": {"lines": [LINES[0], LINES[1], " ", LINES[3]]}},
     ["[valves] lines[2] (V3) = ' '", "empty"]),
    # the right kind of channel, on the card [device] name
    ({"encoder": {"counter": "Dev1/ai5"}}, ["[encoder] counter = 'Dev1/ai5'", "counter"]),
    ({"sensors": {"pb": {"channel": "Dev1/ctr1"}}}, ["[sensors.pb]", "analog input"]),
    ({"sensors": {"pa": {"channel": "Dev2/ai0"}}},
     ["[sensors.pa] channel = 'Dev2/ai0'", "[device] name = 'Dev1'"]),
    ({"device": {"name": "PXI1Slot2"}}, ["[device] name = 'PXI1Slot2'", "'Dev1/ai0'"]),
    ({"sensors": {"pa": {"channel": "Dev1/ai0:99999999"}}},
     ["[sensors.pa] channel", "at most 256"]),
    # the card's input range holds each sensor's fault band (and so its 0.5-4.5 V)
    ({"device": {"ai_min_v": 1.0}},
     ["[sensors.pa] fault band", "[device] ai_min_v..ai_max_v = [1.0, 5.0]"]),
    ({"device": {"ai_max_v": 4.0}}, ["[device] ai_min_v..ai_max_v = [0.0, 4.0]"]),
    ({"sensors": {"supply": {"fault_low_v": -0.5}}},
     ["[sensors.supply] fault band", "[-0.5, 4.75]", "disconnected"]),
    ({"sensors": {"pb": {"fault_high_v": 5.0}}}, ["[sensors.pb] fault band", "[0.25, 5.0]"]),
    # timeouts against the sample period
    ({"device": {"read_timeout_s": 1e-9}},
     ["[device] read_timeout_s = 1e-09", "two sample periods", "rate_hz = 1000.0"]),
    ({"safety": {"watchdog_timeout_s": 5e-4}},
     ["[safety] watchdog_timeout_s = 0.0005", "two sample periods"]),
    ({"device": {"rate_hz": 10.0}}, ["read_timeout_s = 0.1", "rate_hz = 10.0"]),
    ({"loop": {"spin_s": 0.005}}, ["[loop] spin_s = 0.005", "sample period"]),
    # arming could never pass
    ({"safety": {"min_supply_pa": 9.0e5}},
     ["[safety] min_supply_pa = 900000.0", "full scale", "[sensors.supply] range_psi"]),
    # settings that contradict each other
    ({"safety": {"device_watchdog": False, "device_watchdog_required": True}},
     ["device_watchdog_required = true", "device_watchdog = false"]),
    ({"valves": {"do_timing": "hw_timed",
                 "lines": [f"Dev1/port1/line{i}" for i in range(4)]}},
     ["[valves] lines[0] (V1) = 'Dev1/port1/line0'", "hw_timed", "port0"]),
    # declared ranges (a huge number printed compactly)
    ({"sensors": {"pa": {"range_psi": 1e300}}}, ["range_psi = 1e+300", "(0, 10000]"]),
    ({"sensors": {"pb": {"noise_v": 1e300}}}, ["noise_v = 1e+300", "[0, 1]"]),
    ({"safety": {"stroke_max_m": 1e300}}, ["stroke_max_m = 1e+300"]),
    ({"safety": {"stroke_min_m": -0.1}}, ["stroke_min_m = -0.1"]),
    ({"safety": {"max_speed_m_per_s": 1e300}}, ["max_speed_m_per_s = 1e+300"]),
    ({"safety": {"reset_tolerance_m": 1e300}}, ["reset_tolerance_m = 1e+300"]),
    ({"encoder": {"initial_position_m": -1.0}}, ["initial_position_m = -1.0"]),
    ({"encoder": {"resolution_m": 1e-300}}, ["resolution_m = 1e-300"]),
    ({"virtual": {"filter_hz": 1e300}}, ["filter_hz = 1e+300"]),
    ({"loop": {"cpu": 10**9}}, ["cpu = 1000000000"]),
])
def test_cross_field_and_range_errors_name_the_file_table_key_and_value(
        data: dict, words: list[str]) -> None:
    with pytest.raises(RigConfigError) as exc:
        config_from_dict(data, "rig config 'r.toml'")
    msg = str(exc.value)
    assert msg.startswith("rig config 'r.toml'"), msg
    for w in words:
        assert w in msg, msg
    assert len(msg) < 400 and "0" * 30 not in msg, msg


def _numeric_fields(cls: type, where: str) -> list[tuple[str, dataclasses.Field]]:
    out = []
    for f in dataclasses.fields(cls):
        if f.type in ("float", "int") and not f.metadata.get("choices"):
            out.append((f"{where}.{f.name}", f))
    return out


def test_every_numeric_key_declares_a_finite_range() -> None:
    """The mechanism: a number with no upper (or lower) bound reached the plant and the
    controllers (range_psi = 1e300: DVMPC2 pressures of -1.9e301 Pa, exit 0)."""
    from hil import config as c

    tables = [(c.DeviceConfig, "device"), (c.EncoderConfig, "encoder"),
              (c.PressureSensorConfig, "sensors"), (c.SafetyConfig, "safety"),
              (c.LoopConfig, "loop"), (c.VirtualConfig, "virtual"), (c.LogConfig, "log")]
    open_ended = []
    for cls, where in tables:
        for key, f in _numeric_fields(cls, where):
            rng = f.metadata.get("range")
            if rng is None or not (math.isfinite(rng.lo) and math.isfinite(rng.hi)):
                open_ended.append(key)
    assert open_ended == []


@pytest.mark.parametrize("data", [
    {"sensors": {"pa": {"channel": " dev1/AI0 "}}},  # the same channel, spelled otherwise
    {"device": {"name": "PXI1Slot2"},
     "sensors": {k: {"channel": f"PXI1Slot2/ai{i}"} for i, k in enumerate(("pa", "pb",
                                                                            "supply"))},
     "encoder": {"counter": "pxi1slot2/ctr0"},
     "valves": {"lines": [f"PXI1Slot2/port1/line{i}" for i in range(4)]}},
    {"device": {"rate_hz": 100.0}, "safety": {"watchdog_timeout_s": 0.05},
     "loop": {"spin_s": 0.001}},
])
def test_a_consistent_rig_is_accepted(data: dict) -> None:
    cfg = config_from_dict(data)
    assert isinstance(cfg, RigConfig)


def test_channels_expand_ranges_and_normalise() -> None:
    assert channels(" Dev1/Port0/Line3:1 ") == [f"dev1/port0/line{i}" for i in (1, 2, 3)]
    assert channels("Dev1/ai0, Dev1/ai2") == ["dev1/ai0", "dev1/ai2"]
    with pytest.raises(ValueError, match="at most 256"):
        channels("Dev1/ai0:1000")


def test_a_replaced_table_is_checked_across_again() -> None:
    """Overrides in code (the commands' options) go through the same rule."""
    cfg = RigConfig()
    with pytest.raises(RigConfigError, match="watchdog_timeout_s"):
        cfg.replace(safety=dataclasses.replace(cfg.safety, watchdog_timeout_s=1e-6))


def _run(tmp_path: Path, rig: str, params: str | None = None,
         command: str = "run") -> tuple[int, Path]:
    out = tmp_path / "out"
    args = [command, "--rig", "virtual", "--out", str(out), "--no-realtime",
            "--max-lateness", "1.0"]
    if rig:  # else the testbed's defaults
        cfg = tmp_path / "rig.toml"
        cfg.write_text(rig)
        args += ["--config", str(cfg)]
    if command == "run":
        args += ["--controller", "smc3", "--duration", "0.2"]
    else:
        args += ["--free-run", "--duration", "10"]
    if params is not None:
        p = tmp_path / "p.toml"
        p.write_text(params)
        args += ["--params", str(p)]
    return main(args), out


SHORT_PLANT = ('[plant]\nstroke = 0.25\n[initial]\ny0 = 0.1\n[trajectory]\nkind = "sine"\n'
               "offset = 0.1\namplitude = 0.05\n")


@pytest.mark.parametrize("command", ["run", "identify"])
@pytest.mark.parametrize(("rig", "params", "words"), [
    # the examples: exit 0 (or 3 at run time) before
    ('[sensors.pb]\nchannel = "Dev1/ai0"\n', None, ["[sensors.pb] channel"]),
    ("[sensors.pa]\nrange_psi = 1e300\n", None, ["range_psi = 1e+300"]),
    ("[safety]\nwatchdog_timeout_s = 1e-6\n", None, ["watchdog_timeout_s = 1e-06"]),
    ("[device]\nread_timeout_s = 1e-9\n", None, ["read_timeout_s = 1e-09"]),
    # soft limits outside the cylinder, the file's and the plant's
    ("[safety]\nstroke_max_m = 0.7\n", None,
     ["[safety] stroke_max_m = 0.7", "L = 0.6 m", "Table 1"]),
    ("", SHORT_PLANT,
     ["testbed's rig defaults", "stroke_max_m = 0.59", "L = 0.25 m", "p.toml' [plant]"]),
    ("[encoder]\ninitial_position_m = 0.65\n", None, ["initial_position_m = 0.65"]),
    # arming could never pass on the plant's supply (exit 3 at run time before)
    ("[safety]\nmin_supply_pa = 7e5\n", None,
     ["[safety] min_supply_pa = 700000.0", "p_supply = 600000.0"]),
    # a sensor that cannot read the supply pressure (the virtual rig tripped at reset)
    ("[sensors.pa]\nrange_psi = 50.0\n", None,
     ["[sensors.pa] range_psi = 50.0", "p_supply = 600000.0"]),
])
def test_the_commands_refuse_it_with_status_2_before_anything_runs(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str, rig: str,
        params: str | None, words: list[str]) -> None:
    rc, out = _run(tmp_path, rig, params, command)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err
    for w in [str(tmp_path / "rig.toml") if rig else "rig", *words]:
        assert w in err, err
    assert not out.exists()


def test_a_short_plant_runs_with_limits_inside_it(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """The virtual rig started its plant at the default 0.3 m before the run's reset:
    'InitialState.y0 = 0.3' (no file, no table) for any plant shorter than that."""
    rc, out = _run(tmp_path, "[safety]\nstroke_min_m = 0.01\nstroke_max_m = 0.24\n",
                   SHORT_PLANT)
    assert rc == 0, capsys.readouterr().err
    assert (out / "metrics.json").is_file()


def test_a_fault_reading_is_printed_compactly() -> None:
    from controller.plant import Measurement
    from hil.daq import RawSample
    from hil.safety import SafetyMonitor

    mon = SafetyMonitor(RigConfig(), 1e-3)
    msg = mon.check(RawSample(0, (1e300, 1.0, 3.0)), Measurement(0.0, 0.3, 2e5, 2e5, 6e5),
                    None, False)
    assert msg is not None and "1e+300 V" in msg and len(msg) < 200, msg
