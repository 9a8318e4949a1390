"""A tuning history read back on ``--resume`` is validated like input (issue 22, family 2).

Each test tampers with a real history (written by a short tune) and resumes it: a bad
record is skipped with a warning naming the file and line (the good ones are kept and
NOMAD never sees the bad one), a file that is not this problem's history is refused
(exit 2) and left byte for byte as it was.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

import pytest

from controller.tuning.cli import main
from controller.tuning.evaluators import InlineEvaluator
from controller.tuning.history import History, RecordError, read_history, validate_record
from controller.tuning.space import TuningInputError, get_space
from controller.tuning.tuner import tune

QUICK: dict[str, Any] = dict(trajectory="short", fmu_check=False, compare_paper=False,
                             progress=None, max_restarts=0)


@pytest.fixture(scope="module")
def good_history(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("hist") / "good.jsonl"
    tune("smc3", max_evals=6, evaluator=InlineEvaluator(), history_path=p, **QUICK)
    return p


def _copy(good: Path, tmp_path: Path, *extra: dict[str, Any] | str) -> Path:
    p = tmp_path / "h.jsonl"
    shutil.copy(good, p)
    with p.open("a") as fh:
        for e in extra:
            fh.write((e if isinstance(e, str) else json.dumps(e)) + "\n")
    return p


def _record(good: Path, **changes: Any) -> dict[str, Any]:
    rec = dict(read_history(good)[1][1])
    rec.update(changes)
    return {k: v for k, v in rec.items() if v is not _DROP}


_DROP = object()


def _resume(p: Path, lines: list[str], **kw: Any):
    return tune("smc3", max_evals=1, evaluator=InlineEvaluator(), history_path=p,
                resume=True, **{**QUICK, **kw})


def test_a_record_outside_the_bounds_never_becomes_nomads_start(good_history, tmp_path,
                                                                 capsys) -> None:
    # the best feasible record by far, but omega = 2000 rad/s is outside [10, 1000]:
    # handed to NOMAD as its start it segfaulted the NOMAD child on every restart
    bad = _record(good_history, coords=[2000.0, 1.77, -0.28396], itae_s_mm=0.001,
                  sps_per_s=1.0, params={"omega": 2000.0, "xi": 1.77,
                                         "epsilon_mm": float(f"{10 ** -0.28396:.12g}")})
    p = _copy(good_history, tmp_path, bad)
    before = p.read_bytes()
    res = _resume(p, [])
    assert [a.exit for a in res.attempts] == ["finished"]
    assert res.tuned["omega"] != 2000.0 and res.itae_s_mm > 0.001
    err = capsys.readouterr().err
    assert f"{str(p)!r}, line 8" in err and "omega" in err and "skipped" in err
    assert p.read_bytes().startswith(before)  # the line stays; nothing was rewritten


@pytest.mark.parametrize(("changes", "message"), [
    ({"itae_s_mm": "1.0"}, "itae_s_mm = '1.0': expected a number"),
    ({"coords": _DROP}, "no 'coords'"),
    ({"coords": [86.9, "1.77", -0.28]}, "coordinate of xi = '1.77'"),
    ({"coords": [86.9, 1.77, float("nan")]}, "finite"),
    ({"coords": 5}, "expected a list"),
    ({"ok": "yes"}, "ok = 'yes'"),
    ({"ok": True, "sps_per_s": None}, "ok = true with sps_per_s"),
    ({"ok": True, "itae_s_mm": -5.0}, "itae_s_mm = -5"),
    ({"sps_per_s": 10**400}, "1e+400 (a 401-digit integer)"),
    ({"params": {"omega": 999.0, "xi": 1.77, "epsilon_mm": 0.52}}, "params ="),
    ({"params": {"omega": 86.9}}, "params ="),
    ({"kind": "evaluation"}, "kind = 'evaluation'"),
    ({"worker_died": "no"}, "worker_died"),
])
def test_a_bad_record_is_skipped_with_its_line_and_the_good_ones_kept(
        good_history, tmp_path, capsys, changes, message) -> None:
    p = _copy(good_history, tmp_path, _record(good_history, **changes))
    good = len(read_history(good_history)[1])
    h = History(p, read_history(good_history)[0], resume=True, space=get_space("smc3"))
    h.close()
    assert len(h) == good  # every good record kept, the bad one skipped
    err = capsys.readouterr().err
    assert f"{str(p)!r}, line {good + 2}: " in err and message in err, err
    assert "Traceback" not in err and len(err) < 800  # a 300-digit number is not printed


def test_feasibility_is_recomputed_not_read(good_history, tmp_path) -> None:
    forged = _record(good_history, itae_s_mm=0.001, sps_per_s=99.0, feasible=True)
    p = _copy(good_history, tmp_path, forged)
    res = _resume(p, [])
    assert res.sps_per_s <= 15.0 and res.itae_s_mm > 0.001


def test_params_come_from_coords_never_from_the_record(good_history, tmp_path) -> None:
    # a forged params table beside the real coords, on the best record: skipped, so
    # the result never carries omega = 999
    forged = _record(good_history, itae_s_mm=0.001, sps_per_s=1.0,
                     params={"omega": 999.0, "xi": 1.77, "epsilon_mm": 0.52})
    p = _copy(good_history, tmp_path, forged)
    res = _resume(p, [])
    assert res.tuned["omega"] != 999.0 and res.itae_s_mm > 0.001


def test_another_controllers_records_refuse_the_file_naming_the_line(good_history,
                                                                      tmp_path) -> None:
    other = _record(good_history, coords=[4, 32, 0.0269, 2.5, 1.97, -4.71])
    p = _copy(good_history, tmp_path, other)
    before = p.read_bytes()
    with pytest.raises(TuningInputError) as e:
        _resume(p, [])
    msg = str(e.value)
    assert f"{str(p)!r}, line 8" in msg and "another controller's history" in msg
    assert "dvmpc2" in msg and p.read_bytes() == before


def test_validate_record_checks_integers_as_nomad_needs_them() -> None:
    sp = get_space("dvmpc2")
    rec = {"kind": "eval", "coords": [4.5, 32, 0.0269, 2.5, 1.97, -4.71], "ok": False}
    with pytest.raises(RecordError, match="n_moves = 4.5: expected an integer"):
        validate_record(rec, sp, 15.0)
    rec["coords"][0] = 4.0
    out = validate_record(rec, sp, 15.0)
    assert out["params"]["n_moves"] == 4 and out["feasible"] is False
    assert math.isnan(out["itae_s_mm"])


@pytest.mark.parametrize("content", [b"my notes, no newline", b"my notes\n", b"\n",
                                     b'{"kind": "header"}', b"[1, 2]\n",
                                     b'{"kind": "eval", "n": 0}\n'])
@pytest.mark.parametrize("resume", [[], ["--resume"]])
def test_a_file_the_tuner_did_not_write_is_never_overwritten(tmp_path, capsys, content,
                                                              resume) -> None:
    p = tmp_path / "notes.txt"
    p.write_bytes(content)
    code = main(["tune", "--controller", "smc3", "--trajectory", "short", "--max-evals", "2",
                 "--workers", "0", "--no-fmu-check", "--out", str(tmp_path / "r.toml"),
                 "--history", str(p), *resume])
    err = capsys.readouterr().err
    assert code == 2 and p.read_bytes() == content
    assert f"{str(p)!r}, line 1: not a tuning history" in err
    assert not (tmp_path / "r.toml").exists()


def test_a_whole_last_record_without_its_newline_is_kept(good_history, tmp_path) -> None:
    p = tmp_path / "h.jsonl"
    p.write_bytes(good_history.read_bytes().rstrip(b"\n"))  # an editor dropped the newline
    n = len(read_history(good_history)[1])
    assert len(read_history(p)[1]) == n
    _resume(p, [])
    _, recs = read_history(p)
    assert len(recs) == n + 1 and [r["n"] for r in recs] == list(range(n + 1))


def test_a_whole_line_that_is_not_json_refuses_the_file(good_history, tmp_path) -> None:
    # it used to be ignored as a torn line and appended after, so that the next
    # resume failed on it
    p = _copy(good_history, tmp_path, "not json")
    before = p.read_bytes()
    with pytest.raises(TuningInputError, match=r"line 8: not JSON"):
        _resume(p, [])
    assert p.read_bytes() == before


def test_a_second_header_refuses_the_file(good_history, tmp_path) -> None:
    head = good_history.read_text().splitlines()[0]
    p = _copy(good_history, tmp_path, head)
    with pytest.raises(TuningInputError, match=r"line 8: a second header"):
        _resume(p, [])


def test_another_controllers_history_names_both(good_history, tmp_path) -> None:
    p = tmp_path / "h.jsonl"
    shutil.copy(good_history, p)
    with pytest.raises(TuningInputError, match=r"line 1: a 'smc3' history, not 'dvmpc2'"):
        tune("dvmpc2", max_evals=1, evaluator=InlineEvaluator(), history_path=p,
             resume=True, **QUICK)


def test_a_history_of_a_run_stopped_before_its_first_evaluation_is_started_afresh(
        good_history, tmp_path) -> None:
    # only the header: nothing to keep, so no --resume is needed to run again
    p = tmp_path / "h.jsonl"
    p.write_bytes(good_history.read_bytes().splitlines(keepends=True)[0])
    tune("smc3", max_evals=2, evaluator=InlineEvaluator(), history_path=p, **QUICK)
    assert len(read_history(p)[1]) == 2
    with pytest.raises(TuningInputError, match="pass --resume"):  # now it holds some
        tune("smc3", max_evals=2, evaluator=InlineEvaluator(), history_path=p, **QUICK)
