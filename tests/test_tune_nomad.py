"""NOMAD tuning end to end on short runs: budget, integers, bounds, crash safety, resume.

Every tune here uses the 1 s ``short`` trajectory and a few dozen evaluations.
"""

from __future__ import annotations

import functools
import json
import os
import signal
from pathlib import Path
from typing import Any

import pytest

from controller.tuning.evaluators import InlineEvaluator, PoolEvaluator
from controller.tuning.history import read_history
from controller.tuning.nomad_child import child_main
from controller.tuning.objective import evaluate
from controller.tuning.space import TuningInputError, get_space
from controller.tuning.tuner import NoFeasiblePointError, OptimizerCrashError, tune


# Faults are injected from here, through the tuner's and the evaluators' own seams
# (the NOMAD process's target, the evaluation callable): production code has no
# test-only arguments or task keys. These are module-level so that the spawned
# processes can import them.
class _SegfaultBeforeBlock:
    """A connection that kills its process with SIGSEGV before sending block ``at``
    (0-based) to the tuner, as a native NOMAD crash would."""

    def __init__(self, conn: Any, at: int) -> None:
        self._conn, self._at, self._blocks = conn, at, 0

    def send_bytes(self, data: bytes) -> None:
        if json.loads(data)["type"] == "block":
            if self._blocks == self._at:
                os.kill(os.getpid(), signal.SIGSEGV)
            self._blocks += 1
        self._conn.send_bytes(data)

    def recv_bytes(self) -> bytes:
        return self._conn.recv_bytes()

    def close(self) -> None:
        self._conn.close()


def crashing_nomad(conn: Any, spec_json: str, plan: tuple[int | None, ...]) -> None:
    """The NOMAD child, crashing at block ``plan[attempt]`` of each attempt."""
    a = json.loads(spec_json)["attempt"]
    at = plan[a] if a < len(plan) else None
    child_main(conn if at is None else _SegfaultBeforeBlock(conn, at), spec_json)


def exit_if_marked(task: dict[str, Any]) -> dict[str, Any]:
    """Evaluate, but end the worker with ``os._exit`` for a task carrying ``exit_code``."""
    if "exit_code" in task:
        os._exit(int(task["exit_code"]))
    return evaluate(task)


def exit_at_call(task: dict[str, Any], n: int, folder: str) -> dict[str, Any]:
    """Evaluate, but the ``n``-th call (0-based, over all workers) ends its worker with
    ``os._exit(3)``, and so does every later call with that same task (its retry)."""
    key = json.dumps(task, sort_keys=True)
    doomed = Path(folder) / "doomed.json"
    if doomed.exists() and doomed.read_text() == key:
        os._exit(3)
    i = 0
    while True:  # the first free ticket: O_EXCL makes the count race-free
        try:
            os.close(os.open(Path(folder) / f"call-{i}", os.O_CREAT | os.O_EXCL))
            break
        except FileExistsError:
            i += 1
    if i == n:
        doomed.write_text(key)
        os._exit(3)
    return evaluate(task)

QUICK = dict(trajectory="short", fmu_check=False, compare_paper=False, progress=None)


def _tune(tmp_path, controller="smc3", name="h.jsonl", **kw):
    args = {**QUICK, "evaluator": InlineEvaluator(), "history_path": tmp_path / name, **kw}
    return tune(controller, **args)


def test_budget_bounds_and_integers_dvmpc2(tmp_path) -> None:
    res = _tune(tmp_path, "dvmpc2", max_evals=20, out=tmp_path / "d2.toml")
    header, recs = read_history(tmp_path / "h.jsonl")
    assert header["controller"] == "dvmpc2" and header["sps_max_per_s"] == 15.0
    assert res.evaluations == len(recs) == 20
    sp = get_space("dvmpc2")
    keys = {json.dumps(r["coords"]) for r in recs}
    assert len(keys) == 20  # no point simulated twice
    for r in recs:
        sp.check(r["params"])  # inside the bounds
        assert type(r["params"]["n_moves"]) is int and type(r["params"]["n_delta"]) is int
    # the first evaluation is the paper's point; the result is the best feasible one
    assert recs[0]["params"] == sp.paper_point()
    feas = [r for r in recs if r["feasible"]]
    assert res.itae_s_mm == min(r["itae_s_mm"] for r in feas)
    assert res.sps_per_s <= 15.0
    assert all(r["feasible"] == (r["sps_per_s"] <= 15.0) for r in recs)


def test_result_file_is_read_by_run_params(tmp_path) -> None:
    from controller.config import load_config

    res = _tune(tmp_path, "dvmpc2", max_evals=8, out=tmp_path / "d2.toml")
    cfg = load_config(tmp_path / "d2.toml")
    for k, v in res.tuned.items():
        assert getattr(cfg.dvmpc2, k) == v
    assert cfg.trajectory.steps_mm == (200.0, -200.0) and cfg.trajectory.step_period == 0.5
    side = json.loads((tmp_path / "d2.json").read_text())
    assert side["evaluations"] == 8 and side["tuned"] == res.tuned


def test_fmu_rerun_of_the_best_point(tmp_path) -> None:
    res = tune("smc3", max_evals=6, trajectory="short", evaluator=InlineEvaluator(),
               history_path=tmp_path / "h.jsonl", progress=None)
    # the FMU and the in-process core run the same numbers
    assert res.fmu_itae_s_mm == pytest.approx(res.itae_s_mm, rel=1e-9)
    assert res.fmu_sps_per_s == res.sps_per_s
    assert res.paper_itae_s_mm > 0 and res.paper_fmu_itae_s_mm == pytest.approx(
        res.paper_itae_s_mm, rel=1e-9)


def test_injected_segfault_loses_nothing_and_recomputes_nothing(tmp_path) -> None:
    lines: list[str] = []
    res = _tune(tmp_path, max_evals=30, progress=lines.append,
                nomad_target=functools.partial(crashing_nomad, plan=(3,)))
    _, recs = read_history(tmp_path / "h.jsonl")
    assert len(res.attempts) == 2
    assert "SIGSEGV" in res.attempts[0].exit and res.attempts[1].exit == "finished"
    n0 = res.attempts[0].evaluations  # the first 3 blocks, all kept
    assert 3 <= n0 < 30
    assert [r["attempt"] for r in recs] == [0] * n0 + [1] * (30 - n0)
    assert len(recs) == res.evaluations == 30
    assert len({json.dumps(r["coords"]) for r in recs}) == 30  # nothing simulated twice
    # the restart began at the best feasible point so far, answered from the history
    best_before = min((r for r in recs[:n0] if r["feasible"]), key=lambda r: r["itae_s_mm"])
    assert res.attempts[1].start == best_before["params"]
    assert res.attempts[1].answered_from_history >= 1
    assert any("SIGSEGV" in s for s in lines) and any("restarting" in s for s in lines)


def test_repeated_crashes_give_up_with_the_history_kept(tmp_path) -> None:
    with pytest.raises(OptimizerCrashError, match="crashed 2 times.*--resume"):
        _tune(tmp_path, max_evals=30, max_restarts=1,
              nomad_target=functools.partial(crashing_nomad, plan=(2, 2)))
    _, recs = read_history(tmp_path / "h.jsonl")
    att = [r["attempt"] for r in recs]
    assert att.count(0) > 0 and att.count(1) > 0 and len(recs) < 30


def test_resume_continues_without_recomputing(tmp_path) -> None:
    _tune(tmp_path, max_evals=10)
    res = _tune(tmp_path, max_evals=10, resume=True)
    _, recs = read_history(tmp_path / "h.jsonl")
    assert len(recs) == 20 and res.history_evaluations == 20
    assert len({json.dumps(r["coords"]) for r in recs}) == 20
    assert res.attempts[0].answered_from_history >= 1
    with pytest.raises(TuningInputError, match="exists: pass --resume"):
        _tune(tmp_path, max_evals=5)
    with pytest.raises(TuningInputError, match="another problem.*sps_max"):
        _tune(tmp_path, max_evals=5, resume=True, sps_max=10.0)


def test_unreachable_sps_bound_is_reported_and_evaluations_kept(tmp_path) -> None:
    with pytest.raises(NoFeasiblePointError, match=r"SPS <= 0.01 1/s.*lowest SPS seen was"):
        _tune(tmp_path, max_evals=8, sps_max=0.01)
    _, recs = read_history(tmp_path / "h.jsonl")
    assert len(recs) == 8 and not any(r["feasible"] for r in recs)


@pytest.mark.parametrize("kw, match", [
    (dict(sps_max=0.0), "sps-max"),
    (dict(sps_max=float("nan")), "sps-max"),
    (dict(max_evals=0), "max-evals"),
    (dict(bounds={"omega": (300.0, 100.0)}), "not below"),
    (dict(bounds={"gain": (1.0, 2.0)}), "unknown parameter.*gain"),
    (dict(x0={"omega": 2000.0}), "outside the tuner.s search bounds"),
    (dict(plant={"colour": 1.0}), "unknown plant condition"),
    (dict(trajectory="zigzag"), "trajectory"),
])
def test_bad_input_is_refused_before_evaluating(tmp_path, kw, match) -> None:
    with pytest.raises(TuningInputError, match=match):
        _tune(tmp_path, **{"max_evals": 5, **kw})
    assert not (tmp_path / "h.jsonl").exists() or len(read_history(tmp_path / "h.jsonl")[1]) == 0


def test_same_seed_same_points_on_one_or_two_worker_processes(tmp_path) -> None:
    a = _tune(tmp_path, "dvmpc2", name="a.jsonl", max_evals=16)
    ev = PoolEvaluator(2)
    try:
        b = _tune(tmp_path, "dvmpc2", name="b.jsonl", max_evals=16, evaluator=ev)
    finally:
        ev.close()
    ka = sorted(json.dumps(r["coords"]) for r in read_history(tmp_path / "a.jsonl")[1])
    kb = sorted(json.dumps(r["coords"]) for r in read_history(tmp_path / "b.jsonl")[1])
    assert ka == kb
    assert a.tuned == b.tuned and a.itae_s_mm == b.itae_s_mm


def test_a_dying_worker_fails_only_its_point() -> None:
    tasks = [{"controller": "smc3", "trajectory": "short"} for _ in range(4)]
    tasks[2] = {**tasks[2], "exit_code": 7}
    ev = PoolEvaluator(2, evaluate=exit_if_marked)
    try:
        res = dict(ev.map_unordered(tasks))
        again = dict(ev.map_unordered(tasks[:1]))  # the pool works after the death
    finally:
        ev.close()
    assert sorted(res) == [0, 1, 2, 3]
    assert [res[i]["ok"] for i in range(4)] == [True, True, False, True]
    assert res[2]["worker_died"] and "died" in res[2]["error"]
    assert res[0]["itae_s_mm"] == res[1]["itae_s_mm"] == again[0]["itae_s_mm"]


def test_a_worker_dying_during_a_tune_is_reported_and_the_tune_goes_on(tmp_path) -> None:
    lines: list[str] = []
    (tmp_path / "calls").mkdir()
    ev = PoolEvaluator(2, evaluate=functools.partial(exit_at_call, n=3,
                                                     folder=str(tmp_path / "calls")))
    try:
        res = _tune(tmp_path, max_evals=14, evaluator=ev, progress=lines.append)
    finally:
        ev.close()
    _, recs = read_history(tmp_path / "h.jsonl")
    died = [r for r in recs if r.get("worker_died")]
    assert len(recs) == 14 and len(died) == 1 and not died[0]["ok"]
    assert sum(r["ok"] for r in recs) == 13  # every other evaluation finished and is kept
    assert any("worker process died" in s for s in lines)
    assert res.evaluations == 14


def test_no_test_hook_in_the_production_signatures() -> None:
    import inspect

    import controller.tuning.evaluators as evs
    import controller.tuning.tuner as tuner

    for fn in (tune, tuner._tune_claimed, evaluate, child_main, evs.PoolEvaluator,
               evs.DaskEvaluator, evs.InlineEvaluator):
        assert not [n for n in inspect.signature(fn).parameters if n.startswith("_test")]
    # a task key no longer ends a worker: it is an ordinary (ignored) key
    assert evaluate({"controller": "smc3", "trajectory": "short", "_test_exit": 3})["ok"]


def test_a_torn_last_history_line_is_ignored(tmp_path) -> None:
    _tune(tmp_path, max_evals=4)
    p = tmp_path / "h.jsonl"
    p.write_text(p.read_text() + '{"kind": "eval", "n": 4, "coo')
    _, recs = read_history(p)
    assert len(recs) == 4
    _tune(tmp_path, max_evals=3, resume=True)  # appends after the last whole line
    _, recs = read_history(p)
    assert len(recs) == 7 and [r["n"] for r in recs] == list(range(7))


def bad_first_start(conn: Any, spec_json: str) -> None:
    """The NOMAD child, given a start outside the bounds on its first attempt."""
    spec = json.loads(spec_json)
    if spec["attempt"] == 0:
        spec["x0"][0] = 2000.0  # omega above its 1000 rad/s bound
    child_main(conn, json.dumps(spec))


def test_a_real_nomad_segfault_on_a_bad_start_is_survived(tmp_path) -> None:
    """PyNomad 4.6.0 segfaults on a starting point outside the bounds; the tuner never
    sends one (its start is checked, test_tune_history_readback), so the NOMAD child
    is given one behind the tuner's back: the restart (random point, no history yet)
    finishes the job."""
    res = _tune(tmp_path, max_evals=12, nomad_target=bad_first_start)
    assert "SIGSEGV" in res.attempts[0].exit and res.attempts[0].evaluations == 0
    assert res.attempts[1].exit == "finished" and res.evaluations == 12
    assert get_space("smc3").spec("omega").contains(res.attempts[1].start["omega"])


def test_start_on_a_bound_is_accepted(tmp_path) -> None:
    res = _tune(tmp_path, "dvmpc2", max_evals=3,
                x0={"n_moves": 6, "d_s2": 1.0e-2, "v_threshold_mm2": 1.0})
    assert res.attempts[0].exit == "finished"
    assert res.attempts[0].start["n_moves"] == 6


def test_tuning_conditions_are_written_for_run(tmp_path) -> None:
    from controller.config import load_config

    _tune(tmp_path, "dvmpc2", max_evals=3, out=tmp_path / "c.toml",
          plant={"mass": 3.36, "friction_scale": 1.5, "noise_seed": 2})
    cfg = load_config(tmp_path / "c.toml")
    assert cfg.plant.mass == 3.36 and cfg.plant.friction.f_coulomb_pos == pytest.approx(121.5)
    assert cfg.sensors.seed == 2 and cfg.sensors.pressure_noise_pa == 1000.0
    assert cfg.sensors.filter_pressures
    assert cfg.model.mass == 2.14  # the controller's model is not the tuning plant


def test_nomad_and_the_history_agree_on_the_best_point(tmp_path) -> None:
    # DVMPC1 is a one-variable integer problem: with NOMAD's default directions
    # PyNomad 4.6.0 segfaults when its mesh converges (this run did, 4 times)
    res = _tune(tmp_path, "dvmpc1", max_evals=200)
    assert len(res.attempts) == 1 and res.attempts[0].exit == "finished"
    assert res.evaluations < 200  # MADS converged on its own
    assert res.attempts[-1].nomad_best == res.tuned


def test_a_point_whose_worker_died_is_not_answered_from_the_history(tmp_path) -> None:
    from controller.tuning.history import History

    h = History(tmp_path / "h.jsonl", {"controller": "smc3"})
    h.append({"coords": [1.0, 2.0], "ok": False, "worker_died": True, "error": "died"})
    h.append({"coords": [3.0, 4.0], "ok": False, "error": "simulation failed"})
    assert h.lookup([1.0, 2.0]) is None  # transient: try it again
    assert h.lookup([3.0, 4.0]) is not None  # a real failure of the point is kept
    assert len(h) == 2
    again = History(tmp_path / "h.jsonl", {"controller": "smc3"}, resume=True)
    assert again.lookup([1.0, 2.0]) is None and len(again) == 2
