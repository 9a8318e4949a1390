"""Stop requests from outside a rig run: SIGINT, SIGTERM, SIGHUP (a closed terminal or
a dropped ssh session), while the rig runs SIGTSTP and SIGQUIT too (:data:`RUN_SIGNALS`),
and a closed standard output (a broken pipe, e.g. ``pneumatic-hil run ... | head -1``).

Both rig commands share these (``run`` and ``identify``; docs/hil.md):

* :class:`SignalTrap`, while the rig runs (installed by :class:`hil.bridge.RigPlant`):
  the safe state at once, the run ends at the next sample (its row is logged with the
  valves safe), a second signal ends it at once. It also watches standard output: a
  reader that went away (``POLLERR``/``POLLHUP`` on fd 1, without writing to it) is a
  stop request like a signal, numbered SIGPIPE. The request (:attr:`SignalTrap.pending`,
  :attr:`SignalTrap.signum`) outlives a ``reset()``.
* :class:`CommandSignals`, around the whole command: before the rig runs a signal
  raises :class:`Interrupted` (nothing to make safe yet; the command ends in one line);
  after it, a signal is only recorded, so the log, the metrics and the summary are
  still written (a second signal raises).
* :class:`GuardedOutput`, standard output that cannot raise: a write that fails
  (EPIPE, or EIO after a hangup) is recorded and the rest goes to /dev/null.

The exit status is 128 + the signal's number (130 SIGINT, 143 SIGTERM, 129 SIGHUP, 141
a closed output): :func:`hil.session.end_status`.

A handler never raises inside a weakref callback on purpose (SHARP_EDGES: such an
exception can be dropped); the first signal only records and trips, and the default
disposition is never restored while the valves could be open.
"""

from __future__ import annotations

import errno
import os
import select
import signal
import sys
import threading
from collections.abc import Callable
from types import FrameType
from typing import Any, TextIO

SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
#: while the rig runs, also SIGTSTP (Ctrl-Z: suspending would freeze the loop and the
#: software watchdog with the valves as last commanded) and SIGQUIT (Ctrl-\: a core
#: dump without the safe state); both stop the run as SIGTERM does
RUN_SIGNALS = (*SIGNALS, signal.SIGTSTP, signal.SIGQUIT)
#: the number a closed standard output is reported as (exit status 141)
SIGPIPE = int(signal.SIGPIPE)
OUTPUT_CLOSED = "standard output closed (broken pipe)"


class Interrupted(BaseException):
    """A stop signal before the rig ran, or a second one after (``after_run``):
    ``signum``."""

    def __init__(self, signum: int, after_run: bool = False) -> None:
        super().__init__(f"{signal.Signals(signum).name} received")
        self.signum = signum
        self.after_run = after_run


def signal_name(signum: int) -> str:
    """``SIGTERM``, or ``SIGPIPE (standard output closed)``."""
    name = signal.Signals(signum).name
    return f"{name} (standard output closed)" if signum == SIGPIPE else name


def output_closed(fd: int = 1) -> bool:
    """True when ``fd``'s reader has gone (a pipe's reader closed, a terminal hung up),
    found without writing to it; False for a file, an open pipe or terminal, or no fd."""
    try:
        p = select.poll()
        p.register(fd, 0)
        events = p.poll(0)
    except (OSError, ValueError):
        return False
    return any(ev & (select.POLLERR | select.POLLHUP) for _, ev in events)


def _give_back(old: dict[int, Any]) -> None:
    """Reinstall the handlers in ``old`` (signal -> handler) and empty it; a handler that
    cannot be set back (not the main thread, an interpreter shutting down) is skipped."""
    for sig, handler in old.items():
        try:
            signal.signal(sig, handler)
        except (ValueError, TypeError):
            pass
    old.clear()


class SignalTrap:
    """The run's stop-request handlers (signals and a closed standard output).

    Parameters
    ----------
    on_signal : callable
        ``on_signal(reason, again)``: enter the safe state (and raise when ``again``,
        a second signal). Called from the signal handler (main thread) or, for a
        closed output, from the watching thread (then never with ``again``).
    watch_output : bool
        Watch standard output (every ``poll_s``) while installed.
    """

    def __init__(self, on_signal: Callable[[str, bool], None], watch_output: bool = True,
                 poll_s: float = 0.05) -> None:
        self.on_signal = on_signal
        self.pending: str | None = None
        self.signum: int | None = None
        self.watch_output = watch_output
        self.poll_s = poll_s
        self._old: dict[int, Any] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def install(self) -> bool:
        """Install the handlers (only from the main thread: False elsewhere) and start
        watching standard output."""
        if threading.current_thread() is not threading.main_thread():
            return False
        for sig in RUN_SIGNALS:
            self._old[sig] = signal.signal(sig, self._handler)
        # fd 1 only if it is standard output (closed at start, it may be reused by a file
        # or a pipe this process opened since)
        if self.watch_output and self._thread is None and sys.__stdout__ is not None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._watch, name="hil-stdout-watch",
                                            daemon=True)
            self._thread.start()
        return True

    def _request(self, signum: int, reason: str) -> None:
        again = self.pending is not None
        if self.signum is None:
            self.signum = signum
        self.on_signal(reason, again)
        self.pending = reason

    def note(self, signum: int) -> None:
        """Record a stop request that came before the handlers were installed (from
        :class:`CommandSignals`): the rig refuses to arm, a running loop stops at the
        next sample."""
        if self.signum is None:
            self.signum = signum
        if self.pending is None:
            self.pending = f"{signal.Signals(signum).name} received"

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        # not raising on the first signal lets the current sample finish, so the log
        # gets the next sample's row with the valves in the safe state
        self._request(signum, f"{signal.Signals(signum).name} received")

    def _watch(self) -> None:
        from .rt import leave_loop_cpu, set_thread_priority

        set_thread_priority(-1)  # below the loop, as the log writer: it never delays a sample
        leave_loop_cpu()
        while not self._stop.wait(self.poll_s):
            if output_closed():
                if self.pending is None:  # never a second request from this thread
                    if self.signum is None:
                        self.signum = SIGPIPE
                    self.on_signal(OUTPUT_CLOSED, False)
                    self.pending = OUTPUT_CLOSED
                return

    def restore(self) -> None:
        """Give the old handlers back and stop watching (idempotent)."""
        self._stop.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=1.0)
        self._thread = None
        _give_back(self._old)


class CommandSignals:
    """Stop signals around a whole command (a context manager, main thread only).

    Until :meth:`defer`, a signal raises :class:`Interrupted`; after it (the rig has
    run: its outputs are being written) the first signal is only recorded in
    :attr:`signum` and a second one raises.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self.deferring = False
        self.forward: SignalTrap | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> CommandSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in SIGNALS:
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        _give_back(self._old)

    def defer(self, forward: SignalTrap | None = None) -> None:
        """From now on the first signal is only recorded, and passed on to the rig's
        ``forward`` trap (:meth:`SignalTrap.note`) for the moments before it installs
        its own handlers: a rig told to stop never arms."""
        self.deferring = True
        self.forward = forward

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        first = self.signum is None
        if first:
            self.signum = signum
            if self.forward is not None:
                self.forward.note(signum)
        if not (self.deferring and first):
            # SHARP_EDGES: an exception raised here can be dropped (inside a weakref
            # callback): the default action ends the process on the next signal
            signal.signal(signum, signal.SIG_DFL)
            raise Interrupted(signum, self.deferring)


class GuardedOutput:
    """A text stream whose writes never raise: the first failure (``failed``, an
    OSError such as EPIPE) sends the rest, and the interpreter's last flush, to
    /dev/null."""

    def __init__(self, stream: TextIO | None, name: str = "stdout") -> None:
        self.stream = stream
        self.name = name
        self.failed: OSError | None = None

    def restore(self) -> None:
        """Put the stream back as ``sys.<name>`` (if this guard is still there)."""
        if getattr(sys, self.name) is self:
            setattr(sys, self.name, self.stream)

    def _fail(self, exc: OSError) -> None:
        if self.failed is None:
            self.failed = exc
        fd = self._fd()
        if fd < 0:
            return
        try:
            null = os.open(os.devnull, os.O_WRONLY)
            try:
                os.dup2(null, fd)
            finally:
                os.close(null)
        except OSError:
            pass

    def write(self, text: str) -> int:
        if self.stream is None:  # the fd was closed when Python started: print() drops it
            return len(text)
        if self.failed is None:
            try:
                return self.stream.write(text)
            except OSError as exc:
                self._fail(exc)
        return len(text)

    def flush(self) -> None:
        if self.failed is None and self.stream is not None:
            try:
                self.stream.flush()
            except OSError as exc:
                self._fail(exc)

    @property
    def broken_pipe(self) -> bool:
        """The output's reader went away (EPIPE), or is found gone."""
        return (self.failed is not None and self.failed.errno == errno.EPIPE) or \
            output_closed(self._fd())

    def _fd(self) -> int:
        if self.stream is None:
            return -1
        try:
            return self.stream.fileno()
        except (OSError, ValueError, AttributeError):
            return -1

    def __getattr__(self, name: str) -> Any:
        return getattr(self.stream, name)


def guarded_stdout(error: bool = False) -> GuardedOutput:
    """Replace ``sys.stdout`` (``sys.stderr`` with ``error``) by a
    :class:`GuardedOutput` of it; :meth:`GuardedOutput.restore` puts it back."""
    name = "stderr" if error else "stdout"
    g = GuardedOutput(getattr(sys, name), name)
    setattr(sys, name, g)
    return g
