"""``pneumatic-hil run`` killed from outside: the log survives.

SIGKILL gives the process no chance to flush: the log must hold every sample up to
at most 100 ms before the kill (rows reach the kernel every 50 ms). The rows stream
to ``timeseries.partial.csv``; the previous run's ``timeseries.csv`` stays whole.
SIGTERM is handled: valves to the safe state, the log closed and renamed to
``timeseries.csv``, exit status 128 + 15. These run the CLI on the real clock
(``realtime``).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hil.log import COLUMNS, partial_path, read_log

K_COL = COLUMNS.index("k")
T_COL = COLUMNS.index("t_mono_ns")


def _last_row(path: Path) -> tuple[int, int] | None:
    """(k, t_mono_ns) of the last complete row, or None."""
    try:
        with path.open("rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 8192))
            tail = fh.read().decode(errors="replace")
    except FileNotFoundError:
        return None
    lines = tail.split("\n")[:-1]  # drop the partial line after the last newline
    for ln in reversed(lines):
        parts = ln.split(",")
        if len(parts) == len(COLUMNS) and parts[0] != "t":
            return int(parts[K_COL]), int(parts[T_COL])
    return None


def _start(out: Path, duration: float = 30.0) -> subprocess.Popen:
    # these tests are about the log and the signals, not timing: a stall of the shared
    # host must not trip the run before the test stops it
    rig = out / "rig.toml"
    out.mkdir(parents=True, exist_ok=True)
    rig.write_text("[safety]\nmax_lateness_s = 2.0\nmax_consecutive_overruns = 1000\n"
                   "watchdog_timeout_s = 2.0\n")
    cmd = [sys.executable, "-m", "hil.cli", "run", "--rig", "virtual", "--controller", "smc3",
           "--trajectory", "sine", "--duration", str(duration), "--config", str(rig),
           "--out", str(out)]
    return subprocess.Popen(cmd, cwd=Path(__file__).resolve().parents[1],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_rows(proc: subprocess.Popen, path: Path, rows: int, lags: list[int]) -> None:
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        last = _last_row(path)
        if last is not None:
            lags.append(time.monotonic_ns() - last[1])
            if last[0] >= rows:
                return
        time.sleep(0.01)
    pytest.fail(f"no {rows} rows in {path} within 60 s")


@pytest.mark.slow
@pytest.mark.realtime
def test_sigkill_loses_at_most_100_ms(tmp_path: Path) -> None:
    final = tmp_path / "timeseries.csv"
    old = "t,y\n0.0,0.2\n"  # a previous run's log: a killed rerun must not replace it
    final.write_text(old)
    path = partial_path(final)
    proc = _start(tmp_path)
    lags: list[int] = []
    try:
        _wait_rows(proc, path, 1500, lags)
        t_kill = time.monotonic_ns()  # the same clock as t_mono_ns (CLOCK_MONOTONIC)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    assert final.read_text() == old
    log = read_log(path)
    k = log["k"]
    # the loop reached sample 1500 before the kill (samples a stalled host skipped are
    # counted in `skipped`, not logged as rows): the log reaches it too
    assert k[0] == 0 and k[-1] >= 1500
    # every sample taken is there: consecutive k differ by 1 + the clocks skipped
    np.testing.assert_array_equal(np.diff(k), 1 + log["skipped"][1:])
    lost_ms = (t_kill - log["t_mono_ns"][-1]) / 1e6
    steady = lags[len(lags) // 4:]
    print(f"\nSIGKILL after {k.size} logged samples: last logged sample {lost_ms:.1f} ms "
          f"before the kill; file lag while running max {max(steady) / 1e6:.1f} ms")
    assert lost_ms <= 100.0, lost_ms
    # and while it ran, the file never lagged the loop by more than 100 ms
    assert steady and max(steady) / 1e6 <= 100.0, max(steady) / 1e6


@pytest.mark.slow
@pytest.mark.realtime
def test_sigterm_enters_the_safe_state_and_closes_the_log(tmp_path: Path) -> None:
    path = tmp_path / "timeseries.csv"
    proc = _start(tmp_path)
    try:
        _wait_rows(proc, partial_path(path), 500, [])
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, (out, err)
    assert not partial_path(path).exists()  # renamed onto timeseries.csv at close
    assert "STOPPED in the safe state" in out and "SIGTERM" in out
    log = read_log(path)
    last = log["k"].size - 1
    assert [log[f"v{i}"][last] for i in (1, 2, 3, 4)] == [0, 0, 0, 0]
    assert "SIGTERM received" in log["fault"][last]
    assert (tmp_path / "metrics.json").is_file()
