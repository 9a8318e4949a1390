"""Real-time support on Linux: tuning the process for the loop.

Tuning (:func:`apply_tuning`), each step optional and reported, never fatal:

* ``SCHED_FIFO`` at a given priority (``os.sched_setscheduler``); needs root or
  CAP_SYS_NICE, otherwise the process stays SCHED_OTHER and says so;
* ``mlockall(MCL_CURRENT | MCL_FUTURE)`` through ctypes, so no page fault stalls
  the loop;
* the timer slack set to 1 ns (``prctl(PR_SET_TIMERSLACK)``) for precise sleeps
  when SCHED_FIFO is refused;
* garbage collection frozen and disabled for the run;
* idle polling through the kernel's PM QoS interface: the loop's CPU polls instead of
  halting while the loop sleeps (its ``pm_qos_resume_latency_us`` set to ``n/a``,
  put back by a guard process even when the run is killed), or every CPU does (0 us
  held on ``/dev/cpu_dma_latency``, as cyclictest does). On a virtual machine a
  halted vCPU is handed back to the host and resumed late; see docs/hil.md for the
  measurements that chose the per-CPU form;
* optional CPU pinning.

The pacer (absolute deadlines, sleep-then-spin) is :class:`hil.clock.Pacer`; the
timing statistics are :mod:`hil.timing`.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field

MCL_CURRENT = 1
MCL_FUTURE = 2
PR_SET_TIMERSLACK = 29
PR_GET_TIMERSLACK = 30
CPU_DMA_LATENCY = "/dev/cpu_dma_latency"
CPU_RESUME_LATENCY = "/sys/devices/system/cpu/cpu{cpu}/power/pm_qos_resume_latency_us"

now_ns = time.perf_counter_ns  # CLOCK_MONOTONIC on Linux (same clock as time.sleep)

# Set while a tuned loop is pinned: the CPUs its helper threads should use instead.
_helper_cpus: set[int] = set()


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
    idle_poll: str | None = None
    notes: list[str] = field(default_factory=list)
    restored: bool = False
    _saved_policy: tuple[int, int] | None = None
    _saved_affinity: set[int] | None = None
    _gc_was_enabled: bool = True
    _idle_hold: IdlePollHold | None = None
    _saved_timer_slack: int | None = None

    def as_dict(self) -> dict[str, object]:
        """JSON-able summary."""
        return {"sched_fifo": self.sched_fifo, "priority": self.priority, "mlock": self.mlock,
                "gc_disabled": self.gc_disabled, "cpu": self.cpu,
                "timer_slack_ns": self.timer_slack_ns, "idle_poll": self.idle_poll,
                "notes": list(self.notes)}


IDLE_POLL_MODES = ("loop_cpu", "all", "none")

# Runs in a child process that blocks on its stdin; when the pipe closes (the loop
# released the hold, or its process ended, SIGKILL included) it writes the saved
# value back. It ignores SIGINT/SIGTERM/SIGHUP, so a signal sent to the whole group
# or cgroup before a SIGKILL of the loop does not take it down first; a SIGKILL of
# the guard itself (say, an OOM kill of the whole cgroup) leaves the CPU polling.
_GUARD = ("import signal, sys\n"
          "for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):\n"
          "    signal.signal(s, signal.SIG_IGN)\n"
          "sys.stdin.buffer.read()\n"
          "f = open(sys.argv[1], 'w')\n"
          "f.write(sys.argv[2])\n"
          "f.close()\n")


@dataclass
class IdlePollHold:
    """An active request that idle CPUs poll instead of halting.

    ``scope`` is ``"cpu N"`` (one CPU's PM QoS resume latency set to ``n/a`` in
    sysfs, restored by a guard process) or ``"all"`` (``/dev/cpu_dma_latency`` held
    at 0 us, dropped by the kernel when the file closes).
    """

    scope: str
    fd: int | None = None
    path: str | None = None
    saved: str | None = None
    guard: subprocess.Popen[bytes] | None = None


def quietest_cpu(allowed: set[int], interrupts: str = "/proc/interrupts") -> int:
    """The allowed CPU that device interrupts have hit least since boot.

    Sums the per-CPU columns of the numbered lines of ``/proc/interrupts`` (totals
    since boot, not rates). On x86 those are the device interrupts and the named
    per-CPU lines (local timer, IPIs) are left out; on arm64 the per-CPU timer is a
    numbered line too, which evens out across CPUs. Ties and an unreadable file give
    the highest-numbered allowed CPU. A rig PC would rather set ``loop.cpu`` to an
    isolated CPU.
    """
    if not allowed:
        raise ValueError("allowed = set(): expected at least one CPU")
    try:
        with open(interrupts) as fh:
            lines = fh.read().splitlines()
    except OSError:
        return max(allowed)
    if not lines:
        return max(allowed)
    cols = [int(c[3:]) for c in lines[0].split() if c.startswith("CPU") and c[3:].isdigit()]
    load = dict.fromkeys(cols, 0)
    for line in lines[1:]:
        fields = line.split()
        if not fields or not fields[0].rstrip(":").isdigit():
            continue
        for cpu, text in zip(cols, fields[1:1 + len(cols)], strict=False):
            if text.isdigit():
                load[cpu] += int(text)
    return min(sorted(allowed, reverse=True), key=lambda c: load.get(c, 0))


def cpu_resume_latency_path(cpu: int) -> str:
    """The sysfs PM QoS resume-latency file of one CPU."""
    return CPU_RESUME_LATENCY.format(cpu=cpu)


def hold_idle_poll_cpu(cpu: int, path: str | None = None) -> tuple[IdlePollHold | None, str]:
    """Make one CPU poll when idle: its resume latency limit set to ``n/a``.

    The old value is read first and handed to a guard process that writes it back
    when :func:`release_idle_poll` closes its pipe, or when this process dies, so
    a killed run cannot leave the CPU polling. A CPU that already polls (``n/a``,
    e.g. held by a concurrent run) is left to its owner. Returns ``(hold, "")`` or
    ``(None, why)`` (no such file, not root, no interpreter for the guard).
    """
    if isinstance(cpu, bool) or not isinstance(cpu, int) or cpu < 0:
        raise ValueError(f"cpu = {cpu!r}: expected a CPU number >= 0")
    path = cpu_resume_latency_path(cpu) if path is None else path
    try:
        with open(path) as fh:
            saved = fh.read().strip()
    except OSError as exc:
        return None, f"idle poll on CPU {cpu} refused ({path}: {exc.strerror})"
    if not os.access(path, os.W_OK):
        return None, f"idle poll on CPU {cpu} refused ({path}: not writable, not root?)"
    if saved == "n/a":
        # already polling (another run holds it, or the machine is set so): nothing
        # to undo here; restoring "n/a" later could leave the CPU polling for good
        return IdlePollHold(scope=f"cpu {cpu}", path=path), ""
    try:
        guard = subprocess.Popen([sys.executable, "-I", "-S", "-c", _GUARD, path, saved],
                                 stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                 stderr=subprocess.DEVNULL, start_new_session=True)
    except OSError as exc:
        return None, f"idle poll on CPU {cpu} refused (guard process: {exc.strerror})"
    if hasattr(os, "sched_setscheduler"):
        try:  # started under chrt, the guard would inherit SCHED_FIFO
            os.sched_setscheduler(guard.pid, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass
    hold = IdlePollHold(scope=f"cpu {cpu}", path=path, saved=saved, guard=guard)
    try:
        with open(path, "w") as fh:
            fh.write("n/a")
    except OSError as exc:
        release_idle_poll(hold)
        return None, f"idle poll on CPU {cpu} refused (write to {path}: {exc.strerror})"
    return hold, ""


def hold_idle_poll_all(path: str | None = None) -> tuple[IdlePollHold | None, str]:
    """Make every CPU poll when idle: a 0 us request held on ``/dev/cpu_dma_latency``.

    The kernel drops the request when the file is closed (:func:`release_idle_poll`
    or the process ending in any way). Returns ``(hold, "")`` or ``(None, why)``.
    """
    path = CPU_DMA_LATENCY if path is None else path
    try:
        fd = os.open(path, os.O_WRONLY)
    except OSError as exc:
        return None, f"idle poll on all CPUs refused ({path}: {exc.strerror})"
    try:
        os.write(fd, (0).to_bytes(4, "little", signed=True))
    except OSError as exc:
        os.close(fd)
        return None, f"idle poll on all CPUs refused (write to {path}: {exc.strerror})"
    return IdlePollHold(scope="all", fd=fd, path=path), ""


def release_idle_poll(hold: IdlePollHold | None) -> None:
    """Undo a hold (``None``: nothing to do); idempotent."""
    if hold is None:
        return
    if hold.fd is not None:
        try:
            os.close(hold.fd)
        except OSError:
            pass
        hold.fd = None
    guard = hold.guard
    if guard is not None:
        hold.guard = None
        try:
            if guard.stdin is not None:
                guard.stdin.close()
            guard.wait(timeout=5.0)
        except (OSError, subprocess.TimeoutExpired):
            guard.kill()
            guard.wait()
        if guard.returncode != 0 and hold.path is not None and hold.saved is not None:
            try:  # the guard failed: restore from here
                with open(hold.path, "w") as fh:
                    fh.write(hold.saved)
            except OSError:
                pass


def apply_tuning(priority: int = 80, mlock: bool = True, disable_gc: bool = True,
                 cpu: int = -1, idle_poll: str = "none") -> TuningReport:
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
        CPU to pin to, -1 for none (but see ``idle_poll``). A CPU this process may not
        use is reported and treated as -1.
    idle_poll : str
        ``"loop_cpu"``: the loop's CPU polls when idle, and the loop is pinned to it
        (``cpu``, or :func:`quietest_cpu` when ``cpu`` is -1). When the per-CPU file
        cannot be written it falls back to ``"all"``, and a CPU that was only chosen
        for the hold is not pinned. ``"all"``: every CPU polls when idle.
        ``"none"``: idle states left alone.

    Returns
    -------
    TuningReport
        Pass it to :func:`restore_tuning` at the end of the run.
    """
    if idle_poll not in IDLE_POLL_MODES:
        raise ValueError(f"idle_poll = {idle_poll!r}: expected one of {IDLE_POLL_MODES}")
    rep = TuningReport()
    _helper_cpus.clear()
    try:
        _apply(rep, priority, mlock, disable_gc, cpu, idle_poll)
    except BaseException:  # e.g. Ctrl-C halfway: leave nothing behind
        restore_tuning(rep)
        raise
    return rep


def _apply(rep: TuningReport, priority: int, mlock: bool, disable_gc: bool, cpu: int,
           idle_poll: str) -> None:
    can_pin = hasattr(os, "sched_setaffinity")
    allowed = os.sched_getaffinity(0) if can_pin else set()
    if cpu >= 0 and can_pin and cpu not in allowed:
        rep.notes.append(f"loop.cpu = {cpu} is not among the CPUs this process may use "
                         f"{sorted(allowed)}: not pinned there")
        cpu = -1
    # the idle-poll hold comes first: its guard process must inherit neither the
    # pinning nor SCHED_FIFO
    if idle_poll == "loop_cpu":
        target = cpu if cpu >= 0 else (quietest_cpu(allowed) if allowed else -1)
        hold, why = hold_idle_poll_cpu(target) if target >= 0 else (None, "no CPU to pin")
        if hold is None:
            rep.notes.append(why + "; polling on all CPUs instead")
            idle_poll = "all"
        else:
            rep._idle_hold = hold
            cpu = target
            if hold.guard is None:
                rep.notes.append(f"CPU {target} already polls when idle (another run, or "
                                 "the machine's setting): left as it is")
    if idle_poll == "all":
        hold, why = hold_idle_poll_all()
        if hold is None:
            rep.notes.append(why)
        rep._idle_hold = hold
    if rep._idle_hold is not None:
        hold = rep._idle_hold
        rep.idle_poll = hold.scope + ("" if hold.guard is not None or hold.fd is not None
                                      else " (not owned)")
    if cpu >= 0 and can_pin:
        try:
            rep._saved_affinity = allowed
            os.sched_setaffinity(0, {cpu})
            rep.cpu = cpu
            _helper_cpus.update(allowed - {cpu})
        except OSError as exc:
            rep._saved_affinity = None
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
        old_slack = libc.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)
        if old_slack >= 0 and libc.prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0:
            rep.timer_slack_ns = 1
            rep._saved_timer_slack = int(old_slack)
    else:
        rep.notes.append("libc not found: no mlockall, no timer slack")
    rep._gc_was_enabled = gc.isenabled()
    if disable_gc:
        gc.collect()
        gc.freeze()
        gc.disable()
        rep.gc_disabled = True


def restore_tuning(rep: TuningReport) -> None:
    """Undo :func:`apply_tuning` (GC, CPU, scheduling, timer slack, memory lock, idle
    poll); idempotent. Call it from the thread that applied the tuning (scheduling and
    pinning are per thread).

    The idle-poll release, which waits for its guard process, comes last and runs
    even when an earlier step raises (interrupted there, the guard still restores the
    CPU's setting on its own once its pipe is closed). The report keeps saying what
    was applied (for the run's summary).
    """
    if rep.restored:
        return
    rep.restored = True
    try:
        if rep.gc_disabled:
            gc.unfreeze()
            if rep._gc_was_enabled:
                gc.enable()
        _helper_cpus.clear()
        if rep._saved_affinity is not None:
            try:
                os.sched_setaffinity(0, rep._saved_affinity)
            except OSError:
                pass
        if rep.sched_fifo and rep._saved_policy is not None:
            pol, prio = rep._saved_policy
            try:
                os.sched_setscheduler(0, pol, os.sched_param(prio))
            except OSError:
                pass
        libc = _libc() if (rep.mlock or rep._saved_timer_slack is not None) else None
        if libc is not None:
            if rep._saved_timer_slack is not None:
                libc.prctl(PR_SET_TIMERSLACK, rep._saved_timer_slack, 0, 0, 0)
            if rep.mlock:
                libc.munlockall()
    finally:
        hold, rep._idle_hold = rep._idle_hold, None
        release_idle_poll(hold)


def leave_loop_cpu() -> None:
    """Move the calling helper thread off the pinned loop's CPU (when another CPU is
    allowed): threads inherit the loop's pinning, and the loop's CPU is the loop's."""
    if _helper_cpus and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, set(_helper_cpus))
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
