"""``pneumatic-hil``: help, errors and a short run on the virtual rig."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from controller.experiment import TIMESERIES_COLUMNS
from hil.cli import main, with_duration
from hil.log import read_log


def test_help_lists_the_options(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["run", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for opt in ("--rig", "--controller", "--config", "--params", "--trajectory",
                "--duration", "--out", "--arm"):
        assert opt in out


def test_nidaq_without_the_driver_exits_4(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["run", "--rig", "nidaq", "--controller", "smc3", "--duration", "0.1",
               "--out", str(tmp_path)])
    assert rc == 4
    err = capsys.readouterr().err
    assert "NI-DAQmx driver not found" in err


def test_bad_rig_config_exits_2_naming_the_key(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "rig.toml"
    cfg.write_text("[encoder]\nresolution_m = -1e-5\n")
    rc = main(["run", "--rig", "virtual", "--controller", "smc3", "--config", str(cfg),
               "--out", str(tmp_path)])
    assert rc == 2
    assert "resolution_m = -1e-05" in capsys.readouterr().err


def test_short_virtual_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["run", "--rig", "virtual", "--controller", "smc3", "--trajectory",
               "sine:0.05:1.0", "--duration", "1.0", "--out", str(tmp_path),
               # not a timing test: a host stall of this shared VM must not end the run
               "--max-lateness", "1.0"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "lateness  p50" in out and "missed deadlines" in out and "RMSE" in out
    summary = json.loads((tmp_path / "metrics.json").read_text())
    assert summary["rig"] == "virtual" and summary["samples"] == 1000
    assert summary["metric_samples"] == 1000
    assert 0.0 < summary["rmse"] < 50.0  # mm: a 50 mm sine is tracked
    assert summary["timing"]["cycles"] >= 999
    assert summary["stopped_by"] is None
    log = read_log(tmp_path / "timeseries.csv")
    assert list(log)[: len(TIMESERIES_COLUMNS)] == list(TIMESERIES_COLUMNS)
    assert log["armed"][1] == 1 and log["k"][0] == 0


def test_with_duration_extends_and_cuts() -> None:
    from controller.references import multistep

    ref = multistep()
    longer = with_duration(ref, 6.0)
    assert longer.n == 6000 and longer.pos[5999] == ref.pos[3999]
    assert longer.step_times == ref.step_times
    shorter = with_duration(ref, 1.5)
    assert shorter.n == 1500 and shorter.step_times == (0.0, 1.0)
    assert shorter.pos[1499] == ref.pos[1499]


def test_short_virtual_run_of_dvmpc7(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The seven-mode DVMPC on the virtual rig: its commands are rows of its own table."""
    from controller.modes import SEVEN_MODES

    rc = main(["run", "--rig", "virtual", "--controller", "dvmpc7", "--trajectory",
               "sine:0.05:1.0", "--duration", "1.0", "--out", str(tmp_path),
               "--max-lateness", "1.0"])
    out = capsys.readouterr().out
    assert rc == 0, out
    summary = json.loads((tmp_path / "metrics.json").read_text())
    assert summary["controller"] == "dvmpc7" and summary["samples"] == 1000
    assert 0.0 < summary["rmse"] < 50.0
    log = read_log(tmp_path / "timeseries.csv")
    modes = set(int(m) for m in log["mode"])
    assert modes <= set(range(1, 8)) and modes - {1, 4, 7}  # beyond SMC3's three roles
    for k in range(0, 1000, 50):
        row = tuple(int(log[v][k]) for v in ("v1", "v2", "v3", "v4"))
        assert SEVEN_MODES.mode_of(row) == int(log["mode"][k])
