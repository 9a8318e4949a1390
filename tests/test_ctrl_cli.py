"""The pneumatic-servo command line: run writes its files, errors are clear."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from controller.cli import main
from controller.config import ConfigError, load_config


def _run(args: list[str]) -> int:
    return main(args)


def test_run_writes_the_files(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "run"
    assert _run(["run", "--controller", "smc3", "--backend", "inprocess", "--out",
                 str(out)]) == 0
    with (out / "timeseries.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4000
    for col in ("t", "y_ref", "y", "pa", "pb", "mode", "v1", "v2", "v3", "v4"):
        assert col in rows[0]
    assert float(rows[-1]["t"]) == pytest.approx(3.999)
    assert float(rows[0]["y"]) == pytest.approx(0.2)  # the stated start position
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("itae", "rmse", "os", "sse", "sps"):
        assert isinstance(metrics[key], float)
    assert metrics["rmse"] > 10.0  # 200 mm steps: tens of mm RMSE
    assert (out / "figure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = capsys.readouterr().out
    assert "ITAE" in printed and f"{metrics['itae']:.3f}" in printed


def test_run_dvmpc2_through_the_fmu(tmp_path: Path, fmu_path: Path) -> None:
    out = tmp_path / "fmu"
    assert _run(["run", "--controller", "dvmpc2", "--fmu", str(fmu_path), "--mass", "3.36",
                 "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["mass_kg"] == 3.36
    assert m["solves"] == 1000  # a solve every max(tau) = 4 samples
    assert m["solve_time_p50_us"] > 0


def test_sine_and_csv_trajectories(tmp_path: Path) -> None:
    traj = tmp_path / "traj.csv"
    traj.write_text("t,y_ref\n0,0.3\n0.5,0.35\n1.0,0.35\n")
    out = tmp_path / "csv"
    assert _run(["run", "--controller", "dvmpc1", "--backend", "inprocess", "--trajectory",
                 str(traj), "--out", str(out)]) == 0
    with (out / "timeseries.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 1000
    assert float(rows[250]["y_ref"]) == pytest.approx(0.325)
    out2 = tmp_path / "sine"
    assert _run(["run", "--controller", "smc3", "--backend", "inprocess", "--trajectory",
                 "sine:0.05:1", "--out", str(out2)]) == 0


@pytest.mark.parametrize("cmd", [[], ["run"], ["compare"]])
def test_help(cmd: list[str], capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exc:
        main([*cmd, "--help"])
    assert exc.value.code == 0
    assert "usage" in capsys.readouterr().out


@pytest.mark.parametrize(("text", "match"), [
    ("[smc3]\nomega = -1.0\n", "omega"),
    ("[dvmpc2]\nn_moves = 0\n", "n_moves"),
    ("[dvmpc2]\nsearch = 'magic'\n", "search"),
    ("[plant]\nmass = 'heavy'\n", "mass"),
    ("[plant]\nmasss = 2.0\n", "masss"),
    ("[nonsense]\na = 1\n", "nonsense"),
    ("[smc3\nomega = 1\n", "TOML"),
])
def test_bad_parameter_files(tmp_path: Path, capsys: pytest.CaptureFixture, text: str,
                             match: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_config(p)
    assert _run(["run", "--controller", "smc3", "--backend", "inprocess", "--params", str(p),
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "error" in err and str(p) in err


def test_good_parameter_file(tmp_path: Path) -> None:
    p = tmp_path / "ok.toml"
    p.write_text("[plant]\nmass = 3.36\n[smc3]\nomega = 50.0\n[trajectory]\n"
                 "kind = 'multistep'\ny_start = 0.25\nsteps_mm = [50.0]\nstep_period = 0.5\n")
    cfg = load_config(p)
    assert cfg.plant.mass == 3.36 and cfg.model.mass == 2.14
    assert cfg.smc3.omega == 50.0
    assert cfg.trajectory.steps_mm == (50.0,)


def test_missing_parameter_file(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert _run(["run", "--controller", "smc3", "--params", str(tmp_path / "no.toml")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_bad_mass_value(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["run", "--controller", "smc3", "--mass", "-2"])
    assert exc.value.code == 2
    assert "-2" in capsys.readouterr().err


def test_compare_writes_the_grid(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "cmp"
    assert _run(["compare", "--backend", "inprocess", "--noise", "off", "--out",
                 str(out)]) == 0
    doc = json.loads((out / "results.json").read_text())
    recs = doc["records"]
    assert {(r["controller"], r["mass_kg"]) for r in recs} == {
        (c, m) for c in ("smc3", "dvmpc1", "dvmpc2", "dvmpc7") for m in (2.14, 3.36, 0.95)}
    for r in recs:
        for key in ("itae", "rmse", "os", "sse", "sps", "solve_p50_us", "solve_p99_us",
                    "solve_max_us", "infeasible_solves"):
            assert key in r
        # the paper has experiments of its three controllers only
        assert (r["paper"] is None) == (r["controller"] == "dvmpc7") and r["seeds"] == 1
        assert r["modes"] == {"smc3": None, "dvmpc7": "seven"}.get(r["controller"], "paper-3")
    by = {(r["controller"], r["mass_kg"]): r for r in recs}
    assert by[("smc3", 2.14)]["solve_p50_us"] is None  # nothing to solve
    assert by[("dvmpc2", 2.14)]["infeasible_solves"] > 0  # preview before the big steps
    # the paper's abstract figures recomputed from its own Table 2
    red = doc["relative_changes_paper"]["dvmpc2_vs_smc3_reduction_pct"]
    assert round(red["itae"]) == 80 and round(red["rmse"]) == 52 and round(red["os"]) == 43
    assert round(red["sps"]) == 20
    for fig in ("fig5_smc3.png", "fig6_dvmpc1.png", "fig7_dvmpc2.png", "fig7_dvmpc7.png"):
        assert (out / fig).stat().st_size > 10_000
    printed = capsys.readouterr().out
    assert "15.810" in printed and "grid wall time" in printed
    # DVMPC7 against DVMPC2, recomputed from the records, printed and written
    red7 = doc["relative_changes_sim"]["dvmpc7_vs_dvmpc2_reduction_pct"]
    mean = {c: sum(by[(c, m)]["itae"] for m in (2.14, 3.36, 0.95)) / 3
            for c in ("dvmpc2", "dvmpc7")}
    assert red7["itae"] == pytest.approx(100 * (1 - mean["dvmpc7"] / mean["dvmpc2"]))
    assert "DVMPC7 (seven modes) vs DVMPC2" in printed
    assert f"ITAE {red7['itae']:.1f}" in printed
    assert doc["relative_changes_paper"]["dvmpc7_vs_dvmpc2_reduction_pct"]["itae"] is None
    rows7 = [ln for ln in printed.splitlines() if ln.startswith("dvmpc7 ")]
    assert len(rows7) == 3 and all(ln.rstrip().endswith("n/a") for ln in rows7)


def test_nominal_mass_from_the_file_reaches_the_dvmpc_model(tmp_path):
    from controller.config import ConfigError, load_config
    from controller.factory import make_controller

    f = tmp_path / "p.toml"
    f.write_text("[dvmpc2]\nnominal_mass = 3.0\n")
    assert make_controller("dvmpc2", load_config(f)).model.mass == 3.0
    f.write_text("[model]\nmass = 2.5\n")
    assert make_controller("dvmpc2", load_config(f)).model.mass == 2.5
    f.write_text("[model]\nmass = 2.5\n[dvmpc2]\nnominal_mass = 3.0\n")
    with pytest.raises(ConfigError, match="nominal_mass = 3.0 kg conflicts"):
        make_controller("dvmpc2", load_config(f))


def test_run_dvmpc7_writes_its_seven_modes(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from controller.modes import SEVEN_MODES

    out = tmp_path / "run7"
    assert _run(["run", "--controller", "dvmpc7", "--backend", "inprocess", "--trajectory",
                 "short", "--out", str(out)]) == 0
    with (out / "timeseries.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    modes = {int(r["mode"]) for r in rows}
    assert modes <= set(range(1, 8)) and len(modes) > 3
    for r in rows[::97]:
        assert SEVEN_MODES.mode_of(tuple(int(float(r[v])) for v in ("v1", "v2", "v3", "v4"))
                                   ) == int(r["mode"])
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["controller"] == "dvmpc7" and metrics["solves"] > 0
    assert "dvmpc7 on the inprocess plant" in capsys.readouterr().out


@pytest.mark.parametrize(("text", "words"), [
    ('[dvmpc7]\nmodes = "eight"\n', ["modes = 'eight'", "unknown mode set"]),
    ("[dvmpc2]\nmodes = [[1, 0, 0, 1], [0, 1, 1]]\n", ["[dvmpc2]", "row 2", "3 entries"]),
    ("[dvmpc7]\nmodes = [[0, 0, 0, 0], [0, 0, 0, 0]]\n", ["rows 1 and 2 are both"]),
])
def test_bad_modes_exit_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture,
                                        text: str, words: list[str]) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    out = tmp_path / "o"
    assert _run(["run", "--controller", "dvmpc7", "--backend", "inprocess", "--params",
                 str(p), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    for w in [str(p), *words]:
        assert w in err, err
    assert not (out / "timeseries.csv").exists()


@pytest.mark.parametrize(("signame", "status", "word"), [("SIGTERM", 143, "terminated"),
                                                        ("SIGHUP", 129, "hung up"),
                                                        ("SIGINT", 130, "interrupted")])
@pytest.mark.parametrize("backend", ["fmu", "inprocess"])
def test_a_stop_signal_ends_compare_in_one_line(tmp_path: Path, signame: str, status: int,
                                                word: str, backend: str) -> None:
    """SIGTERM, SIGHUP (a closed terminal) and SIGINT end a running ``compare`` with one
    line and 128 + the signal, and leave no partial results.json. Through the FMU the
    signal must not land inside the slave's Python (pythonfmu would free it and fmpy
    use it again): the run stops between samples, and the FMU is freed whole."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "cmp"
    code = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            "from controller.cli import main; "
            f"sys.exit(main(['compare', '--backend', {backend!r}, '--out', {str(out)!r}]))")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        deadline = time.monotonic() + 120.0
        while not (out / ".pneumatic-run.lock").exists() and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.05)
        time.sleep(0.5)  # inside the grid
        proc.send_signal(getattr(signal, signame))
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == status, err
    assert err.strip().splitlines()[-1] == f"pneumatic-servo compare: {word}", err
    assert "Traceback" not in err and "fmi2" not in err, err
    assert not (out / "results.json").exists()


def test_a_closed_stdout_ends_compare_in_one_line(tmp_path: Path) -> None:
    """``compare | head -1``: once the reader is gone the grid ends with one line on
    stderr and 141 (128 + SIGPIPE), not 'error: Broken pipe' with the status of bad
    input, and no results are written."""
    import subprocess
    import sys

    out = tmp_path / "cmp"
    code = ("import sys; from controller.cli import main; "
            f"sys.exit(main(['compare', '--backend', 'inprocess', '--out', {str(out)!r}]))")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    first = proc.stdout.readline()  # the first grid cell's line, then the reader leaves
    proc.stdout.close()
    _, err = proc.communicate(timeout=120)
    assert "M = 2.14 kg" in first
    assert proc.returncode == 141, err
    assert err.strip().splitlines() == ["pneumatic-servo compare: standard output closed"], err
    assert not (out / "results.json").exists()
