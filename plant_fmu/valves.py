"""Valve delays, eqs. (12)-(15): each valve's command history and its flowing state.

A valve flows at time ``s`` iff it was commanded on both at ``s - tau_open`` and at
``s - tau_close``. The history keeps every command change a delay query can still
reach, in a fixed-size array per valve (no allocation on the step path).
"""

from __future__ import annotations

import numpy as np

from .jit import jit
from .layout import ERR_HISTORY_FULL, N_VALVES, OK

__all__ = [
    "HISTORY_LEN",
    "NEG_INF_TIME",
    "commanded_at",
    "init_history",
    "new_history",
    "push_commands",
    "valve_flowing",
]

HISTORY_LEN = 256  # events kept per valve; see push_commands
#: s; the time of the first (virtual) event of each history, "since ever".
NEG_INF_TIME = -1.0e300


@jit
def init_history(hist_t: np.ndarray, hist_v: np.ndarray, hist_n: np.ndarray) -> None:
    """Reset the command history: every valve de-energized since the beginning of time."""
    for i in range(N_VALVES):
        hist_t[i, 0] = NEG_INF_TIME
        hist_v[i, 0] = 0
        hist_n[i] = 1


@jit
def push_commands(hist_t: np.ndarray, hist_v: np.ndarray, hist_n: np.ndarray, t: float,
                  cmd: np.ndarray, tau_max: float) -> int:
    """Record the valve commands ``cmd`` (0/1 each) applied from time ``t`` on.

    Only changes are stored. Events that can no longer be looked up (superseded
    before ``t - tau_max``, the oldest time a delay query can reach) are dropped.
    All or nothing: if any valve's history is full, no command is recorded.
    Returns ``OK`` or ``ERR_HISTORY_FULL``.
    """
    oldest = t - tau_max
    full = False
    for i in range(N_VALVES):
        n = hist_n[i]
        # drop events superseded before the oldest query time (no change of meaning)
        drop = 0
        while drop + 1 < n and hist_t[i, drop + 1] <= oldest:
            drop += 1
        if drop > 0:
            for j in range(n - drop):
                hist_t[i, j] = hist_t[i, j + drop]
                hist_v[i, j] = hist_v[i, j + drop]
            n -= drop
            hist_n[i] = n
        c = 1 if cmd[i] != 0 else 0
        if hist_v[i, n - 1] != c and n >= hist_t.shape[1]:
            full = True
    if full:
        return ERR_HISTORY_FULL
    for i in range(N_VALVES):
        n = hist_n[i]
        c = 1 if cmd[i] != 0 else 0
        if hist_v[i, n - 1] != c:
            hist_t[i, n] = t
            hist_v[i, n] = c
            hist_n[i] = n + 1
    return OK


@jit
def commanded_at(hist_t: np.ndarray, hist_v: np.ndarray, hist_n: np.ndarray, i: int,
                 s: float) -> int:
    """The command of valve ``i`` in force at time ``s`` (0 or 1)."""
    for j in range(hist_n[i] - 1, -1, -1):
        if hist_t[i, j] <= s:
            return hist_v[i, j]
    return hist_v[i, 0]


@jit
def valve_flowing(hist_t: np.ndarray, hist_v: np.ndarray, hist_n: np.ndarray, i: int,
                  s: float, tau_open: float, tau_close: float) -> float:
    """1.0 if valve ``i`` flows at time ``s``, else 0.0 (the delays of (12)-(15)).

    A valve flows at ``s`` iff it was commanded on both at ``s - tau_open`` and at
    ``s - tau_close``: it opens ``tau_open`` after an energize command and closes
    ``tau_close`` after a de-energize command, and a pulse shorter than
    ``tau_open - tau_close`` never opens it.
    """
    if commanded_at(hist_t, hist_v, hist_n, i, s - tau_open) == 0:
        return 0.0
    if commanded_at(hist_t, hist_v, hist_n, i, s - tau_close) == 0:
        return 0.0
    return 1.0



@jit
def new_history() -> tuple:
    """An empty valve command history ``(hist_t, hist_v, hist_n)``."""
    hist_t = np.empty((N_VALVES, HISTORY_LEN))
    hist_v = np.empty((N_VALVES, HISTORY_LEN), dtype=np.int64)
    hist_n = np.empty(N_VALVES, dtype=np.int64)
    init_history(hist_t, hist_v, hist_n)
    return hist_t, hist_v, hist_n
