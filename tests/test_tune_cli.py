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


@pytest.mark.parametrize("table", ['[dvmpc7]\nmodes = "SEVEN"\n', "[dvmpc2]\nbudget_steps = 0\n",
                                   "[dvmpc8]\nn_moves = 4\n", "[trajectory]\nn_moves = 4\n",
                                   '[sensors]\nbound = "x"\n'])
@pytest.mark.parametrize("command", ["tune", "sweep"])
def test_tune_and_sweep_refuse_what_run_refuses_in_any_table(tmp_path, capsys, table: str,
                                                             command: str) -> None:
    """Every table of --params is checked, not only the one of the controller run."""
    f = tmp_path / "p.toml"
    f.write_text("[smc3]\nomega = 86.9\n" + table)
    out = tmp_path / "out"
    args = {"tune": [*BASE, "--max-evals", "1", "--out", str(out / "t.toml")],
            "sweep": ["sweep", "--controller", "smc3", "--trajectory", "short", "--workers",
                      "0", "--no-plots", "--grid", "mass=2.14", "--out", str(out)]}[command]
    assert main([*args, "--params", str(f)]) == 2
    err = capsys.readouterr().err
    head = table.splitlines()[0]
    assert str(f) in err and (head.strip("[]") in err), err
    assert not out.exists()  # refused before anything is written


def _start(tmp_path, controller: str, table: str, bound: tuple[str, ...] = ()):
    import argparse

    from controller.tuning.cli import _start_from_params

    f = tmp_path / "p.toml"
    f.write_text(f"[{controller}]\n{table}\n")
    return _start_from_params(argparse.Namespace(params=f, controller=controller,
                                                 bound=list(bound)))


def test_a_tune_start_may_restate_the_tuners_own_settings(tmp_path) -> None:
    from controller.modes import SEVEN_MODES

    assert _start(tmp_path, "dvmpc2", 'modes = "paper-3"\nlambda1 = 0.03') == {"lambda1": 0.03}
    assert _start(tmp_path, "dvmpc2", "budget_steps = 16000") == {}
    rows = [list(r) for r in SEVEN_MODES.valves]
    assert _start(tmp_path, "dvmpc7", f"modes = {rows}") == {}  # "seven", written out


@pytest.mark.parametrize(("controller", "table", "bound", "message"), [
    ("dvmpc2", 'modes = "seven"', (), "modes = 'seven' is not tuned (the tuner uses its "
                                     "default, 'paper-3')"),
    ("dvmpc7", 'modes = "paper-3"', (), "modes = 'paper-3' is not tuned (the tuner keeps it "
                                       "at 'seven')"),
    ("dvmpc7", "budget_steps = 12000", (), "budget_steps = 12000 is not tuned"),
    ("dvmpc7", "n_moves = 5", (), "n_moves = 5 is outside the tuner's search bounds [1, 4] "
                                  "for n_moves, so it cannot be the start; widen them with "
                                  "--bound n_moves=LO:HI"),
    ("dvmpc2", "n_moves = 3", ("n_moves=4:6",), "n_moves = 3 is outside the tuner's search "
                                                "bounds [4, 6]"),
])
def test_a_tune_start_the_tuner_cannot_use_is_refused_naming_the_file(
        tmp_path, controller: str, table: str, bound: tuple[str, ...], message: str) -> None:
    from controller.tuning.space import TuningInputError

    with pytest.raises(TuningInputError) as exc:
        _start(tmp_path, controller, table, bound)
    msg = str(exc.value)
    assert message in msg and str(tmp_path / "p.toml") in msg and f"[{controller}]" in msg, msg


@pytest.mark.parametrize(("text", "message"), [
    ("", "no name"), (",", "no name"), (" , ", "no name"),
    ("dvmpc7,,smc3", "an empty name between commas"), ("smc3,", "an empty name"),
    ("dvmpc7,dvmpc7", "['dvmpc7'] named more than once"),
    ("smc3, dvmpc2,smc3 ", "['smc3'] named more than once"),
    ("DVMPC7", "unknown ['DVMPC7']"), ("dvmpc7;smc3", "unknown ['dvmpc7;smc3']"),
])
def test_sweep_controllers_are_each_named_once(text: str, message: str) -> None:
    from controller.tuning.cli import parse_controllers
    from controller.tuning.space import TuningInputError

    with pytest.raises(TuningInputError) as exc:
        parse_controllers(text)
    assert message in str(exc.value) and repr(text) in str(exc.value)


def test_sweep_controllers_may_be_spaced() -> None:
    from controller.tuning.cli import parse_controllers

    assert parse_controllers(" dvmpc7, smc3") == ["dvmpc7", "smc3"]
