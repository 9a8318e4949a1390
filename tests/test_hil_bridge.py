"""The bridge's wiring, on a fake clock: the log's row type, a log across resets, the
DAQ protocol's optional parts, and the sample clock a DAQ gets.

Everything here runs on :class:`hil.clock.ManualTime` (deterministic, no wall time).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from controller.plant import Measurement
from hil.bridge import RigPlant
from hil.clock import ManualTime, SelfPacedClock, SoftwarePacedClock
from hil.config import RigConfig
from hil.daq import DaqBase, RawSample
from hil.log import COLUMNS, LogRow, SampleLog, read_log
from hil.virtual import VirtualDaq
from plant_fmu.logschema import COLUMNS as LOG_COLUMNS
from plant_fmu.params import InitialState

MODE_1 = (True, False, False, True)


def _cfg() -> RigConfig:
    c = RigConfig()
    return c.replace(loop=dataclasses.replace(c.loop, realtime=False),
                     virtual=dataclasses.replace(c.virtual, noise=False))


def _fake(pacing: str = "realtime", **kw: object) -> tuple[RigPlant, VirtualDaq, ManualTime]:
    cfg = _cfg()
    clock = ManualTime()
    daq = VirtualDaq(cfg, pacing=pacing, time_source=clock)
    return RigPlant(daq, cfg, install_signals=False, time_source=clock, **kw), daq, clock


def test_the_log_row_type_is_the_column_order(tmp_path) -> None:
    assert LogRow._fields == COLUMNS
    assert COLUMNS[:len(LOG_COLUMNS)] == tuple(LOG_COLUMNS)
    # every field a different value: each must come back in its own column
    values: dict[str, object] = {}
    for i, name in enumerate(COLUMNS):
        if name == "fault":
            values[name] = "sensor fault, at once"
        elif name in ("v1", "v2", "v3", "v4", "armed", "overrun"):
            values[name] = i % 2 == 0
        elif name in ("mode", "k", "t_mono_ns", "counts", "skipped", "cmd1", "cmd2", "cmd3",
                      "cmd4"):
            values[name] = 100 + i
        else:
            values[name] = 1000.0 + i + 0.25
    log = SampleLog(tmp_path / "timeseries.csv")
    log.append(LogRow(**values))  # type: ignore[arg-type]
    log.close()
    back = read_log(tmp_path / "timeseries.csv")
    assert list(back) == list(COLUMNS)
    for name, v in values.items():
        got = back[name][0]
        if name == "fault":
            assert got == "sensor fault; at once"
        elif name in ("t", "lateness_us", "compute_us"):  # written with fixed decimals
            assert got == pytest.approx(float(v), abs=1e-3), name
        else:
            assert got == float(v), name


def test_the_log_holds_each_signal_in_its_column(tmp_path) -> None:
    rig, daq, _ = _fake(log_path=tmp_path / "timeseries.csv")
    ms: list[Measurement] = []
    raws: list[RawSample] = []
    truth = []
    with rig:
        ms.append(rig.reset(InitialState(y0=0.3)))
        raws.append(rig._raw)
        truth.append(daq.true_state)
        rig.arm()
        for _ in range(40):
            ms.append(rig.step(MODE_1))
            raws.append(rig._raw)
            truth.append(daq.true_state)
    log = read_log(tmp_path / "timeseries.csv")
    assert log["k"].size == 41
    pa, pb = np.array([m.pa for m in ms]), np.array([m.pb for m in ms])
    assert np.all(pa[10:] > pb[10:] + 1e4)  # filling A, exhausting B: a swap would show
    np.testing.assert_array_equal(log["pa"], pa)
    np.testing.assert_array_equal(log["pb"], pb)
    np.testing.assert_array_equal(log["p_supply"], [m.p_supply for m in ms])
    np.testing.assert_array_equal(log["y"], [m.y for m in ms])
    np.testing.assert_allclose(log["t"], np.arange(41) * 1e-3, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(log["counts"], [r.counts for r in raws])
    for i, name in enumerate(("volts_pa", "volts_pb", "volts_supply")):
        np.testing.assert_array_equal(log[name], [r.volts[i] for r in raws])
    np.testing.assert_array_equal(log["y_true"], [t[0] for t in truth])
    np.testing.assert_array_equal(log["ydot_true"], [t[1] for t in truth])
    # on the fake clock every sample is taken exactly at its deadline
    np.testing.assert_array_equal(np.diff(log["t_mono_ns"]), 1_000_000)
    np.testing.assert_array_equal(log["lateness_us"], 0.0)
    assert log["cmd1"][-1] == -1 and list(log["cmd1"][1:-1]) == [1.0] * 39


def test_a_second_reset_continues_the_log(tmp_path) -> None:
    rig, _, _ = _fake(log_path=tmp_path / "timeseries.csv", arm_after_reset=True)
    with rig:
        rig.reset(InitialState(y0=0.3))
        for _ in range(5):
            rig.step(MODE_1)
        m0 = rig.reset(InitialState(y0=0.25))
        assert m0.t == 0.0 and rig.k == 0  # the run restarts for the controller
        for _ in range(3):
            rig.step(MODE_1)
    log = read_log(tmp_path / "timeseries.csv")
    # every sample of both runs once: 0..5 of the first (5 logged at the reset), then 0..3
    np.testing.assert_array_equal(log["k"], np.arange(10))
    np.testing.assert_array_equal(np.diff(log["k"]), 1 + log["skipped"][1:])
    np.testing.assert_allclose(log["t"], np.r_[np.arange(6), np.arange(4)] * 1e-3, atol=1e-9)
    assert log["cmd1"][5] == -1 and log["v1"][5] == 0  # the safe state at the reset
    assert log["y"][6] == pytest.approx(0.25, abs=1e-5)


class _BenchDaq(DaqBase):
    """A minimal rig that cannot move its plant: only the required members."""

    self_paced = True
    ts = 1e-3

    def __init__(self, counts: int) -> None:
        super().__init__()
        self.counts = counts
        self.index = -1
        self.levels: tuple[bool, ...] = ()

    def start(self) -> None:
        self.notes.append("bench daq: started without a watchdog")

    def read(self) -> RawSample:
        self.index += 1
        return RawSample(self.counts, (0.5, 0.5, 3.4), False, self.index)

    def write(self, levels: tuple[bool, bool, bool, bool]) -> None:
        self.levels = levels

    def stop(self) -> None:
        pass

    def close(self) -> None:
        pass


def test_optional_daq_capabilities_have_protocol_defaults(tmp_path) -> None:
    daq = _BenchDaq(counts=20_000)  # y = 0.2 m
    clock = ManualTime()
    rig = RigPlant(daq, _cfg(), install_signals=False, time_source=clock,
                   log_path=tmp_path / "timeseries.csv")
    assert isinstance(rig.clock, SelfPacedClock)
    with rig:
        rig.reset(InitialState(y0=0.3))  # DaqBase.reset_plant: False, this rig cannot
        rig.step(MODE_1)
    assert any("a real rig cannot be moved by reset" in w for w in rig.warnings)
    assert "bench daq: started without a watchdog" in rig.warnings  # DaqBase.notes
    log = read_log(tmp_path / "timeseries.csv")
    np.testing.assert_array_equal(log["y_true"], log["y"])  # DaqBase.true_state: None
    assert np.isnan(log["ydot_true"]).all()


def test_a_daq_without_the_protocol_is_refused_by_name() -> None:
    class Bare:
        ts = 1e-3
        self_paced = True
        hardware_clock = False

        def start(self) -> None: ...
        def read(self) -> RawSample: ...
        def advance(self, n: int) -> None: ...
        def write(self, levels: tuple[bool, bool, bool, bool]) -> None: ...
        def kick(self) -> None: ...
        def stop(self) -> None: ...
        def close(self) -> None: ...

    with pytest.raises(TypeError, match=r"Bare is not a hil.daq.Daq: missing notes, "
                       r"pressure_filter_hz, reset_plant, true_state \(derive from "
                       r"hil.daq.DaqBase"):
        RigPlant(Bare(), _cfg(), install_signals=False)  # type: ignore[arg-type]


def test_a_free_running_virtual_rig_does_not_claim_a_hardware_clock() -> None:
    rig, daq, clock = _fake(pacing="free")
    assert daq.self_paced and not daq.hardware_clock
    assert isinstance(rig.clock, SelfPacedClock)
    with rig:
        rig.reset(InitialState(y0=0.3))
        t0 = clock.now_ns()
        for _ in range(10):
            rig.step(MODE_1)
        assert clock.now_ns() == t0  # free: nothing waits, not even on the fake clock
        assert rig.k == 10 and daq.sample == 10
        tm = rig.timing()
    # a sample's timing is recorded when its command comes: 10 commands, 9 cycles
    assert tm["hardware_clock"] is False and tm["cycles"] == 9
    assert math.isnan(tm["lateness_us"]["p50"])  # a self-paced clock cannot tell
    paced, _, _ = _fake()
    assert isinstance(paced.clock, SoftwarePacedClock) and not paced.daq.self_paced
    paced.close()


def test_a_run_on_the_fake_clock_is_reproduced_byte_for_byte(tmp_path) -> None:
    def run(path):
        rig, _, clock = _fake(log_path=path, arm_after_reset=True)
        with rig:
            rig.reset(InitialState(y0=0.3))
            for i in range(60):
                if i in (20, 21, 40):
                    clock.advance(0.0023)  # a slow controller: deadlines missed, skipped
                rig.step(MODE_1)
            return rig.timing()

    t1, t2 = run(tmp_path / "a.csv"), run(tmp_path / "b.csv")
    a, b = (tmp_path / "a.csv").read_bytes(), (tmp_path / "b.csv").read_bytes()
    assert a == b  # nothing from the real clock reaches the log
    assert t1 == t2
    # each 2.3 ms delay skips one clock; the second in a row arrives 1.6 ms late
    assert t1["missed_deadlines"] == 3 and t1["overrun_cycles"] == 3
    assert t1["lateness_us"]["max"] == 1600.0 and t1["compute_us"]["max"] == 2300.0
    log = read_log(tmp_path / "a.csv")
    assert log["skipped"].sum() == 3 and np.all(np.diff(log["k"]) == 1 + log["skipped"][1:])


def test_a_fault_message_is_escaped_once_where_it_is_written(tmp_path, monkeypatch) -> None:
    from hil import log as log_mod

    escaped: list[str] = []
    real = log_mod.csv_field
    monkeypatch.setattr(log_mod, "csv_field", lambda s: escaped.append(s) or real(s))
    reason = "sensor fault, pa at 9.9 V\nout of range"
    # through the bridge: its row carries the reason as it is, the log escapes it
    rig, _, _ = _fake(log_path=tmp_path / "rig.csv")
    with rig:
        rig.reset(InitialState(y0=0.3))
        rig.trip(reason)
    assert escaped == [reason]
    # the log: once per message, however many rows carry it
    row = LogRow(**{name: 0 for name in COLUMNS})._replace(fault=reason)
    log = SampleLog(tmp_path / "timeseries.csv")
    for k in range(30):
        log.append(row._replace(k=k))
    log.append(row._replace(k=30, fault="watchdog"))
    log.close()
    faults = list(read_log(tmp_path / "timeseries.csv")["fault"])
    assert faults == ["sensor fault; pa at 9.9 V out of range"] * 30 + ["watchdog"]
    assert escaped == [reason, reason, "watchdog"]
