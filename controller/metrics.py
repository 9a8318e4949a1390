"""Performance metrics of Sections 4-5 and Table 2, in the paper's units.

Definitions (the paper names them but only writes out SPS; see docs/controllers.md):

``e_k = y_d(t_k) - y(t_k)`` in mm, with ``y`` the *sensed* position, samples
``k = 0..n-1`` at ``t_k = k Ts``; the reference steps at ``t_s1 < t_s2 < ...`` cut
the run into segments ``i``.

* ITAE (s mm) = ``sum_k (t_k - t_step(k)) |e_k| Ts`` where ``t_step(k)`` is the time
  of the most recent reference step at or before ``t_k``. ``itae_t0_s_mm`` uses
  ``t_k`` itself (time from the start of the run).
* RMSE (mm) = ``sqrt(mean_k e_k^2)``.
* Settled window of segment ``i``: from its step to ``lead_s`` (0.2 s) before the
  next step; the last segment runs to the end of the run. The lead keeps the
  DVMPC controllers' preview (they start moving up to ``Np Ts = 128 ms`` before a
  step) out of OS and SSE.
* OS (mm): for segment ``i`` with step direction ``sigma_i = sign(y_d,i - y_d,i-1)``
  (for the first segment, relative to the position at ``t = 0``), the overshoot is
  ``OS_i = max(0, max_k sigma_i (y_k - y_d,i))`` over its settled window; OS is the
  mean over segments.
* SSE (mm): ``SSE_i = |e|`` at the last sample of the settled window of segment
  ``i``; SSE is the mean over segments.
* SPS (1/s), eqs. (39)-(40): ``sum_k S_k / (4 n Ts)`` with ``S_k`` the number of valves
  whose command changes between samples ``k-1`` and ``k`` (the command before the run
  is all valves off). For the paper's three modes this is exactly (40).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class Metrics:
    """The five metrics of Table 2 plus the ITAE from t = 0 and per-segment values."""

    itae_s_mm: float
    itae_t0_s_mm: float
    rmse_mm: float
    os_mm: float
    sse_mm: float
    sps_per_s: float
    os_segments_mm: tuple[float, ...]
    sse_segments_mm: tuple[float, ...]

    def table(self) -> dict[str, float]:
        """The keys written to metrics.json: itae, rmse, os, sse, sps (paper units)."""
        return {"itae": self.itae_s_mm, "rmse": self.rmse_mm, "os": self.os_mm,
                "sse": self.sse_mm, "sps": self.sps_per_s}

    def as_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["os_segments_mm"] = list(self.os_segments_mm)
        d["sse_segments_mm"] = list(self.sse_segments_mm)
        return d


def switches_per_second(valves: np.ndarray, ts: float,
                        initial: np.ndarray | None = None) -> float:
    """SPS (1/s), eqs. (39)-(40), from the valve commands of shape (n, 4)."""
    v = np.asarray(valves, dtype=float)
    if v.ndim != 2 or v.shape[1] != 4 or v.shape[0] == 0:
        raise ValueError(f"valves: expected shape (n, 4) with n > 0, got {v.shape}")
    prev = np.zeros(4) if initial is None else np.asarray(initial, dtype=float)
    full = np.vstack([prev[None, :], v])
    s = np.abs(np.diff(full, axis=0)).sum()
    return float(s / (4.0 * v.shape[0] * ts))


def compute_metrics(t: np.ndarray, y_ref: np.ndarray, y: np.ndarray, valves: np.ndarray,
                    ts: float, step_times: tuple[float, ...] = (0.0,),
                    lead_s: float = 0.2) -> Metrics:
    """All metrics for one run.

    Parameters
    ----------
    t : ndarray
        Sample times (s), shape (n,), ``t[k] = k ts``.
    y_ref, y : ndarray
        Desired and sensed positions (m), shape (n,).
    valves : ndarray
        Valve commands applied at each sample, shape (n, 4), 0/1.
    ts : float
        Sampling period (s).
    step_times : tuple of float
        Times of the reference steps (s); the first should be 0.
    lead_s : float
        The settled window of a segment ends this long before the next step (s).
    """
    t = np.asarray(t, dtype=float)
    y_ref = np.asarray(y_ref, dtype=float)
    y = np.asarray(y, dtype=float)
    n = t.size
    if n == 0 or y_ref.shape != (n,) or y.shape != (n,):
        raise ValueError(f"t, y_ref, y: expected equal non-empty 1-D arrays, got shapes "
                         f"{t.shape}, {y_ref.shape}, {y.shape}")
    e_mm = (y_ref - y) * 1e3
    starts = sorted(set([0.0] + [float(s) for s in step_times]))
    idx = [min(max(int(round(s / ts)), 0), n) for s in starts]
    idx = sorted(set(i for i in idx if i < n))
    seg_of = np.zeros(n, dtype=int)
    for j, i0 in enumerate(idx):
        seg_of[i0:] = j
    t_step = np.asarray(idx, dtype=float)[seg_of] * ts
    itae = float(np.sum((t - t_step) * np.abs(e_mm)) * ts)
    itae0 = float(np.sum(t * np.abs(e_mm)) * ts)
    rmse = float(np.sqrt(np.mean(e_mm ** 2)))
    os_list: list[float] = []
    sse_list: list[float] = []
    bounds = idx + [n]
    lead = int(round(lead_s / ts))
    for j in range(len(idx)):
        a, b = bounds[j], bounds[j + 1]
        if j + 1 < len(idx):
            b = max(a + 1, b - lead)
        target = y_ref[a]
        before = y[0] if j == 0 else y_ref[a - 1]
        sigma = float(np.sign(target - before))
        over = sigma * (y[a:b] - y_ref[a:b]) * 1e3 if sigma != 0.0 else np.zeros(1)
        os_list.append(float(max(0.0, over.max())))
        sse_list.append(float(abs(e_mm[b - 1])))
    return Metrics(
        itae_s_mm=itae, itae_t0_s_mm=itae0, rmse_mm=rmse,
        os_mm=float(np.mean(os_list)), sse_mm=float(np.mean(sse_list)),
        sps_per_s=switches_per_second(valves, ts),
        os_segments_mm=tuple(os_list), sse_segments_mm=tuple(sse_list),
    )
