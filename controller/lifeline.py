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
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
POLL_S = 0.5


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
