"""Desired position trajectories y_d(t) sampled at Ts (Section 4, Figure 3).

Every reference is sampled once on the grid ``t_k = k Ts`` for ``k = 0..n + pad``
(after the end it holds its last value), so the controllers' preview
``y_d(t_j)``, ``j = 0..Np`` is a slice. Positions in m, velocities in m/s.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PAD = 4096  # samples of preview held past the end of a trajectory


class ReferenceError(ValueError):
    """A trajectory definition or file is invalid."""


@dataclass
class Reference:
    """A sampled desired trajectory.

    Attributes
    ----------
    name : str
        Label.
    ts : float
        Sampling period (s).
    n : int
        Number of samples of the experiment (duration / ts).
    pos, vel : ndarray
        y_d (m) and dy_d/dt (m/s) at ``k ts`` for ``k = 0..n + PAD``.
    step_times : tuple of float
        Times (s) of the reference steps (segments for ITAE, OS and SSE); ``(0.0,)``
        for a trajectory without steps.
    y_start : float
        Position (m) the piston starts from (before a step at t = 0).
    """

    name: str
    ts: float
    n: int
    pos: np.ndarray
    vel: np.ndarray
    step_times: tuple[float, ...]
    y_start: float

    @property
    def duration(self) -> float:
        """Duration of the experiment (s)."""
        return self.n * self.ts

    def index(self, t: float) -> int:
        """Sample index of time ``t`` (s)."""
        return int(round(t / self.ts))

    def at(self, t: float) -> float:
        """y_d(t) (m)."""
        k = min(max(self.index(t), 0), self.pos.size - 1)
        return float(self.pos[k])

    def preview(self, t: float, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``(y_d, dy_d/dt)`` at ``t + j ts`` for ``j = 0..n`` (views, length n + 1)."""
        k = min(max(self.index(t), 0), self.pos.size - 1)
        end = k + n + 1
        if end > self.pos.size:
            pos = np.concatenate([self.pos[k:], np.full(end - self.pos.size, self.pos[-1])])
            vel = np.concatenate([self.vel[k:], np.zeros(end - self.vel.size)])
            return pos, vel
        return self.pos[k:end], self.vel[k:end]


def _grid(duration: float, ts: float) -> tuple[int, np.ndarray]:
    if not (math.isfinite(duration) and duration > 0):
        raise ReferenceError(f"duration = {duration!r}: expected a finite number > 0 (s)")
    n = int(round(duration / ts))
    return n, np.arange(n + 1 + PAD) * ts


def multistep(y_start: float = 0.2, steps_mm: tuple[float, ...] = (200.0, -200.0, 100.0, 10.0),
              step_period: float = 1.0, ts: float = 1.0e-3,
              stroke: float = 0.6) -> Reference:
    """The Section 4 multi-step trajectory (Figure 3).

    Steps of ``steps_mm`` (mm, the paper's unit) at ``t = 0, step_period, ...``; the
    total duration is ``len(steps_mm) * step_period`` (4 s). The start position
    ``y_start`` (m) is not in the paper: 0.2 m gives 0.2 -> 0.4 -> 0.2 -> 0.3 ->
    0.31 m, inside the 0.6 m stroke.
    """
    if not steps_mm:
        raise ReferenceError("steps_mm: expected at least one step")
    n, t = _grid(len(steps_mm) * step_period, ts)
    levels = y_start + np.cumsum(np.asarray(steps_mm, dtype=float)) * 1e-3
    for lv in levels:
        if not 0.0 <= lv <= stroke:
            raise ReferenceError(f"multistep: level {lv:.4f} m is outside the stroke "
                                 f"[0, {stroke}] m (y_start = {y_start!r})")
    seg = np.minimum((t / step_period + 1e-9).astype(int), len(steps_mm) - 1)
    pos = levels[seg]
    times = tuple(i * step_period for i in range(len(steps_mm)))
    return Reference("multistep", ts, n, pos, np.zeros_like(pos), times, float(y_start))


def sinusoid(offset: float = 0.3, amplitude: float = 0.1, frequency_hz: float = 0.5,
             duration: float = 4.0, ts: float = 1.0e-3) -> Reference:
    """``y_d = offset + amplitude sin(2 pi f t)`` (m); held after ``duration``."""
    if not (math.isfinite(frequency_hz) and frequency_hz > 0):
        raise ReferenceError(f"frequency_hz = {frequency_hz!r}: expected a number > 0 (Hz)")
    n, t = _grid(duration, ts)
    w = 2.0 * math.pi * frequency_hz
    tt = np.minimum(t, n * ts)
    pos = offset + amplitude * np.sin(w * tt)
    vel = np.where(t <= n * ts, amplitude * w * np.cos(w * tt), 0.0)
    return Reference(f"sine-{frequency_hz:g}Hz", ts, n, pos, vel, (0.0,), float(pos[0]))


def from_csv(path: str | Path, ts: float = 1.0e-3) -> Reference:
    """A user trajectory from a CSV file with columns ``t`` (s) and ``y_ref`` (m).

    Times must start at 0 and increase strictly; the trajectory is interpolated
    linearly onto the Ts grid and lasts until the last time. A jump of more than
    1 mm between consecutive grid samples is taken as a step (for the metrics); a
    run of such samples (a step spread over several CSV intervals) is one step, and
    the velocity is zero on it.
    """
    p = Path(path)
    try:
        with p.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise ReferenceError(f"trajectory file {str(p)!r}: {exc.strerror}") from None
    if not rows or "t" not in rows[0] or "y_ref" not in rows[0]:
        raise ReferenceError(f"trajectory file {str(p)!r}: expected a header with columns "
                             "'t' (s) and 'y_ref' (m)")
    try:
        tt = np.array([float(r["t"]) for r in rows])
        yy = np.array([float(r["y_ref"]) for r in rows])
    except (TypeError, ValueError) as exc:
        raise ReferenceError(f"trajectory file {str(p)!r}: non-numeric value ({exc})") from None
    if tt.size < 2 or tt[0] != 0.0 or np.any(np.diff(tt) <= 0) or not np.all(np.isfinite(yy)):
        raise ReferenceError(f"trajectory file {str(p)!r}: expected at least 2 rows, t "
                             "starting at 0 and strictly increasing, finite y_ref")
    n, t = _grid(float(tt[-1]), ts)
    pos = np.interp(t, tt, yy)
    vel = np.gradient(pos, ts)
    vel[n:] = 0.0
    jump = np.abs(np.diff(pos[: n + 1])) > 1e-3
    # a step interpolated over several grid samples is one step, starting at its
    # first sample; its samples carry no velocity (like multistep: a step's
    # derivative is not a speed to track, and d (dy_d/dt)^2 would swamp (38))
    first = np.nonzero(jump & ~np.concatenate(([False], jump[:-1])))[0]
    steps = (0.0,) + tuple(float((j + 1) * ts) for j in first)
    idx = np.nonzero(jump)[0]
    vel[idx] = 0.0
    vel[idx + 1] = 0.0
    return Reference(p.stem, ts, n, pos, vel, steps, float(pos[0]))
