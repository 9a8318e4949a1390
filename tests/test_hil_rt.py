"""Real-time helpers: the pacer's deadlines and overrun policy, tuning without root,
the CPU latency request."""

from __future__ import annotations

import gc
import os
import time

import pytest

from hil import rt


def test_pacer_absolute_deadlines_do_not_drift() -> None:
    p = rt.Pacer(1e-3, spin_s=2e-4)
    p.start()
    total_skipped = 0
    for _ in range(50):
        k, lat, skipped, overrun = p.wait()
        total_skipped += skipped
        assert rt.now_ns() >= p.deadline_ns(k)  # never early
    # (a stall of this shared machine may skip a deadline; it is then counted)
    assert k == p.k == 50 + total_skipped
    # the deadlines are t0 + k Ts: each wake lands after its own deadline and well
    # before the next one would have been skipped, so no error accumulates
    assert 0 <= rt.now_ns() - p.deadline_ns(k) < 50_000_000


def test_pacer_skips_missed_deadlines_instead_of_bursting() -> None:
    p = rt.Pacer(1e-3)
    p.start()
    p.wait()
    time.sleep(0.0055)  # the loop overran by 4.5 periods
    k, lat, skipped, overrun = p.wait()
    assert overrun
    assert skipped >= 4 and k == 1 + 1 + skipped
    assert lat >= 4_000_000  # counted from the missed deadline, not the new one
    k2, lat2, skipped2, overrun2 = p.wait()
    # back on the grid with no burst (a host stall may skip more; it is counted)
    assert k2 == k + 1 + skipped2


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


def test_cpu_latency_request_is_held_until_restore(tmp_path, monkeypatch) -> None:  # noqa: ANN001
    qos = tmp_path / "cpu_dma_latency"
    qos.write_bytes(b"")
    monkeypatch.setattr(rt, "CPU_DMA_LATENCY", str(qos))
    rep = rt.apply_tuning(80, mlock=False, disable_gc=False, cpu_latency_us=7)
    try:
        fd = rep._latency_fd
        assert fd is not None and rep.cpu_latency_us == 7
        assert qos.read_bytes() == (7).to_bytes(4, "little", signed=True)
        os.fstat(fd)  # open while the run lasts
    finally:
        rt.restore_tuning(rep)
    with pytest.raises(OSError):
        os.fstat(fd)
    assert rep._latency_fd is None and rep.as_dict()["cpu_latency_us"] == 7


def test_cpu_latency_request_refused_is_a_note(tmp_path) -> None:  # noqa: ANN001
    missing = tmp_path / "no_such_qos_file"
    fd, why = rt.hold_cpu_latency(0, str(missing))
    assert fd is None and str(missing) in why
    with pytest.raises(ValueError, match="limit_us = -1"):
        rt.hold_cpu_latency(-1, str(missing))
    rep = rt.apply_tuning(80, mlock=False, disable_gc=False, cpu_latency_us=None)
    rt.restore_tuning(rep)
    assert rep._latency_fd is None and rep.cpu_latency_us is None


def test_percentiles() -> None:
    import numpy as np

    v = np.arange(1, 101, dtype=float) * 1000.0  # 1..100 us in ns
    p = rt.percentiles_us(v)
    assert p["max"] == 100.0 and p["p50"] == pytest.approx(50.5)
    assert np.isnan(rt.percentiles_us(np.array([np.nan]))["p99"])
