"""Tuning and sweeps on a two-worker Dask LocalCluster (processes)."""

from __future__ import annotations

import json
import os

import pytest

distributed = pytest.importorskip("distributed")

from controller.tuning.evaluators import DaskEvaluator, InlineEvaluator  # noqa: E402
from controller.tuning.history import read_history  # noqa: E402
from controller.tuning.sweep import sweep  # noqa: E402
from controller.tuning.tuner import tune  # noqa: E402


@pytest.fixture(scope="module")
def client():
    import dask

    # one retry after a worker death, so the dying-worker test stays short
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                           dashboard_address=None)
        c = distributed.Client(cluster)
        try:
            yield c
        finally:
            c.close()
            cluster.close()


def test_dask_tune_matches_inline(client, tmp_path) -> None:
    common = dict(max_evals=14, trajectory="short", fmu_check=False, compare_paper=False,
                  progress=None)
    ev = DaskEvaluator(client=client)
    assert ev.n_workers == 2
    a = tune("smc3", evaluator=ev, history_path=tmp_path / "dask.jsonl", **common)
    b = tune("smc3", evaluator=InlineEvaluator(), history_path=tmp_path / "inline.jsonl",
             **common)
    ra = read_history(tmp_path / "dask.jsonl")[1]
    rb = read_history(tmp_path / "inline.jsonl")[1]
    assert len(ra) == 14
    assert sorted(json.dumps(r["coords"]) for r in ra) == sorted(
        json.dumps(r["coords"]) for r in rb)
    assert a.tuned == b.tuned
    assert all(r["eval_s"] > 0 for r in ra)
    pids = {r["pid"] for r in ra}
    assert os.getpid() not in pids  # evaluated on the cluster's worker processes
    assert "dask" in a.evaluator


def test_dask_worker_death_is_reported_and_the_rest_finish(client) -> None:
    tasks = [{"controller": "smc3", "trajectory": "short"} for _ in range(3)]
    from controller.tuning.objective import evaluate

    def exit_if_marked(task):  # local: cloudpickle sends it to the workers by value
        if "exit_code" in task:
            os._exit(int(task["exit_code"]))
        return evaluate(task)

    tasks[1] = {**tasks[1], "exit_code": 3}
    ev = DaskEvaluator(client=client, evaluate=exit_if_marked)
    res = dict(ev.map_unordered(tasks))
    assert [res[i]["ok"] for i in range(3)] == [True, False, True]
    assert res[1]["worker_died"] and "Dask worker died" in res[1]["error"]


def test_dask_sweep(client, tmp_path) -> None:
    rows = sweep(["smc3"], [{"mass": 0.95}, {"mass": 3.36}], trajectory="short",
                 evaluator=DaskEvaluator(client=client), out_dir=tmp_path, plots=False)
    assert [r["mass"] for r in rows] == [0.95, 3.36] and all(r["ok"] for r in rows)
    assert rows[0]["itae_s_mm"] != rows[1]["itae_s_mm"]


def test_cli_dask_address(client, tmp_path, capsys) -> None:
    from controller.tuning.cli import main

    code = main(["tune", "--controller", "dvmpc1", "--max-evals", "5", "--trajectory", "short",
                 "--no-fmu-check", "--out", str(tmp_path / "d1.toml"), "--dask",
                 client.scheduler.address])
    cap = capsys.readouterr()
    assert code == 0 and "on dask(" in cap.out
    assert main(["tune", "--controller", "smc3", "--dask", "tcp://127.0.0.1:9",
                 "--dask-timeout", "1", "--out", str(tmp_path / "x.toml")]) == 2
    assert "cannot connect to the Dask scheduler" in capsys.readouterr().err
