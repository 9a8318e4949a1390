"""tune and sweep replace only files they wrote (issue 22, family 2: files written
over and read back).

A hand-written parameters file given as --out (or as both --params and --out), a JSON
file of one's own where the result's sidecar goes, the history on the sidecar's path,
a table of one's own in the sweep folder: each is refused with exit 2 before anything
runs and left byte for byte as it was; a file the command wrote before is replaced.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from controller.tuning.cli import main

TUNE = ["tune", "--controller", "smc3", "--trajectory", "short", "--max-evals", "2",
        "--workers", "0", "--no-fmu-check"]
SWEEP = ["sweep", "--controller", "smc3", "--grid", "mass=2", "--trajectory", "short",
         "--workers", "0"]
MINE = "[smc3]\nomega = 90.0\n"


def _files(tmp_path: Path) -> dict[str, bytes]:
    return {str(p): p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}


@pytest.mark.parametrize(("case", "message"), [
    ("params-is-out", "--out '{d}/mine.toml' is the same file as --params"),
    ("history-is-out", "--history '{d}/mine.toml' is the same file as --out"),
    ("history-is-sidecar", "--history '{d}/r.json' is the same file as the JSON sidecar"),
    ("foreign-out", "--out '{d}/mine.toml' exists and is not a result of pneumatic-servo "
                    "tune"),
    ("foreign-sidecar", "'{d}/r.json' exists and is not the JSON sidecar"),
    ("json-out", "--out '{d}/r.json': a .json name is its JSON sidecar's"),
])
def test_tune_never_overwrites_a_file_it_did_not_write(tmp_path, capsys, case,
                                                       message) -> None:
    d = str(tmp_path)
    (tmp_path / "mine.toml").write_text(MINE)
    (tmp_path / "r.json").write_text('{"my": "data"}\n')
    args = {"params-is-out": ["--params", f"{d}/mine.toml", "--out", f"{d}/mine.toml",
                              "--history", f"{d}/h.jsonl"],
            "history-is-out": ["--out", f"{d}/mine.toml", "--history", f"{d}/mine.toml"],
            "history-is-sidecar": ["--out", f"{d}/r.toml", "--history", f"{d}/r.json"],
            "foreign-out": ["--out", f"{d}/mine.toml", "--history", f"{d}/h.jsonl"],
            "foreign-sidecar": ["--out", f"{d}/r.toml", "--history", f"{d}/h.jsonl"],
            "json-out": ["--out", f"{d}/r.json", "--history", f"{d}/h.jsonl"]}[case]
    before = _files(tmp_path)
    assert main([*TUNE, *args]) == 2
    assert message.format(d=d) in capsys.readouterr().err
    after = {k: v for k, v in _files(tmp_path).items() if not Path(k).name.startswith(".")}
    assert after == before  # nothing written, nothing replaced (lock files aside)


def test_tune_replaces_its_own_result(tmp_path, capsys) -> None:
    out = ["--out", str(tmp_path / "r.toml")]
    assert main([*TUNE, *out, "--history", str(tmp_path / "a.jsonl")]) == 0
    first = (tmp_path / "r.toml").read_text()
    assert main([*TUNE, *out, "--history", str(tmp_path / "b.jsonl"), "--sps-max", "20"]) == 0
    assert (tmp_path / "r.toml").read_text() != first
    assert "b.jsonl" in (tmp_path / "r.json").read_text()


@pytest.mark.parametrize(("name", "content"), [
    ("results.csv", b"my,own,table\n1,2,3\n"), ("results.partial.csv", b"x\n"),
    ("itae_s_mm.png", b"\x89PNG\r\n\x1a\nnot a figure of ours"),
])
def test_sweep_never_overwrites_a_file_it_did_not_write(tmp_path, capsys, name,
                                                        content) -> None:
    out = tmp_path / "sw"
    out.mkdir()
    (out / name).write_bytes(content)
    assert main([*SWEEP, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{str(out / name)!r} exists and is not a" in err and "sweep" in err
    assert (out / name).read_bytes() == content
    assert main([*SWEEP, "--out", str(out)]) == 2  # refused again, not half-replaced


def test_sweep_replaces_its_own_outputs(tmp_path, capsys) -> None:
    out = ["--out", str(tmp_path / "sw")]
    assert main([*SWEEP, *out]) == 0
    assert main([*SWEEP, *out]) == 0
    assert (tmp_path / "sw" / "results.csv").read_text().startswith("run,controller,")
