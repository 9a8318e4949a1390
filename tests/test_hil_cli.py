"""``pneumatic-hil``: help, errors and a short run on the virtual rig."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.cli import main, with_duration
from hil.log import read_log
from plant_fmu.logschema import COLUMNS as LOG_COLUMNS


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
    assert list(log)[: len(LOG_COLUMNS)] == list(LOG_COLUMNS)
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


_SPY_ON_FIRST_USE = r"""
import sys
from numba.core import dispatcher
import controller.experiment as ex
state = {"in_loop": False, "loaded": []}
first_use = dispatcher.Dispatcher._compile_for_args

def spy(self, *args, **kwargs):  # a call with no loaded machine code for its types
    if state["in_loop"]:
        state["loaded"].append(self.py_func.__qualname__)
    return first_use(self, *args, **kwargs)

dispatcher.Dispatcher._compile_for_args = spy
python_loop = ex.run_python_loop

def loop(*args, **kwargs):
    state["in_loop"] = True
    try:
        return python_loop(*args, **kwargs)
    finally:
        state["in_loop"] = False

ex.run_python_loop = loop
from hil.cli import main
status = main(["run", "--rig", "virtual", "--controller", sys.argv[1], "--duration", "0.03",
               "--no-realtime", "--max-lateness", "1.0", "--out", sys.argv[2]])
print("STATUS", status)
print("LOADED", ",".join(state["loaded"]))
"""


@pytest.mark.parametrize("controller", ["smc3", "dvmpc7"])
def test_the_rig_loop_loads_no_compiled_code_after_the_warm_up(tmp_path, controller) -> None:
    """Every compiled function the 1 kHz loop calls is loaded before its first sample: a
    first call inside the loop makes numba load it from its cache (5-6 ms for the sensor
    kernel: sample 0 missed its deadline and one run stopped in the safe state). A fresh
    interpreter, so that nothing an earlier test ran has loaded it already."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _SPY_ON_FIRST_USE, controller,
                          str(tmp_path / "run")], capture_output=True, text=True, timeout=600)
    lines = dict(line.split(" ", 1) for line in out.stdout.splitlines()
                 if line.startswith(("STATUS ", "LOADED ")))
    assert lines.get("STATUS") == "0", out.stdout + out.stderr
    assert lines.get("LOADED", "?") == "", f"loaded inside the loop: {lines.get('LOADED')}"


@pytest.mark.parametrize("table", ['[dvmpc7]\nmodes = "SEVEN"\n',
                                   "[dvmpc7]\ndeadline_us = 2000.0\n",
                                   '[dvmpc7]\nsearch = "exhaustive"\n'])
def test_a_refused_run_creates_no_output_directory(tmp_path: Path, table: str,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "p.toml"
    f.write_text(table)
    out = tmp_path / "out"
    rc = main(["run", "--rig", "virtual", "--controller", "dvmpc7", "--params", str(f),
               "--duration", "0.1", "--no-realtime", "--out", str(out)])
    assert rc == 2
    assert "dvmpc7" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("value", ["", " ", "\t"])
def test_run_refuses_an_empty_out(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                  capsys: pytest.CaptureFixture[str], value: str) -> None:
    """``--out ''`` would silently be the current folder (``Path('')`` is ``.``)."""
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(["run", "--rig", "virtual", "--controller", "smc3", "--duration", "0.1",
              "--out", value])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--out" in err and repr(value) in err and "expected a path" in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("value", ["1e308", "1e400", "601", "nan", "inf", "-0", "0", "x"])
def test_run_refuses_a_bad_max_lateness(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                        value: str) -> None:
    """--max-lateness takes what safety.max_lateness_s takes, (0, 600] s (1e308 s
    overflowed the limit in ns: a traceback after the output folder was made)."""
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        main(["run", "--rig", "virtual", "--controller", "smc3", "--duration", "0.1",
              "--max-lateness", value, "--out", str(out)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--max-lateness" in err and repr(value) in err and "(0, 600]" in err
    assert not out.exists()


@pytest.mark.parametrize("value", ["1e308", "601.0", "1e300"])
def test_a_rig_config_max_lateness_beyond_600_s_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], value: str) -> None:
    cfg = tmp_path / "rig.toml"
    cfg.write_text(f"[safety]\nmax_lateness_s = {value}\n")
    out = tmp_path / "out"
    rc = main(["run", "--rig", "virtual", "--controller", "smc3", "--config", str(cfg),
               "--duration", "0.1", "--no-realtime", "--out", str(out)])
    assert rc == 2
    err = capsys.readouterr().err
    assert "max_lateness_s" in err and "(0, 600]" in err and "Traceback" not in err
    assert not out.exists()
