"""Rig and simulation logs for identification: reading, checking, the sample grid.

A log is a CSV with at least the columns ``t`` (s, a fixed period), ``y`` (m), ``pa``,
``pb`` (Pa absolute) and ``v1``..``v4`` (0/1, the command applied over
``[t_k, t_k + Ts)``); other columns are ignored, except ``sensor_filter_hz``
(:data:`FILTER_COLUMN`): the cut-off of the first-order filter in front of the logged
pressures (0: unfiltered), the same in every row, which ``fit`` then uses instead of
assuming one. ``pneumatic-servo run`` and ``pneumatic-hil run``/``identify`` write
such logs.

Missed samples (the rig's loop skipped a sample clock, so ``t`` jumps by several
periods) are kept as gaps on the sample grid: the valves held their last command
over the gap (that is what the rig's outputs did), and the samples in it are not
measured. A command is never interpolated.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import fileio, logschema
from .checks import InputError

#: The columns a log must have (:data:`plant_fmu.logschema.FIT_COLUMNS`).
REQUIRED = logschema.FIT_COLUMNS
#: The optional column recording the pressure filter (Hz; 0 unfiltered, empty unknown).
FILTER_COLUMN = logschema.SENSOR_FILTER_COLUMN
#: the longest sample period a log may have: the valves' delays are a few ms, so a
#: coarser log cannot inform the plant (and a period of 1 is t in ms, not s)
MAX_PERIOD_S = 0.02


class LogError(InputError):
    """A log cannot be used (names the file, the column and the row)."""


@dataclass(frozen=True)
class GridLog:
    """A log on its sample grid ``t_k = t_0 + k Ts``, ``k = 0..n-1``.

    ``present[k]`` is False inside a gap; ``y``, ``pa``, ``pb`` are NaN there.
    ``cmd[k]`` (0.0/1.0, shape (n, 4)) is the command over ``[t_k, t_k + Ts)``, held
    over a gap.
    """

    path: str
    ts: float
    t0: float
    y: np.ndarray
    pa: np.ndarray
    pb: np.ndarray
    cmd: np.ndarray
    present: np.ndarray
    rows: int
    #: Hz; the pressure filter the log records (:data:`FILTER_COLUMN`), None if not
    sensor_filter_hz: float | None = None

    @property
    def n(self) -> int:
        return int(self.y.size)

    @property
    def gaps(self) -> int:
        """Number of missed samples."""
        return int(self.n - self.present.sum())


def read_rows(path: str | Path, what: str = "log") -> list[list[str]]:
    """The rows of a CSV log, header first, as strings; blank lines are skipped and a
    last line without its newline (cut by a kill) is dropped. :class:`LogError`
    (naming ``what`` and the path) if the file cannot be read."""
    p = Path(path)
    # utf-8-sig: a header written by a spreadsheet starts with a byte-order mark
    with fileio.reading(p, what, LogError, "a CSV log"), \
            p.open(newline="", encoding="utf-8-sig") as fh:
        text = fh.read()
    lines = text.split("\n")
    if lines and lines[-1] != "":
        lines = lines[:-1]  # a last row cut by a kill
    numbers = [i + 1 for i, ln in enumerate(lines) if ln.strip()]
    reader = csv.reader([lines[i - 1] for i in numbers])
    rows: list[list[str]] = []
    start = 1
    try:
        for row in reader:
            if reader.line_num > start:  # one row took several lines: an open quote
                raise csv.Error("a quoted cell runs over several lines")
            rows.append(row)
            start = reader.line_num + 1
    except csv.Error as exc:  # a stray quote, a cell beyond the csv module's field limit
        line = numbers[min(max(start, 1), len(numbers)) - 1]
        raise LogError(f"{what} {str(p)!r}, line {line}: not a valid CSV row ({exc}); "
                       "expected comma-separated values (a quote that is not closed runs "
                       "one cell on over the lines after it)") from None
    return rows


def shown(cell: str, most: int = 40) -> str:
    """A cell for a message: its repr, cut to ``most`` characters."""
    return repr(cell if len(cell) <= most else cell[:most] + "...")


def read_log(path: str | Path) -> GridLog:
    """Read and check one log; :class:`LogError` for anything unusable."""
    name = str(Path(path))
    rows = read_rows(path)
    if not rows:
        raise LogError(f"log {name!r}: empty file, expected a CSV header with columns "
                       f"{list(REQUIRED)}")
    header = [h.strip() for h in rows[0]]
    twice = fileio.duplicate_names(header, REQUIRED)
    if twice:
        raise LogError(f"log {name!r}: column(s) {twice} appear more than once in the header; "
                       "expected each of t, y, pa, pb, v1..v4 once")
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise LogError(f"log {name!r}: missing column(s) {missing}; expected at least "
                       f"{list(REQUIRED)} (t in s, y in m, pa/pb in Pa absolute, v1..v4 0/1)")
    idx = {c: header.index(c) for c in REQUIRED}
    body = rows[1:]
    if not body:
        raise LogError(f"log {name!r}: no data rows")
    cols: dict[str, np.ndarray] = {}
    for c in REQUIRED:
        j = idx[c]
        vals = np.empty(len(body))
        for i, r in enumerate(body):
            try:
                vals[i] = fileio.csv_number(r[j])
            except (IndexError, ValueError):
                cell = r[j] if j < len(r) else "<missing>"
                raise LogError(f"log {name!r}, row {i + 2}, column {c!r}: {shown(cell)} is not "
                               "a number") from None
        bad = ~np.isfinite(vals)
        if bad.any():
            i = int(np.nonzero(bad)[0][0])
            raise LogError(f"log {name!r}, column {c!r}: {int(bad.sum())} non-finite value(s), "
                           f"first at row {i + 2} ({shown(body[i][j])}); expected finite numbers")
        cols[c] = vals
    for c in ("v1", "v2", "v3", "v4"):
        bad = (cols[c] != 0.0) & (cols[c] != 1.0)
        if bad.any():
            i = int(np.nonzero(bad)[0][0])
            raise LogError(f"log {name!r}, row {i + 2}, column {c!r}: {float(cols[c][i])!r}; "
                           "expected 0 or 1")
    for c in ("pa", "pb"):
        if (cols[c] <= 0.0).any():
            i = int(np.nonzero(cols[c] <= 0.0)[0][0])
            raise LogError(f"log {name!r}, row {i + 2}, column {c!r}: {float(cols[c][i])!r} Pa; "
                           "expected an absolute pressure > 0 Pa")
    grid = to_grid(name, cols)
    if FILTER_COLUMN in header:
        grid = dataclasses.replace(grid, sensor_filter_hz=_recorded_filter(
            name, body, header.index(FILTER_COLUMN)))
    return grid


def _recorded_filter(name: str, body: list[list[str]], j: int) -> float | None:
    """The :data:`FILTER_COLUMN` of a log: one value in every row (a number >= 0 Hz, or
    empty in every row: not recorded)."""
    cells = {(r[j].strip() if j < len(r) else "") for r in body}
    if cells == {""}:
        return None
    first = body[0][j] if j < len(body[0]) else ""
    values = set()
    for i, r in enumerate(body):
        cell = r[j] if j < len(r) else ""
        try:
            v = fileio.csv_number(cell)
        except ValueError:
            raise LogError(f"log {name!r}, row {i + 2}, column {FILTER_COLUMN!r}: "
                           f"{shown(cell)} is not a number; expected the cut-off in Hz of the "
                           "pressure filter (0: unfiltered), the same in every row") from None
        if not (math.isfinite(v) and v >= 0.0):
            raise LogError(f"log {name!r}, row {i + 2}, column {FILTER_COLUMN!r}: {v!r}; "
                           "expected a cut-off >= 0 Hz (0: unfiltered)")
        values.add(v)
    if len(values) > 1:
        raise LogError(f"log {name!r}, column {FILTER_COLUMN!r}: {len(values)} different "
                       f"values (first {shown(first)}); expected one pressure filter for the "
                       "whole log")
    return values.pop()


def to_grid(name: str, cols: dict[str, np.ndarray]) -> GridLog:
    """Put checked columns on the sample grid (gaps where ``t`` jumps)."""
    t = cols["t"]
    if t.size < 2:
        raise LogError(f"log {name!r}: {t.size} row(s); expected many samples")
    dt = np.diff(t)
    if (dt <= 0.0).any():
        i = int(np.nonzero(dt <= 0.0)[0][0])
        raise LogError(f"log {name!r}, column 't': not increasing at row {i + 3} "
                       f"(t = {float(t[i + 1])!r} s after {float(t[i])!r} s); expected one "
                       "run with monotonic time")
    # the logs write t in decimal (6 places in run's): the period to 1 ns
    ts = round(float(np.median(dt)), 9)
    if ts <= 0.0:
        raise LogError(f"log {name!r}, column 't': sample period {float(np.median(dt))!r} s; "
                       "expected at least 1 ns")
    if ts > MAX_PERIOD_S:
        raise LogError(f"log {name!r}, column 't': sample period {ts:g} s; expected t in "
                       f"seconds and a period of at most {MAX_PERIOD_S:g} s (the rig samples "
                       "at 1 kHz: 0.001 s; t in ms or us?)")
    steps = dt / ts
    k_step = np.rint(steps)
    # the run log writes t with 6 decimals: allow that rounding, nothing more
    tol = max(1e-3, 2e-6 / ts)
    off = np.abs(steps - k_step) > tol
    if off.any() or (k_step < 1).any():
        i = int(np.nonzero(off | (k_step < 1))[0][0])
        raise LogError(f"log {name!r}, column 't': non-uniform sampling at row {i + 3} "
                       f"(step {dt[i]:g} s, the period is {ts:g} s); expected every step a "
                       "whole number of periods (gaps of missed samples are allowed)")
    k = np.concatenate([[0], np.cumsum(k_step.astype(np.int64))])
    n = int(k[-1]) + 1
    present = np.zeros(n, dtype=bool)
    present[k] = True
    y = np.full(n, np.nan)
    pa = np.full(n, np.nan)
    pb = np.full(n, np.nan)
    y[k] = cols["y"]
    pa[k] = cols["pa"]
    pb[k] = cols["pb"]
    cmd_rows = np.stack([cols[f"v{i}"] for i in range(1, 5)], axis=1)
    # hold: grid sample j takes the command of the last row at or before it
    row = np.searchsorted(k, np.arange(n), side="right") - 1
    cmd = np.ascontiguousarray(cmd_rows[row])
    if not cmd.any():
        raise LogError(f"log {name!r}: every valve is off in every row; nothing to identify "
                       "(the valves must move the piston or the pressures)")
    return GridLog(name, ts, float(t[0]), y, pa, pb, cmd, present, int(t.size))


def check_period(logs: list[GridLog]) -> float:
    """The common sample period of ``logs`` (LogError if they differ)."""
    ts = logs[0].ts
    for g in logs[1:]:
        if not math.isclose(g.ts, ts, rel_tol=1e-6):
            raise LogError(f"log {g.path!r}: period {g.ts:g} s differs from {ts:g} s of "
                           f"{logs[0].path!r}")
    return ts
