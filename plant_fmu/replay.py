"""Replay logged valve commands through the plant core, window by window.

Multiple shooting for identification (:mod:`plant_fmu.fit`): each window restarts
the simulation from a given state ``x0 = [y, ydot, pa, pb]`` and replays the logged
commands with :func:`plant_fmu.core.step_with_commands`, the one step the FMU, the
in-process backend and the virtual rig all take. Before the window's first sample
the valve command history is filled with the commands of the preceding samples
(:data:`HISTORY_S` of them), so the valve delays of (12)-(15) act at the window's
start exactly as in the continuous run.

Pure numba functions over arrays; no I/O.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from . import core

#: s; commands older than this before a window's start are not pushed into the
#: history (it must exceed the largest delay the fit may try; see fit.DELAY_MAX_S).
HISTORY_S = 0.025


@njit(cache=True, error_model="numpy")
def replay_window(prm: np.ndarray, cmd: np.ndarray, ts: float, k0: int, n_steps: int,
                  k_hist: int, x0: np.ndarray, out: np.ndarray) -> int:
    """Simulate ``n_steps`` samples from grid sample ``k0`` with state ``x0``.

    ``cmd`` (shape (n, 4), 0/1) holds the command applied over ``[k Ts, (k+1) Ts)``
    for every grid sample ``k``; samples ``k_hist..k0-1`` fill the delay history.
    ``out`` (shape (n_steps + 1, 4)) receives the state at samples ``k0..k0+n_steps``.
    Returns a ``core`` status code; rows after a failing step are NaN.
    """
    hist_t, hist_v, hist_n = core.new_history()
    work, iwork = core.new_workspace()
    aux = np.zeros(core.N_AUX)
    tau_max = max(prm[core.P_TAU_OPEN], prm[core.P_TAU_CLOSE])
    for j in range(k_hist, k0):
        st = core.push_commands(hist_t, hist_v, hist_n, j * ts, cmd[j], tau_max)
        if st != core.OK:
            out[:, :] = np.nan
            return st
    x = x0.copy()
    for i in range(core.N_STATE):
        out[0, i] = x[i]
    for s in range(n_steps):
        k = k0 + s
        st = core.step_with_commands(x, hist_t, hist_v, hist_n, k * ts, ts, cmd[k], 0.0,
                                     prm, aux, work, iwork)
        if st != core.OK:
            out[s + 1:, :] = np.nan
            return st
        for i in range(core.N_STATE):
            out[s + 1, i] = x[i]
    return core.OK


@njit(cache=True, error_model="numpy", parallel=True)
def replay_windows(prm: np.ndarray, cmd: np.ndarray, ts: float, starts: np.ndarray,
                   lengths: np.ndarray, x0s: np.ndarray, offsets: np.ndarray,
                   out: np.ndarray, status: np.ndarray) -> None:
    """:func:`replay_window` for every window (in parallel over windows).

    Window ``w`` starts at grid sample ``starts[w]`` from ``x0s[w]`` and runs
    ``lengths[w]`` steps; its states go to ``out[offsets[w]:offsets[w] + lengths[w] + 1]``
    and its status to ``status[w]``.
    """
    n_hist = int(np.ceil(HISTORY_S / ts))
    for w in prange(starts.size):
        k0 = starts[w]
        kh = max(k0 - n_hist, 0)
        a = offsets[w]
        status[w] = replay_window(prm, cmd, ts, k0, lengths[w], kh, x0s[w],
                                  out[a:a + lengths[w] + 1])
