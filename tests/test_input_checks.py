"""Input validation: sizes, references, one type rule, clear errors, presets.

Every case here was accepted (and then hung, ran nonsense or crashed with a
traceback) or gave an error naming neither the file nor the key before the fix.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from controller import search as dvmpc_search
from controller.cli import main as servo_main
from controller.config import PRESET_DIR, ConfigError, load_config, resolve_params
from controller.dvmpc import (
    MAX_EULER_STEPS_PER_SOLVE,
    Dvmpc,
    DvmpcConfig,
    make_dvmpc2,
    worst_case_work,
)
from controller.modes import SEVEN_MODES
from controller.references import MAX_SAMPLES, ReferenceError, from_csv
from hil.cli import main as hil_main
from hil.config import RigConfigError, config_from_dict, load_rig_config

# --- helpers -----------------------------------------------------------------------


def _call(main, argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    """Exit code and stderr of a CLI's main (argparse errors raise SystemExit)."""
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    cap = capsys.readouterr()
    assert "Traceback" not in cap.out + cap.err
    return int(code), cap.err


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(lines) == 1, err
    return lines[0]


def _write(tmp: Path, name: str, text: str | bytes) -> Path:
    p = tmp / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text)
    return p


# --- family 1: sizes bounded by what they cost, before the run ---------------------


@pytest.mark.parametrize(("search", "nm", "nd"), [("exhaustive", 2, 5), ("exhaustive", 3, 4),
                                                   ("sdfs", 3, 4), ("sdfs", 4, 8)])
def test_the_work_bound_is_the_solvers_own_count(search: str, nm: int, nd: int) -> None:
    """worst_case_work is what the solver reports (exhaustive: equal; SDFS: at most)."""
    cfg = DvmpcConfig(n_moves=nm, n_delta=nd, search=search, constrained=False)
    ctl = make_dvmpc2(cfg)
    seq = np.full(nm, -1, dtype=np.int64)
    stats = dvmpc_search.new_stats()
    fn = dvmpc_search.exhaustive_solve if search == "exhaustive" else dvmpc_search.sdfs_solve
    yd = np.full(cfg.horizon + 1, 0.4)
    start = dvmpc_search.SearchStart(x0=np.array([0.2, 0.0, 2e5, 2e5]), past=ctl.state.past,
                                      prev_mode=0, yd=yd, vd=np.zeros_like(yd))
    fn(ctl._problem, start, seq, stats)
    nodes, steps = worst_case_work(nm, nd, 3, search)
    got = (stats[dvmpc_search.STAT_NODES], stats[dvmpc_search.STAT_STEPS])
    if search == "exhaustive":
        assert got == (nodes, steps)
    else:
        assert 0 < got[0] <= nodes and 0 < got[1] <= steps


@pytest.mark.parametrize(("table", "words"), [
    ("[dvmpc2]\nn_moves = 50\n", ["[dvmpc2]", "n_moves = 50", "3^50", "Euler steps", "1e+06"]),
    ("[dvmpc1]\nn_delta = 100000000\n", ["[dvmpc1]", "n_delta = 100000000", "3e+08 Euler"]),
    ("[dvmpc1]\nn_delta = 1e8\n", ["[dvmpc1]", "n_delta", "Euler steps", "1e+06"]),
    ("[dvmpc2]\nn_moves = 1000000000000\n", ["[dvmpc2]", "n_moves", "[1, 64]", "2^64"]),
    ("[dvmpc2]\nsearch = \"exhaustive\"\nn_moves = 12\n", ["3^12", "sequences", "1e+06"]),
], ids=["n_moves-50", "n_delta-1e8-int", "n_delta-1e8-float", "n_moves-1e12", "exhaustive-12"])
def test_oversized_searches_are_refused_at_load(tmp_path: Path, table: str,
                                                words: list[str]) -> None:
    p = _write(tmp_path, "big.toml", table)
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    msg = str(exc.value)
    for w in [str(p), *words]:
        assert w in msg, msg


def test_the_bound_counts_the_mode_set() -> None:
    cfg = DvmpcConfig(n_moves=7, n_delta=32)  # 3 modes: 3279 nodes x 32 steps, fine
    assert worst_case_work(7, 32, 3, "sdfs")[1] <= MAX_EULER_STEPS_PER_SOLVE
    with pytest.raises(ValueError, match="7 modes"):
        Dvmpc(cfg, SEVEN_MODES)


def test_a_csv_reference_ending_late_is_refused_without_allocating(tmp_path: Path) -> None:
    p = _write(tmp_path, "long.csv", "t,y_ref\n0,0.3\n1e7,0.3\n")
    with pytest.raises(ReferenceError) as exc:
        from_csv(p)
    msg = str(exc.value)
    assert str(p) in msg and "1e+10 samples" in msg and str(MAX_SAMPLES) in msg


@pytest.mark.parametrize("text, needle", [
    ("t,y_ref,y_ref\n0,0.3,0.1\n1,0.3,0.1\n", "['y_ref'] appear more than once"),
    ("t,t,y_ref\n0,5,0.3\n1,6,0.3\n", "['t'] appear more than once"),
    ("t,y_ref\n0,0.3\n1,0.3_5\n", "expected numbers"),
    ("t,y_ref\n0,0.3\n1_0,0.3\n", "expected numbers"),
])
def test_a_csv_reference_with_a_doubled_column_or_a_mangled_number_is_refused(
        tmp_path: Path, text: str, needle: str) -> None:
    """csv.DictReader keeps the last of two columns of one name, and Python's float
    reads "0.3_5" as 0.35: both were taken without a word."""
    p = _write(tmp_path, "r.csv", text)
    with pytest.raises(ReferenceError) as exc:
        from_csv(p)
    assert needle in str(exc.value) and str(p) in str(exc.value)


@pytest.mark.parametrize("argv", [
    ["run", "--rig", "virtual", "--controller", "smc3", "--duration", "1e12"],
    ["run", "--rig", "virtual", "--controller", "smc3", "--duration", "700"],
])
def test_hil_duration_is_bounded(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                 argv: list[str]) -> None:
    code, err = _call(hil_main, [*argv, "--out", str(tmp_path)], capsys)
    assert code == 2
    line = _one_error_line(err)
    assert "--duration" in line and "samples" in line
    assert not (tmp_path / "timeseries.csv").exists()


# --- family 2: references inside the stroke (and the rig's soft limits) ------------


@pytest.mark.parametrize("spec", ["sine:5:0.5", "sine:0.31", "multistep:500",
                                  "multistep:-250"])
def test_run_refuses_references_outside_the_stroke(tmp_path: Path, spec: str,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    code, err = _call(servo_main, ["run", "--controller", "smc3", "--backend", "inprocess",
                                   "--trajectory", spec, "--out", str(tmp_path)], capsys)
    assert code == 2
    line = _one_error_line(err)
    assert f"--trajectory {spec!r}" in line and "stroke" in line


@pytest.mark.parametrize(("table", "words"), [
    ('kind = "sine"\namplitude = 0.4\n', ["amplitude 0.4", "stroke"]),
    ('kind = "multistep"\ny_start = 0.7\nsteps_mm = [-200.0]\n', ["y_start", "0.7"]),
    ('kind = "multistep"\nsteps_mm = [300.0, 300.0]\n', ["step 2", "stroke"]),
    ('kind = "csv"\nfile = "high.csv"\n', ["0.7", "stroke"]),
], ids=["sine", "multistep-start", "multistep-level", "csv"])
def test_every_kind_in_a_file_is_checked_against_the_stroke(tmp_path: Path, table: str,
                                                            words: list[str]) -> None:
    _write(tmp_path, "high.csv", "t,y_ref\n0,0.3\n1,0.7\n")
    p = _write(tmp_path, "p.toml", "[trajectory]\n" + table)
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    msg = str(exc.value)
    for w in [str(p), "[trajectory]", *words]:
        assert w in msg, msg


def test_the_stroke_of_the_plant_table_is_used(tmp_path: Path) -> None:
    p = _write(tmp_path, "p.toml", '[plant]\nstroke = 0.3\n')
    with pytest.raises(ConfigError, match="stroke"):  # 0.2 -> 0.4 m leaves a 0.3 m stroke
        load_config(_write(tmp_path, "q.toml", p.read_text() + "[trajectory]\n"
                           "steps_mm = [200.0]\n"))


def test_hil_refuses_a_reference_outside_the_soft_limits(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # 0.3 +- 0.295 m is inside the 0.6 m stroke but not inside 0.01..0.59 m
    code, err = _call(hil_main, ["run", "--rig", "virtual", "--controller", "smc3",
                                 "--trajectory", "sine:0.295", "--out", str(tmp_path)], capsys)
    assert code == 2
    line = _one_error_line(err)
    assert "soft limits" in line and "stroke_min_m" in line and "sine:0.295" in line


def test_hil_refuses_a_start_outside_the_soft_limits(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = _write(tmp_path, "ys.toml", "[trajectory]\ny_start = 0.005\nsteps_mm = [100.0]\n")
    code, err = _call(hil_main, ["run", "--rig", "virtual", "--controller", "smc3", "--params",
                                 str(p), "--out", str(tmp_path / "o")], capsys)
    assert code == 2
    line = _one_error_line(err)
    assert str(p) in line and "y_start = 0.0050" in line and "soft limits" in line


@pytest.mark.parametrize("spec", ["sinex", "sine:", "sine:0.1:", "sine:0.1:1:2",
                                  "sine:nan", "sine:inf", "sine:0.1:-1", "sine:0.1:0",
                                  "sine:-0.1", "sine:abc", "multistep:", "multistep:1,,2",
                                  "multistep:nan", "multisteps", "short:1", "nosuch.csv",
                                  "sine:0.1:1e9", "sine:0.1:101"])
def test_the_trajectory_grammar_is_strict(tmp_path: Path, spec: str,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    code, err = _call(servo_main, ["run", "--controller", "smc3", "--backend", "inprocess",
                                   "--trajectory", spec, "--out", str(tmp_path)], capsys)
    assert code == 2
    assert f"--trajectory {spec!r}" in _one_error_line(err)


def test_help_says_where_the_sine_is_centred(capsys: pytest.CaptureFixture[str]) -> None:
    for main, argv in ((servo_main, ["run", "--help"]), (servo_main, ["tune", "--help"]),
                       (hil_main, ["run", "--help"])):
        with pytest.raises(SystemExit):
            main(argv)
        out = " ".join(capsys.readouterr().out.split())
        assert "centred on" in out and "0.3 m" in out


# --- family 3: one type rule for every table ---------------------------------------

_BAD_VALUES = [
    ("trajectory", "y_start", '"abc"', "'abc'", "got a string"),
    ("trajectory", "steps_mm", '"abc"', "'abc'", "an array of numbers"),
    ("trajectory", "steps_mm", '[100.0, "x"]', "'x'", "an array of numbers"),
    ("trajectory", "step_period", "-1", "-1", "> 0 (s)"),
    ("trajectory", "step_period", "true", "True", "got a bool"),
    ("trajectory", "duration", "nan", "nan", "not finite"),
    ("trajectory", "kind", '"sinex"', "'sinex'", "expected one of"),
    ("trajectory", "kind", "3", "3", "a string"),
    ("smc3", "omega", '"86.9"', "'86.9'", "got a string"),
    ("smc3", "omega", "inf", "inf", "not finite"),
    ("smc3", "xi", "true", "True", "got a bool"),
    ("smc3", "hold_samples", "1.5", "1.5", "an integer"),
    ("dvmpc2", "n_moves", "4.5", "4.5", "an integer"),
    ("dvmpc2", "n_moves", "true", "True", "got a bool"),
    ("dvmpc2", "lambda1", '"x"', "'x'", "got a string"),
    ("dvmpc2", "preview", "1", "1", "true or false"),
    ("dvmpc2", "search", '"bfs"', "'bfs'", "expected one of"),
    ("dvmpc2", "hold_samples", "0", "0", ">= 1"),
    ("dvmpc2", "lambda1", "inf", "inf", "not finite"),
    ("dvmpc2", "lyapunov_reference", '"later"', "'later'", "expected one of"),
    ("dvmpc1", "n_delta", "0", "0", ">= 1"),
    ("sensors", "seed", "-1", "-1", "in [0, "),
    ("sensors", "seed", "1.5", "1.5", "an integer"),
    ("sensors", "quantise", "1", "1", "true or false"),
    ("sensors", "pressure_noise_pa", "nan", "nan", "not finite"),
    ("sensors", "pressure_noise_pa", "-1", "-1", ">= 0 (Pa)"),
    ("initial", "y0", '"a"', "'a'", "got a string"),
    ("initial", "pa0", "nan", "nan", "not finite"),
    ("initial", "y0", "0.9", "0.9", "stroke"),
    ("plant", "p_supply", '"6e5"', "'6e5'", "got a string"),
    ("plant", "mass", "true", "True", "got a bool"),
    ("model", "mass", "nan", "nan", "not finite"),
]


@pytest.mark.parametrize(("table", "key", "toml", "shown", "expected"), _BAD_VALUES)
def test_a_bad_value_names_file_table_key_value_and_type(tmp_path: Path, table: str, key: str,
                                                         toml: str, shown: str,
                                                         expected: str) -> None:
    p = _write(tmp_path, "bad.toml", f"[{table}]\n{key} = {toml}\n")
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    msg = str(exc.value)
    for w in (str(p), f"[{table}]", key, shown, expected):
        assert w in msg, msg


def test_integral_floats_and_ints_for_floats_keep_their_meaning(tmp_path: Path) -> None:
    p = _write(tmp_path, "ok.toml", "[dvmpc2]\nn_moves = 4.0\n[smc3]\nomega = 87\n"
                                    "[trajectory]\nsteps_mm = [200, -200]\n")
    cfg = load_config(p)
    assert cfg.dvmpc2.n_moves == 4 and isinstance(cfg.dvmpc2.n_moves, int)
    assert cfg.smc3.omega == 87.0 and isinstance(cfg.smc3.omega, float)
    assert cfg.trajectory.steps_mm == (200.0, -200.0)


@pytest.mark.parametrize(("data", "words"), [
    ({"encoder": {"counter": 5}}, ["[encoder]", "counter = 5", "a string"]),
    ({"sensors": {"pa": {"channel": 3}}}, ["[sensors.pa]", "channel = 3", "a string"]),
    ({"device": {"rate_hz": "1000"}}, ["[device]", "rate_hz = '1000'", "got a string"]),
    ({"valves": {"active_high": 1}}, ["[valves]", "active_high = 1", "true or false"]),
    ({"encoder": {"direction": True}}, ["[encoder]", "direction = True", "got a bool"]),
    ({"virtual": {"seed": 1.5}}, ["[virtual]", "seed = 1.5", "an integer"]),
    ({"safety": {"max_lateness_s": float("nan")}}, ["[safety]", "max_lateness_s", "finite"]),
    ({"loop": {"priority": 80.5}}, ["[loop]", "priority = 80.5", "an integer"]),
])
def test_rig_tables_use_the_same_rule(data: dict, words: list[str]) -> None:
    with pytest.raises(RigConfigError) as exc:
        config_from_dict(data)
    for w in words:
        assert w in str(exc.value), str(exc.value)


# --- family 4: every error names its culprit, exit 2, no traceback -----------------


@pytest.fixture
def files(tmp_path: Path) -> dict[str, str]:
    return {
        "binary": str(_write(tmp_path, "binary.toml", bytes(range(256)) * 4)),
        "badtoml": str(_write(tmp_path, "bad.toml", "[smc3\nomega = 1\n")),
        "text": str(_write(tmp_path, "notes.txt", "not an fmu\n")),
        "huge": str(_write(tmp_path, "huge.toml", "[dvmpc2]\nn_moves = 50\n")),
        "ystr": str(_write(tmp_path, "ystr.toml", '[trajectory]\ny_start = "abc"\n')),
        "omega": str(_write(tmp_path, "omega.toml", '[smc3]\nomega = "fast"\n')),
        "csvbin": str(_write(tmp_path, "bin.csv", b"t,y_ref\n\xff\xfe\x00\x01\n")),
        "csvtxt": str(_write(tmp_path, "txt.csv", "t,y_ref\n0,0.3\n1,abc\n")),
        "rigstr": str(_write(tmp_path, "rig.toml", '[loop]\npriority = "80"\n')),
        "dir": str(tmp_path),
    }


RUN = ["run", "--controller", "smc3", "--backend", "inprocess"]
TUNE = ["tune", "--controller", "smc3", "--trajectory", "short", "--workers", "0",
        "--no-fmu-check", "--max-evals", "2"]
SWEEP = ["sweep", "--controller", "smc3", "--workers", "0", "--no-plots"]
HIL = ["run", "--rig", "virtual", "--controller", "smc3", "--no-realtime"]

_SERVO_CASES = [
    (RUN + ["--seed", "-5"], ["--seed", "-5"]),
    (RUN + ["--seed", "abc"], ["--seed", "abc"]),
    (RUN + ["--mass", "-1"], ["--mass", "-1"]),
    (RUN + ["--mass", "nan"], ["--mass", "nan"]),
    (RUN + ["--y-start", "nan"], ["--y-start", "nan"]),
    (RUN + ["--y-start", "0.5"], ["--y-start", "0.5", "stroke"]),
    (RUN + ["--trajectory", "sine:0.1", "--y-start", "0.3"], ["--y-start", "multistep"]),
    (RUN + ["--fmu", "{text}"], ["--fmu", "notes.txt", "not an FMU"]),
    (RUN + ["--fmu", "{dir}/none.fmu"], ["--fmu", "none.fmu", "no such file"]),
    (RUN + ["--fmu", "{dir}"], ["--fmu", "a directory"]),
    (RUN + ["--params", "{binary}"], ["binary.toml", "UTF-8"]),
    (RUN + ["--params", "{badtoml}"], ["bad.toml", "not valid TOML"]),
    (RUN + ["--params", "{dir}"], ["is a directory"]),
    (RUN + ["--params", "nosuch-preset"], ["nosuch-preset", "sim-sps15"]),
    (RUN + ["--params", "{ystr}"], ["ystr.toml", "[trajectory]", "y_start = 'abc'"]),
    (RUN + ["--params", "{huge}"], ["huge.toml", "[dvmpc2]", "n_moves = 50"]),
    (RUN + ["--trajectory", "{csvbin}"], ["bin.csv", "UTF-8"]),
    (RUN + ["--trajectory", "{csvtxt}"], ["txt.csv", "line 3", "'abc'"]),
    (["compare", "--backend", "inprocess", "--seeds", "0"], ["--seeds", "0"]),
    (["compare", "--backend", "inprocess", "--seeds", "100000"], ["--seeds", "100000"]),
    (["compare", "--backend", "inprocess", "--params", "{huge}"], ["huge.toml", "n_moves"]),
    (["compare", "--backend", "inprocess", "--seed", "-1"], ["--seed", "-1"]),
    (TUNE + ["--plant", "mass=-1"], ["--plant", "mass=-1", "mass"]),
    (TUNE + ["--plant", "mass=nan"], ["--plant", "mass=nan"]),
    (TUNE + ["--plant", "weight=2"], ["weight"]),
    (TUNE + ["--seed", "-5"], ["--seed", "-5"]),
    (TUNE + ["--max-restarts", "-1"], ["--max-restarts", "-1"]),
    (TUNE + ["--max-evals", "0"], ["--max-evals", "0"]),
    (TUNE + ["--max-evals", "90000000"], ["--max-evals", "simulated samples"]),
    (TUNE + ["--sps-max", "0"], ["--sps-max", "0"]),
    (TUNE + ["--sps-max", "nan"], ["--sps-max", "nan"]),
    (TUNE + ["--trajectory", "sine:5"], ["--trajectory", "sine:5", "stroke"]),
    (TUNE + ["--trajectory", "sinex"], ["--trajectory", "sinex"]),
    (TUNE + ["--bound", "omega=nan:3"], ["--bound", "omega=nan:3"]),
    (TUNE + ["--x0", "xi=inf"], ["--x0", "xi=inf"]),
    (TUNE + ["--workers", "-1"], ["--workers", "-1"]),
    (TUNE + ["--workers", "100000"], ["--workers", "100000", "200 MB"]),
    (TUNE + ["--dask-timeout", "0"], ["--dask-timeout", "0"]),
    (TUNE + ["--nomad", "FOO 1"], ["--nomad", "FOO 1"]),
    (TUNE + ["--nomad", "SEED 3"], ["--nomad", "SEED"]),
    (TUNE + ["--controller", "dvmpc2", "--bound", "n_delta=4:1000000"],
     ["--bound", "n_delta = 1000000", "Euler steps"]),
    (TUNE + ["--controller", "dvmpc2", "--bound", "n_moves=1:100"], ["--bound", "n_moves"]),
    (TUNE + ["--seed", "2147483647"], ["--seed", "2147483647", "int32"]),
    (TUNE + ["--params", "{omega}"], ["omega.toml", "[smc3]", "omega = 'fast'"]),
    (TUNE + ["--params", "{binary}"], ["binary.toml", "UTF-8"]),
    (SWEEP + ["--grid", "mass=0.5:5:1000000000"], ["--grid", "1000000000"]),
    (SWEEP + ["--grid", "mass=-1,2"], ["--grid", "mass", "-1"]),
    (SWEEP + ["--grid", "mass=nan,2"], ["--grid", "mass=nan,2"]),
    (SWEEP + ["--grid", "mass=1:3:200", "--grid", "p_supply=4e5:7e5:200"],
     ["40000 point(s)", "simulated samples"]),
    (SWEEP + ["--random", "0", "--range", "mass=1:2"], ["--random", "0"]),
    (SWEEP + ["--grid", "stroke=0.3,0.6"], ["--grid stroke=0.3", "stroke [0, 0.3]"]),
    (SWEEP + ["--random", "3", "--range", "mass=-1:2"], ["--range", "mass"]),
    (SWEEP + ["--noise-seeds", "-1"], ["--noise-seeds", "-1"]),
    (SWEEP + ["--sample-seed", "-1"], ["--sample-seed", "-1"]),
    (SWEEP + ["--params", "{binary}"], ["binary.toml", "UTF-8"]),
    (SWEEP + ["--params", "{omega}"], ["omega.toml", "[smc3]", "omega = 'fast'"]),
    (SWEEP + ["--trajectory", "sine:0.1:-2"], ["--trajectory", "sine:0.1:-2"]),
]


@pytest.mark.parametrize(("argv", "words"), _SERVO_CASES)
def test_pneumatic_servo_bad_inputs(tmp_path: Path, files: dict[str, str], argv: list[str],
                                    words: list[str],
                                    capsys: pytest.CaptureFixture[str]) -> None:
    argv = [a.format(**files) for a in argv] + ["--out", str(tmp_path / "out")]
    code, err = _call(servo_main, argv, capsys)
    assert code == 2, err
    line = _one_error_line(err)
    for w in words:
        assert w in line, line
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


_HIL_CASES = [
    (HIL + ["--duration", "nan"], ["--duration", "nan"]),
    (HIL + ["--duration", "1e12"], ["--duration", "1e+15 samples"]),
    (HIL + ["--trajectory", "sinex"], ["--trajectory", "sinex"]),
    (HIL + ["--config", "{binary}"], ["binary.toml", "UTF-8"]),
    (HIL + ["--config", "{rigstr}"], ["rig.toml", "[loop]", "priority = '80'"]),
    (HIL + ["--params", "{ystr}"], ["ystr.toml", "y_start = 'abc'"]),
    (HIL + ["--params", "nosuch-preset"], ["nosuch-preset"]),
    (HIL + ["--mass", "-1"], ["--mass", "-1"]),
    (HIL + ["--max-lateness", "0"], ["--max-lateness", "0"]),
    (HIL + ["--rig", "usb"], ["--rig", "usb"]),
]


@pytest.mark.parametrize(("argv", "words"), _HIL_CASES)
def test_pneumatic_hil_bad_inputs(tmp_path: Path, files: dict[str, str], argv: list[str],
                                  words: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    argv = [a.format(**files) for a in argv] + ["--out", str(tmp_path / "out")]
    code, err = _call(hil_main, argv, capsys)
    assert code == 2, err
    line = _one_error_line(err)
    for w in words:
        assert w in line, line


def test_binary_rig_config_names_the_file(files: dict[str, str]) -> None:
    with pytest.raises(RigConfigError, match="binary.toml"):
        load_rig_config(files["binary"])


# --- family 5: preset names wherever --params is taken, from any directory --------


def test_presets_resolve_from_any_directory(tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    want = load_config(PRESET_DIR / "sim-sps15.toml")
    for name in ("sim-sps15", "sim-sps15.toml", "controller/presets/sim-sps15.toml"):
        assert resolve_params(name) == PRESET_DIR / "sim-sps15.toml"
        assert load_config(name) == want
    assert want.dvmpc2.n_moves == 6  # the re-tuned preset, not the defaults
    # a file of that name in the working directory wins over the preset
    _write(tmp_path, "sim-sps15.toml", "[smc3]\nomega = 50.0\n")
    assert load_config("sim-sps15.toml").smc3.omega == 50.0


def test_run_takes_a_preset_name(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    code = servo_main(["run", "--controller", "smc3", "--backend", "inprocess", "--params",
                       "sim-sps15", "--trajectory", "multistep:20", "--out", "o"])
    assert code == 0
    assert (tmp_path / "o" / "metrics.json").is_file()


@pytest.mark.parametrize(("main", "argv", "culprit"), [
    # the preset is read first; the error that follows is about the next input
    (servo_main, TUNE + ["--params", "sim-sps15", "--plant", "mass=-1"], "--plant"),
    (hil_main, HIL + ["--params", "sim-sps15", "--duration", "1e12"], "--duration"),
    (servo_main, ["compare", "--backend", "inprocess", "--params", "sim-sps15",
                  "--seeds", "100000"], "--seeds"),
])
def test_tune_compare_and_hil_take_preset_names(tmp_path: Path, main, argv: list[str],
                                                culprit: str,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    code, err = _call(main, [*argv, "--out", str(tmp_path / "o")], capsys)
    assert code == 2
    line = _one_error_line(err)
    assert culprit in line and "sim-sps15" not in line


def test_tune_starts_from_the_params_file(tmp_path: Path) -> None:
    import argparse

    from controller.tuning.cli import _start_from_params

    ns = argparse.Namespace(controller="dvmpc2", params="sim-sps15")
    start = _start_from_params(ns)
    assert start["n_moves"] == 6 and start["n_delta"] == 15
    p = _write(tmp_path, "fixed.toml", "[dvmpc1]\nn_delta = 40\nconstrained = true\n")
    from controller.tuning.space import TuningInputError

    with pytest.raises(TuningInputError, match="constrained = True is not tuned"):
        _start_from_params(argparse.Namespace(controller="dvmpc1", params=str(p)))


def test_valid_configs_are_unchanged() -> None:
    """The shipped presets load to the same dataclasses as built in code."""
    cfg = load_config("sim-sps15")
    assert cfg.dvmpc1 == dataclasses.replace(cfg.dvmpc1, n_delta=45)
    assert cfg.smc3.omega == 346.654 and cfg.dvmpc2.d_s2 == 0.00794328234724
    assert load_config("paper") == load_config(None).__class__(
        **{f.name: getattr(load_config(None), f.name)
           for f in dataclasses.fields(load_config(None))})


@pytest.mark.parametrize("argv", [
    ["run", "--out", ""], ["compare", "--out", " "], ["run", "--params", ""],
    ["sweep", "--out", ""], ["tune", "--controller", "smc3", "--out", ""],
    ["tune", "--controller", "smc3", "--history", "\t"], ["run", "--fmu", ""],
])
def test_an_empty_path_option_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                         capsys: pytest.CaptureFixture[str],
                                         argv: list[str]) -> None:
    """``Path("")`` is ``.``: an empty --out wrote into the current folder without a word.
    Every path option of every command goes through ``plant_fmu.fileio.path_arg``."""
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        servo_main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "expected a path" in err and argv[-2] in err
    assert list(tmp_path.iterdir()) == []
