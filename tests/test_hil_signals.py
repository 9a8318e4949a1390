"""Stop requests on the rig (issue 22, family 4): SIGHUP, SIGTERM, SIGINT and a closed
standard output each end a ``pneumatic-hil run`` or ``identify`` with the valves in the
safe state, the log closed, the summary written and exit status 128 + N (141 for a
closed output), the same for both commands (hil/signals.py, hil/session.py).

Each test sends a real signal to a child process. The child's virtual rig runs on the
plant's own clock (``pacing = "free"``: each sample as soon as the last is done, as
``identify --free-run``), so no test depends on this machine's timing.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.log import partial_path, read_log

ROOT = Path(__file__).resolve().parents[1]
# the child: pneumatic-hil with every virtual rig on the free (fake) clock
CHILD = r"""
import sys
import hil.virtual as virtual
init = virtual.VirtualDaq.__init__
def free(self, *args, **kwargs):
    kwargs["pacing"] = "free"
    init(self, *args, **kwargs)
virtual.VirtualDaq.__init__ = free
from hil.cli import main
sys.exit(main(sys.argv[1:]))
"""
# a host stall must not trip the run before the test stops it
LOOSE = ("[safety]\nmax_lateness_s = 2.0\nmax_consecutive_overruns = 1000\n"
         "watchdog_timeout_s = 2.0\n")


def _start(tmp: Path, command: str) -> tuple[subprocess.Popen, Path, Path]:
    rig = tmp / "rig.toml"
    rig.write_text(LOOSE)
    out = tmp / "out"
    if command == "run":
        args = ["run", "--rig", "virtual", "--controller", "smc3", "--trajectory", "sine",
                "--duration", "600"]
        summary = out / "metrics.json"
    else:
        args = ["identify", "--rig", "virtual", "--free-run", "--duration", "600"]
        summary = out / "identify.json"
    args += ["--no-realtime", "--config", str(rig), "--out", str(out)]
    proc = subprocess.Popen([sys.executable, "-c", CHILD, *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return proc, out / "timeseries.csv", summary


def _wait_rows(proc: subprocess.Popen, log: Path, rows: int = 300) -> None:
    """Until the streamed log holds ``rows`` rows (the loop runs, the valves armed)."""
    part = partial_path(log)
    deadline = time.monotonic() + 120.0
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        try:
            n = part.read_bytes().count(b"\n")
        except FileNotFoundError:
            n = 0
        if n > rows:
            return
        time.sleep(0.02)
    pytest.fail(f"no {rows} rows in {part} within 120 s")


def _check_stopped(proc: subprocess.Popen, log: Path, summary: Path, status: int,
                   reason: str, err: str) -> None:
    assert proc.returncode == status, err
    assert "Traceback" not in err, err
    assert not partial_path(log).exists()  # the log closed (renamed at close)
    rows = read_log(log)
    last = rows["k"].size - 1
    assert last > 300
    # the last row: the valves in the safe state (closed), the reason logged
    assert [int(rows[f"v{i}"][last]) for i in (1, 2, 3, 4)] == [0, 0, 0, 0]
    assert rows["armed"][last] == 0
    assert reason in rows["fault"][last]
    assert summary.is_file()
    data = json.loads(summary.read_text())
    assert reason in data["stopped_by"]


@pytest.mark.slow
@pytest.mark.parametrize("command", ["run", "identify"])
@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGTERM, signal.SIGINT,
                                 signal.SIGTSTP, signal.SIGQUIT])
def test_a_signal_stops_the_run_in_the_safe_state(tmp_path: Path, command: str,
                                                  sig: signal.Signals) -> None:
    """SIGHUP killed ``run`` (129 by the signal: no safe-state write, log not closed);
    ``identify`` exited 3 on SIGTERM where ``run`` exited 143. Ctrl-Z (SIGTSTP)
    suspended the loop and its watchdog with the valves as last commanded, Ctrl-\\
    (SIGQUIT) dumped core without the safe state: both stop the run now."""
    proc, log, summary = _start(tmp_path, command)
    try:
        _wait_rows(proc, log)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    _check_stopped(proc, log, summary, 128 + int(sig), f"{sig.name} received", err)
    assert "STOPPED in the safe state" in out and sig.name in out
    assert json.loads(summary.read_text())["stop_signal"] == sig.name


@pytest.mark.slow
@pytest.mark.parametrize("command", ["run", "identify"])
def test_a_closed_stdout_stops_the_run_in_the_safe_state(tmp_path: Path,
                                                          command: str) -> None:
    """``pneumatic-hil run ... | head -1``: the reader of the progress output goes away
    mid-run. It used to run on to its end and exit 4 ("I/O error: Broken pipe")."""
    proc, log, summary = _start(tmp_path, command)
    try:
        _wait_rows(proc, log)
        assert proc.stdout is not None and proc.stdout.readline()  # what head -1 reads
        proc.stdout.close()
        assert proc.stderr is not None
        proc.wait(timeout=60)
        err = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
    _check_stopped(proc, log, summary, 128 + int(signal.SIGPIPE),
                   "standard output closed", err)


def test_the_exit_status_rule_is_shared() -> None:
    """One rule for both commands: a stop request wins over the trip it causes."""
    from hil.bridge import ArmingError, SafetyTrip
    from hil.session import end_status

    trip = SafetyTrip("SIGTERM received", 12, int(signal.SIGTERM))
    assert end_status(trip, trip.signum) == 143
    assert end_status(SafetyTrip("soft stroke limit", 3), None) == 3
    assert end_status(ArmingError("refused"), None) == 3
    assert end_status(None, int(signal.SIGHUP)) == 129
    assert end_status(None, None) == 0


# the child stops while its virtual rig is built (after the checks, before the rig runs)
BEFORE = r"""
import sys, time
import hil.virtual as virtual
def building(self, *args, **kwargs):
    print("BUILDING", file=sys.stderr, flush=True)
    time.sleep(60)
virtual.VirtualDaq.__init__ = building
from hil.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("command", [["run", "--controller", "smc3", "--duration", "1"],
                                     ["identify", "--duration", "10"]])
@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGTERM, signal.SIGINT])
def test_a_signal_before_the_rig_runs_ends_the_command_in_one_line(
        tmp_path: Path, sig: signal.Signals, command: list[str]) -> None:
    """Nothing to make safe yet: one line, 128 + N, and no output folder left (SIGHUP and
    SIGTERM ended it silently by the signal, SIGINT with a KeyboardInterrupt traceback)."""
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-c", BEFORE, command[0], "--rig", "virtual",
                             *command[1:], "--no-realtime", "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        while line and "BUILDING" not in line:
            line = proc.stderr.readline()
        assert "BUILDING" in line
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + int(sig), err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines == [f"pneumatic-hil: {sig.name} received before the rig ran: stopped, "
                     "nothing was run"], err
    assert not out.exists()


def test_a_signal_before_the_rig_installs_its_handlers_keeps_it_disarmed(tmp_path) -> None:
    """Between the command's handlers and the rig's (the rig being built and started)
    a first signal is only recorded; it is passed on, so the rig refuses to arm and the
    status is the signal's, instead of the run going on to its end."""
    import os

    from hil.bridge import ArmingError, RigPlant
    from hil.clock import ManualTime
    from hil.signals import CommandSignals
    from hil.virtual import VirtualDaq

    clock = ManualTime()
    daq = VirtualDaq(time_source=clock)
    rig = RigPlant(daq, install_signals=False, realtime=False, time_source=clock,
                   arm_after_reset=True)
    with CommandSignals() as stops:
        stops.defer(rig.signals)
        os.kill(os.getpid(), signal.SIGHUP)  # recorded, no exception
        with rig, pytest.raises(ArmingError, match=r"stop requested \(SIGHUP received\)"):
            rig.reset()
        assert not rig.armed and daq.levels == (False,) * 4
    assert stops.signum == rig.signals.signum == signal.SIGHUP


def test_guarded_output_survives_a_closed_pipe() -> None:
    import os

    from hil.signals import GuardedOutput, output_closed

    r, w = os.pipe()
    stream = os.fdopen(w, "w")
    assert not output_closed(w)
    os.close(r)
    assert output_closed(w)  # found without writing
    g = GuardedOutput(stream)
    g.write("report\n")
    g.flush()  # EPIPE: recorded, not raised
    assert g.failed is not None and g.broken_pipe
    g.write("more\n")
    g.flush()
    stream.close()  # its buffer now goes to /dev/null: no error at exit either
