"""The ``tune`` command through its argparse hook: output, files and exit codes."""

from __future__ import annotations

import argparse

import pytest

from controller.tuning.cli import add_sweep_parser, add_tune_parser, main

BASE = ["tune", "--controller", "smc3", "--trajectory", "short", "--workers", "0",
        "--no-fmu-check"]


def test_hooks_attach_to_a_host_parser() -> None:
    ap = argparse.ArgumentParser(prog="pneumatic-servo")
    sub = ap.add_subparsers(dest="command", required=True)
    add_tune_parser(sub)
    add_sweep_parser(sub)
    args = ap.parse_args(["tune", "--controller", "dvmpc2"])
    assert args.sps_max == 15.0 and args.max_evals == 500 and callable(args.tuning_func)
    args = ap.parse_args(["sweep", "--grid", "mass=1,2"])
    assert args.grid == ["mass=1,2"] and callable(args.tuning_func)


def test_tune_writes_the_params_file_and_reports(tmp_path, capsys) -> None:
    out = tmp_path / "smc3.toml"
    code = main([*BASE, "--max-evals", "6", "--out", str(out)])
    cap = capsys.readouterr()
    assert code == 0
    assert "6 evaluations" in cap.out and "paper" in cap.out and "meets SPS_max" in cap.out
    assert "[tune smc3] 6/6 evals" in cap.err  # progress line
    assert out.is_file() and (tmp_path / "smc3.history.jsonl").is_file()
    from controller.config import load_config

    assert load_config(out).smc3.omega > 0
    # the same history again without --resume is refused, with --resume it continues
    assert main([*BASE, "--max-evals", "3", "--out", str(out)]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main([*BASE, "--max-evals", "3", "--out", str(out), "--resume"]) == 0
    assert len((tmp_path / "smc3.history.jsonl").read_text().splitlines()) == 1 + 6 + 3


@pytest.mark.parametrize("extra, code, message", [
    (["--bound", "omega=300:100"], 2, "wrong order"),
    (["--bound", "gain=1:2"], 2, "unknown parameter(s) ['gain']"),
    (["--x0", "xi=fast"], 2, "must be a number"),
    (["--plant", "colour=1"], 2, "unknown plant condition"),
    (["--sps-max", "0.01"], 3, "no evaluated point of smc3 met SPS <= 0.01"),
])
def test_bad_input_exit_codes_and_messages(tmp_path, capsys, extra, code, message) -> None:
    assert main([*BASE, "--max-evals", "4", "--out", str(tmp_path / "x.toml"), *extra]) == code
    assert message in capsys.readouterr().err


def test_tune_dvmpc7_writes_its_table_with_the_seven_modes(tmp_path, capsys) -> None:
    out = tmp_path / "dvmpc7.toml"
    code = main(["tune", "--controller", "dvmpc7", "--trajectory", "short", "--workers", "0",
                 "--no-fmu-check", "--max-evals", "4", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    from controller.config import load_config
    from controller.factory import make_controller

    cfg = load_config(out)
    assert cfg.dvmpc7.modes == "seven"
    assert make_controller("dvmpc7", cfg).mode_set.n_modes == 7


def test_tune_dvmpc7_bounds_count_its_seven_modes(tmp_path, capsys) -> None:
    # n_moves <= 5 at N_delta 64 is fine for three modes, not for seven
    code = main(["tune", "--controller", "dvmpc7", "--trajectory", "short", "--workers", "0",
                 "--no-fmu-check", "--max-evals", "4", "--out", str(tmp_path / "x.toml"),
                 "--bound", "n_moves=1:5"])
    err = capsys.readouterr().err
    assert code == 2 and "7 modes" in err and "Euler steps" in err, err
