"""Outputs and processes: claimed folders, whole files, strict JSON, no orphans.

One test (or a parametrised family) per family of output defects:

1. every child of ``tune``/``sweep`` dies with it after SIGKILL (no orphaned pool
   worker, NOMAD child or resource tracker);
2. an ``--out`` held by another live run, or one that is a file, is refused before
   any simulation;
3. a run that dies while writing leaves the previous files whole;
4. no JSON or CSV output holds NaN or Infinity, and a ``null`` says why beside it;
5. a cold numba cache is announced on one line;
6. figures say which seed they show and name the modes on the mode axis;
7. an output that cannot be written is one line naming the path, no traceback.
"""

from __future__ import annotations

import builtins
import csv
import errno
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import controller.cli as ccli
from controller.cli import main as servo_main
from controller.metrics import compute_metrics
from controller.result import RunResult
from controller.tuning.evaluators import InlineEvaluator
from controller.tuning.history import History, read_history
from plant_fmu.fileio import claim_output_dir

REPO = Path(__file__).resolve().parents[1]


def _strict_load(text: str) -> Any:
    """json.loads that refuses NaN / Infinity (what strict parsers do)."""
    def bad(token: str) -> Any:
        raise ValueError(f"non-standard JSON token {token}")

    return json.loads(text, parse_constant=bad)


def _fake_result(ydot_nan: bool = True, seed: int | None = 3) -> RunResult:
    n = 400
    ts = 1e-3
    t = np.arange(n) * ts
    y_ref = np.full(n, 0.3)
    y = 0.2 + 0.1 * (1 - np.exp(-t / 0.05))
    valves = np.zeros((n, 4), dtype=np.int64)
    valves[: n // 2] = (1, 0, 0, 1)
    mode = np.where(np.arange(n) < n // 2, 1, 3)
    m = compute_metrics(t, y_ref, y, valves, ts, (0.0,))
    kw: dict[str, Any] = {}
    if "noise_seed" in RunResult.__dataclass_fields__:
        kw = {"noise_seed": seed,
              "mode_labels": ("fill A, exhaust B", "exhaust A, fill B", "all closed")}
    return RunResult(controller="smc3", mass=2.14, t=t, y_ref=y_ref, y=y, y_true=y.copy(),
                     ydot_true=np.full(n, np.nan) if ydot_nan else np.zeros(n),
                     pa=np.full(n, 3e5), pb=np.full(n, 2e5), mode=mode, valves=valves,
                     metrics=m, stats={}, solve_times_us=np.zeros(0), wall_s=0.1, **kw)


# -- 1. orphans after SIGKILL ------------------------------------------------------------


def _proc_table() -> dict[int, tuple[int, str, int]]:
    """pid -> (ppid, state, start time in clock ticks) from /proc."""
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            st = Path(f"/proc/{d}/stat").read_text()
        except OSError:
            continue
        rest = st[st.rindex(")") + 2:].split()
        out[int(d)] = (int(rest[1]), rest[0], int(rest[19]))
    return out


def _descendants(pid: int) -> dict[int, int]:
    """Every descendant of ``pid``: pid -> start time."""
    table = _proc_table()
    kids: dict[int, list[int]] = {}
    for p, (pp, _, _) in table.items():
        kids.setdefault(pp, []).append(p)
    out, todo = {}, [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            out[c] = table[c][2]
            todo.append(c)
    return out


def _alive(procs: dict[int, int]) -> list[int]:
    table = _proc_table()
    return [p for p, start in procs.items()
            if p in table and table[p][2] == start and table[p][1] not in ("Z", "X")]


def _lines(path: Path) -> int:
    try:
        return path.read_bytes().count(b"\n")
    except FileNotFoundError:
        return 0


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("command", ["tune", "sweep"])
def test_sigkill_leaves_no_child_behind(tmp_path: Path, command: str) -> None:
    if command == "tune":
        args = ["tune", "--controller", "smc3", "--max-evals", "5000", "--trajectory",
                "short", "--no-fmu-check", "--workers", "1",
                "--out", str(tmp_path / "smc3.toml")]
        progress = tmp_path / "smc3.history.jsonl"  # header + one line per evaluation
    else:
        args = ["sweep", "--controller", "smc3", "--grid", "mass=0.9:3.4:1000",
                "--trajectory", "short", "--workers", "1", "--no-plots",
                "--out", str(tmp_path / "sweep")]
        progress = tmp_path / "sweep" / "results.partial.csv"  # header + one row per run
    log = (tmp_path / "stderr.txt").open("w")
    proc = subprocess.Popen([sys.executable, "-m", "controller.cli", *args], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=log)
    kids: dict[int, int] = {}
    try:
        deadline = time.monotonic() + 180.0
        while _lines(progress) < 3:  # the workers evaluate: every child is up
            assert proc.poll() is None, (tmp_path / "stderr.txt").read_text()
            assert time.monotonic() < deadline, "no evaluation within 180 s"
            time.sleep(0.2)
        kids = _descendants(proc.pid)
        # a pool worker and the resource tracker (and, for tune, the NOMAD child)
        assert len(kids) >= (3 if command == "tune" else 2), kids
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        deadline = time.monotonic() + 10.0
        while _alive(kids) and time.monotonic() < deadline:
            time.sleep(0.1)
        left = _alive(kids)
        assert not left, f"still alive 10 s after the SIGKILL: {left} of {sorted(kids)}"
        if command == "tune":
            # the kill lost at most the line being written, and its claims died with it:
            # the same tune resumes at once
            _, recs = read_history(progress)
            assert len(recs) >= 2
            again = [a if a != "5000" else "2" for a in args]
            again[again.index("--workers") + 1] = "0"
            res = subprocess.run([sys.executable, "-m", "controller.cli", *again, "--resume"],
                                 cwd=REPO, capture_output=True, text=True, timeout=300)
            assert res.returncode == 0, res.stderr
            _, after = read_history(progress)
            assert [r["n"] for r in after] == list(range(len(recs) + 2))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for p in _alive(kids):  # only the processes this test started
            os.kill(p, signal.SIGKILL)
        log.close()


# -- 2. an --out in use or unusable is refused before any simulation ---------------------


@pytest.fixture()
def no_simulation(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Record any simulation the commands start (there must be none)."""
    calls: list[str] = []

    def fail(*a: Any, **k: Any) -> Any:
        calls.append("simulated")
        raise RuntimeError("a simulation ran although --out was refused")

    # imported first: a module imported while patched would keep the fake for good
    import controller.tuning.evaluators as ev
    import controller.tuning.objective as obj
    import controller.tuning.sweep
    import controller.tuning.tuner as tuner

    assert controller.tuning.sweep
    monkeypatch.setattr(ccli, "run_one", fail)
    monkeypatch.setattr(ccli, "run_grid", fail)
    for mod in (obj, ev, tuner):
        monkeypatch.setattr(mod, "evaluate", fail)
    return calls


def _servo(argv: list[str], capsys: pytest.CaptureFixture) -> tuple[int | None, str]:
    try:
        rc = servo_main(argv)
    except Exception as exc:  # noqa: BLE001 - the old code let these escape
        return None, f"traceback: {type(exc).__name__}: {exc}"
    return rc, capsys.readouterr().err


COMMANDS = {
    "run": ["run", "--controller", "smc3", "--backend", "inprocess"],
    "compare": ["compare", "--backend", "inprocess", "--noise", "off"],
    "sweep": ["sweep", "--controller", "smc3", "--grid", "mass=2.14", "--workers", "0",
              "--trajectory", "short", "--no-plots"],
}


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_folder_held_by_another_run_is_refused(tmp_path: Path, command: str,
                                                  no_simulation: list[str],
                                                  capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "out"
    held = claim_output_dir(out)  # another live run writes there
    (out / "results.json").write_text('{"first": "run"}')
    try:
        rc, err = _servo([*COMMANDS[command], "--out", str(out)], capsys)
    finally:
        held.release()
    assert rc == 2, err
    assert "in use by another run" in err and str(out) in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert no_simulation == []
    assert (out / "results.json").read_text() == '{"first": "run"}'


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_an_out_that_is_a_file_is_refused_before_simulating(
        tmp_path: Path, command: str, no_simulation: list[str],
        capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "a-file"
    out.write_text("keep me")
    rc, err = _servo([*COMMANDS[command], "--out", str(out)], capsys)
    assert rc == 2, err
    assert str(out) in err and "is a file" in err and "Traceback" not in err
    assert no_simulation == []
    assert out.read_text() == "keep me"


def test_tune_refuses_a_result_file_another_tune_writes(tmp_path: Path,
                                                        no_simulation: list[str],
                                                        capsys: pytest.CaptureFixture) -> None:
    from controller.outputs import claim_file

    out = tmp_path / "smc3.toml"
    held = claim_file(out)
    try:
        rc, err = _servo(["tune", "--controller", "smc3", "--max-evals", "2", "--workers",
                          "0", "--no-fmu-check", "--trajectory", "short", "--out",
                          str(out)], capsys)
    finally:
        held.release()
    assert rc == 2 and "being written by another run" in err and str(out) in err
    assert no_simulation == [] and not (tmp_path / "smc3.history.jsonl").exists()
    # a tune of another controller into the same folder is not blocked
    other = claim_file(tmp_path / "dvmpc2.toml")
    other.release()


def test_tune_refuses_an_out_that_is_a_folder(tmp_path: Path, no_simulation: list[str],
                                              capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "d.toml"
    out.mkdir()
    rc, err = _servo(["tune", "--controller", "smc3", "--max-evals", "2", "--workers", "0",
                      "--no-fmu-check", "--history", str(tmp_path / "h.jsonl"), "--out",
                      str(out)], capsys)
    assert rc == 2 and "is a folder" in err and str(out) in err
    assert no_simulation == []


def test_hil_refuses_a_held_out_before_touching_the_rig(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    import hil.cli as hcli

    def fail(*a: Any, **k: Any) -> Any:
        raise RuntimeError("the rig configuration was loaded although --out was refused")

    monkeypatch.setattr(hcli, "load_rig_config", fail)
    out = tmp_path / "hil"
    held = claim_output_dir(out)
    try:
        try:
            rc = hcli.main(["run", "--rig", "virtual", "--controller", "smc3", "--out",
                            str(out)])
        except RuntimeError as exc:
            pytest.fail(str(exc))
    finally:
        held.release()
    err = capsys.readouterr().err
    assert rc == 2 and "in use by another run" in err and str(out) in err


# -- 3. a run that dies while writing leaves the old files whole ---------------------------


def test_a_run_dying_while_writing_leaves_the_previous_files(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "run"
    assert servo_main(["run", "--controller", "smc3", "--backend", "inprocess", "--out",
                       str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir() if not p.name.startswith(".")}
    assert set(before) == {"timeseries.csv", "metrics.json", "figure.png"}

    real_writer = csv.writer

    class Dying:
        """A csv writer that dies after 100 rows (the process killed mid-file)."""

        def __init__(self, fh: Any) -> None:
            self.w = real_writer(fh)
            self.n = 0

        def writerow(self, row: Any) -> None:
            self.n += 1
            if self.n > 100:
                raise KeyboardInterrupt
            self.w.writerow(row)

    monkeypatch.setattr(csv, "writer", Dying)
    capsys.readouterr()
    # the CLI turns the interrupt into one line and exit status 130 (as a shell does)
    assert servo_main(["run", "--controller", "dvmpc1", "--backend", "inprocess", "--out",
                       str(out)]) == 130
    assert capsys.readouterr().err.strip() == "pneumatic-servo run: interrupted"
    after = {p.name: p.read_bytes() for p in out.iterdir() if not p.name.startswith(".")}
    assert after == before  # the old run's files, whole; no temporary left visible
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]


def test_concurrent_writers_of_one_params_file_never_mix(tmp_path: Path) -> None:
    import threading

    from controller.tuning import paramfile

    path = tmp_path / "smc3.toml"
    bodies = [{"smc3": {"omega": float(i), "pad": "x" * 200_000}} for i in range(6)]
    texts = {paramfile.dumps(b) for b in bodies}
    errors: list[BaseException] = []

    def writer(body: dict[str, Any]) -> None:
        try:
            for _ in range(15):
                paramfile.write(path, body)
        except BaseException as exc:  # noqa: BLE001 - collected and asserted below
            errors.append(exc)

    threads = [threading.Thread(target=writer, args=(b,)) for b in bodies]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors[:3]
    assert path.read_text() in texts  # one writer's file, whole
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_the_history_survives_a_kill_mid_line_and_resumes(tmp_path: Path) -> None:
    p = tmp_path / "h.jsonl"
    header = {"controller": "smc3", "space": [], "fixed": [], "sps_max_per_s": 15.0,
              "trajectory": "short", "plant": {}}
    h = History(p, header)
    h.append({"coords": [1.0], "params": {}, "ok": True, "itae_s_mm": 3.0,
              "sps_per_s": 5.0, "feasible": True})
    h.close()
    whole = p.read_bytes()
    p.write_bytes(whole + b'{"kind": "eval", "n": 1, "coords": [2.0], "ok": tr')  # torn
    h = History(p, header, resume=True)
    assert len(h) == 1 and p.read_bytes() == whole  # the torn line was cut off
    h.append({"coords": [2.0], "params": {}, "ok": True, "itae_s_mm": 2.0,
              "sps_per_s": 6.0, "feasible": True})
    h.close()
    _, recs = read_history(p)
    assert [r["n"] for r in recs] == [0, 1]
    # a kill while the header itself was being written leaves nothing to resume
    q = tmp_path / "torn-header.jsonl"
    q.write_bytes(b'{"kind": "header", "contr')
    h = History(q, header)
    h.close()
    assert read_history(q)[0]["controller"] == "smc3"


# -- 4. no NaN / Infinity in any output ------------------------------------------------------


def _fake_grid(*a: Any, **k: Any) -> tuple[list[dict[str, object]], dict]:
    from controller.compare import CONTROLLERS, MASSES, PAPER_TABLE2

    records = []
    for c in CONTROLLERS:
        for m in MASSES:
            records.append({"controller": c, "mass_kg": m, "seeds": 1, "sps": 5.0,
                            "rmse": 40.0, "itae": 10.0 + m, "sse": 0.5,
                            "os": 0.0 if c == "smc3" else 1.0, "itae_t0": 50.0,
                            "solve_p50_us": None, "solve_p99_us": None,
                            "solve_max_us": None, "solves": 0, "infeasible_solves": 0,
                            "preview": None, "paper": PAPER_TABLE2.get((c, m))})
    return records, {}


def test_compare_results_json_is_strict_and_says_why(tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch,
                                                     capsys: pytest.CaptureFixture) -> None:
    monkeypatch.setattr(ccli, "run_grid", _fake_grid)
    out = tmp_path / "compare"
    assert servo_main(["compare", "--backend", "inprocess", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "(SMC3's simulated mean is 0)" in printed
    doc = _strict_load((out / "results.json").read_text())
    rel = doc["relative_changes_sim"]
    assert rel["dvmpc2_vs_smc3_reduction_pct"]["os"] is None
    assert "SMC3" in rel["dvmpc2_vs_smc3_reduction_notes"]["os"]
    assert "undefined" in rel["dvmpc2_vs_smc3_reduction_notes"]["os"]
    assert rel["dvmpc2_vs_smc3_reduction_pct"]["itae"] == pytest.approx(0.0)
    # DVMPC7 against DVMPC2: the same rule (DVMPC2's OS is 1 here, so it is defined)
    assert rel["dvmpc7_vs_dvmpc2_reduction_pct"]["os"] == pytest.approx(0.0)
    assert doc["relative_changes_paper"]["dvmpc7_vs_dvmpc2_reduction_pct"]["os"] is None
    assert "no DVMPC7 cells" in doc["relative_changes_paper"][
        "dvmpc7_vs_dvmpc2_reduction_notes"]["os"]


def test_relative_changes_of_a_zero_itae_do_not_divide_by_zero() -> None:
    from controller.compare import CONTROLLERS, MASSES, relative_changes

    table = {(c, m): {"sps": 1.0, "rmse": 1.0, "itae": 0.0 if c == "smc3" else 1.0,
                      "sse": 1.0, "os": 1.0} for c in CONTROLLERS for m in MASSES}
    rel = relative_changes(table)
    assert math.isnan(rel["itae_mass_effect_pct"]["smc3"]["3.36"])  # type: ignore[index]
    assert "smc3" in rel["itae_mass_effect_notes"]  # type: ignore[operator]


def test_timeseries_csv_writes_no_nan(tmp_path: Path) -> None:
    res = _fake_result(ydot_nan=True)
    p = tmp_path / "timeseries.csv"
    res.write_csv(p)
    text = p.read_text()
    assert "nan" not in text.lower() and "inf" not in text.lower()
    rows = list(csv.DictReader(text.splitlines()))
    assert rows[5]["ydot_true"] == "" and float(rows[5]["y"]) == pytest.approx(res.y[5])
    # numpy reads the empty field back as NaN
    arr = np.genfromtxt(p, delimiter=",", names=True)
    assert np.isnan(arr["ydot_true"]).all()


class _FailingEvaluator:
    """Every run fails the way a dead worker does (eval_s = NaN)."""

    label = "failing"

    def map_unordered(self, tasks: Any) -> Any:
        for i, _ in enumerate(tasks):
            yield i, {"ok": False, "error": "worker died", "worker_died": True,
                      "eval_s": float("nan")}

    def close(self) -> None:
        pass


def test_sweep_csv_writes_no_nan(tmp_path: Path) -> None:
    from controller.tuning.sweep import sweep

    rows = sweep(["smc3"], [{"mass": 2.14}, {"mass": 3.36}], trajectory="short",
                 evaluator=_FailingEvaluator(), out_dir=tmp_path, plots=False)
    assert len(rows) == 2
    text = (tmp_path / "results.csv").read_text()
    assert "nan" not in text.lower() and "inf" not in text.lower()
    assert not (tmp_path / "results.partial.csv").exists()


def test_history_lines_are_strict_json_and_old_nan_files_still_resume(tmp_path: Path) -> None:
    p = tmp_path / "h.jsonl"
    header = {"controller": "smc3", "space": [], "fixed": [], "sps_max_per_s": 15.0,
              "trajectory": "short", "plant": {}}
    h = History(p, header)
    h.append({"coords": [1.0], "params": {}, "ok": False, "itae_s_mm": float("nan"),
              "sps_per_s": float("inf"), "feasible": False, "error": "diverged"})
    h.close()
    for line in p.read_text().splitlines():
        _strict_load(line)
    h = History(p, header, resume=True)
    assert math.isnan(h.records[0]["itae_s_mm"]) and h.least_infeasible() is None
    h.close()
    old = tmp_path / "old.jsonl"  # as written before: allow_nan=True
    old.write_text(json.dumps({"kind": "header", **header}) + "\n" + json.dumps(
        {"kind": "eval", "n": 0, "coords": [1.0], "params": {}, "ok": False,
         "itae_s_mm": float("nan"), "sps_per_s": float("nan"), "feasible": False}) + "\n")
    h = History(old, header, resume=True)
    assert len(h) == 1 and math.isnan(h.records[0]["sps_per_s"])
    h.close()


def test_tune_sidecar_is_strict_json_with_notes(tmp_path: Path,
                                                capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "smc3.toml"
    rc, err = _servo(["tune", "--controller", "smc3", "--max-evals", "3", "--workers", "0",
                      "--no-fmu-check", "--trajectory", "short", "--out", str(out)], capsys)
    assert rc == 0, err
    doc = _strict_load(out.with_suffix(".json").read_text())
    assert doc["fmu_itae_s_mm"] is None
    assert "--no-fmu-check" in doc["notes"]["fmu_itae_s_mm"]
    assert "nan" not in out.read_text().lower()  # the TOML's provenance comment too


# -- 5. the numba compilation is announced -------------------------------------------------


def test_a_compilation_is_announced_once() -> None:
    from numba import njit

    from controller.progress import MESSAGE, announce_compilation, stop_announcing

    lines: list[str] = []
    stop_announcing()
    try:
        assert announce_compilation(lines.append)

        @njit
        def f(x: float) -> float:
            return x + 1.0

        @njit
        def g(x: float) -> float:
            return x * 2.0

        f(1.0)
        g(1.0)
        f(2.0)  # compiled already: nothing more
    finally:
        stop_announcing()
    assert lines == [MESSAGE] and "numba" in MESSAGE and "first run" in MESSAGE


@pytest.mark.slow
def test_a_cold_cache_run_says_it_compiles_and_a_warm_one_does_not(tmp_path: Path) -> None:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    cmd = [sys.executable, "-m", "controller.cli", "run", "--controller", "smc3",
           "--backend", "inprocess", "--out", str(tmp_path / "run")]
    first = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True,
                           timeout=600)
    assert first.returncode == 0, first.stderr
    assert first.stderr.count("compiling the numba kernels") == 1, first.stderr
    second = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True,
                            timeout=600)
    assert second.returncode == 0, second.stderr
    assert "compiling" not in second.stderr, second.stderr


def test_sweep_reports_progress_per_point(tmp_path: Path) -> None:
    from controller.tuning.sweep import sweep

    lines: list[str] = []
    sweep(["smc3"], [{"mass": 2.14}], trajectory="short", evaluator=InlineEvaluator(),
          out_dir=tmp_path, plots=False, progress=lines.append)
    assert lines and "1/1 runs" in lines[-1] and "mass=2.14" in lines[-1]


# -- 6. figures name the seed and the modes ----------------------------------------------


def test_figure_title_names_the_seed_and_the_mode_axis_the_modes(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from matplotlib.figure import Figure

    from controller.figures import plot_run

    seen: list[Figure] = []
    real = Figure.savefig

    def spy(self: Figure, *a: Any, **k: Any) -> Any:
        seen.append(self)
        return real(self, *a, **k)

    monkeypatch.setattr(Figure, "savefig", spy)
    res = _fake_result(seed=3)
    plot_run(res, tmp_path / "f.png", **({"seeds": 5} if "seeds" in
                                         plot_run.__code__.co_varnames else {}))
    fig = seen[0]
    title = fig._suptitle.get_text()  # type: ignore[union-attr]
    assert "seed 3" in title and "5 seeds" in title
    labels = [t.get_text() for t in fig.axes[2].get_yticklabels()]
    assert any("fill A, exhaust B" in s for s in labels)
    assert any("all closed" in s for s in labels)
    assert (tmp_path / "f.png").read_bytes()[:4] == b"\x89PNG"


# -- 7. an output that cannot be written is one line naming the path ----------------------


def test_an_out_below_a_file_is_one_line(tmp_path: Path, no_simulation: list[str],
                                         capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "f").write_text("x")
    out = tmp_path / "f" / "sub"
    rc, err = _servo([*COMMANDS["run"], "--out", str(out)], capsys)
    assert rc == 2 and str(out) in err and len(err.strip().splitlines()) == 1
    assert no_simulation == []


@pytest.mark.parametrize("command", ["run", "sweep"])
def test_disk_full_while_writing_is_one_line_naming_the_file(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture,
        command: str) -> None:
    out = tmp_path / "out"
    real_open = builtins.open

    class Full:
        """A file on a full disk: every write fails with ENOSPC (no file name)."""

        def __init__(self, fh: Any) -> None:
            self._fh = fh

        def write(self, data: Any) -> int:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        def __getattr__(self, name: str) -> Any:
            return getattr(self._fh, name)

        def __enter__(self) -> Full:
            return self

        def __exit__(self, *exc: object) -> None:
            self._fh.close()

        def __iter__(self) -> Any:
            return iter(self._fh)

    def full_open(file: Any, mode: str = "r", *a: Any, **k: Any) -> Any:
        fh = real_open(file, mode, *a, **k)
        if str(file).startswith(str(out)) and ("w" in mode or "a" in mode):
            return Full(fh)
        return fh

    monkeypatch.setattr(builtins, "open", full_open)
    import io

    monkeypatch.setattr(io, "open", full_open)
    rc, err = _servo([*COMMANDS[command], "--out", str(out)], capsys)
    assert rc == 2, err
    assert "No space left on device" in err and str(out) in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_hil_log_streams_to_a_partial_file_and_writes_no_nan(tmp_path: Path) -> None:
    from hil.log import COLUMNS, LogRow, SampleLog, read_log

    path = tmp_path / "timeseries.csv"
    path.write_text("the previous run\n")
    log = SampleLog(path, flush_interval_s=0.0)
    nan = float("nan")
    for k in range(3):
        log.append(LogRow(
            t=k * 1e-3, y_ref=0.3, y=0.2, y_true=nan, ydot_true=nan, pa=2e5, pb=3e5, mode=3,
            v1=False, v2=False, v3=False, v4=False, sensor_filter_hz=nan, k=k, t_mono_ns=k,
            p_supply=6e5, counts=100, volts_pa=1.0, volts_pb=nan, volts_supply=2.0,
            cmd1=-1, cmd2=-1, cmd3=-1, cmd4=-1, armed=True,
            fault="trip: y outside [0.01, 0.302] m,\nsecond line" if k == 2 else "",
            lateness_us=0.005, compute_us=0.007, overrun=False, skipped=0))
    log.flush()
    assert path.read_text() == "the previous run\n"  # untouched while the run goes on
    log.close()
    text = path.read_text()
    assert "nan" not in text.lower()
    rows = text.splitlines()
    assert len(rows) == 4 and all(len(r.split(",")) == len(COLUMNS) for r in rows)
    data = read_log(path)
    assert np.isnan(data["ydot_true"]).all() and np.isnan(data["volts_pb"]).all()
    assert data["fault"][2].startswith("trip: y outside [0.01; 0.302] m")
    assert not (tmp_path / "timeseries.partial.csv").exists()


@pytest.mark.parametrize(("command", "name"), [("run", "metrics.json"),
                                               ("compare", "fig7_dvmpc2.png"),
                                               ("sweep", "results.csv")])
def test_a_folder_where_an_output_file_goes_is_refused_before_simulating(
        tmp_path: Path, command: str, name: str, no_simulation: list[str],
        capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "out"
    (out / name).mkdir(parents=True)
    rc, err = _servo([*COMMANDS[command], "--out", str(out)], capsys)
    assert rc == 2 and str(out / name) in err and "is a folder" in err, err
    assert no_simulation == []
