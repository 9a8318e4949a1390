"""Wall time of a DVMPC2 tune and a DVMPC7 tune of the same budget, on this machine.

Issue 9's target: a ``dvmpc7`` tune of <= 500 evaluations takes at most 2x the
``dvmpc2`` tune's wall time. Both tunes run in this one process, one after the other,
with the same NOMAD seed, trajectory, SPS_max and evaluator (a pool of ``--workers``
processes, warmed up first: process start and the numba cache load are not timed),
each as ``pneumatic-servo tune --controller C --sps-max 15 --max-evals N --seed S``
does (minus the FMU re-run of the best point). The ratio is printed beside the times,
so it survives a faster or slower machine; run it in a quiet minute (the load average
is printed before and after). Run::

    python benchmarks/bench_tune_wall.py [--max-evals 500] [--seed 0] [--workers 2]

NOMAD may stop before the budget (its mesh converged): the evaluation counts are
printed, and the per-evaluation ratio beside the wall-time ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from controller.tuning.evaluators import PoolEvaluator
from controller.tuning.tuner import tune

CONTROLLERS = ("dvmpc2", "dvmpc7")


def one_tune(controller: str, ev: object, args: argparse.Namespace) -> dict[str, float]:
    """One tune; wall time (s), evaluations, per-evaluation times (ms), result."""
    with tempfile.TemporaryDirectory() as d:
        hist = Path(d) / "h.jsonl"
        t0 = time.perf_counter()
        res = tune(controller, sps_max=args.sps_max, max_evals=args.max_evals, seed=args.seed,
                   trajectory=args.trajectory, evaluator=ev, history_path=hist,
                   progress=None, fmu_check=False, compare_paper=False)
        wall = time.perf_counter() - t0
        recs = [json.loads(x) for x in hist.read_text().splitlines()[1:]]
    e = np.asarray([r["eval_s"] for r in recs if "eval_s" in r]) * 1e3
    return {"wall": wall, "evals": float(res.evaluations), "itae": res.itae_s_mm,
            "sps": res.sps_per_s, "median_ms": float(np.median(e)) if e.size else np.nan,
            "p99_ms": float(np.percentile(e, 99)) if e.size else np.nan,
            "max_ms": float(e.max()) if e.size else np.nan}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-evals", type=int, default=500,
                    help="evaluation budget of each tune (default 500)")
    ap.add_argument("--seed", type=int, default=0, help="NOMAD seed of both tunes")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                    help="worker processes (default: all cores)")
    ap.add_argument("--sps-max", type=float, default=15.0)
    ap.add_argument("--trajectory", default="multistep")
    ap.add_argument("--dvmpc7-first", action="store_true",
                    help="run the DVMPC7 tune first (to see an order effect)")
    args = ap.parse_args()
    if args.max_evals < 1 or args.workers < 1:
        ap.error("--max-evals and --workers must be >= 1")
    order = CONTROLLERS[::-1] if args.dvmpc7_first else CONTROLLERS
    print(f"tunes of {args.max_evals} evaluations, seed {args.seed}, SPS_max {args.sps_max:g}, "
          f"{args.trajectory}, pool({args.workers}) on {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.2f} at the start")
    ev = PoolEvaluator(args.workers)
    try:
        list(ev.map_unordered([{"controller": c, "params": {}, "trajectory": "short"}
                               for c in CONTROLLERS for _ in range(args.workers)]))
        out = {c: one_tune(c, ev, args) for c in order}
    finally:
        ev.close()
    print(f"{'controller':<10} {'wall s':>8} {'evals':>6} {'evals/s':>8} {'eval median ms':>15} "
          f"{'p99 ms':>8} {'max ms':>8} {'ITAE s mm':>10} {'SPS 1/s':>8}")
    for c in CONTROLLERS:
        r = out[c]
        print(f"{c:<10} {r['wall']:>8.1f} {int(r['evals']):>6d} {r['evals'] / r['wall']:>8.2f} "
              f"{r['median_ms']:>15.1f} {r['p99_ms']:>8.1f} {r['max_ms']:>8.1f} "
              f"{r['itae']:>10.3f} {r['sps']:>8.3f}")
    a, b = out["dvmpc7"], out["dvmpc2"]
    per_eval = (a["wall"] / a["evals"]) / (b["wall"] / b["evals"])
    print(f"dvmpc7 / dvmpc2 wall time: {a['wall'] / b['wall']:.2f}x (target <= 2x); per "
          f"evaluation: {per_eval:.2f}x")
    print(f"load average {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
