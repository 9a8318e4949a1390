"""Real-time helpers: the pacer's deadlines and overrun policy (on a fake clock, and
two ``realtime`` tests on the real one), tuning without root, the idle-poll holds."""

from __future__ import annotations

import gc
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from hil import rt
from hil.clock import ManualTime, Pacer
from hil.timing import percentiles_us


def test_pacer_deadlines_do_not_drift_on_a_fake_clock() -> None:
    # every wake-up 50 us late: an absolute-deadline pacer stays 50 us late; one that
    # slept a period from each wake-up would be 1000 x 50 us = 50 ms late at the end
    clock = ManualTime(start_ns=7_000_000_000, wake_late_ns=50_000)
    p = Pacer(1e-3, time_source=clock)
    p.start(5_000_000_000)  # an external start time, before now: 2000 deadlines passed
    k, lat, skipped, overrun = p.wait()
    assert (k, lat, skipped, overrun) == (2000, 1_999_000_000, 1999, True)
    out = [p.wait() for _ in range(1000)]
    assert [o[0] for o in out] == list(range(2001, 3001))
    assert {o[1:] for o in out} == {(50_000, 0, False)}
    assert clock.now_ns() == 5_000_000_000 + 3000 * 1_000_000 + 50_000


def test_pacer_skips_missed_deadlines_instead_of_bursting() -> None:
    clock = ManualTime()
    p = Pacer(1e-3, time_source=clock)
    p.start()
    assert p.wait() == (1, 0, 0, False)
    clock.advance(0.0055)  # the loop overran by 4.5 periods: now at 6.5 ms
    # the latest passed clock (6), counted late from the missed deadline (2 ms)
    assert p.wait() == (6, 4_500_000, 4, True)
    # then back on the grid: sample 7 at 7 ms, not a burst through 2..5
    assert p.wait() == (7, 0, 0, False)
    assert clock.now_ns() == p.deadline_ns(7)


@pytest.mark.realtime
def test_pacer_drift_against_an_external_start_time() -> None:
    """The real clock: lateness measured here against the test's own start time
    (not the pacer's word); its median must stay small over 500 samples, which a
    pacer that drifted by even 5 us per sample would not."""
    t0 = time.perf_counter_ns() + 2_000_000
    p = Pacer(1e-3, spin_s=2e-4)
    p.start(t0)
    late = []
    for _ in range(500):
        k, _, _, _ = p.wait()
        late.append(time.perf_counter_ns() - (t0 + k * 1_000_000))
    late_us = np.array(late) / 1e3
    assert late_us.min() >= 0  # never early
    # a drift of 5 us per sample would put the median at 1250 us
    assert np.median(late_us) < 200.0, np.percentile(late_us, [50, 90, 99])


@pytest.mark.realtime
def test_pacer_counts_a_real_stall() -> None:
    p = Pacer(1e-3)
    p.start()
    p.wait()
    time.sleep(0.0055)  # the loop overran by 4.5 periods
    k, lat, skipped, overrun = p.wait()
    assert overrun and skipped >= 4 and k == 2 + skipped
    assert lat >= 4_500_000  # counted from the missed deadline, not the new one


def test_tuning_degrades_without_permission(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    was = gc.isenabled()
    rep = rt.apply_tuning(80, mlock=False, disable_gc=True)
    try:
        assert not rep.sched_fifo
        assert any("SCHED_FIFO refused" in n for n in rep.notes)
        assert rep.gc_disabled and not gc.isenabled()
    finally:
        rt.restore_tuning(rep)
    assert gc.isenabled() == was
    assert rep.as_dict()["sched_fifo"] is False


def _qos_file(tmp_path, value: str = "0"):
    f = tmp_path / "pm_qos_resume_latency_us"
    f.write_text(value)
    return f


def _wait_for(f, text: str, timeout: float = 10.0) -> str:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = f.read_text()
        if got == text:
            return got
        time.sleep(0.02)
    return f.read_text()


def test_per_cpu_idle_poll_is_put_back_on_release(tmp_path) -> None:
    f = _qos_file(tmp_path, "25")
    hold, why = rt.hold_idle_poll_cpu(0, str(f))
    assert hold is not None and why == "" and hold.scope == "cpu 0"
    assert f.read_text() == "n/a"
    rt.release_idle_poll(hold)
    assert f.read_text() == "25"  # written back before release returns
    rt.release_idle_poll(hold)  # idempotent
    assert f.read_text() == "25"


def test_a_cpu_that_already_polls_is_left_to_its_owner(tmp_path) -> None:
    f = _qos_file(tmp_path, "0")
    first, _ = rt.hold_idle_poll_cpu(0, str(f))
    second, why = rt.hold_idle_poll_cpu(0, str(f))  # a concurrent run, same CPU
    assert first is not None and second is not None and why == ""
    assert second.guard is None and f.read_text() == "n/a"
    rt.release_idle_poll(first)
    assert f.read_text() == "0"
    rt.release_idle_poll(second)  # must not write its "n/a" back
    assert f.read_text() == "0"


def test_per_cpu_idle_poll_is_put_back_when_the_run_is_killed(tmp_path) -> None:
    f = _qos_file(tmp_path, "0")
    child = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time\n"
         "from hil import rt\n"
         "hold, why = rt.hold_idle_poll_cpu(0, sys.argv[1])\n"
         "print('held' if hold else why, flush=True)\n"
         "time.sleep(60)\n", str(f)],
        stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "held"
        assert f.read_text() == "n/a"
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=10)
    finally:
        if child.poll() is None:
            child.kill()
    assert _wait_for(f, "0") == "0"


def test_idle_poll_refused_falls_back_and_says_why(tmp_path, monkeypatch) -> None:
    missing = tmp_path / "no_such_cpu" / "pm_qos_resume_latency_us"
    hold, why = rt.hold_idle_poll_cpu(3, str(missing))
    assert hold is None and str(missing) in why and "CPU 3" in why
    with pytest.raises(ValueError, match="cpu = -2"):
        rt.hold_idle_poll_cpu(-2)
    with pytest.raises(ValueError, match="idle_poll = 'some'"):
        rt.apply_tuning(80, mlock=False, disable_gc=False, idle_poll="some")
    # loop_cpu without a writable per-CPU file: every CPU polls instead, and says so
    dma = tmp_path / "cpu_dma_latency"
    dma.write_bytes(b"")
    monkeypatch.setattr(rt, "CPU_RESUME_LATENCY", str(missing))
    monkeypatch.setattr(rt, "CPU_DMA_LATENCY", str(dma))
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: None)
    first = min(os.sched_getaffinity(0))
    rep = rt.apply_tuning(80, mlock=False, disable_gc=False, cpu=first, idle_poll="loop_cpu")
    try:
        assert rep.idle_poll == "all" and rep.cpu == first  # asked for: still pinned
        assert any("polling on all CPUs instead" in n for n in rep.notes)
        assert dma.read_bytes() == (0).to_bytes(4, "little", signed=True)
        fd = rep._idle_hold.fd
        os.fstat(fd)  # held open while the run lasts
    finally:
        rt.restore_tuning(rep)
    with pytest.raises(OSError):
        os.fstat(fd)
    assert rep._idle_hold is None and rep.as_dict()["idle_poll"] == "all"


def test_loop_cpu_mode_pins_and_helpers_leave_that_cpu(tmp_path, monkeypatch) -> None:
    allowed = os.sched_getaffinity(0)
    f = _qos_file(tmp_path, "0")
    monkeypatch.setattr(rt, "CPU_RESUME_LATENCY", str(f))
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: None)
    rep = rt.apply_tuning(80, mlock=False, disable_gc=False, idle_poll="loop_cpu")
    seen: list[set[int]] = []
    try:
        cpu = rep.cpu
        assert cpu in allowed and os.sched_getaffinity(0) == {cpu}
        assert rep.idle_poll == f"cpu {cpu}" and f.read_text() == "n/a"

        def helper() -> None:
            rt.leave_loop_cpu()
            seen.append(os.sched_getaffinity(0))

        t = threading.Thread(target=helper)
        t.start()
        t.join()
    finally:
        rt.restore_tuning(rep)
    assert os.sched_getaffinity(0) == allowed and f.read_text() == "0"
    assert seen == [(allowed - {cpu}) or {cpu}]


def test_cpu_chosen_only_for_a_refused_hold_is_not_pinned(tmp_path, monkeypatch) -> None:
    allowed = os.sched_getaffinity(0)
    monkeypatch.setattr(rt, "CPU_RESUME_LATENCY", str(tmp_path / "missing"))
    monkeypatch.setattr(rt, "CPU_DMA_LATENCY", str(tmp_path / "missing_too"))
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: None)
    rep = rt.apply_tuning(80, mlock=False, disable_gc=False, idle_poll="loop_cpu")
    try:
        assert rep.cpu == -1 and rep.idle_poll is None
        assert os.sched_getaffinity(0) == allowed
        assert len(rep.notes) == 2  # per-CPU refused, then all CPUs refused
    finally:
        rt.restore_tuning(rep)


def test_a_cpu_outside_the_allowed_set_is_reported_not_held(tmp_path, monkeypatch) -> None:
    allowed = os.sched_getaffinity(0)
    f = _qos_file(tmp_path, "0")
    monkeypatch.setattr(rt, "CPU_RESUME_LATENCY", str(f))
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: None)
    bad = max(allowed) + 64
    rep = rt.apply_tuning(80, mlock=False, disable_gc=False, cpu=bad, idle_poll="loop_cpu")
    try:
        assert any(f"loop.cpu = {bad}" in n for n in rep.notes)
        assert rep.cpu in allowed and rep.idle_poll == f"cpu {rep.cpu}"
    finally:
        rt.restore_tuning(rep)
    assert f.read_text() == "0" and os.sched_getaffinity(0) == allowed


def test_interrupted_tuning_leaves_nothing_behind(tmp_path, monkeypatch) -> None:
    allowed = os.sched_getaffinity(0)
    f = _qos_file(tmp_path, "0")
    monkeypatch.setattr(rt, "CPU_RESUME_LATENCY", str(f))
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: None)

    def interrupted() -> int:
        raise KeyboardInterrupt

    monkeypatch.setattr(gc, "collect", interrupted)
    was = gc.isenabled()
    with pytest.raises(KeyboardInterrupt):
        rt.apply_tuning(80, mlock=False, disable_gc=True, idle_poll="loop_cpu")
    assert f.read_text() == "0" and os.sched_getaffinity(0) == allowed
    assert gc.isenabled() == was and rt._helper_cpus == set()


def test_parent_restores_when_the_guard_died_first(tmp_path) -> None:
    f = _qos_file(tmp_path, "12")
    hold, _ = rt.hold_idle_poll_cpu(0, str(f))
    assert hold is not None and hold.guard is not None and f.read_text() == "n/a"
    hold.guard.kill()
    hold.guard.wait()
    assert f.read_text() == "n/a"  # the guard could not do its job
    rt.release_idle_poll(hold)
    assert f.read_text() == "12"


def test_quietest_cpu_reads_device_interrupts(tmp_path) -> None:
    f = tmp_path / "interrupts"
    f.write_text("           CPU0       CPU1       CPU2\n"
                 " 36:          0     571436       10  PCI-MSIX  virtio1-req.0\n"
                 " 39:      31770          0       20  PCI-MSIX  virtio2-output.0\n"
                 "LOC:    9999999    9999999        1  Local timer interrupts\n")
    assert rt.quietest_cpu({0, 1, 2}, str(f)) == 2  # LOC lines do not count
    assert rt.quietest_cpu({0, 1}, str(f)) == 0
    assert rt.quietest_cpu({1}, str(f)) == 1
    assert rt.quietest_cpu({0, 1}, str(tmp_path / "missing")) == 1
    with pytest.raises(ValueError, match="allowed"):
        rt.quietest_cpu(set())


def test_percentiles() -> None:
    v = np.arange(1, 101, dtype=float) * 1000.0  # 1..100 us in ns
    p = percentiles_us(np.r_[v, np.nan])  # NaN (unknown lateness) is left out
    assert p["max"] == 100.0 and p["p50"] == pytest.approx(50.5)
    assert np.isnan(percentiles_us(np.array([np.nan]))["p99"])
