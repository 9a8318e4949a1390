"""Fault injection on the virtual rig: one test per fault, each must reach the safe
state within one sample; plus arming, the Plant conformance suite on the bridge, the
DAQ protocol's optional parts and the log across resets.

The tests run on a fake clock (:class:`hil.clock.ManualTime`, shared by the bridge and
the virtual rig): time moves only when a test says so (a slow controller, a stall) or
when the loop waits for a deadline, so every figure is exact and no test depends on
this shared machine's scheduling. "Within one sample" is checked twice: the safe
write is recorded at the index of the sample that showed the fault (before the next
sample clock), and no fake time passed between that sample and the write (a bridge
that waited for the next clock first would show one period). A few tests, marked
``realtime``, run the same on the real clock: the watchdog thread, a signal from
another thread, a real stall.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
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
from hil.clock import ManualTime
from hil.config import RigConfig
from hil.daq import RawSample
from hil.log import read_log
from hil.safety import OverrunPolicy, SafetyMonitor
from hil.scaling import Scaling
from hil.virtual import VirtualDaq
from plant_fmu.params import InitialState, PlantParams

MODE_1 = (True, False, False, True)  # fill A, exhaust B: +y
SAFE = (False, False, False, False)
TS_NS = 1_000_000


def _bound_ns(rig: RigPlant) -> int:
    """Real clock: one sample under SCHED_FIFO; 10 samples for a plain process."""
    fifo = rig.tuning is not None and rig.tuning.sched_fifo
    return TS_NS if fifo else 10 * TS_NS


LOOSE = {"max_lateness_s": 1.0, "max_consecutive_overruns": 10_000, "watchdog_timeout_s": 1.0}


def _cfg(**safety: object) -> RigConfig:
    """Test config; limits not under test are loosened (on the real clock a stall of
    this shared machine must not trip the rig before the injected fault does)."""
    safety = {**LOOSE, **safety}
    c = RigConfig()
    # SCHED_FIFO when permitted (root) as on the rig for the real-clock tests, so the
    # one-sample bound is about the bridge, not about other processes; no mlockall
    c = c.replace(loop=dataclasses.replace(c.loop, mlock=False),
                  virtual=dataclasses.replace(c.virtual, noise=False))
    c = c.replace(safety=dataclasses.replace(c.safety, **safety))
    return c


def _fake_rig(cfg: RigConfig | None = None, log=None, signals: bool = False,
              **kw: object) -> tuple[RigPlant, VirtualDaq, ManualTime]:
    """Bridge and virtual rig on one fake clock (no real-time tuning: nothing waits)."""
    cfg = cfg or _cfg()
    clock = ManualTime()
    daq = VirtualDaq(cfg, record_writes=True, time_source=clock, **kw)
    rig = RigPlant(daq, cfg, install_signals=signals, log_path=log, realtime=False,
                   time_source=clock)
    return rig, daq, clock


@contextlib.contextmanager
def _rig_at(y0: float, cfg: RigConfig | None = None, **kw: object):
    """A fake rig (:func:`_fake_rig`) reset at ``y0`` (m), closed afterwards."""
    rig, daq, clock = _fake_rig(cfg, **kw)
    with rig:
        rig.reset(InitialState(y0=y0))
        yield rig, daq, clock


@pytest.fixture
def armed():
    """A running, armed virtual rig on a fake clock with valves in mode 1 for 5 samples."""
    made: list[RigPlant] = []

    def make(cfg: RigConfig | None = None, y0: float = 0.3, log=None, signals=False):
        rig, daq, clock = _fake_rig(cfg, log, signals)
        made.append(rig)
        rig.reset(InitialState(y0=y0))
        rig.arm()
        for _ in range(5):
            rig.step(MODE_1)
        assert daq.levels == MODE_1  # the valves are really open before the fault
        assert rig.k == 5 and rig.missed == 0  # on the fake clock, every deadline is met
        return rig, daq, clock

    yield make
    for r in made:
        r.close()


@pytest.fixture
def armed_rt():
    """As ``armed``, on the real clock (SCHED_FIFO when permitted)."""
    made: list[RigPlant] = []

    def make(cfg: RigConfig | None = None, signals=False):
        cfg = cfg or _cfg()
        daq = VirtualDaq(cfg, record_writes=True)
        rig = RigPlant(daq, cfg, install_signals=signals)
        made.append(rig)
        rig.reset(InitialState(y0=0.3))
        rig.arm()
        for _ in range(5):
            rig.step(MODE_1)
        assert daq.levels == MODE_1
        return rig, daq

    yield make
    for r in made:
        r.close()


def _assert_safe_within_one_sample(rig: RigPlant, daq: VirtualDaq, k_fault: int,
                                   bound_ns: int = TS_NS) -> None:
    assert daq.levels == SAFE
    first_safe = next(w for w in daq.writes if w.sample >= k_fault and w.levels == SAFE)
    assert first_safe.sample == k_fault  # written before the next sample clock
    assert all(w.levels == SAFE for w in daq.writes if w.sample >= k_fault)
    # and in time: less than one period after the faulty sample was read
    taken = rig._t_sample_ns
    assert 0 <= first_safe.t_ns - taken < bound_ns, (first_safe.t_ns - taken) / 1e3
    # latched: the controller cannot reopen the valves
    with pytest.raises(SafetyTrip):
        rig.step(MODE_1)
    assert daq.levels == SAFE


def test_valves_stay_closed_until_armed() -> None:
    with _rig_at(0.3) as (rig, daq, _):
        for _ in range(10):
            rig.step(MODE_1)
        assert {w.levels for w in daq.writes} == {SAFE}
        assert not rig.armed
        rig.arm()
        rig.step(MODE_1)
        assert daq.levels == MODE_1


def test_arming_refuses_outside_the_stroke_limits_and_low_supply() -> None:
    with _rig_at(0.005) as (rig, _, _), pytest.raises(ArmingError,
                                                      match="soft stroke limits"):
        rig.arm()
    low = PlantParams().with_values(p_supply=3.0e5)
    with _rig_at(0.3, params=low) as (rig, _, _), pytest.raises(
            ArmingError, match="supply pressure 300000 Pa"):
        rig.arm()
    rig, _, _ = _fake_rig()
    with pytest.raises(ArmingError, match="reset"), rig:
        rig.arm()


def test_exception_in_the_controller() -> None:
    cfg = _cfg()
    clock = ManualTime()
    daq = VirtualDaq(cfg, record_writes=True, time_source=clock)
    rig = RigPlant(daq, cfg, install_signals=False, arm_after_reset=True, realtime=False,
                   time_source=clock)
    at_raise: list[int] = []

    class Boom(Smc3):
        def step(self, measurement, reference):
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
    assert after[0].sample == k == 8  # before the next sample clock
    assert after[0].t_ns == rig._t_sample_ns  # no time passed on the fake clock


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal(armed, sig: signal.Signals) -> None:
    before = signal.getsignal(sig)
    rig, daq, clock = armed(signals=True)
    n = len(daq.writes)
    t_sent = clock.now_ns()
    os.kill(os.getpid(), sig)  # the handler runs before the next bytecode
    assert daq.levels == SAFE and daq.writes[n].levels == SAFE  # at once, not next sample
    assert daq.writes[n].t_ns == t_sent and daq.writes[n].sample == rig.k
    with pytest.raises(SafetyTrip, match=f"{sig.name} received") as exc:
        rig.step(MODE_1)  # latched: the controller cannot reopen the valves
    assert exc.value.sample == 5 and daq.levels == SAFE and rig.k == 5
    rig.close()
    assert signal.getsignal(sig) == before  # the handlers are given back


def test_a_second_signal_ends_the_run_at_once(armed) -> None:
    rig, daq, _ = armed(signals=True)
    os.kill(os.getpid(), signal.SIGTERM)
    with pytest.raises(SafetyTrip, match=r"SIGINT received \(again\)"):
        os.kill(os.getpid(), signal.SIGINT)
    assert daq.levels == SAFE and rig.trip_reason == "SIGTERM received"


@pytest.mark.realtime
def test_signal_from_another_thread_in_real_time(armed_rt) -> None:
    before = signal.getsignal(signal.SIGINT)
    rig, daq = armed_rt(signals=True)
    sent: list[int] = []

    def send() -> None:
        sent.append(time.perf_counter_ns())
        os.kill(os.getpid(), signal.SIGINT)

    threading.Timer(0.01, send).start()
    with pytest.raises(SafetyTrip, match="SIGINT received"):
        for _ in range(2000):
            rig.step(MODE_1)
    assert daq.levels == SAFE
    w = next(w for w in daq.writes if w.levels == SAFE and w.t_ns >= sent[0])
    assert w.t_ns - sent[0] < _bound_ns(rig)
    rig.close()
    assert signal.getsignal(signal.SIGINT) == before


def test_overrun_consecutive(armed) -> None:
    rig, daq, clock = armed(_cfg(max_consecutive_overruns=3, max_lateness_s=0.05))
    ks = []
    with pytest.raises(SafetyTrip, match="4 consecutive missed deadlines") as exc:
        for _ in range(10):
            clock.advance(0.0015)  # the "controller" takes 1.5 ms: every deadline is missed
            ks.append(rig.step(MODE_1).t)
    # samples at 5 ms (+1.5 ms each): 6.5 -> k 6, 8.0 -> k 8 (k 7 skipped), 9.5 -> k 9,
    # 11.0 -> k 11: the fourth overrun in a row trips, at sample 11
    assert [round(t * 1e3) for t in ks] == [6, 8, 9]
    assert exc.value.sample == 11 and rig.overruns == 4 and rig.missed == 4
    late = rig.lateness_ns()
    assert list(late[-3:]) == [500_000.0, 1_000_000.0, 500_000.0]
    _assert_safe_within_one_sample(rig, daq, exc.value.sample)


def test_overrun_lateness(armed) -> None:
    rig, daq, clock = armed(_cfg(max_lateness_s=0.005))
    clock.advance(0.008)  # one 8 ms stall > max_lateness_s = 5 ms
    with pytest.raises(SafetyTrip, match=r"sample 13 taken 7.000 ms after its deadline > "
                       "max_lateness_s") as exc:
        rig.step(MODE_1)
    # the stalled periods were not replayed as a burst: the plant moved on in time
    assert exc.value.sample == 13 and daq.sample == 13
    _assert_safe_within_one_sample(rig, daq, exc.value.sample)


def test_lateness_just_under_the_limit_does_not_trip(armed) -> None:
    rig, daq, clock = armed(_cfg(max_lateness_s=0.005))
    clock.advance(0.006)  # sample 6 due at 6 ms, taken at 11 ms: 5 ms late, not more
    rig.step(MODE_1)
    assert rig.trip_reason is None and rig.k == 11 and rig.missed == 5
    assert daq.levels == MODE_1


@pytest.mark.realtime
def test_overrun_lateness_in_real_time(armed_rt) -> None:
    rig, daq = armed_rt(_cfg(max_lateness_s=0.005))
    time.sleep(0.008)  # one 8 ms stall > max_lateness_s = 5 ms
    with pytest.raises(SafetyTrip, match="after its deadline > max_lateness_s") as exc:
        rig.step(MODE_1)
    assert exc.value.sample >= 5 + 8
    _assert_safe_within_one_sample(rig, daq, exc.value.sample, _bound_ns(rig))


@pytest.mark.parametrize("fault, match", [
    # 200 mm at once: a glitch, whatever the time since the last sample (the limit
    # grows with the samples skipped by a stall, 3 mm per sample)
    ({"encoder_jump": 20_000}, r"encoder .* jumped 200.. counts"),
    ({"volts_pb": 4.9}, r"pb \(Dev1/ai1\) reads 4.900 V.*beyond"),
    ({"volts_supply": 0.0}, r"supply \(Dev1/ai2\) reads 0.000 V.*disconnected"),
], ids=["encoder_jump", "pressure_beyond_range", "disconnected_input"])
def test_a_sensor_fault_trips_within_one_sample(armed, fault, match) -> None:
    rig, daq, _ = armed()
    daq.inject(**fault)
    with pytest.raises(SafetyTrip, match=match) as exc:
        rig.step(MODE_1)
    _assert_safe_within_one_sample(rig, daq, exc.value.sample)


def test_encoder_jump_limit_is_3_mm_per_sample() -> None:
    cfg = _cfg()
    mon, sc = SafetyMonitor(cfg, 1e-3), Scaling(cfg)
    prev = RawSample(30_000, (1.0, 1.0, 3.4))

    def check(dcounts: int, gap: int) -> str | None:
        raw = dataclasses.replace(prev, counts=prev.counts + dcounts)
        return mon.check(raw, sc.to_measurement(raw, gap * 1e-3), prev, True, gap)

    assert "jumped 302 counts" in check(302, 1)
    assert check(301, 1) is None
    assert check(-301, 1) is None and "jumped 302" in check(-302, 1)
    assert check(500, 2) is None  # two periods: 6 mm allowed
    assert "jumped 603 counts = 6.03 mm in 2 sample(s)" in check(603, 2)


def test_safety_monitor_is_pure_and_names_the_signal() -> None:
    cfg = _cfg()
    mon, sc = SafetyMonitor(cfg, 1e-3), Scaling(cfg)
    ok = RawSample(30_000, (1.0, 1.0, 3.4))
    m = sc.to_measurement(ok, 0.0)
    assert m.y == pytest.approx(0.3) and mon.check(ok, m, None, True) is None
    assert mon.arming_problems(ok, m) == []
    nan = RawSample(30_000, (1.0, math.nan, 3.4))
    assert "pb (Dev1/ai1) reads nan V" in mon.check(nan, sc.to_measurement(nan, 0.0), None, False)
    out = RawSample(59_500, (1.0, 1.0, 3.4))  # y = 0.595 m > stroke_max_m = 0.59 m
    m_out = sc.to_measurement(out, 0.0)
    assert mon.check(out, m_out, None, False) is None  # disarmed: no stroke limit
    assert "soft stroke limit: y = 0.59500 m" in mon.check(out, m_out, None, True)
    assert any("soft stroke limits" in p for p in mon.arming_problems(out, m_out))


def test_overrun_policy_counts_consecutive_and_bounds_unknown_lateness() -> None:
    pol = OverrunPolicy(_cfg(max_consecutive_overruns=2, max_lateness_s=0.005), 1_000_000)
    assert pol.check(1, True, 0, 1e5) is None and pol.check(2, True, 0, 1e5) is None
    assert "3 consecutive missed deadlines" in pol.check(3, True, 0, 1e5)
    pol.reset()
    assert pol.check(4, True, 0, 1e5) is None
    assert pol.check(5, False, 0, 0.0) is None and pol.consecutive == 0
    # a self-paced clock cannot measure lateness: 6 skipped clocks are at least 6 ms
    assert "sample 12 taken 6.000 ms" in pol.check(12, True, 6, math.nan)
    assert pol.check(13, True, 4, math.nan) is None


def test_encoder_moving_fast_is_not_a_fault(armed) -> None:
    rig, daq, _ = armed()
    daq.inject(encoder_jump=250)  # 2.5 mm in one sample: fast, but possible
    rig.step(MODE_1)
    assert rig.trip_reason is None and daq.levels == MODE_1


def test_soft_stroke_limit(armed) -> None:
    rig, daq, _ = armed(_cfg(stroke_max_m=0.302))
    ys = []
    with pytest.raises(SafetyTrip, match="soft stroke limit") as exc:
        for _ in range(2000):
            ys.append(rig.step(MODE_1).y)
    assert rig._meas.y > 0.302 and ys[-1] <= 0.302  # tripped at the first sample beyond
    _assert_safe_within_one_sample(rig, daq, exc.value.sample)


def test_software_watchdog(armed) -> None:
    rig, daq, clock = armed(_cfg(watchdog_timeout_s=0.02))
    t_last = rig.watchdog.heartbeat_ns
    n = len(daq.writes)
    clock.advance(0.019)  # the loop hangs (a controller stuck) for 19 ms < 20 ms
    rig.watchdog.poll()  # (the watchdog thread polls the same fake clock meanwhile)
    assert rig.trip_reason is None and daq.levels == MODE_1
    clock.advance(0.002)  # 21 ms > watchdog_timeout_s
    rig.watchdog.poll()
    assert rig.trip_reason == ("software watchdog: no loop cycle for 21.0 ms > "
                               "watchdog_timeout_s = 0.02 s")
    first = daq.writes[n]
    assert first.levels == SAFE and first.t_ns - t_last == 21_000_000
    assert daq.levels == SAFE
    with pytest.raises(SafetyTrip, match="software watchdog"):
        rig.step(MODE_1)


def test_software_watchdog_sleeps_while_disarmed() -> None:
    with _rig_at(0.3, _cfg(watchdog_timeout_s=0.02)) as (rig, _daq, clock):
        clock.advance(1.0)
        assert rig.watchdog.poll() is None and rig.trip_reason is None


@pytest.mark.realtime
def test_software_watchdog_thread_in_real_time(armed_rt) -> None:
    rig, daq = armed_rt(_cfg(watchdog_timeout_s=0.02))
    t_last = rig.watchdog.heartbeat_ns
    time.sleep(0.1)  # the loop hangs (a controller stuck for 100 ms)
    trips = [w for w in daq.writes if w.thread == "hil-watchdog"]
    assert trips and trips[0].levels == SAFE
    delay = trips[0].t_ns - t_last
    # timeout (20 ms) + the watchdog's poll period (5 ms), + 10 ms for host stalls
    assert 20e6 < delay < 35e6, delay / 1e6
    assert daq.levels == SAFE
    with pytest.raises(SafetyTrip, match="software watchdog"):
        rig.step(MODE_1)


def test_the_log_shows_the_trip(tmp_path, armed) -> None:
    rig, daq, _ = armed(log=tmp_path / "timeseries.csv")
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
        clock = ManualTime()
        return RigPlant(VirtualDaq(cfg, pacing="free", time_source=clock), cfg,
                        install_signals=False, arm_after_reset=True, realtime=False,
                        time_source=clock)

    check_plant(factory)


def test_a_trip_between_decision_and_write_cannot_leave_valves_open(armed) -> None:
    """A signal handler (or the watchdog) may trip after step() chose the command."""
    rig, daq, _ = armed()
    real_write = daq.write
    fired: list[bool] = []

    def write(levels):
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
