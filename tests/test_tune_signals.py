"""tune and sweep end cleanly on SIGINT, SIGTERM, SIGHUP and a closed output pipe
(issue 22, family 4).

Each test starts a real ``tune`` or ``sweep`` in its own session, waits until it has
finished a few evaluations, sends the signal (to the whole group, as a terminal does
for Ctrl-C and a hang-up, or to the command alone, as ``kill`` does) and checks: exit
128 + N, one line saying what happened and what was kept, no traceback or
leaked-semaphore warning, the finished work on disk, and no child process left.
"""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from controller.tuning.history import read_history


def _children(pid: int) -> set[int]:
    """Every live descendant of ``pid`` (from /proc)."""
    parents: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            parents[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    out: set[int] = set()
    todo = [pid]
    while todo:
        p = todo.pop()
        kids = {c for c, pp in parents.items() if pp == p}
        todo.extend(kids - out)
        out |= kids
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _command(kind: str, tmp: Path) -> tuple[list[str], Path]:
    if kind == "tune":
        return (["tune", "--controller", "smc3", "--trajectory", "multistep", "--max-evals",
                 "5000", "--workers", "1", "--no-fmu-check", "--out", str(tmp / "r.toml")],
                tmp / "r.history.jsonl")
    return (["sweep", "--controller", "smc3", "--grid", "mass=0.9:3.4:2000", "--trajectory",
             "multistep", "--workers", "1", "--no-plots", "--out", str(tmp / "sw")],
            tmp / "sw" / "results.partial.csv")


def _lines(p: Path) -> int:
    return p.read_bytes().count(b"\n") if p.is_file() else 0


@pytest.mark.parametrize(("kind", "sig", "group"), [
    ("tune", signal.SIGINT, True), ("tune", signal.SIGTERM, False),
    ("tune", signal.SIGHUP, True), ("sweep", signal.SIGINT, True),
    ("sweep", signal.SIGTERM, False), ("sweep", signal.SIGHUP, True),
])
def test_a_signal_ends_the_run_in_one_line_keeping_the_work(tmp_path, kind, sig,
                                                            group) -> None:
    args, progress = _command(kind, tmp_path)
    proc = subprocess.Popen([sys.executable, "-m", "controller.tuning.cli", *args],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 240  # a cold numba cache compiles first
        while _lines(progress) < 4 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()
        kids = _children(proc.pid)
        assert kids  # the pool worker (and the NOMAD child)
        (os.killpg if group else os.kill)(proc.pid, sig)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 128 + sig, err
    assert "Traceback" not in err and "leaked" not in err and "Error" not in err, err
    last = [ln for ln in err.splitlines() if ln.startswith(f"pneumatic-servo {kind}:")]
    assert len(last) == 1 and signal.Signals(sig).name in last[0], err
    if kind == "tune":
        n = len(read_history(progress)[1])
        assert n >= 3 and f"{n} evaluation(s) are kept in {str(progress)!r}" in last[0]
        assert "--resume" in last[0]
    else:
        with progress.open() as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) >= 3 and all(r["ok"] == "True" for r in rows)
        assert f"{len(rows)} finished run(s) are kept in {str(progress)!r}" in last[0]
    deadline = time.monotonic() + 30
    while any(_alive(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not [k for k in kids if _alive(k)]


@pytest.mark.parametrize("kind", ["tune", "sweep"])
def test_a_closed_output_pipe_ends_the_run_in_one_line(tmp_path, kind) -> None:
    if kind == "tune":
        args = ["tune", "--controller", "smc3", "--trajectory", "short", "--max-evals", "3",
                "--workers", "0", "--no-fmu-check", "--out", str(tmp_path / "r.toml")]
        kept = f"and the result in {str(tmp_path / 'r.toml')!r}"
    else:
        args = ["sweep", "--controller", "smc3", "--grid", "mass=1,2", "--trajectory",
                "short", "--workers", "0", "--no-plots", "--out", str(tmp_path / "sw")]
        kept = f"{str(tmp_path / 'sw' / 'results.csv')!r} is written"
    r, w = os.pipe()
    os.close(r)  # a reader that went away: `... | head -0`
    try:
        res = subprocess.run([sys.executable, "-m", "controller.tuning.cli", *args],
                             cwd=tmp_path, stdout=w, stderr=subprocess.PIPE, text=True,
                             timeout=240)
    finally:
        os.close(w)
    assert res.returncode == 128 + signal.SIGPIPE, res.stderr
    assert "Traceback" not in res.stderr and "Exception ignored" not in res.stderr
    last = res.stderr.splitlines()[-1]
    assert last.startswith(f"pneumatic-servo {kind}: its output was closed (broken pipe)")
    assert kept in last


def test_an_ignored_sighup_stays_ignored(tmp_path) -> None:
    # `nohup pneumatic-servo tune ...`: closing the terminal must not stop the run
    args, progress = _command("sweep", tmp_path)
    args[args.index("mass=0.9:3.4:2000")] = "mass=0.9:3.4:40"
    proc = subprocess.Popen(["nohup", sys.executable, "-m", "controller.tuning.cli", *args],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        while _lines(progress) < 4 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGHUP)
        out, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, err
    assert "40 runs, 0 failed" in out and "hung up" not in err


def test_a_stop_signal_never_interrupts_waiting_on_the_pool(monkeypatch) -> None:
    """concurrent.futures.wait takes the futures' locks outside a ``try``: a Ctrl-C
    raised inside it left one held, and the pool's thread and the interpreter's exit
    hung on it (about one interrupted sweep in 15). The signal is handled after it,
    whichever thread the kernel gave it to."""
    import threading

    from controller.tuning import cli, evaluators

    inside: list[str] = []
    other = threading.Event()
    # a thread that does not block the signal (as a Dask client's would not)
    t = threading.Thread(target=other.wait, daemon=True)
    t.start()

    def wait_hit_by_a_signal(pending, timeout, return_when):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)  # time for the handler to run here, were it not held off
        inside.append("wait finished")
        return set(pending), set()

    monkeypatch.setattr(evaluators, "wait", wait_hit_by_a_signal)
    try:
        with pytest.raises(cli.Stopped), cli._stop_on_signals():
            evaluators._wait({object()})  # type: ignore[arg-type]
    finally:
        other.set()
    assert inside == ["wait finished"]
