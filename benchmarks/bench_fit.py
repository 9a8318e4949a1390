"""Wall time of ``pneumatic-plant fit`` on a 60 s identify log, with machine-independent counts.

Usage: ``python benchmarks/bench_fit.py [--repeat N] [--log timeseries.csv]``.
Without ``--log`` it first runs ``pneumatic-hil identify`` on the virtual rig (noise on,
the perturbed truth of tests/data/perturbed_truth.toml, free-running) for 60 s.
Prints the fit's wall time (median/p99/max over the repeats), the residual
evaluations and the simulated communication steps (the work, independent
of the machine), and the time of one residual evaluation measured in the same run.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--log", type=Path)
    args = ap.parse_args()
    from plant_fmu.fit import DEFAULT_FREE, fit, read_log
    from plant_fmu.params import PlantParams

    tmp = Path(tempfile.mkdtemp(prefix="bench_fit_"))
    log_path = args.log
    if log_path is None:
        from hil.cli import main as hil_main

        code = hil_main(["identify", "--rig", "virtual", "--free-run", "--no-realtime",
                         "--params", str(ROOT / "tests/data/perturbed_truth.toml"),
                         "--duration", "60", "--out", str(tmp / "id")])
        if code != 0:
            return code
        log_path = tmp / "id" / "timeseries.csv"
    log = read_log(log_path)
    walls, evals, steps = [], [], []
    for _ in range(args.repeat):
        t = time.perf_counter()
        res = fit([log], PlantParams(), DEFAULT_FREE)
        walls.append(time.perf_counter() - t)
        evals.append(res.evaluations)
        steps.append(res.steps)
    # one residual evaluation alone (the unit of work), same process and machine
    from plant_fmu.fit import Replayer, make_windows

    rep = Replayer([make_windows(log, 0.5, 1.0 - np.exp(-2 * np.pi * 95 * log.ts), 0.6, 1.0e5)])
    prm = PlantParams().vector()
    rep.residuals(prm)
    one = []
    for _ in range(10):
        t = time.perf_counter()
        rep.residuals(prm)
        one.append(time.perf_counter() - t)
    w = np.array(walls)
    print(f"log: {log.n} samples ({log.n * log.ts:.1f} s), {res.windows} windows")
    print(f"fit wall time: median {np.median(w):.1f} s, p99 {np.percentile(w, 99):.1f} s, "
          f"max {w.max():.1f} s over {len(w)} run(s)")
    print(f"work: {int(np.median(evals))} residual evaluations, {int(np.median(steps))} "
          "simulated communication steps (1 ms, each cut at valve events and split in "
          "RK4 sub-steps of 0.25 ms)")
    print(f"one residual evaluation: median {1e3 * np.median(one):.0f} ms, max "
          f"{1e3 * max(one):.0f} ms; fit = {np.median(w) / np.median(one):.0f} evaluations' time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
