"""Issue 22, family 5: ``fit`` assumed the testbed's 95 Hz pressure filter unless told
otherwise, and on a log of unfiltered (white-noise) pressures returned valve delays
about 0.9 ms short with every parameter "identified". Now the filter is the option's,
else the one the log records (``pneumatic-servo run`` writes it), else 95 Hz checked
against the pressure noise at rest."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from plant_fmu import core
from plant_fmu.cli import main as plant_main
from plant_fmu.fit import FitError, rest_noise, sensor_filter
from plant_fmu.fitlog import read_log
from plant_fmu.params import InitialState, PlantParams

NOISE_PA = 1000.0


def _cmds(n: int = 3000) -> np.ndarray:
    """Pushes of 120 ms each way with 380 ms holds (all closed) between them."""
    seq = [(1, 0, 0, 1)] * 120 + [(0, 0, 0, 0)] * 380 + [(0, 1, 1, 0)] * 120 \
        + [(0, 0, 0, 0)] * 380
    return np.array([seq[k % len(seq)] for k in range(n)], dtype=np.int64)


def _log(path: Path, filter_hz: float, record: str | None = None, seed: int = 1) -> Path:
    """A simulated log: white pressure noise, through a first-order filter at
    ``filter_hz`` (0: none); ``record``: a sensor_filter_hz column with that text."""
    cmds = _cmds()
    n = cmds.shape[0]
    out = np.zeros((n + 1, core.N_STATE + core.N_AUX))
    x0 = InitialState(y0=0.3).vector()
    assert core.simulate(x0, cmds.astype(float), np.zeros(n), 0.0, 1e-3,
                         PlantParams().vector(), out)[0] == core.OK
    rng = np.random.default_rng(seed)
    p = out[:n, 2:4] + rng.normal(0.0, NOISE_PA, (n, 2))
    if filter_hz > 0:
        a = 1.0 - math.exp(-2.0 * math.pi * filter_hz * 1e-3)
        z = np.empty_like(p)
        z[0] = out[0, 2:4]
        for k in range(1, n):
            z[k] = z[k - 1] + a * (p[k] - z[k - 1])
        p = z
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(("t", "y", "pa", "pb", "v1", "v2", "v3", "v4")
                   + (("sensor_filter_hz",) if record is not None else ()))
        for k in range(n):
            y = round(out[k, 0] / 1e-5) * 1e-5
            w.writerow([f"{k * 1e-3:.6f}", repr(y), repr(float(p[k, 0])), repr(float(p[k, 1])),
                        *(int(v) for v in cmds[k]), *((record,) if record is not None else ())])
    return path


def test_the_rest_noise_tells_white_from_filtered(tmp_path: Path) -> None:
    white = rest_noise(read_log(_log(tmp_path / "w.csv", 0.0)))
    filt = rest_noise(read_log(_log(tmp_path / "f.csv", 95.0)))
    assert white.rho is not None and filt.rho is not None
    assert white.samples >= 1000
    assert abs(white.rho) < 0.1
    assert abs(filt.rho - math.exp(-2 * math.pi * 95 * 1e-3)) < 0.1
    assert white.consistent(0.0, 1e-3) and not white.consistent(95.0, 1e-3)
    assert filt.consistent(95.0, 1e-3) and not filt.consistent(0.0, 1e-3)


def test_a_noise_free_log_cannot_tell_and_is_warned_about(tmp_path: Path) -> None:
    g = read_log(_log(tmp_path / "w.csv", 0.0))
    quiet = type(g)(**{**g.__dict__, "pa": np.round(g.pa, -5), "pb": np.round(g.pb, -5)})
    assert rest_noise(quiet).rho is None
    sf = sensor_filter([quiet], None)
    assert sf.hz == 95.0 and sf.source == "assumed"
    assert len(sf.warnings) == 1 and "--sensor-filter-hz" in sf.warnings[0]


def _fit(tmp_path: Path, log: Path, *extra: str) -> tuple[int, Path]:
    out = tmp_path / "res" / "fitted.toml"
    code = plant_main(["fit", str(log), "--out", str(out), "--no-plots", "--free", "c_fill",
                       "--max-nfev", "2", *extra])
    return code, out


def test_an_unfiltered_log_is_refused_when_the_filter_is_assumed(tmp_path: Path,
                                                                  capsys) -> None:
    code, out = _fit(tmp_path, _log(tmp_path / "white.csv", 0.0))
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for w in ("white.csv", "--sensor-filter-hz", "unfiltered", "95 Hz", "assumed"):
        assert w in err, err
    assert not out.exists()


def test_a_filtered_log_is_accepted_with_the_assumed_filter(tmp_path: Path, capsys) -> None:
    code, out = _fit(tmp_path, _log(tmp_path / "filtered.csv", 95.0))
    cap = capsys.readouterr()
    assert code == 0, cap.err
    assert "warning" not in cap.err, cap.err
    rep = json.loads((out.parent / "fit.json").read_text())["sensor_filter"]
    assert rep["hz"] == 95.0 and rep["source"] == "assumed"
    assert rep["noise_at_rest"][str(tmp_path / "filtered.csv")]["lag1_autocorrelation"] > 0.4


def test_the_recorded_filter_is_read_and_used(tmp_path: Path, capsys) -> None:
    log = _log(tmp_path / "white0.csv", 0.0, record="0.0")
    assert read_log(log).sensor_filter_hz == 0.0
    code, out = _fit(tmp_path, log)
    cap = capsys.readouterr()
    assert code == 0, cap.err
    rep = json.loads((out.parent / "fit.json").read_text())["sensor_filter"]
    assert rep == {"hz": 0.0, "source": "log", "noise_at_rest": {}}
    assert "pressure filter: 0 Hz (recorded in the log)" in cap.out


def test_an_option_that_contradicts_the_log_is_refused(tmp_path: Path, capsys) -> None:
    code, out = _fit(tmp_path, _log(tmp_path / "rec.csv", 0.0, record="0"),
                     "--sensor-filter-hz", "95")
    err = capsys.readouterr().err
    assert code == 2 and "rec.csv" in err and "records" in err and "95" in err, err
    assert not out.exists()


def test_an_explicit_filter_the_noise_contradicts_is_warned_about(tmp_path: Path,
                                                                   capsys) -> None:
    code, _ = _fit(tmp_path, _log(tmp_path / "white.csv", 0.0), "--sensor-filter-hz", "95")
    err = capsys.readouterr().err
    assert code == 0, err
    assert "warning" in err and "white.csv" in err and "unfiltered" in err, err


@pytest.mark.parametrize(("cells", "words"), [
    (["95", "0"], ["2 different values"]),
    (["95", "x"], ["row 3", "'x' is not a number"]),
    (["-1", "-1"], ["-1.0", ">= 0 Hz"]),
])
def test_a_bad_filter_column_is_refused(tmp_path: Path, cells: list[str],
                                        words: list[str]) -> None:
    from plant_fmu.fitlog import LogError

    p = tmp_path / "log.csv"
    p.write_text("t,y,pa,pb,v1,v2,v3,v4,sensor_filter_hz\n"
                 f"0.000,0.3,1e5,1e5,1,0,0,1,{cells[0]}\n"
                 f"0.001,0.3,1e5,1e5,1,0,0,1,{cells[1]}\n")
    with pytest.raises(LogError) as exc:
        read_log(p)
    for w in ("log.csv", "sensor_filter_hz", *words):
        assert w in str(exc.value), str(exc.value)


def test_logs_recording_different_filters_are_refused(tmp_path: Path) -> None:
    a = read_log(_log(tmp_path / "a.csv", 0.0, record="0"))
    b = read_log(_log(tmp_path / "b.csv", 95.0, record="95"))
    with pytest.raises(FitError, match="different pressure filters"):
        sensor_filter([a, b], None)


@pytest.mark.parametrize(("noise", "want"), [("on", 95.0), ("off", 0.0)])
def test_run_logs_record_their_sensor_filter(tmp_path: Path, noise: str, want: float) -> None:
    from controller.cli import main as servo_main

    out = tmp_path / "run"
    assert servo_main(["run", "--controller", "smc3", "--backend", "inprocess", "--trajectory",
                       "short", "--noise", noise, "--out", str(out)]) == 0
    assert read_log(out / "timeseries.csv").sensor_filter_hz == want
    assert json.loads((out / "metrics.json").read_text())["sensor_filter_hz"] == want


@pytest.mark.parametrize(("command", "summary"), [("run", "metrics.json"),
                                                 ("identify", "identify.json")])
def test_rig_logs_record_the_virtual_rigs_filter(tmp_path: Path, command: str,
                                                 summary: str) -> None:
    """The rig's log and summary carry the virtual rig's pressure filter, and ``fit``
    reads it from the log (95 Hz, the testbed's; a real card's is unknown: empty)."""
    from hil.cli import main as hil_main

    out = tmp_path / command
    args = [command, "--rig", "virtual", "--no-realtime", "--out", str(out)]
    if command == "run":  # paced on the real clock, half a second
        args += ["--controller", "smc3", "--duration", "0.5", "--max-lateness", "1.0"]
    else:
        args += ["--free-run", "--duration", "2.5"]
    assert hil_main(args) == 0
    assert read_log(out / "timeseries.csv").sensor_filter_hz == 95.0
    assert json.loads((out / summary).read_text())["sensor_filter_hz"] == 95.0
