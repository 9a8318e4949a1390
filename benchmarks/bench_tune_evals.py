"""Tuning throughput: evaluations per second with 2 worker processes (SMC3, DVMPC2).

Per controller, two measurements per back end on the same work:

* ``map``: a fixed batch of closed-loop evaluations (random points of the
  controller's search space, seed 0, Section 4 trajectory) submitted at once;
* ``tune``: a NOMAD tune of ``--tune-evals`` evaluations (blocks as NOMAD makes them).

Per evaluation, measured inside the worker: ``eval`` (the whole evaluation: building
the plant, controller and sensors, the run, the metrics) and ``loop`` (the compiled
closed loop alone); ``eval - loop`` is the per-evaluation overhead. evals/s is the wall
rate seen by the caller, against issue 12's targets (2 workers: >= 40 for SMC3, >= 25
for DVMPC2). Every back end is warmed up first (process spawn, imports, numba cache
load: once per worker, not per evaluation). Run::

    python benchmarks/bench_tune_evals.py [--controllers smc3,dvmpc2] [--n 60]
        [--tune-evals 120] [--all-backends] [--no-dask]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from controller.tuning.evaluators import DaskEvaluator, InlineEvaluator, PoolEvaluator
from controller.tuning.space import get_space
from controller.tuning.tuner import tune

#: evaluations/s with 2 workers (issue 12)
TARGETS = {"smc3": 40.0, "dvmpc2": 25.0}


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


def stats(name: str, mode: str, res: list[dict], wall: float) -> tuple[str, float]:
    e = np.asarray([r["eval_s"] for r in res]) * 1e3
    loop = np.asarray([r.get("loop_s", np.nan) for r in res], dtype=float) * 1e3
    has_loop = bool(np.any(np.isfinite(loop)))
    loop_med = float(np.nanmedian(loop)) if has_loop else float("nan")
    over_med = float(np.nanmedian(e - loop)) if has_loop else float("nan")
    rate = len(res) / wall
    return (f"{name:<24} {mode:<5} {len(res):>5} {np.median(e):>8.1f} "
            f"{np.percentile(e, 99):>8.1f} {e.max():>8.1f} {loop_med:>8.1f} {over_med:>9.1f} "
            f"{rate:>8.2f}", rate)


def bench(name: str, ev, tasks: list[dict], controller: str, tune_evals: int,
          trajectory: str) -> list[tuple[str, str, float]]:
    warm = tasks[: max(2, getattr(ev, "n_workers", 1))]
    list(ev.map_unordered(warm))
    t0 = time.perf_counter()
    res = [r for _, r in ev.map_unordered(tasks)]
    wall = time.perf_counter() - t0
    line, rate = stats(name, "map", res, wall)
    out = [("map", line, rate)]
    if tune_evals:
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            tune(controller, max_evals=tune_evals, trajectory=trajectory, evaluator=ev,
                 history_path=Path(d) / "h.jsonl", progress=None, fmu_check=False,
                 compare_paper=False)
            wall = time.perf_counter() - t0
            recs = [json.loads(x) for x in (Path(d) / "h.jsonl").read_text().splitlines()[1:]]
        line, rate = stats(name, "tune", recs, wall)
        first = float(recs[0]["t_s"]) if recs else float("nan")
        after = (len(recs) - 1) / (float(recs[-1]["t_s"]) - first) if len(recs) > 1 else 0.0
        line += (f"\n{'':<24} tune: first result after {first:.2f} s (the NOMAD child's "
                 f"start), then {after:.2f} evals/s")
        out.append(("tune", line, rate))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", default="smc3,dvmpc2")
    ap.add_argument("--n", type=int, default=60, help="evaluations in the map batch")
    ap.add_argument("--tune-evals", type=int, default=120, help="0 = skip the tune runs")
    ap.add_argument("--trajectory", default="multistep")
    ap.add_argument("--all-backends", action="store_true",
                    help="also inline, 1 worker and a 2-worker Dask LocalCluster")
    ap.add_argument("--no-dask", action="store_true")
    args = ap.parse_args()
    print(f"{args.trajectory}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} "
          "at the start; per-evaluation times in ms (in the worker), evals/s = wall rate")
    print(f"{'back end':<24} {'mode':<5} {'evals':>5} {'median':>8} {'p99':>8} {'max':>8} "
          f"{'loop':>8} {'overhead':>9} {'evals/s':>8}")
    summary = []
    for controller in args.controllers.split(","):
        tasks = tasks_for(controller, args.n, args.trajectory)
        print(f"-- {controller}")
        backends = [("2 worker processes", lambda: PoolEvaluator(2))]
        if args.all_backends:
            backends = [("inline (this process)", InlineEvaluator),
                        ("1 worker process", lambda: PoolEvaluator(1)), *backends]
        for name, make in backends:
            ev = make()
            try:
                for mode, line, rate in bench(name, ev, tasks, controller, args.tune_evals,
                                              args.trajectory):
                    print(line, flush=True)
                    if name.startswith("2 worker"):
                        summary.append((controller, mode, rate))
            finally:
                ev.close()
        if args.all_backends and not args.no_dask:
            from distributed import Client, LocalCluster

            with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                              dashboard_address=None) as cluster, Client(cluster) as client:
                for _, line, _ in bench("LocalCluster 2 workers", DaskEvaluator(client=client),
                                        tasks, controller, args.tune_evals, args.trajectory):
                    print(line, flush=True)
    print(f"load average {os.getloadavg()[0]:.2f} (1 min) at the end")
    print("2 worker processes against issue 12's targets:")
    for controller, mode, rate in summary:
        target = TARGETS.get(controller)
        verdict = ("" if target is None else
                   f"target >= {target:g}: {'meets' if rate >= target else 'MISSES'}")
        print(f"  {controller:<7s} {mode:<5s} {rate:7.2f} evals/s   {verdict}")


if __name__ == "__main__":
    main()
