"""Evaluations per second: 1 and 2 worker processes and a two-worker Dask LocalCluster.

Two measurements per back end, on the same work:

* ``map``: a fixed batch of closed-loop evaluations (random points of the
  controller's search space, seed 0, Section 4 trajectory) submitted at once;
* ``tune``: a NOMAD tune of ``--tune-evals`` evaluations (blocks as NOMAD makes them).

Per-evaluation time is measured inside the worker (``eval_s``); evals/s is the wall
rate seen by the caller. Every back end is warmed up first (process start, numba
cache load). Run::

    python benchmarks/bench_tune_evals.py [--controller dvmpc2] [--n 60] [--tune-evals 120]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from controller.tuning.evaluators import DaskEvaluator, InlineEvaluator, PoolEvaluator
from controller.tuning.space import get_space
from controller.tuning.tuner import tune


def tasks_for(controller: str, n: int, trajectory: str) -> list[dict]:
    """``n`` random points of the search space (seed 0) as evaluation tasks."""
    sp = get_space(controller)
    rng = np.random.default_rng(0)
    lb, ub = sp.bounds()
    out = []
    for _ in range(n):
        coords = [rng.uniform(a, b) for a, b in zip(lb, ub, strict=True)]
        out.append({"controller": controller, "params": sp.config_values(sp.decode(coords)),
                    "trajectory": trajectory})
    return out


def stats(name: str, mode: str, eval_s: list[float], n: int, wall: float) -> str:
    e = np.asarray(eval_s) * 1e3
    return (f"{name:<22} {mode:<5} {n:>5} {np.median(e):>10.1f} {np.percentile(e, 99):>10.1f} "
            f"{e.max():>10.1f} {n / wall:>9.2f}")


def bench(name: str, ev, tasks: list[dict], controller: str, tune_evals: int,
          trajectory: str) -> list[str]:
    warm = tasks[: max(2, getattr(ev, "n_workers", 1))]
    list(ev.map_unordered(warm))
    t0 = time.perf_counter()
    res = [r for _, r in ev.map_unordered(tasks)]
    wall = time.perf_counter() - t0
    lines = [stats(name, "map", [r["eval_s"] for r in res], len(res), wall)]
    if tune_evals:
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            tune(controller, max_evals=tune_evals, trajectory=trajectory, evaluator=ev,
                 history_path=Path(d) / "h.jsonl", progress=None, fmu_check=False,
                 compare_paper=False)
            wall = time.perf_counter() - t0
            import json

            recs = [json.loads(x) for x in (Path(d) / "h.jsonl").read_text().splitlines()[1:]]
        lines.append(stats(name, "tune", [r["eval_s"] for r in recs], len(recs), wall))
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="dvmpc2")
    ap.add_argument("--n", type=int, default=60, help="evaluations in the map batch")
    ap.add_argument("--tune-evals", type=int, default=120, help="0 = skip the tune runs")
    ap.add_argument("--trajectory", default="multistep")
    ap.add_argument("--no-dask", action="store_true")
    args = ap.parse_args()
    tasks = tasks_for(args.controller, args.n, args.trajectory)
    print(f"{args.controller}, {args.trajectory}, {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.2f} at the start; per-evaluation time in ms (in the worker), "
          "evals/s = wall rate")
    print(f"{'back end':<22} {'mode':<5} {'evals':>5} {'median':>10} {'p99':>10} {'max':>10} "
          f"{'evals/s':>9}")
    backends = [("inline (this process)", InlineEvaluator()),
                ("1 worker process", PoolEvaluator(1)), ("2 worker processes", PoolEvaluator(2))]
    for name, ev in backends:
        try:
            for line in bench(name, ev, tasks, args.controller, args.tune_evals,
                              args.trajectory):
                print(line, flush=True)
        finally:
            ev.close()
    print(f"load average {os.getloadavg()[0]:.2f} (1 min) after the process back ends")
    if not args.no_dask:
        from distributed import Client, LocalCluster

        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster, Client(cluster) as client:
            for line in bench("LocalCluster 2 workers", DaskEvaluator(client=client), tasks,
                              args.controller, args.tune_evals, args.trajectory):
                print(line, flush=True)


if __name__ == "__main__":
    main()
