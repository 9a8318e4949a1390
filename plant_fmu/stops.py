"""Stop signals for the commands outside the rig's loop (``pneumatic-plant``,
``pneumatic-servo run`` and ``compare``): they end with one line and exit status
128 + the signal, after every cleanup ran (temporaries removed, folders released, the
FMU freed).

Two ways, by what the command runs:

* :func:`stop_signals_raise`: SIGTERM and SIGHUP raise :class:`Terminated` where the
  main thread is (SIGINT is Python's KeyboardInterrupt). For code that holds no FMU
  while a signal can arrive (``pneumatic-plant``, whose demo holds the signals around
  the FMU itself).
* :func:`stop_signals_deferred`: SIGINT, SIGTERM and SIGHUP are only recorded, and
  :func:`check_stop` raises :class:`Terminated` where the caller asks (between samples
  and between runs). The FMU's slave is Python running in this interpreter: an
  exception raised inside one of its calls becomes fmi2Fatal, and pythonfmu frees the
  slave while fmpy keeps its pointer, so a signal must never raise there.

A signal the process was started with ignored (``nohup``) stays ignored. A second
signal ends the process at once (CPython drops an exception raised inside a weakref
callback or ``__del__``, so the first one can be lost; and a deferred one may not be
asked for soon). The rig's loop, ``tune`` and ``sweep`` have their own handling
(:mod:`hil.signals`, :mod:`controller.lifeline`).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from types import FrameType

#: The stop signals raised by :func:`stop_signals_raise` (SIGINT is Python's
#: KeyboardInterrupt there; :func:`stop_signals_deferred` records it too).
STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)
#: The signals a deferred stop was asked for by, first first (empty: none).
_PENDING: list[int] = []


class Terminated(BaseException):
    """A stop signal, raised in the main thread (not an Exception: nothing that catches
    errors catches it). ``signum``: the signal; ``exit_status``: 128 + ``signum``."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.exit_status = 128 + signum


def _raise(signum: int, frame: FrameType | None) -> None:
    signal.signal(signum, signal.SIG_DFL)
    raise Terminated(signum)


@contextlib.contextmanager
def _handled(signals: tuple[int, ...], handler: Callable[[int, FrameType | None], None]
             ) -> Iterator[None]:
    """``handler`` for ``signals`` within the block (main thread only; elsewhere nothing
    is installed), the previous handlers back afterwards. An ignored signal (``nohup``,
    a background job's SIGINT) stays ignored."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {}
    for sig in signals:
        if signal.getsignal(sig) is not signal.SIG_IGN:
            old[sig] = signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, prev in old.items():
            signal.signal(sig, prev if prev is not None else signal.SIG_DFL)


def stop_signals_raise() -> contextlib.AbstractContextManager[None]:
    """Within the block, SIGTERM and SIGHUP raise :class:`Terminated`."""
    return _handled(STOP_SIGNALS, _raise)


def _record(signum: int, frame: FrameType | None) -> None:
    if _PENDING:  # a second signal: at once
        signal.signal(signum, signal.SIG_DFL)
        signal.raise_signal(signum)
        return
    _PENDING.append(signum)


@contextlib.contextmanager
def stop_signals_deferred() -> Iterator[None]:
    """Within the block, SIGINT, SIGTERM and SIGHUP are recorded for :func:`check_stop`; a
    second one ends the process at once. The record is cleared afterwards."""
    try:
        with _handled((signal.SIGINT, *STOP_SIGNALS), _record):
            yield
    finally:
        _PENDING.clear()


def check_stop() -> None:
    """Raise :class:`Terminated` if a deferred stop signal arrived (cheap: call it between
    samples)."""
    if _PENDING:
        raise Terminated(_PENDING[0])


__all__ = ["STOP_SIGNALS", "Terminated", "check_stop", "stop_signals_deferred",
           "stop_signals_raise"]
