"""Timing statistics of the loop: per-sample lateness, compute time, missed deadlines.

:class:`TimingStats` keeps preallocated arrays (grown by doubling if a run outlasts
them) so recording a sample allocates nothing; :meth:`TimingStats.summary` gives the
figures ``pneumatic-hil run`` prints and writes to ``metrics.json``. No clock here:
the bridge passes the times it measured.
"""

from __future__ import annotations

import numpy as np


def percentiles_us(values_ns: np.ndarray) -> dict[str, float]:
    """p50, p99, max (and mean) of a nanosecond array, in microseconds (NaN ignored)."""
    v = np.asarray(values_ns, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"),
                "mean": float("nan")}
    return {"p50": float(np.percentile(v, 50)) / 1e3, "p99": float(np.percentile(v, 99)) / 1e3,
            "max": float(v.max()) / 1e3, "mean": float(v.mean()) / 1e3}


class TimingStats:
    """Per-run timing of the samples (sample 0, the reset's, has no deadline).

    Parameters
    ----------
    capacity : int
        Samples preallocated (at least 16).
    """

    def __init__(self, capacity: int = 65536) -> None:
        cap = max(int(capacity), 16)
        self._lat = np.full(cap, np.nan)
        self._comp = np.full(cap, np.nan)
        self._over = np.zeros(cap, dtype=np.int8)
        self.n = 0
        self.missed = 0
        self.overruns = 0

    def reset(self) -> None:
        """A new run (the arrays are reused)."""
        self.n = 0
        self.missed = 0
        self.overruns = 0

    def record(self, compute_ns: int, lateness_ns: float, missed: bool) -> None:
        """Sample ``n``: the time from the sample to the command (ns) and how it was
        taken (its lateness in ns, NaN if unknown; whether it missed a deadline)."""
        i = self.n
        if i >= self._lat.size:
            self._lat = np.concatenate([self._lat, np.full(self._lat.size, np.nan)])
            self._comp = np.concatenate([self._comp, np.full(self._comp.size, np.nan)])
            self._over = np.concatenate([self._over, np.zeros(self._over.size, np.int8)])
        if i > 0:  # sample 0 has no deadline
            self._lat[i] = lateness_ns
            self._over[i] = 1 if missed else 0
        self._comp[i] = compute_ns
        self.n = i + 1

    def count_overrun(self, skipped: int) -> None:
        """An overrun cycle: ``max(skipped, 1)`` deadlines missed."""
        self.overruns += 1
        self.missed += max(skipped, 1)

    def summary(self) -> dict[str, object]:
        """Cycles, lateness and compute-time percentiles (us), missed deadlines."""
        n = self.n
        cycles = max(n - 1, 0)
        return {
            "cycles": cycles,
            "lateness_us": percentiles_us(self._lat[1:n]),
            "compute_us": percentiles_us(self._comp[:n]),
            "missed_deadlines": int(self.missed),
            "missed_fraction": (self.missed / cycles) if cycles else 0.0,
            "overrun_cycles": int(self.overruns),
        }

    def lateness_ns(self) -> np.ndarray:
        """Per-cycle lateness (ns) of the samples so far (NaN where unknown)."""
        return self._lat[1:self.n].copy()

    def overrun_flags(self) -> np.ndarray:
        """Per cycle (as :meth:`lateness_ns`): 1 where a deadline was missed."""
        return self._over[1:self.n].copy()
