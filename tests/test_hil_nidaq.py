"""The NI backend against the nidaqmx test double (tests/nidaq_double.py).

The double binds every call to the installed nidaqmx 1.7.0 signatures and enums, so
these tests check the calls (channels, units, timing, watchdog) that the real driver
would receive. Nothing here has run on a real card.
"""

from __future__ import annotations

import dataclasses

import nidaqmx.constants as C  # noqa: N812
import numpy as np
import pytest
from nidaq_double import FakeCard

from controller.experiment import run_closed_loop
from controller.references import multistep
from controller.sensors import SensorConfig, SensorLayer
from controller.smc import Smc3
from hil.bridge import RigPlant, SafetyTrip
from hil.clock import ManualTime
from hil.config import RigConfig
from hil.daq import RigError
from hil.log import read_log
from hil.nidaq import NidaqDaq
from hil.virtual import VirtualDaq
from plant_fmu.params import InitialState

MODE_1 = (True, False, False, True)


def _cfg(**tables: object) -> RigConfig:
    c = RigConfig()
    c = c.replace(loop=dataclasses.replace(c.loop, realtime=False))
    return c.replace(**tables) if tables else c


def _rig(card: FakeCard, cfg: RigConfig | None = None, **kw: object) -> tuple[RigPlant, NidaqDaq]:
    cfg = cfg or _cfg()
    daq = NidaqDaq(cfg, api=card.api())
    # the double's clock is its sample count: the bridge's clock (software watchdog,
    # the time-based skip estimate) is a fake one too, so a stall of this machine
    # cannot trip the run
    return RigPlant(daq, cfg, install_signals=False, time_source=ManualTime(),
                    **kw), daq  # type: ignore[arg-type]


def test_channels_units_and_timing() -> None:
    card = FakeCard()
    rig, _ = _rig(card)
    with rig:
        rig.reset()
        ai = card.find("add_ai")
        assert [a["physical_channel"] for _, a in ai] == ["Dev1/ai0", "Dev1/ai1", "Dev1/ai2"]
        for _, a in ai:
            assert a["units"] is C.VoltageUnits.VOLTS
            assert a["terminal_config"] is C.TerminalConfiguration.RSE
            assert (a["min_val"], a["max_val"]) == (0.0, 5.0)
        (_, ci), = card.find("add_ci")
        assert ci["counter"] == "Dev1/ctr0"
        assert ci["decoding_type"] is C.EncoderType.X_4
        assert ci["units"] is C.LengthUnits.METERS
        assert ci["dist_per_pulse"] == pytest.approx(4e-5)  # 0.01 mm per count, X4
        assert ci["initial_pos"] == 0.0
        (_, do), = card.find("add_do")
        assert do["lines"] == ",".join(f"Dev1/port0/line{i}" for i in range(4))
        assert do["line_grouping"] is C.LineGrouping.CHAN_FOR_ALL_LINES
        timing = dict(card.find("cfg_samp_clk_timing"))
        assert set(timing) == {"hil_ai", "hil_ci"}  # DO on demand by default
        for name in ("hil_ai", "hil_ci"):
            assert timing[name]["rate"] == 1000.0
            assert timing[name]["sample_mode"] is C.AcquisitionType.HW_TIMED_SINGLE_POINT
        assert timing["hil_ai"]["source"] == ""  # onboard clock: the master
        assert timing["hil_ci"]["source"] == "/Dev1/ai/SampleClock"


def test_start_order_safe_levels_first_and_watchdog() -> None:
    card = FakeCard()
    rig, _ = _rig(card)
    with rig:
        rig.reset()
        order = [(o, m) for o, m, _ in card.calls if m in ("start", "write_one_sample_multi_line")]
        assert order[0] == ("hil_do", "start")
        assert order[1] == ("hil_do", "write_one_sample_multi_line")
        assert order.index(("hil_wd", "start")) < order.index(("hil_ai", "start"))
        assert order.index(("hil_ci", "start")) < order.index(("hil_ai", "start"))
        (_, first_write), = [(o, a) for o, m, a in card.calls
                             if m == "write_one_sample_multi_line"][:1]
        assert first_write["data"] == (False, False, False, False)
        (_, exp), = card.find("cfg_watchdog_do_expir_states")
        states = {e.physical_channel: e.expiration_state for e in exp["expiration_states"]}
        assert states == {f"Dev1/port0/line{i}": C.Level.LOW for i in range(4)}
        assert card.find("__init__")[-1][0] == "WatchdogTask"
        assert card.find("__init__")[-1][1]["timeout"] == 0.02
        rig.arm()
        for _ in range(10):
            rig.step(MODE_1)
        assert card.watchdog is not None and card.watchdog.resets == 10
        assert card.do_levels(card.tasks["hil_do"].do_lines) == MODE_1
    # closed: lines at the safe levels, every task and the watchdog cleared
    assert card.lines == {f"Dev1/port0/line{i}": False for i in range(4)}
    assert card.tasks == {}
    assert ("hil_wd", "close", {}) in card.calls


def test_active_low_valves_expire_high() -> None:
    card = FakeCard()
    cfg = _cfg()
    cfg = cfg.replace(valves=dataclasses.replace(cfg.valves, active_high=False))
    rig, _ = _rig(card, cfg)
    with rig:
        rig.reset()
        (_, exp), = card.find("cfg_watchdog_do_expir_states")
        assert {e.expiration_state for e in exp["expiration_states"]} == {C.Level.HIGH}
        assert card.do_levels(card.tasks["hil_do"].do_lines) == (True,) * 4


def test_hw_timed_outputs_use_the_ai_clock() -> None:
    card = FakeCard()
    cfg = _cfg()
    cfg = cfg.replace(valves=dataclasses.replace(cfg.valves, do_timing="hw_timed"))
    rig, _ = _rig(card, cfg)
    with rig:
        rig.reset()
        timing = dict(card.find("cfg_samp_clk_timing"))
        assert timing["hil_do"]["source"] == "/Dev1/ai/SampleClock"
        assert timing["hil_do"]["sample_mode"] is C.AcquisitionType.HW_TIMED_SINGLE_POINT


def test_missing_driver_is_a_clear_error() -> None:
    daq = NidaqDaq(_cfg())  # the real nidaqmx: no NI-DAQmx library on this machine
    with pytest.raises(RigError, match="NI-DAQmx driver not found.*--rig virtual"):
        daq.start()


def test_watchdog_unsupported_falls_back_or_refuses() -> None:
    card = FakeCard(watchdog_supported=False)
    rig, daq = _rig(card)
    with rig:
        rig.reset()
        assert any("card DO watchdog not available" in w for w in rig.warnings)
        assert daq.watchdog is None
    cfg = _cfg()
    cfg = cfg.replace(safety=dataclasses.replace(cfg.safety, device_watchdog_required=True))
    rig, _ = _rig(FakeCard(watchdog_supported=False), cfg)
    with pytest.raises(RigError, match="device_watchdog_required"), rig:
        rig.reset()


def test_late_reads_are_counted_and_skipped_not_burst() -> None:
    card = FakeCard()
    rig, daq = _rig(card)
    with rig:
        rig.reset()
        rig.arm()
        rig.step(MODE_1)
        card.pending_late = 2  # the loop missed two clocks: the driver reports -209800
        m = rig.step(MODE_1)
        assert daq.late_reads == 1
        assert rig.k == 4 and m.t == pytest.approx(0.004)
        assert rig.missed == 2 and rig.overruns == 1
        y_before = rig.step(MODE_1).y
        assert rig.k == 5
        card.pending_late = 1  # the encoder read shares the late clock: it reports too
        m = rig.step(MODE_1)
        assert daq.late_reads == 2  # one per late cycle, whichever reads reported it
        assert m.y == y_before and rig.trip_reason in (None, "")  # last position held
        rig.step(MODE_1)
        assert rig.trip_reason in (None, "") and rig.k == 8  # the run goes on


def test_card_watchdog_expires_when_the_loop_stalls() -> None:
    card = FakeCard()
    rig, _ = _rig(card)
    with rig:
        rig.reset()
        rig.arm()
        for _ in range(3):
            rig.step(MODE_1)
        assert card.do_levels(card.tasks["hil_do"].do_lines) == MODE_1
        card.pending_late = 25  # 25 clocks without reset_timer > 20 ms timeout
        with pytest.raises(SafetyTrip, match="overrun"):
            rig.step(MODE_1)
        assert card.expired
        assert card.do_levels(card.tasks["hil_do"].do_lines) == (False,) * 4


def _virtual_world(cfg: RigConfig):
    """A double's world made of the virtual rig's plant and sensor chain."""
    vd = VirtualDaq(cfg, time_source=ManualTime())  # its emulated DO watchdog: fake time
    vd.reset_plant(InitialState(y0=0.2))
    vd.start()
    enc = cfg.encoder

    def world(k: int, levels: tuple[bool, bool, bool, bool]):
        vd.kick()
        vd.write(levels)
        if k > 0:
            vd.advance(1)
        raw = vd.read()
        return enc.initial_position_m + raw.counts * enc.resolution_m, raw.volts

    return world


def test_closed_loop_through_the_double_matches_the_virtual_rig(tmp_path) -> None:
    cfg = _cfg()
    cfg = cfg.replace(virtual=dataclasses.replace(cfg.virtual, noise=False))
    ref = multistep(steps_mm=(100.0,), step_period=0.6)
    card = FakeCard(world=_virtual_world(cfg))
    rig_n, _ = _rig(card, cfg, reference=ref, log_path=tmp_path / "n.csv",
                    arm_after_reset=True)
    with rig_n:
        res_n = run_closed_loop(rig_n, Smc3(), ref, SensorLayer(SensorConfig(quantise=False)),
                                InitialState(y0=0.2))
    clock = ManualTime()
    vd = VirtualDaq(cfg, pacing="free", time_source=clock)
    rig_v = RigPlant(vd, cfg, reference=ref, log_path=tmp_path / "v.csv",
                     install_signals=False, arm_after_reset=True, time_source=clock)
    with rig_v:
        res_v = run_closed_loop(rig_v, Smc3(), ref, SensorLayer(SensorConfig(quantise=False)),
                                InitialState(y0=0.2))
    assert res_n.y[-1] > 0.29  # the step was followed
    np.testing.assert_array_equal(res_n.valves, res_v.valves)
    np.testing.assert_allclose(res_n.y, res_v.y, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res_n.pa, res_v.pa, rtol=1e-12)
    ln, lv = read_log(tmp_path / "n.csv"), read_log(tmp_path / "v.csv")
    np.testing.assert_array_equal(ln["counts"], lv["counts"])
    np.testing.assert_array_equal(ln["v1"], lv["v1"])


def test_encoder_counting_down_still_gives_plus_y() -> None:
    cfg = _cfg()
    cfg = cfg.replace(encoder=dataclasses.replace(cfg.encoder, direction=-1,
                                                  initial_position_m=0.1))
    card = FakeCard(world=_virtual_world(cfg))
    rig, _daq = _rig(card, cfg)
    with rig:
        m0 = rig.reset()
        assert m0.y == pytest.approx(0.2, abs=1e-9)
        rig.arm()
        for _ in range(150):
            m = rig.step(MODE_1)
        raw = rig._raw
        assert m.y > m0.y + 1e-3  # moved +y
        assert raw.counts < -10_000  # while the counter counted down from 0 at 0.1 m
        assert m.y == pytest.approx(0.1 - raw.counts * 1e-5, abs=1e-12)


def test_shutdown_errors_become_notes_and_shutdown_goes_on() -> None:
    card = FakeCard()
    rig, daq = _rig(card)
    rig.reset()
    errors = daq.api.errors

    def boom(what: str):
        def fail(*args: object, **kwargs: object) -> None:
            raise errors.DaqError(f"{what} failed", -200000)
        return fail

    daq.tasks["hil_ai"].stop = boom("ai stop")
    daq.tasks["hil_ci"].close = boom("ci close")
    daq.watchdog.close = boom("wd close")
    rig.close()
    assert any(n.startswith("stop hil_ai: ") and "ai stop failed" in n for n in daq.notes)
    assert any(n.startswith("close hil_ci: ") and "ci close failed" in n for n in daq.notes)
    assert any(n.startswith("close hil_wd: ") and "wd close failed" in n for n in daq.notes)
    assert daq.closed and daq.tasks == {} and daq.watchdog is None
