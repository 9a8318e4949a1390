"""Issue 22, families 3 and 6 on the plant side: one reader for every parameters file
(build, fit, run refuse the same files alike), one exit status for bad input (2), every
path option through the shared path type, one number formatter, OSErrors without their
``[Errno N]`` prefix and naming the file."""

from __future__ import annotations

import argparse
import errno
import os
import re
from pathlib import Path

import pytest

from plant_fmu.cli import main as plant_main
from plant_fmu.fileio import claim_output_dir, path_arg

#: name -> text of a parameters file every command must refuse
BAD_PARAMS = {
    "misspelt table": "[plnat]\nmass = 3.36\n",
    "rig config": "[device]\nname = 'Dev1'\n[channels]\npa = 'Dev1/ai0'\n",
    "top-level key": "mass = 3.36\n",
    "unknown key": "[plant]\nmsas = 3.36\n",
    "not a table": "plant = 3\n",
    "string number": "[plant]\nmass = '3.36'\n",
    "out of range": "[plant]\nmass = -1.0\n",
    "initial outside the stroke": "[plant]\nstroke = 0.2\n[initial]\ny0 = 0.3\n",
    "unknown initial key": "[initial]\nyy0 = 0.3\n",
}


def _one_line(err: str) -> None:
    assert err.count("\n") == 1 and "Traceback" not in err, err


@pytest.mark.parametrize("case", list(BAD_PARAMS))
def test_build_fit_and_run_refuse_the_same_parameters_files(tmp_path, capsys, case) -> None:
    from controller.cli import main as servo_main

    p = tmp_path / "bad.toml"
    p.write_text(BAD_PARAMS[case])
    fmu = tmp_path / "B.fmu"
    assert plant_main(["build", "--params", str(p), "--out", str(fmu)]) == 2
    err = capsys.readouterr().err
    _one_line(err)
    assert "bad.toml" in err, err
    assert not fmu.exists() and sorted(q.name for q in tmp_path.iterdir()) == ["bad.toml"]
    log = tmp_path / "log.csv"
    log.write_text("t,y,pa,pb,v1,v2,v3,v4\n0.000,0.3,1e5,1e5,1,0,0,1\n")
    assert plant_main(["fit", str(log), "--params", str(p), "--out",
                       str(tmp_path / "fit" / "fitted.toml")]) == 2
    err_fit = capsys.readouterr().err
    _one_line(err_fit)
    assert "bad.toml" in err_fit, err_fit
    assert servo_main(["run", "--controller", "smc3", "--backend", "inprocess", "--params",
                       str(p), "--out", str(tmp_path / "run")]) == 2
    err_run = capsys.readouterr().err
    _one_line(err_run)
    # one reader: the same refusal after the command's own prefix
    tail = err.split("bad.toml'", 1)[1]
    assert err_fit.split("bad.toml'", 1)[1] == tail
    assert err_run.split("bad.toml'", 1)[1] == tail


@pytest.mark.parametrize("argv", [
    ["build", "--params", "missing.toml", "--out", "x.fmu"],
    ["demo", "--fmu", "missing.txt", "--out", "o"],
    ["demo", "--fmu", "a_folder", "--out", "o"],
])
def test_build_and_demo_bad_input_exits_2(tmp_path, monkeypatch, capsys, argv) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a_folder").mkdir()
    assert plant_main(argv) == 2
    err = capsys.readouterr().err
    _one_line(err)
    assert "[Errno" not in err, err


#: every path option of every pneumatic-plant command, with the rest of a valid argv
PLANT_PATH_OPTIONS = [
    ["build", "--out", "{}"],
    ["build", "--params", "{}"],
    ["demo", "--fmu", "{}"],
    ["demo", "--out", "{}"],
    ["fit", "{}"],
    ["fit", "log.csv", "--params", "{}"],
    ["fit", "log.csv", "--validate", "{}"],
    ["fit", "log.csv", "--out", "{}"],
]


@pytest.mark.parametrize("argv", PLANT_PATH_OPTIONS)
@pytest.mark.parametrize("value", ["", "  "])
def test_an_empty_path_is_refused_by_every_plant_option(tmp_path, monkeypatch, capsys, argv,
                                                        value) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        plant_main([a.replace("{}", value) for a in argv])
    assert exc.value.code == 2
    assert "expected a path" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []  # nothing built or written in the current folder


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


#: option strings (or positional dests) that name a file or a folder
PATH_NAMES = {"--out", "--params", "--fmu", "--history", "--validate", "--rig-config",
              "--config", "--log", "logs", "--resume-from"}


def _path_actions(parser: argparse.ArgumentParser):
    for name, sub in _subparsers(parser).items():
        for action in sub._actions:
            names = set(action.option_strings) or {action.dest}
            if names & PATH_NAMES or isinstance(action.default, Path):
                yield name, "/".join(sorted(names)), action


def test_every_path_option_of_the_plant_and_servo_clis_uses_path_arg() -> None:
    import plant_fmu.cli as pc
    from controller.cli import _parser as servo_parser

    parsers = {"pneumatic-servo": servo_parser()}
    captured: dict[str, argparse.ArgumentParser] = {}
    real = argparse.ArgumentParser.parse_args

    def grab(self, args=None, namespace=None):  # the plant CLI builds its parser in main
        captured["p"] = self
        raise SystemExit(0)

    argparse.ArgumentParser.parse_args = grab  # type: ignore[method-assign]
    try:
        with pytest.raises(SystemExit):
            pc.main(["build"])
    finally:
        argparse.ArgumentParser.parse_args = real  # type: ignore[method-assign]
    parsers["pneumatic-plant"] = captured["p"]
    seen = []
    for prog, parser in parsers.items():
        for cmd, names, action in _path_actions(parser):
            if prog == "pneumatic-servo" and cmd in ("tune", "sweep"):
                continue  # controller/tuning/cli.py: its owner's (reported)
            seen.append(f"{prog} {cmd} {names}")
            assert action.type is path_arg, f"{prog} {cmd} {names}: type {action.type}"
    assert "pneumatic-plant build --out" in seen and "pneumatic-plant fit logs" in seen


def test_a_300_digit_number_is_shown_short(tmp_path, capsys) -> None:
    p = tmp_path / "big.toml"
    p.write_text("[plant]\nmass = 1" + "0" * 300 + "\n")
    assert plant_main(["build", "--params", str(p), "--out", str(tmp_path / "x.fmu")]) == 2
    err = capsys.readouterr().err
    _one_line(err)
    assert not re.search(r"\d{20}", err), err
    assert re.search(r"mass = 1(\.0+)?e\+300", err), err
    assert "big.toml" in err and "[plant]" in err, err
    from plant_fmu.checks import Range, check_value

    with pytest.raises(ValueError, match=r"k = 1\.00000e\+300: expected an integer") as exc:
        check_value("w", "k", 10**300, int, rng=Range(0, 10))
    assert len(str(exc.value)) < 100


def test_fit_names_a_busy_folder_without_an_errno_prefix(tmp_path, capsys) -> None:
    log = tmp_path / "log.csv"
    rows = ["t,y,pa,pb,v1,v2,v3,v4"] + [f"{k * 1e-3:.6f},0.3,1e5,1e5,{k // 100 % 2},0,0,"
                                        f"{k // 100 % 2}" for k in range(3000)]
    log.write_text("\n".join(rows) + "\n")
    out = tmp_path / "res" / "fitted.toml"
    claim = claim_output_dir(out.parent)  # another run holds the folder
    try:
        assert plant_main(["fit", str(log), "--out", str(out), "--no-plots",
                           "--free", "c_fill", "--sensor-filter-hz", "0"]) == 2
    finally:
        claim.release()
    err = capsys.readouterr().err
    _one_line(err)
    assert "[Errno" not in err and "in use by another run" in err, err


def test_a_full_disk_names_the_file(tmp_path, monkeypatch) -> None:
    from plant_fmu import fileio

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(fileio.os, "fsync", full)
    dest = tmp_path / "fitted.toml"
    with pytest.raises(OSError) as exc:
        fileio.atomic_write_text(dest, "x = 1\n")
    assert exc.value.filename == str(dest)
    text = fileio.error_text(exc.value)
    assert str(dest) in text and "No space left" in text and "[Errno" not in text, text
    assert list(tmp_path.iterdir()) == []


def test_a_shorter_stroke_runs_or_is_refused_naming_the_file(tmp_path, capsys) -> None:
    """A [plant] stroke of 0.25 m was refused with "InitialState.y0 = 0.3: ..." (the
    plant's own default start, naming no file or table) even with a trajectory inside
    it; a default trajectory outside it was refused without naming the file."""
    from controller.cli import main as servo_main

    p = tmp_path / "short.toml"
    p.write_text("[plant]\nstroke = 0.2\n")
    assert servo_main(["run", "--controller", "smc3", "--backend", "inprocess", "--params",
                       str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    _one_line(err)
    assert "short.toml" in err and "[plant]" in err and "stroke 0.2 m" in err, err
    assert "--trajectory" in err, err
    assert not (tmp_path / "o").exists()
    p.write_text("[plant]\nstroke = 0.25\n[trajectory]\nkind = 'multistep'\ny_start = 0.05\n"
                 "steps_mm = [100.0]\n")
    assert servo_main(["run", "--controller", "smc3", "--backend", "inprocess", "--params",
                       str(p), "--out", str(tmp_path / "o")]) == 0
