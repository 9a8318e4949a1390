"""Real-time support on Linux: process tuning, an absolute-deadline pacer, timing stats.

Tuning (:func:`apply_tuning`), each step optional and reported, never fatal:

* ``SCHED_FIFO`` at a given priority (``os.sched_setscheduler``); needs root or
  CAP_SYS_NICE, otherwise the process stays SCHED_OTHER and says so;
* ``mlockall(MCL_CURRENT | MCL_FUTURE)`` through ctypes, so no page fault stalls
  the loop;
* the timer slack set to 1 ns (``prctl(PR_SET_TIMERSLACK)``) for precise sleeps
  when SCHED_FIFO is refused;
* garbage collection frozen and disabled for the run;
* a CPU latency request of 0 us held on ``/dev/cpu_dma_latency`` (the kernel's PM QoS
  interface, as cyclictest does): idle CPUs poll instead of halting, so the wake-up
  before each deadline does not wait for a halted (virtual) CPU to be resumed. The
  kernel drops the request when the file is closed, also when the process is killed;
* optional CPU pinning.

:class:`Pacer` waits for ``t0 + k * period`` (absolute, no drift): it sleeps until
``spin`` before the deadline, then busy-waits on ``CLOCK_MONOTONIC``. On this
project's VM as root, that held the p99 lateness under 1 us; a pure busy-wait under
SCHED_FIFO is throttled by the kernel's RT throttling (about 50 ms lost per second).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import time
from dataclasses import dataclass, field

import numpy as np

MCL_CURRENT = 1
MCL_FUTURE = 2
PR_SET_TIMERSLACK = 29
CPU_DMA_LATENCY = "/dev/cpu_dma_latency"

now_ns = time.perf_counter_ns  # CLOCK_MONOTONIC on Linux (same clock as time.sleep)


def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        return ctypes.CDLL(name, use_errno=True)
    except OSError:
        return None


@dataclass
class TuningReport:
    """What :func:`apply_tuning` managed to do (``notes`` says why not)."""

    sched_fifo: bool = False
    priority: int = 0
    mlock: bool = False
    gc_disabled: bool = False
    cpu: int = -1
    timer_slack_ns: int | None = None
    cpu_latency_us: int | None = None
    notes: list[str] = field(default_factory=list)
    restored: bool = False
    _saved_policy: tuple[int, int] | None = None
    _saved_affinity: set[int] | None = None
    _gc_was_enabled: bool = True
    _latency_fd: int | None = None

    def as_dict(self) -> dict[str, object]:
        """JSON-able summary."""
        return {"sched_fifo": self.sched_fifo, "priority": self.priority, "mlock": self.mlock,
                "gc_disabled": self.gc_disabled, "cpu": self.cpu,
                "timer_slack_ns": self.timer_slack_ns, "cpu_latency_us": self.cpu_latency_us,
                "notes": list(self.notes)}


def hold_cpu_latency(limit_us: int, path: str | None = None) -> tuple[int | None, str]:
    """Ask the kernel for CPU wake-up latency <= ``limit_us`` while the fd stays open.

    Returns ``(fd, "")``, or ``(None, why)`` when the request cannot be made (no such
    file, not root). Writing a 32-bit integer to the PM QoS file registers the
    request; closing the file (:func:`release_cpu_latency`, or the process ending in
    any way) removes it.
    """
    if isinstance(limit_us, bool) or not isinstance(limit_us, int) or limit_us < 0:
        raise ValueError(f"limit_us = {limit_us!r}: expected an integer >= 0 (us)")
    path = CPU_DMA_LATENCY if path is None else path
    try:
        fd = os.open(path, os.O_WRONLY)
    except OSError as exc:
        return None, f"CPU latency request refused ({path}: {exc.strerror})"
    try:
        os.write(fd, limit_us.to_bytes(4, "little", signed=True))
    except OSError as exc:
        os.close(fd)
        return None, f"CPU latency request refused (write to {path}: {exc.strerror})"
    return fd, ""


def release_cpu_latency(fd: int | None) -> None:
    """Drop a request made by :func:`hold_cpu_latency` (``None``: nothing to do)."""
    if fd is not None:
        try:
            os.close(fd)
        except OSError:
            pass


def apply_tuning(priority: int = 80, mlock: bool = True, disable_gc: bool = True,
                 cpu: int = -1, cpu_latency_us: int | None = 0) -> TuningReport:
    """Tune the calling process for the loop; degrade gracefully when not permitted.

    Parameters
    ----------
    priority : int
        SCHED_FIFO priority (1..99).
    mlock : bool
        Lock current and future memory.
    disable_gc : bool
        Freeze the heap and disable the cyclic garbage collector.
    cpu : int
        CPU to pin to, -1 for none.
    cpu_latency_us : int or None
        Hold this CPU wake-up latency limit (us) on ``/dev/cpu_dma_latency`` for the
        run (0: idle CPUs poll); ``None`` leaves the idle states alone.

    Returns
    -------
    TuningReport
        Pass it to :func:`restore_tuning` at the end of the run.
    """
    rep = TuningReport()
    if cpu >= 0 and hasattr(os, "sched_setaffinity"):
        try:
            rep._saved_affinity = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {cpu})
            rep.cpu = cpu
        except OSError as exc:
            rep.notes.append(f"CPU pinning to {cpu} refused: {exc.strerror}")
    if hasattr(os, "sched_setscheduler"):
        try:
            rep._saved_policy = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            rep.sched_fifo = True
            rep.priority = priority
        except PermissionError:
            rep.notes.append("SCHED_FIFO refused (not root / no CAP_SYS_NICE): running "
                             "SCHED_OTHER, expect more jitter")
        except OSError as exc:
            rep.notes.append(f"SCHED_FIFO failed: {exc.strerror}")
    else:
        rep.notes.append("os.sched_setscheduler unavailable on this platform")
    libc = _libc()
    if libc is not None:
        if mlock:
            if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
                rep.mlock = True
            else:
                err = ctypes.get_errno()
                rep.notes.append(f"mlockall refused: {os.strerror(err)}")
        if libc.prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0:
            rep.timer_slack_ns = 1
    else:
        rep.notes.append("libc not found: no mlockall, no timer slack")
    if cpu_latency_us is not None:
        fd, why = hold_cpu_latency(cpu_latency_us)
        if fd is None:
            rep.notes.append(why)
        else:
            rep._latency_fd = fd
            rep.cpu_latency_us = cpu_latency_us
    rep._gc_was_enabled = gc.isenabled()
    if disable_gc:
        gc.collect()
        gc.freeze()
        gc.disable()
        rep.gc_disabled = True
    return rep


def restore_tuning(rep: TuningReport) -> None:
    """Undo :func:`apply_tuning` (scheduling, memory lock, latency request, GC, CPU);
    idempotent.

    The report keeps saying what was applied (for the run's summary).
    """
    if rep.restored:
        return
    rep.restored = True
    if rep.sched_fifo and rep._saved_policy is not None:
        pol, prio = rep._saved_policy
        try:
            os.sched_setscheduler(0, pol, os.sched_param(prio))
        except OSError:
            pass
    if rep.mlock:
        libc = _libc()
        if libc is not None:
            libc.munlockall()
    release_cpu_latency(rep._latency_fd)
    rep._latency_fd = None
    if rep.gc_disabled:
        gc.unfreeze()
        if rep._gc_was_enabled:
            gc.enable()
    if rep._saved_affinity is not None:
        try:
            os.sched_setaffinity(0, rep._saved_affinity)
        except OSError:
            pass


def set_thread_priority(delta: int) -> None:
    """Move the calling thread's SCHED_FIFO priority by ``delta`` (no-op if not FIFO).

    Helper threads created by a tuned loop inherit its SCHED_FIFO priority; the log
    writer drops below the loop (it never delays a sample), the software watchdog
    rises above it (it must run when the loop hangs).
    """
    if not hasattr(os, "sched_getscheduler"):
        return
    try:
        if os.sched_getscheduler(0) != os.SCHED_FIFO:
            return
        prio = os.sched_getparam(0).sched_priority
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(min(max(prio + delta, 1), 99)))
    except OSError:
        pass


class Pacer:
    """Absolute deadlines ``t0 + k * period`` with sleep-then-spin waiting.

    Parameters
    ----------
    period_s : float
        Sample period (s).
    spin_s : float
        Busy-wait for the last ``spin_s`` before each deadline (s).
    """

    def __init__(self, period_s: float, spin_s: float = 2.0e-4) -> None:
        self.period_ns = int(round(period_s * 1e9))
        self.spin_ns = int(round(spin_s * 1e9))
        self.t0_ns = 0
        self.k = 0

    def start(self, t0_ns: int | None = None) -> None:
        """Sample 0 is at ``t0_ns`` (now by default)."""
        self.t0_ns = now_ns() if t0_ns is None else t0_ns
        self.k = 0

    def deadline_ns(self, k: int) -> int:
        """Time of sample ``k`` (ns, CLOCK_MONOTONIC)."""
        return self.t0_ns + k * self.period_ns

    def wait(self) -> tuple[int, int, int, bool]:
        """Wait for the next sample clock after the current one.

        Returns
        -------
        k : int
            Index of the sample taken now. It is ``previous + 1`` unless the caller
            arrived after later deadlines had passed: then the latest passed one
            (the skipped deadlines are never run as a burst).
        lateness_ns : int
            Time from the deadline of ``previous + 1`` to now (ns), so a late
            arrival counts in full.
        skipped : int
            Deadlines skipped (0 when on time).
        overrun : bool
            The caller arrived after the deadline (a missed deadline).
        """
        target = self.k + 1
        deadline = self.t0_ns + target * self.period_ns
        t = now_ns()
        if t < deadline:
            rest = deadline - t - self.spin_ns
            if rest > 0:
                time.sleep(rest * 1e-9)
            t = now_ns()
            while t < deadline:
                t = now_ns()
            self.k = target
            return target, t - deadline, 0, False
        k_now = (t - self.t0_ns) // self.period_ns
        self.k = int(k_now)
        return self.k, t - deadline, self.k - target, True


def percentiles_us(values_ns: np.ndarray) -> dict[str, float]:
    """p50, p99, max (and mean) of a nanosecond array, in microseconds."""
    v = np.asarray(values_ns, dtype=float)
    if v.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"),
                "mean": float("nan")}
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"),
                "mean": float("nan")}
    return {"p50": float(np.percentile(v, 50)) / 1e3, "p99": float(np.percentile(v, 99)) / 1e3,
            "max": float(v.max()) / 1e3, "mean": float(v.mean()) / 1e3}
