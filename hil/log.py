r"""The sample log: every sample appended to ``timeseries.csv`` during the run.

The first columns are exactly ``pneumatic-servo run``'s
(:data:`plant_fmu.logschema.COLUMNS`: ``t, y_ref, y, y_true, ydot_true, pa, pb,
mode, v1..v4, sensor_filter_hz``), so every analysis of simulated runs reads rig
runs too. ``v1..v4`` are the valve states actually applied (after arming and the
safety logic); the controller's own command is in ``cmd1..cmd4``. The raw signals
(``counts``, ``volts_*``), the supply pressure, the monotonic time of the sample
(``t_mono_ns``, CLOCK_MONOTONIC), the timing (``lateness_us`` after the deadline,
``compute_us`` from the sample to the command, ``overrun`` = the loop reached the
deadline late, ``skipped`` = sample clocks passed without a sample, so consecutive
``k`` differ by ``1 + skipped``), the arming state and any fault follow.

Rows are formatted in the loop; every ``flush_interval_s`` (50 ms by default) the
loop hands the batch to a writer thread, which ``os.write``\ s it at once. The loop
itself never blocks on the file (page-cache writeback can stall a writer for
milliseconds). A process killed with SIGKILL loses at most the rows of the last
interval plus the writer's wake-up: the kernel keeps what was written; it reaches
the disk later, which only matters on power loss.

While the run goes on the rows go to ``timeseries.partial.csv`` (:func:`partial_path`)
beside the log's path; :meth:`SampleLog.close` fsyncs it and renames it onto
``timeseries.csv``. So a run killed halfway leaves its rows in the partial file and
the previous run's ``timeseries.csv`` whole, never a file of one run overwritten by
a fragment of another. A value that is not a finite number (``y_true`` on the real
rig) is an empty field (:data:`controller.outputs.NA`); :func:`read_log` reads it as
NaN (and still reads ``nan`` in logs written before).
"""

from __future__ import annotations

import math
import os
import threading
from collections import deque
from pathlib import Path
from typing import NamedTuple

import numpy as np

from controller.outputs import NA, writing
from plant_fmu import fileio, logschema
from plant_fmu.fitlog import LogError, read_rows

from .rt import leave_loop_cpu, now_ns, set_thread_priority


class LogRow(NamedTuple):
    """One row of the sample log; its fields, in order, are the log's columns.

    Built by keyword (``LogRow(t=..., pa=..., pb=..., ...)``), so a value cannot land
    in a neighbour's column unnoticed. SI units (s, m, m/s, Pa absolute) except where
    the column's name gives the unit.
    """

    t: float  # s, the run's time k Ts
    y_ref: float  # m
    y: float  # m, measured
    y_true: float  # m, the model's (the measurement on a real rig)
    ydot_true: float  # m/s, the model's (NaN on a real rig)
    pa: float  # Pa absolute, measured
    pb: float  # Pa absolute, measured
    mode: int  # 1-based mode of the applied valve states (0: none of the mode set)
    v1: bool  # valve states applied (after arming and safety)
    v2: bool
    v3: bool
    v4: bool
    sensor_filter_hz: float  # Hz, the filter in front of pa, pb (0: none; NaN: unknown)
    k: int  # sample index since the log opened
    t_mono_ns: int  # when the sample was taken (ns, the loop's clock)
    p_supply: float  # Pa absolute, measured
    counts: int  # encoder reading
    volts_pa: float  # V
    volts_pb: float  # V
    volts_supply: float  # V
    cmd1: int  # the controller's command: 0/1, -1 when it gave none
    cmd2: int
    cmd3: int
    cmd4: int
    armed: bool
    fault: str  # why the rig tripped ("" while it has not)
    lateness_us: float  # after the deadline; NaN where the clock cannot tell (written -0.001)
    compute_us: float  # from the sample to the command
    overrun: bool  # the loop reached the deadline late
    skipped: int  # sample clocks passed without a sample


COLUMNS: tuple[str, ...] = LogRow._fields
#: The rig's own columns, after the schema's (:data:`plant_fmu.logschema.COLUMNS`, which
#: :class:`LogRow` starts with: tests/test_hil_bridge.py checks it)
EXTRA_COLUMNS = COLUMNS[len(logschema.COLUMNS):]
NO_COMMAND = (-1, -1, -1, -1)


def _f(x: float) -> str:
    return repr(float(x)) if math.isfinite(x) else NA


def csv_field(text: str) -> str:
    """``text`` as one CSV field on one line, whatever it holds (``,`` -> ``;``, line
    breaks -> spaces)."""
    return text.replace(",", ";").replace("\n", " ").replace("\r", " ")


def partial_path(path: str | Path) -> Path:
    """Where the rows of the log ``path`` stream while the run goes on:
    ``timeseries.csv`` -> ``timeseries.partial.csv``."""
    p = Path(path)
    return p.with_name(f"{p.stem}.partial{p.suffix}")


class SampleLog:
    """Append-only CSV of samples, written by a background thread.

    Parameters
    ----------
    path : path
        The CSV file, written when the log is closed; until then the rows stream to
        :func:`partial_path` (created, truncated).
    flush_interval_s : float
        Maximum time rows stay in the loop's buffer (s).
    """

    def __init__(self, path: str | Path, flush_interval_s: float = 0.05) -> None:
        self.path = Path(path)
        self.partial = partial_path(self.path)
        with writing(self.partial):
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fd = os.open(self.partial, os.O_WRONLY | os.O_CREAT | os.O_TRUNC
                               | os.O_CLOEXEC, 0o644)
        self._interval_ns = int(flush_interval_s * 1e9)
        self._buf: list[str] = []
        self._pending: deque[bytes] = deque()
        self._wake = threading.Event()
        self._stop = False
        self._last_flush = now_ns()
        self.rows = 0
        self.error: OSError | None = None
        self._fault_text = self._fault_field = ""  # the last fault and its CSV field
        self._filt_value: object = None  # the last sensor_filter_hz and its CSV field
        self._filt_field = ""
        os.write(self._fd, (",".join(COLUMNS) + "\n").encode())
        self._thread = threading.Thread(target=self._writer, name="hil-log", daemon=True)
        self._thread.start()

    def append(self, row: LogRow) -> None:
        """One sample (formatted now, written within ``flush_interval_s``)."""
        # unpacked once (faster than 29 attribute reads); the names are the fields,
        # in order (tests/test_hil_bridge.py writes a row of distinct values back)
        (t, y_ref, y, y_true, ydot_true, pa, pb, mode, v1, v2, v3, v4, filt, k, t_mono_ns,
         p_supply, counts, volts_pa, volts_pb, volts_supply, cmd1, cmd2, cmd3, cmd4, armed,
         fault, lateness_us, compute_us, overrun, skipped) = row
        if filt is not self._filt_value:  # the same in every row: formatted once
            self._filt_value, self._filt_field = filt, _f(filt)
        if fault:  # escaped once per message, not once per row
            if fault != self._fault_text:
                self._fault_text, self._fault_field = fault, csv_field(fault)
            fault = self._fault_field
        self._buf.append(
            f"{t:.6f},{_f(y_ref)},{_f(y)},{_f(y_true)},{_f(ydot_true)},{_f(pa)},{_f(pb)},"
            f"{mode},{int(v1)},{int(v2)},{int(v3)},{int(v4)},{self._filt_field},{k},"
            f"{t_mono_ns},{_f(p_supply)},"
            f"{counts},{_f(volts_pa)},{_f(volts_pb)},{_f(volts_supply)},"
            f"{int(cmd1)},{int(cmd2)},{int(cmd3)},{int(cmd4)},{int(armed)},{fault},"
            f"{(lateness_us if lateness_us == lateness_us else -1e-3):.3f},"
            f"{compute_us:.3f},{int(overrun)},{skipped}\n")
        self.rows += 1
        t_now = now_ns()
        if t_now - self._last_flush >= self._interval_ns:
            self.flush(t_now)

    def flush(self, t_now: int | None = None) -> None:
        """Hand the buffered rows to the writer thread (does not block on the file)."""
        if self._buf:
            # joined and encoded here, so the writer thread holds the GIL only for a
            # few bytecodes around os.write (a writer preempted while holding the GIL
            # would stall the loop)
            self._pending.append("".join(self._buf).encode())
            self._buf = []
            self._wake.set()
        self._last_flush = now_ns() if t_now is None else t_now

    def _write_pending(self) -> None:
        while self._pending:
            view = memoryview(self._pending.popleft())
            while view:
                n = os.write(self._fd, view)
                view = view[n:]

    def _writer(self) -> None:
        set_thread_priority(-10)
        leave_loop_cpu()
        while True:
            self._wake.wait()
            self._wake.clear()
            try:
                self._write_pending()
            except OSError as exc:  # disk full, ...: reported by close()
                self.error = OSError(exc.errno, f"sample log {str(self.partial)!r}: "
                                     f"{exc.strerror or exc}")
                return
            if self._stop:
                return

    def close(self) -> None:
        """Write everything, fsync, close and rename the rows onto :attr:`path`
        (idempotent). After a write error the rows stay in :attr:`partial`.

        Raises
        ------
        OSError
            If the writer thread failed to write (the message names the file).
        """
        if self._fd < 0:
            return
        self.flush()
        self._stop = True
        self._wake.set()
        self._thread.join(timeout=5.0)
        if self._thread.is_alive() and self.error is None:
            # the writer is stuck inside a write of a batch it already took: writing
            # the rest from here could put rows out of order
            self.error = OSError(f"sample log {str(self.partial)!r}: the writer did not "
                                 "finish within 5 s; rows after its last batch are not "
                                 "written")
        try:
            if self.error is None:
                try:
                    self._write_pending()
                    os.fsync(self._fd)
                except OSError as exc:
                    self.error = OSError(exc.errno, f"sample log {str(self.partial)!r}: "
                                         f"{exc.strerror or exc}")
        finally:
            os.close(self._fd)
            self._fd = -1
        if self.error is not None:
            raise self.error
        try:
            os.replace(self.partial, self.path)
        except OSError as exc:
            raise OSError(exc.errno, f"sample log: cannot rename {str(self.partial)!r} to "
                          f"{str(self.path)!r} ({exc.strerror or exc}); the rows are in the "
                          "first") from None


def read_log(path: str | Path) -> dict[str, np.ndarray]:
    """Read a sample log into arrays by column; a truncated last line is dropped.

    :class:`plant_fmu.fitlog.LogError` (a ValueError) if the file cannot be read or
    is empty.
    """
    rows = read_rows(path, "sample log")
    if not rows:
        raise LogError(f"sample log {str(path)!r}: empty file, expected a header")
    header, body = rows[0], rows[1:]
    body = [r for r in body if len(r) == len(header)]
    out: dict[str, np.ndarray] = {}
    for j, name in enumerate(header):
        col = [r[j] for r in body]
        if name == "fault":
            out[name] = np.array(col, dtype=object)
        else:
            out[name] = np.array([fileio.csv_number(v) if v != NA else math.nan for v in col])
    return out


def on_sample_grid(log: dict[str, np.ndarray], commanded_only: bool = True,
                   n: int | None = None) -> dict[str, np.ndarray]:
    """The log on the full sample grid ``t_k = k Ts``, skipped samples held.

    A sample clock the loop skipped (an overrun) has no row; this fills it with the
    previous row (zero-order hold: the controller saw nothing new and the valves
    kept their state), so :func:`controller.metrics.compute_metrics`, which indexes
    by sample, applies. ``commanded_only`` drops the trailing rows without a
    controller command (the sample logged at close or at a trip); ``n`` keeps the
    samples ``k < n`` only (a loop that skipped samples ran past the trajectory).
    """
    k = log["k"].astype(np.int64)
    keep = np.ones(k.size, dtype=bool)
    if commanded_only and k.size:
        has_cmd = log["cmd1"] >= 0
        last = int(np.nonzero(has_cmd)[0][-1]) if has_cmd.any() else -1
        keep[last + 1:] = False
    if n is not None:
        keep &= k < n
    k = k[keep]
    if k.size == 0:
        raise ValueError("on_sample_grid: no rows")
    grid = np.arange(int(k[0]), int(k[-1]) + 1)
    row = np.searchsorted(k, grid, side="right") - 1
    out = {name: col[keep][row] for name, col in log.items()}
    out["k"] = grid.astype(float)
    return out
