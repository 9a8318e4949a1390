"""A virtual plant whose parameters leave physics mid-run (issue 22, family 5): both rig
commands stop in the safe state, keep the log and the summary, and exit 2 with one
line naming the parameters file, as ``pneumatic-servo run`` does; ``identify`` gave a
PlantError traceback (exit 1)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.cli import main
from hil.log import read_log


def _log_closed(log: Path) -> None:
    """The log is whole and closed (renamed from its partial name). Its last row is the
    last sample taken, with the command applied in it: the plant failed while the rig
    waited for the next sample, so the safe state written then has no sample row."""
    from hil.log import partial_path

    assert not partial_path(log).exists()
    rows = read_log(log)
    assert rows["k"].size > 100


def test_identify_with_a_plant_that_leaves_physics(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    params = tmp_path / "p.toml"
    params.write_text("[plant]\nc_fill = 4e-3\n")  # chamber A's pressure goes negative
    out = tmp_path / "id"
    rc = main(["identify", "--rig", "virtual", "--params", str(params), "--duration", "10",
               "--free-run", "--no-realtime", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert f"parameters file {str(params)!r} [plant]" in err and "left physics" in err
    assert "Traceback" not in err
    _log_closed(out / "timeseries.csv")
    assert "left physics" in json.loads((out / "identify.json").read_text())["stopped_by"]


def test_run_with_a_plant_that_leaves_physics(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """No controller here drives Table 1 out of physics in a short run: the plant's own
    refusal is injected at its 150th step (the message is the plant's)."""
    from controller.plant import InProcessPlant, PlantError

    step = InProcessPlant.step
    calls = [0]

    def failing(self: InProcessPlant, command: object) -> object:
        calls[0] += 1
        if calls[0] > 150:
            raise PlantError("InProcessPlant: step failed: the state left physics: pa < 0")
        return step(self, command)  # type: ignore[arg-type]

    params = tmp_path / "p.toml"
    params.write_text("[plant]\nmass = 2.0\n")
    out = tmp_path / "run"
    monkeypatch.setattr(InProcessPlant, "step", failing)
    rc = main(["run", "--rig", "virtual", "--controller", "smc3", "--params", str(params),
               "--duration", "1.0", "--no-realtime", "--max-lateness", "1.0",
               "--out", str(out)])
    cap = capsys.readouterr()
    assert rc == 2, cap.err
    assert f"parameters file {str(params)!r} [plant]" in cap.err
    assert "STOPPED in the safe state" in cap.out
    _log_closed(out / "timeseries.csv")
    summary = json.loads((out / "metrics.json").read_text())
    assert "left physics" in summary["stopped_by"] and summary["exit_status"] == 2
