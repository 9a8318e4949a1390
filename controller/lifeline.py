"""Child processes that die with their parent, SIGKILL of the parent included.

Every process the toolkit starts for itself (the tuning and sweep pool workers, the
NOMAD child, the FMU re-run) calls :func:`die_with_parent` first. Without it a
``kill -9`` of ``pneumatic-servo tune`` left its pool workers (about 200 MB each)
blocked for good on their task queue: every spawned worker holds the queue's write
end too, so it never sees end-of-file. multiprocessing's resource tracker then
stayed as well: it exits when the last holder of its pipe is gone, and the orphaned
workers held it.

On Linux the child asks the kernel for SIGKILL when its parent dies
(``prctl(PR_SET_PDEATHSIG)``, through ctypes). The kernel sends it when the *thread*
that started the child exits, so children must be started from a thread that lives
as long as the run (the toolkit starts them from its main thread). Elsewhere, or if
prctl is refused, a daemon thread polls the parent pid twice a second.
A parent that died before the request took effect is caught by comparing
``os.getppid()`` with the pid the parent passed down.

Stop signals (SIGINT, SIGTERM, SIGHUP) are the parent's business: a Ctrl-C reaches the
whole process group, and a child that took it would print its own KeyboardInterrupt
traceback (a pool worker), or stop NOMAD behind the tuner's back (PyNomad installs its
own SIGINT handler). The parent starts each child inside :func:`stop_signals_held`, so
the child starts with them blocked (a blocked mask survives exec, and a signal during
the child's start-up is never delivered), and the child keeps them blocked and ignored
(:func:`ignore_stop_signals`). The parent then stops its children itself; SIGKILL is
never blocked.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
POLL_S = 0.5
#: The signals that stop a run; the parent handles them, its children never see them.
STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP")
                     if hasattr(signal, n))


_HOLD = [0]  # depth of stop_signals_held blocks in this (main) thread
_PENDING: list[int] = []


@contextlib.contextmanager
def stop_signals_held() -> Iterator[None]:
    """Hold :data:`STOP_SIGNALS` for the block: children (and the threads that talk to
    them) started in it start with them blocked, and a signal that arrives meanwhile
    is delivered again when the block ends.

    The mask alone does not hold a signal off the main thread: the kernel hands a
    process's signal to any thread that does not block it, and CPython then runs the
    handler in the main thread wherever it is. A handler that honours
    :func:`defer_stop` therefore only records it in the block."""
    old = (signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
           if hasattr(signal, "pthread_sigmask") else None)
    _HOLD[0] += 1
    try:
        yield
    finally:
        _HOLD[0] -= 1
        if old is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
    if not _HOLD[0] and _PENDING:
        signum = _PENDING.pop()
        _PENDING.clear()
        signal.raise_signal(signum)  # its handler runs now, outside the block


def defer_stop(signum: int) -> bool:
    """For a stop-signal handler: True (and ``signum`` recorded, to be delivered again
    when the block ends) inside :func:`stop_signals_held`, where raising could leave a
    library's lock held; False elsewhere."""
    if _HOLD[0] and threading.current_thread() is threading.main_thread():
        _PENDING.append(signum)
        return True
    return False


def ignore_stop_signals() -> None:
    """In a child: ignore :data:`STOP_SIGNALS` and keep them blocked, so that native
    code that installs its own handler (NOMAD's for SIGINT) never receives them."""
    for s in STOP_SIGNALS:
        signal.signal(s, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)


def _prctl_pdeathsig(sig: int) -> bool:
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def _watch(parent_pid: int, sig: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(POLL_S)
    os.kill(os.getpid(), sig)


def die_with_parent(parent_pid: int, sig: int = signal.SIGKILL) -> str:
    """Make this process receive ``sig`` when process ``parent_pid`` (its parent) dies.

    Meant as a ``ProcessPoolExecutor`` initializer or the first call of a
    ``multiprocessing.Process`` target, with ``parent_pid = os.getpid()`` taken in the
    parent. Returns the mechanism used: ``"prctl"`` or ``"watch thread"``.
    """
    how = "prctl" if _prctl_pdeathsig(sig) else "watch thread"
    if how != "prctl":
        threading.Thread(target=_watch, args=(parent_pid, sig), name="lifeline",
                         daemon=True).start()
    if os.getppid() != parent_pid:  # the parent died before the request took effect
        os.kill(os.getpid(), sig)
    return how
