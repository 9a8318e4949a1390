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

from controller.clock import TS
from plant_fmu import fileio
from plant_fmu.checks import InputError

PAD = 4096  # samples of preview held past the end of a trajectory

#: Longest experiment (samples). What a sample costs: the reference keeps 16 bytes
#: (y_d, dy_d/dt), a run keeps about 100 bytes in memory (run_closed_loop's arrays)
#: and writes about 150 bytes of timeseries.csv, and takes 10-100 us to simulate.
#: 600,000 samples (600 s at Ts = 1 ms) is then about 70 MB of memory, 90 MB of CSV
#: and at most a minute of simulation, or 10 minutes on the rig in real time.
MAX_SAMPLES = 600_000
#: Most samples one command simulates in all (compare's seeds, tune's evaluations, a
#: sweep's runs): 10-100 us each, so 1e8 samples is 20 minutes to 3 hours of work.
MAX_TOTAL_SAMPLES = 100_000_000
#: Most rows a trajectory CSV may have (one per 0.1 ms over the longest experiment).
MAX_CSV_ROWS = 10 * MAX_SAMPLES


class ReferenceError(InputError):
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


def check_samples(duration: float, ts: float, what: str = "duration") -> int:
    """The number of samples of a ``duration`` (s) at ``ts`` (s); ReferenceError if it is
    not a finite positive time or needs more than :data:`MAX_SAMPLES` samples."""
    if isinstance(duration, bool) or not isinstance(duration, (int, float)) or not (
            math.isfinite(duration) and duration > 0):
        raise ReferenceError(f"{what} = {duration!r}: expected a finite number > 0 (s)")
    n = duration / ts
    if n > MAX_SAMPLES:
        raise ReferenceError(
            f"{what} = {duration!r} s at Ts = {ts:g} s is {n:.3g} samples; expected at most "
            f"{MAX_SAMPLES} ({MAX_SAMPLES * ts:g} s): each sample keeps about 100 bytes in "
            "memory and writes about 150 bytes of timeseries.csv")
    n_int = int(round(n))
    if n_int < 1:
        raise ReferenceError(f"{what} = {duration!r} s: shorter than one sample (Ts = {ts:g} s)")
    return n_int


def _grid(duration: float, ts: float, what: str = "duration") -> tuple[int, np.ndarray]:
    n = check_samples(duration, ts, what)
    return n, np.arange(n + 1 + PAD) * ts


def check_range(ref: Reference, lo: float, hi: float, limits: str) -> None:
    """ReferenceError unless the start position and every sample of ``ref.pos`` lie in
    ``[lo, hi]`` (m).

    ``limits`` names the interval in the message (``"the stroke"``, ``"the soft
    limits safety.stroke_min_m..stroke_max_m"``).
    """
    pos = ref.pos[: ref.n + 1]
    if not np.all(np.isfinite(pos)):
        raise ReferenceError(f"trajectory {ref.name!r}: y_d is not finite")
    if not lo <= ref.y_start <= hi:
        raise ReferenceError(f"trajectory {ref.name!r}: start position y_start = "
                             f"{ref.y_start:.4f} m is outside {limits} [{lo:g}, {hi:g}] m")
    k_lo, k_hi = int(np.argmin(pos)), int(np.argmax(pos))
    for k in (k_lo, k_hi):
        if not lo <= pos[k] <= hi:
            raise ReferenceError(
                f"trajectory {ref.name!r}: y_d = {pos[k]:.4f} m at t = {k * ref.ts:g} s is "
                f"outside {limits} [{lo:g}, {hi:g}] m (its range is [{pos[k_lo]:.4f}, "
                f"{pos[k_hi]:.4f}] m)")


def multistep(y_start: float = 0.2, steps_mm: tuple[float, ...] = (200.0, -200.0, 100.0, 10.0),
              step_period: float = 1.0, ts: float = TS,
              stroke: float = 0.6) -> Reference:
    """The Section 4 multi-step trajectory (Figure 3).

    Steps of ``steps_mm`` (mm, the paper's unit) at ``t = 0, step_period, ...``; the
    total duration is ``len(steps_mm) * step_period`` (4 s). The start position
    ``y_start`` (m) is not in the paper: 0.2 m gives 0.2 -> 0.4 -> 0.2 -> 0.3 ->
    0.31 m, inside the 0.6 m stroke.
    """
    if not steps_mm:
        raise ReferenceError("steps_mm: expected at least one step")
    if not all(math.isfinite(v) for v in (y_start, step_period, *steps_mm)):
        raise ReferenceError(f"multistep: y_start = {y_start!r}, step_period = "
                             f"{step_period!r}, steps_mm = {list(steps_mm)!r}: expected "
                             "finite numbers")
    if not step_period > 0:
        raise ReferenceError(f"step_period = {step_period!r}: expected a finite number > 0 (s)")
    if not 0.0 <= y_start <= stroke:
        raise ReferenceError(f"y_start = {y_start!r} m is outside the stroke [0, {stroke}] m")
    n, t = _grid(len(steps_mm) * step_period, ts,
                 f"duration (len(steps_mm) = {len(steps_mm)} x step_period)")
    levels = y_start + np.cumsum(np.asarray(steps_mm, dtype=float)) * 1e-3
    for i, lv in enumerate(levels):
        if not 0.0 <= lv <= stroke:
            raise ReferenceError(f"multistep: level {lv:.4f} m after step {i + 1} "
                                 f"({steps_mm[i]!r} mm) is outside the stroke [0, {stroke}] m "
                                 f"(y_start = {y_start!r} m)")
    seg = np.minimum((t / step_period + 1e-9).astype(int), len(steps_mm) - 1)
    pos = levels[seg]
    times = tuple(i * step_period for i in range(len(steps_mm)))
    return Reference("multistep", ts, n, pos, np.zeros_like(pos), times, float(y_start))


def sinusoid(offset: float = 0.3, amplitude: float = 0.1, frequency_hz: float = 0.5,
             duration: float = 4.0, ts: float = TS) -> Reference:
    """``y_d = offset + amplitude sin(2 pi f t)`` (m); held after ``duration``."""
    if not (math.isfinite(frequency_hz) and frequency_hz > 0):
        raise ReferenceError(f"frequency_hz = {frequency_hz!r}: expected a number > 0 (Hz)")
    if frequency_hz > 0.1 / ts:
        # above a tenth of the sample rate the samples no longer describe the sine (at
        # the Nyquist rate 0.5/ts they are all equal); no valve plant follows that anyway
        raise ReferenceError(f"frequency_hz = {frequency_hz!r}: expected at most "
                             f"{0.1 / ts:g} Hz (a tenth of the {1 / ts:g} Hz sample rate: "
                             "ten samples per period)")
    if not (math.isfinite(amplitude) and amplitude >= 0):
        raise ReferenceError(f"amplitude = {amplitude!r}: expected a finite number >= 0 (m)")
    if not math.isfinite(offset):
        raise ReferenceError(f"offset = {offset!r}: expected a finite number (m)")
    n, t = _grid(duration, ts)
    w = 2.0 * math.pi * frequency_hz
    tt = np.minimum(t, n * ts)
    pos = offset + amplitude * np.sin(w * tt)
    vel = np.where(t <= n * ts, amplitude * w * np.cos(w * tt), 0.0)
    return Reference(f"sine-{frequency_hz:g}Hz", ts, n, pos, vel, (0.0,), float(pos[0]))


def from_csv(path: str | Path, ts: float = TS) -> Reference:
    """A user trajectory from a CSV file with columns ``t`` (s) and ``y_ref`` (m).

    Times must start at 0 and increase strictly; the trajectory is interpolated
    linearly onto the Ts grid and lasts until the last time. A jump of more than
    1 mm between consecutive grid samples is taken as a step (for the metrics); a
    run of such samples (a step spread over several CSV intervals) is one step, and
    the velocity is zero on it.
    """
    p = Path(path)
    where = f"trajectory file {str(p)!r}"
    tl: list[float] = []
    yl: list[float] = []
    with fileio.reading(p, "trajectory file", ReferenceError, "a CSV file"), \
            p.open(newline="", encoding="utf-8-sig") as fh:
        try:
            reader = csv.DictReader(fh)
            if reader.fieldnames is None or "t" not in reader.fieldnames or (
                    "y_ref" not in reader.fieldnames):
                raise ReferenceError(f"{where}: expected a header with columns 't' (s) and "
                                     f"'y_ref' (m), got {reader.fieldnames!r}")
            twice = fileio.duplicate_names(list(reader.fieldnames), ("t", "y_ref"))
            if twice:  # DictReader would silently take the last of them
                raise ReferenceError(f"{where}: column(s) {twice} appear more than once in "
                                     "the header; expected 't' and 'y_ref' once each")
            for r in reader:
                if len(tl) >= MAX_CSV_ROWS:
                    raise ReferenceError(f"{where}: more than {MAX_CSV_ROWS} rows; expected at "
                                         f"most that many (one per 0.1 ms over the longest "
                                         f"experiment, {MAX_SAMPLES} samples)")
                try:
                    tl.append(fileio.csv_number(r["t"]))
                    yl.append(fileio.csv_number(r["y_ref"]))
                except (TypeError, ValueError, AttributeError):
                    raise ReferenceError(
                        f"{where}, line {reader.line_num}: t = {r.get('t')!r}, y_ref = "
                        f"{r.get('y_ref')!r}: expected numbers (s, m)") from None
        except csv.Error as exc:
            raise ReferenceError(f"{where}: not a valid CSV file ({exc})") from None
    tt = np.array(tl)
    yy = np.array(yl)
    if tt.size < 2 or tt[0] != 0.0 or np.any(np.diff(tt) <= 0) or not np.all(
            np.isfinite(yy)) or not np.all(np.isfinite(tt)):
        raise ReferenceError(f"{where}: expected at least 2 rows, t starting at 0 and "
                             "strictly increasing, finite t and y_ref")
    n, t = _grid(float(tt[-1]), ts, f"{where}: last t")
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
