"""The software watchdog: a thread that trips the rig when the loop stops cycling.

The loop kicks it every sample (:meth:`SoftwareWatchdog.kick`); a thread one FIFO
priority above the loop polls every ``timeout / 4`` (at least 0.5 ms) and, while
the rig is armed, calls ``on_expiry`` with the reason once no kick came for
``watchdog_timeout_s``. :meth:`SoftwareWatchdog.poll` is the check itself, on the
injected time source, so a test drives it on a fake clock without the thread.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from .clock import REAL_TIME, TimeSource
from .rt import leave_loop_cpu, set_thread_priority


class SoftwareWatchdog:
    """Trips through ``on_expiry`` when no loop cycle came for ``timeout_s``.

    Parameters
    ----------
    timeout_s : float
        ``safety.watchdog_timeout_s`` (s).
    on_expiry : callable
        Called with the reason (from the watchdog thread).
    watching : callable
        True while a stale loop matters (running, armed, not tripped).
    time_source : TimeSource, optional
        :data:`hil.clock.REAL_TIME` by default.
    """

    def __init__(self, timeout_s: float, on_expiry: Callable[[str], None],
                 watching: Callable[[], bool], time_source: TimeSource | None = None) -> None:
        self.timeout_s = timeout_s
        self.timeout_ns = int(timeout_s * 1e9)
        self.poll_s = max(timeout_s / 4.0, 5e-4)
        self.time = time_source if time_source is not None else REAL_TIME
        self.on_expiry = on_expiry
        self.watching = watching
        self.heartbeat_ns = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def kick(self, t_ns: int) -> None:
        """A loop cycle at ``t_ns`` (ns, on the time source)."""
        self.heartbeat_ns = t_ns

    def poll(self) -> str | None:
        """Check once: the reason of an expiry (after calling ``on_expiry``), or None."""
        if not self.watching():
            return None
        stale = self.time.now_ns() - self.heartbeat_ns
        if stale <= self.timeout_ns:
            return None
        reason = (f"software watchdog: no loop cycle for {stale / 1e6:.1f} ms > "
                  f"watchdog_timeout_s = {self.timeout_s} s")
        self.on_expiry(reason)
        return reason

    def _loop(self) -> None:
        set_thread_priority(+1)
        leave_loop_cpu()
        while not self._stop.wait(self.poll_s):
            self.poll()

    def start(self) -> None:
        """Start the polling thread (``hil-watchdog``), kicked now."""
        self._stop.clear()
        self.kick(self.time.now_ns())
        self._thread = threading.Thread(target=self._loop, name="hil-watchdog", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the thread (idempotent; a no-op from the thread itself)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        self._thread = None
