"""SIGINT and SIGTERM during a run: the safe state at once, the run ends at the next
sample; a second signal ends it at once.

:class:`SignalTrap` installs the handlers (main thread only) and gives the old ones
back; the handler calls ``on_signal(reason, again)`` and remembers the request in
:attr:`SignalTrap.pending`, which outlives a ``reset()`` (a stop request is not
cleared by starting over).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from types import FrameType
from typing import Any

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class SignalTrap:
    """The run's SIGINT/SIGTERM handlers.

    Parameters
    ----------
    on_signal : callable
        ``on_signal(reason, again)``: enter the safe state (and raise when ``again``,
        a second signal).
    """

    def __init__(self, on_signal: Callable[[str, bool], None]) -> None:
        self.on_signal = on_signal
        self.pending: str | None = None
        self._old: dict[int, Any] = {}

    def install(self) -> bool:
        """Install the handlers (only from the main thread: False elsewhere)."""
        if threading.current_thread() is not threading.main_thread():
            return False
        for sig in SIGNALS:
            self._old[sig] = signal.signal(sig, self._handler)
        return True

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        # not raising on the first signal lets the current sample finish, so the log
        # gets the next sample's row with the valves in the safe state
        reason = f"{signal.Signals(signum).name} received"
        again = self.pending is not None
        self.on_signal(reason, again)
        self.pending = reason

    def restore(self) -> None:
        """Give the old handlers back (idempotent)."""
        for sig, old in self._old.items():
            try:
                signal.signal(sig, old)
            except (ValueError, TypeError):
                pass
        self._old.clear()
