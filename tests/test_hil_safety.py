"""Fault injection on the virtual rig: one test per fault, each must reach the safe
state within one sample; plus arming, and the Plant conformance suite on the bridge.

"Within one sample" is checked twice: the safe write is recorded at the index of
the sample that showed the fault (before the next sample clock), and its time is
less than one period after that sample's deadline.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import threading
import time

import pytest

from controller.conformance import check_plant
from controller.experiment import run_closed_loop
from controller.references import multistep
from controller.smc import Smc3
from hil.bridge import ArmingError, RigPlant, SafetyTrip
from hil.config import RigConfig
from hil.log import read_log
from hil.virtual import VirtualDaq
from plant_fmu.params import InitialState, PlantParams

MODE_1 = (True, False, False, True)  # fill A, exhaust B: +y
SAFE = (False, False, False, False)
TS_NS = 1_000_000


def _bound_ns(rig: RigPlant) -> int:
    """One sample under SCHED_FIFO; 10 samples for a plain process (not root)."""
    fifo = rig.tuning is not None and rig.tuning.sched_fifo
    return TS_NS if fifo else 10 * TS_NS


LOOSE = {"max_lateness_s": 1.0, "max_consecutive_overruns": 10_000, "watchdog_timeout_s": 1.0}


def _cfg(**safety: object) -> RigConfig:
    """Test config; limits not under test are loosened so that a scheduling stall of
    this shared machine cannot trip the rig before the injected fault does."""
    safety = {**LOOSE, **safety}
    c = RigConfig()
    # SCHED_FIFO when permitted (root) as on the rig, so the one-sample bound below is
    # about the bridge, not about other processes; no mlockall inside pytest
    c = c.replace(loop=dataclasses.replace(c.loop, mlock=False),
                  virtual=dataclasses.replace(c.virtual, noise=False))
    c = c.replace(safety=dataclasses.replace(c.safety, **safety))
    return c


@pytest.fixture
def armed():  # noqa: ANN201
    """A running, armed virtual rig with valves in mode 1 for 5 samples."""
    made: list[RigPlant] = []

    def make(cfg: RigConfig | None = None, y0: float = 0.3, log=None, signals=False):  # noqa: ANN001, ANN202
        cfg = cfg or _cfg()
        daq = VirtualDaq(cfg, record_writes=True)
        rig = RigPlant(daq, cfg, install_signals=signals, log_path=log)
        made.append(rig)
        rig.reset(InitialState(y0=y0))
        rig.arm()
        for _ in range(5):
            rig.step(MODE_1)
        assert daq.levels == MODE_1  # the valves are really open before the fault
        return rig, daq

    yield make
    for r in made:
        r.close()


def _assert_safe_within_one_sample(rig: RigPlant, daq: VirtualDaq, k_fault: int) -> None:
    assert daq.levels == SAFE
    first_safe = next(w for w in daq.writes if w.sample >= k_fault and w.levels == SAFE)
    assert first_safe.sample == k_fault  # written before the next sample clock
    assert all(w.levels == SAFE for w in daq.writes if w.sample >= k_fault)
    # and in wall time: less than one period after the faulty sample was read
    taken = rig._t_sample_ns
    assert 0 <= first_safe.t_ns - taken < _bound_ns(rig), (first_safe.t_ns - taken) / 1e3
    # latched: the controller cannot reopen the valves
    with pytest.raises(SafetyTrip):
        rig.step(MODE_1)
    assert daq.levels == SAFE


def test_valves_stay_closed_until_armed() -> None:
    cfg = _cfg()
    daq = VirtualDaq(cfg, record_writes=True)
    with RigPlant(daq, cfg, install_signals=False) as rig:
        rig.reset(InitialState(y0=0.3))
        for _ in range(10):
            rig.step(MODE_1)
        assert {w.levels for w in daq.writes} == {SAFE}
        assert not rig.armed
        rig.arm()
        rig.step(MODE_1)
        assert daq.levels == MODE_1


def test_arming_refuses_outside_the_stroke_limits_and_low_supply() -> None:
    cfg = _cfg()
    with RigPlant(VirtualDaq(cfg), cfg, install_signals=False) as rig:
        rig.reset(InitialState(y0=0.005))
        with pytest.raises(ArmingError, match="soft stroke limits"):
            rig.arm()
    low = PlantParams().with_values(p_supply=3.0e5)
    with RigPlant(VirtualDaq(cfg, params=low), cfg, install_signals=False) as rig:
        rig.reset(InitialState(y0=0.3))
        with pytest.raises(ArmingError, match="supply pressure 300000 Pa"):
            rig.arm()
    with pytest.raises(ArmingError, match="reset"):
        RigPlant(VirtualDaq(cfg), cfg, install_signals=False).arm()


def test_exception_in_the_controller() -> None:
    cfg = _cfg()
    daq = VirtualDaq(cfg, record_writes=True)
    rig = RigPlant(daq, cfg, install_signals=False, arm_after_reset=True)
    at_raise: list[int] = []

    class Boom(Smc3):
        def step(self, measurement, reference):  # noqa: ANN001, ANN201
            if measurement.t >= 0.008:
                at_raise.append(len(daq.writes))
                raise ZeroDivisionError("controller bug")
            return MODE_1

    with pytest.raises(ZeroDivisionError), rig:
        run_closed_loop(rig, Boom(), multistep(y_start=0.3, steps_mm=(50.0,)))
    k = rig.k
    assert daq.writes[at_raise[0] - 1].levels == MODE_1  # open when the bug struck
    assert rig.trip_reason.startswith("exception: ZeroDivisionError")
    assert daq.closed and daq.levels == SAFE
    after = daq.writes[at_raise[0]:]
    assert after and all(w.levels == SAFE for w in after)
    assert after[0].sample == k  # before the next sample clock
    assert 0 <= after[0].t_ns - rig._t_sample_ns < _bound_ns(rig)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal(armed, sig: signal.Signals) -> None:  # noqa: ANN001
    before = signal.getsignal(sig)
    rig, daq = armed(signals=True)
    sent: list[int] = []

    def send() -> None:
        sent.append(time.perf_counter_ns())
        os.kill(os.getpid(), sig)

    threading.Timer(0.01, send).start()
    with pytest.raises(SafetyTrip, match=f"{sig.name} received"):
        for _ in range(2000):
            rig.step(MODE_1)
    assert daq.levels == SAFE
    w = next(w for w in daq.writes if w.levels == SAFE and w.t_ns >= sent[0])
    assert w.t_ns - sent[0] < _bound_ns(rig)
    rig.close()
    assert signal.getsignal(sig) == before  # the handlers are given back


def test_overrun_consecutive(armed) -> None:  # noqa: ANN001
    rig, daq = armed(_cfg(max_consecutive_overruns=3, max_lateness_s=0.05))
    # each "controller" below takes 1.5 ms: every deadline is missed
    with pytest.raises(SafetyTrip, match="4 consecutive missed deadlines") as exc:
        for _ in range(10):
            time.sleep(0.0015)  # the "controller" takes 1.5 ms: every deadline is missed
            rig.step(MODE_1)
    assert rig.overruns == 4
    _assert_safe_within_one_sample(rig, daq, exc.value.sample)


def test_overrun_lateness(armed) -> None:  # noqa: ANN001
    rig, daq = armed(_cfg(max_lateness_s=0.005))
    time.sleep(0.008)  # one 8 ms stall > max_lateness_s = 5 ms
    with pytest.raises(SafetyTrip, match="after its deadline > max_lateness_s") as exc:
        rig.step(MODE_1)
    # the stalled periods were not replayed as a burst: the plant moved on in real time
    assert exc.value.sample >= 5 + 8
    _assert_safe_within_one_sample(rig, daq, exc.value.sample)


def test_encoder_jump(armed) -> None:  # noqa: ANN001
    rig, daq = armed()
    # 200 mm at once: a glitch, whatever the time since the last sample (the limit
    # grows with the samples skipped by a stall, 3 mm per sample)
    daq.inject(encoder_jump=20_000)
    with pytest.raises(SafetyTrip, match=r"encoder .* jumped 200.. counts") as exc:
        rig.step(MODE_1)
    _assert_safe_within_one_sample(rig, daq, exc.value.sample)


def test_encoder_jump_limit_is_3_mm_per_sample(armed) -> None:  # noqa: ANN001
    rig, daq = armed()
    prev = rig._raw
    raw = dataclasses.replace(prev, counts=prev.counts + 302)
    assert "jumped 302 counts" in rig.check_sample(raw, rig.to_measurement(raw, 1), prev, 1)
    raw = dataclasses.replace(prev, counts=prev.counts + 301)
    assert rig.check_sample(raw, rig.to_measurement(raw, 1), prev, 1) is None
    raw = dataclasses.replace(prev, counts=prev.counts + 500)  # two periods: 6 mm allowed
    assert rig.check_sample(raw, rig.to_measurement(raw, 2), prev, 2) is None


def test_encoder_moving_fast_is_not_a_fault(armed) -> None:  # noqa: ANN001
    rig, daq = armed()
    daq.inject(encoder_jump=250)  # 2.5 mm in one sample: fast, but possible
    rig.step(MODE_1)
    assert rig.trip_reason is None and daq.levels == MODE_1


def test_pressure_beyond_range(armed) -> None:  # noqa: ANN001
    rig, daq = armed()
    daq.inject(volts_pb=4.9)
    with pytest.raises(SafetyTrip, match=r"pb \(Dev1/ai1\) reads 4.900 V.*beyond") as exc:
        rig.step(MODE_1)
    _assert_safe_within_one_sample(rig, daq, exc.value.sample)


def test_disconnected_input(armed) -> None:  # noqa: ANN001
    rig, daq = armed()
    daq.inject(volts_supply=0.0)
    with pytest.raises(SafetyTrip, match=r"supply \(Dev1/ai2\) reads 0.000 V.*disconnected") \
            as exc:
        rig.step(MODE_1)
    _assert_safe_within_one_sample(rig, daq, exc.value.sample)


def test_soft_stroke_limit(armed) -> None:  # noqa: ANN001
    rig, daq = armed(_cfg(stroke_max_m=0.302))
    ys = []
    with pytest.raises(SafetyTrip, match="soft stroke limit") as exc:
        for _ in range(2000):
            ys.append(rig.step(MODE_1).y)
    assert rig._meas.y > 0.302 and ys[-1] <= 0.302  # tripped at the first sample beyond
    _assert_safe_within_one_sample(rig, daq, exc.value.sample)


def test_software_watchdog(armed) -> None:  # noqa: ANN001
    rig, daq = armed(_cfg(watchdog_timeout_s=0.02))
    t_last = rig._heartbeat_ns
    time.sleep(0.1)  # the loop hangs (a controller stuck for 100 ms)
    trips = [w for w in daq.writes if w.thread == "hil-watchdog"]
    assert trips and trips[0].levels == SAFE
    delay = trips[0].t_ns - t_last
    # timeout (20 ms) + the watchdog's poll period (5 ms), + 10 ms for host stalls
    assert 20e6 < delay < 35e6, delay / 1e6
    assert daq.levels == SAFE
    with pytest.raises(SafetyTrip, match="software watchdog"):
        rig.step(MODE_1)


def test_the_log_shows_the_trip(tmp_path, armed) -> None:  # noqa: ANN001
    rig, daq = armed(log=tmp_path / "timeseries.csv")
    daq.inject(volts_pa=0.0)
    with pytest.raises(SafetyTrip):
        rig.step(MODE_1)
    rig.close()
    log = read_log(tmp_path / "timeseries.csv")
    k = log["k"]
    last = int(k.size - 1)
    assert k[last] == 6
    assert [log[f"v{i}"][last] for i in (1, 2, 3, 4)] == [0, 0, 0, 0]
    assert [log[f"v{i}"][last - 1] for i in (1, 2, 3, 4)] == [1, 0, 0, 1]
    assert "sensor fault" in log["fault"][last]
    assert log["armed"][last] == 0 and log["volts_pa"][last] == 0.0


def test_bridge_passes_the_plant_conformance_suite() -> None:
    cfg = _cfg()

    def factory() -> RigPlant:
        return RigPlant(VirtualDaq(cfg, pacing="free"), cfg, install_signals=False,
                        arm_after_reset=True)

    check_plant(factory)


def test_a_trip_between_decision_and_write_cannot_leave_valves_open(armed) -> None:  # noqa: ANN001
    """A signal handler (or the watchdog) may trip after step() chose the command."""
    rig, daq = armed()
    real_write = daq.write
    fired: list[bool] = []

    def write(levels):  # noqa: ANN001, ANN202
        if levels == MODE_1 and not fired:
            fired.append(True)
            rig.trip("SIGTERM received (simulated inside the write)")
        real_write(levels)

    daq.write = write  # type: ignore[method-assign]
    with pytest.raises(SafetyTrip, match="simulated inside the write"):
        rig.step(MODE_1)  # the trip lands while this command is being written
    assert fired and daq.levels == SAFE
    # the open write that slipped through was undone at once, not a sample later
    i = max(j for j, w in enumerate(daq.writes) if w.levels == MODE_1)
    assert daq.writes[i + 1].levels == SAFE
    assert daq.writes[i + 1].sample == daq.writes[i].sample
