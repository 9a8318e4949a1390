"""Robustness sweeps: fixed controller parameters over plant conditions (``sweep``).

The paper's robustness study changes the total mass (0.95, 2.14, 3.36 kg) with
the controllers' model kept at 2.14 kg; a sweep generalises it to a grid or a
random sample over any of

* ``mass`` (kg), ``p_supply`` (Pa absolute) or any other flat plant parameter
  (:data:`plant_fmu.params.PARAMETER_INFO`),
* ``friction_scale`` (-): factor on every friction force and viscous coefficient,
* ``valve_delay_scale`` (-): factor on both valve delays,
* ``noise_seed``: sensor-noise seed (testbed sensors: 1 kPa pressure noise and the
  95 Hz filter), crossed with the rest by ``noise_seeds``,

for one or more controllers. The controllers' prediction model and parameters stay
fixed. Every run is an evaluation task of :mod:`controller.tuning.objective`, so
sweeps run inline, on a process pool or on Dask like tuning does. Results go to a
CSV table and to one figure per metric with one panel per swept factor.

Outputs: the folder is checked and held before the first run
(:func:`controller.outputs.claim_dir`; a second sweep into it is refused). Rows are
streamed to ``results.partial.csv`` as runs finish, so an interrupted sweep keeps
them; ``results.csv`` and the figures are then written atomically, so a killed sweep
leaves the previous ``results.csv`` whole. A value that is not a finite number (the
metrics of a failed run) is an empty CSV field (:data:`controller.outputs.NA`), and
the row's ``error`` says why.
"""

from __future__ import annotations

import csv
import itertools
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..outputs import atomic_open, claim_dir, csv_field, writing
from .objective import check_conditions, check_tasks
from .owned import check_replaceable
from .space import CONTROLLERS, TuningInputError, number_text, parse_bound

#: Metric columns of the results table (paper units) and their axis labels.
METRICS: dict[str, str] = {"itae_s_mm": "ITAE (s mm)", "rmse_mm": "RMSE (mm)",
                           "os_mm": "OS (mm)", "sse_mm": "SSE (mm)", "sps_per_s": "SPS (1/s)"}

#: Most levels of one --grid factor (the product over factors is bounded by the
#: sample budget of ``controller.references.MAX_TOTAL_SAMPLES`` in the CLI).
MAX_LEVELS = 10_000

#: The paper's total masses (kg): nominal, +57 %, -56 %.
PAPER_MASSES = (0.95, 2.14, 3.36)


def parse_levels(text: str) -> tuple[str, list[float]]:
    """``NAME=V1,V2,...`` or ``NAME=LO:HI:N`` (N levels, linear) -> ``(name, levels)``."""
    name, sep, rest = text.partition("=")
    name = name.strip()
    if not sep or not name or not rest:
        raise TuningInputError(f"--grid {text!r}: expected NAME=V1,V2,... or NAME=LO:HI:N")
    try:
        if ":" in rest:
            lo_s, hi_s, n_s = rest.split(":")
            lo, hi, n = float(lo_s), float(hi_s), int(n_s)
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise TuningInputError(f"--grid {text!r}: LO and HI must be finite numbers")
            if n > MAX_LEVELS:
                raise TuningInputError(f"--grid {text!r}: N = {n}; expected at most "
                                       f"{MAX_LEVELS} levels per factor (each level is a "
                                       "run per controller and per other level)")
            if not lo < hi:
                raise TuningInputError(f"--grid {text!r}: bounds in the wrong order (LO = "
                                       f"{lo!r} is not below HI = {hi!r})")
            if n < 2:
                raise TuningInputError(f"--grid {text!r}: N must be >= 2")
            return name, [float(v) for v in np.linspace(lo, hi, n)]
        values = [float(v) for v in rest.split(",")]
        if len(values) > MAX_LEVELS or not all(math.isfinite(v) for v in values):
            raise TuningInputError(f"--grid {text!r}: expected at most {MAX_LEVELS} finite "
                                   "numbers")
        return name, values
    except ValueError as exc:
        if isinstance(exc, TuningInputError):
            raise
        raise TuningInputError(f"--grid {text!r}: expected numbers ({exc})") from None


def parse_range(text: str) -> tuple[str, tuple[float, float]]:
    """``NAME=LO:HI`` -> ``(name, (lo, hi))`` for random sampling."""
    return parse_bound(text, "--range", "mass=0.95:3.36")


def grid_points(levels: Mapping[str, Sequence[float]]) -> list[dict[str, float]]:
    """Full factorial design over ``levels`` (first factor varies slowest)."""
    check_conditions(levels)
    names = list(levels)
    return [dict(zip(names, combo, strict=True))
            for combo in itertools.product(*(levels[n] for n in names))]


def random_points(ranges: Mapping[str, tuple[float, float]], n: int,
                  seed: int = 0) -> list[dict[str, float]]:
    """``n`` points uniform in ``ranges`` (``noise_seed`` drawn as an integer)."""
    check_conditions(ranges)
    if n < 1:
        raise TuningInputError(f"--random {n!r}: expected an integer >= 1")
    rng = np.random.default_rng(seed)
    pts = []
    for _ in range(n):
        p = {}
        for k, (lo, hi) in ranges.items():
            p[k] = int(rng.integers(int(lo), int(hi) + 1)) if k == "noise_seed" else float(
                rng.uniform(lo, hi))
        pts.append(p)
    return pts


def with_noise_seeds(points: Sequence[Mapping[str, float]],
                     n_seeds: int) -> list[dict[str, float]]:
    """Cross every point with noise seeds ``0..n_seeds-1`` (no crossing if 0)."""
    if n_seeds <= 0:
        return [dict(p) for p in points]
    return [{**p, "noise_seed": s} for p in points for s in range(n_seeds)]


def sweep(controllers: Sequence[str], points: Sequence[Mapping[str, float]], *,
          params: Mapping[str, Mapping[str, object]] | None = None,
          base_plant: Mapping[str, float] | None = None,
          model: Mapping[str, float] | None = None, trajectory: str = "multistep",
          evaluator: Any = None,
          out_dir: str | Path = "out/sweep", plots: bool = True,
          progress: Callable[[str], None] | None = None,
          origin: str = "sweep point") -> list[dict[str, Any]]:
    """Run every controller at every plant condition; write the CSV and the plots.

    Parameters
    ----------
    controllers : sequence of str
        Subset of :data:`controller.config.CONTROLLERS`.
    points : sequence of mapping
        Plant conditions (see the module docstring).
    params : mapping, optional
        ``controller -> config values`` (Section 4 defaults for a missing one).
    base_plant : mapping, optional
        Plant conditions every point starts from (e.g. the ``[plant]`` table of a
        fitted plant); a point's own factors override them. Not sweep factors.
    model : mapping, optional
        The DVMPCs' prediction model (flat plant names, the ``[model]`` table of
        ``run --params``); Table 1 by default. It stays fixed over the sweep.
    trajectory : str
        Reference spec.
    evaluator : optional
        Evaluator of :mod:`controller.tuning.evaluators` (a process pool on every core
        by default).
    out_dir : path
        Receives ``results.csv`` and ``<metric>.png``.
    plots : bool
        Draw the figures.
    progress : callable, optional
        Receives progress lines.
    origin : str
        Where the points came from, for the message refusing one (``--grid``).

    Returns
    -------
    list of dict
        One row per run (controller, factors, metrics, ok, error), in task order.
    """
    from .evaluators import PoolEvaluator

    bad = [c for c in controllers if c not in CONTROLLERS]
    if bad or not controllers:
        raise TuningInputError(f"--controller {list(controllers)!r}: expected names from "
                               f"{list(CONTROLLERS)}")
    if not points:
        raise TuningInputError("sweep: no points to run")
    base = dict(base_plant or {})
    check_conditions(base)
    for p in points:
        check_conditions(p)
    params = dict(params or {})
    factors = list(dict.fromkeys(k for p in points for k in p))
    # each run's task is built once, here, and checked as it will run (its factors over
    # the base plant, a scale applied to the value it scales in that run, the reference
    # on that plant's stroke, the controller with its parameters and model): a point
    # the run would refuse is refused now, before any run, naming the point
    tasks: list[dict[str, Any]] = [
        {"controller": c, "params": dict(params.get(c, {})), "plant": {**base, **p},
         "trajectory": trajectory, "backend": "inprocess",
         **({"model": dict(model)} if model else {})}
        for c in controllers for p in points]

    def where(i: int) -> str:
        shown = ", ".join(f"{k}={number_text(v)}" for k, v in points[i % len(points)].items())
        over = ", ".join(f"{k}={number_text(v)}" for k, v in base.items() if
                         k not in points[i % len(points)])
        return (f"{origin} {shown}" + (f" over the base plant {over}" if over else "")
                + f" ({tasks[i]['controller']})")

    check_tasks(tasks, where)
    # before any run: refused while another sweep writes it
    claim = claim_dir(out_dir, files=("results.csv", "results.partial.csv",
                                      *(f"{m}.png" for m in METRICS)))
    try:
        out = claim.path
        # only what a sweep wrote is replaced (a table of one's own there is refused)
        for name, kind in (("results.csv", "sweep-table"), ("results.partial.csv", "sweep-table"),
                           *((f"{m}.png", "sweep-figure") for m in METRICS if plots)):
            check_replaceable(out / name, kind, f"--out {str(out)!r}:")
        if progress is not None:  # an inline evaluator compiles here (pool workers say so too)
            from ..progress import announce_compilation

            announce_compilation(progress)
        columns = ["run", "controller", *factors, "ok", *METRICS, "itae_t0_s_mm", "eval_s",
                   "error"]
        rows: list[dict[str, Any] | None] = [None] * len(tasks)
        own = evaluator is None
        ev = evaluator if evaluator is not None else PoolEvaluator()
        t0 = time.perf_counter()
        partial = out / "results.partial.csv"
        last = -1.0
        try:
            with writing(partial), partial.open("w", newline="") as fh:
                w = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
                w.writeheader()
                for done, (i, res) in enumerate(ev.map_unordered(tasks), start=1):
                    t = tasks[i]
                    row = {"run": i, "controller": t["controller"], **t["plant"], **res}
                    rows[i] = row
                    w.writerow(_csv_row(row))
                    fh.flush()
                    now = time.perf_counter() - t0
                    # a line per point, at most one a second (and always the last one)
                    if progress is not None and (now - last >= 1.0 or done == len(tasks)):
                        last = now
                        progress(f"[sweep] {done}/{len(tasks)} runs, {now:.1f} s: "
                                 f"{_point_text(row, factors)}")
        except BaseException:
            if own:  # a signal or an error: the running runs are not waited for
                ev.abort()
            raise
        finally:
            if own:
                ev.close()
        final = [r for r in rows if r is not None]
        with atomic_open(out / "results.csv", "w", newline="") as whole:
            w = csv.DictWriter(whole, fieldnames=columns, extrasaction="ignore")
            w.writeheader()
            w.writerows(_csv_row(r) for r in final)
        partial.unlink()
        if plots:
            plot_sweep(final, factors, out)
        return final
    finally:
        claim.release()


def _csv_row(row: Mapping[str, Any]) -> dict[str, Any]:
    """``row`` with non-finite floats as :data:`controller.outputs.NA`."""
    return {k: csv_field(v) for k, v in row.items()}


def _point_text(row: Mapping[str, Any], factors: Sequence[str]) -> str:
    where = ", ".join(f"{f}={row[f]:g}" if isinstance(row.get(f), (int, float)) else
                      f"{f}={row.get(f)}" for f in factors)
    if row.get("ok"):
        return f"{row['controller']} at {where}: ITAE {float(row['itae_s_mm']):.4g} s mm"
    return f"{row['controller']} at {where}: failed"


def factor_label(name: str) -> str:
    """Axis label of a factor with its unit."""
    from plant_fmu.params import PARAMETER_INFO

    if name in PARAMETER_INFO:
        return f"{name} ({PARAMETER_INFO[name][1]})"
    return f"{name} (-)"


def plot_sweep(rows: Sequence[Mapping[str, Any]], factors: Sequence[str],
               out_dir: str | Path) -> list[Path]:
    """One figure per metric, one panel per factor: every run as a dot, the mean over
    the other factors as a line (per controller). Returns the written paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    paths = []
    controllers = list(dict.fromkeys(str(r["controller"]) for r in rows))
    ok = [r for r in rows if r.get("ok")]
    for metric, label in METRICS.items():
        fig, axes = plt.subplots(1, len(factors), figsize=(4.2 * len(factors), 3.4),
                                 squeeze=False)
        for ax, f in zip(axes[0], factors, strict=True):
            for k, c in enumerate(controllers):
                sel = [r for r in ok if r["controller"] == c and f in r]
                if not sel:
                    continue
                x = np.array([float(r[f]) for r in sel])
                y = np.array([float(r[metric]) for r in sel])
                color = f"C{k}"
                ax.plot(x, y, ".", color=color, alpha=0.35)
                levels = np.unique(x)
                if levels.size <= 25:
                    means = [float(np.mean(y[x == v])) for v in levels]
                    ax.plot(levels, means, "-o", color=color, ms=3, label=c)
                else:
                    ax.plot([], [], ".", color=color, label=c)
            ax.set_xlabel(factor_label(f))
            ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        axes[0][0].legend(fontsize=8)
        fig.tight_layout()
        p = out / f"{metric}.png"
        try:
            with atomic_open(p, "wb") as fh:
                fig.savefig(fh, dpi=110, format="png")
        finally:
            plt.close(fig)
        paths.append(p)
    return paths


def summarise(rows: Sequence[Mapping[str, Any]], factor: str) -> list[dict[str, Any]]:
    """Mean of each metric per (controller, level of ``factor``) over the other factors."""
    out = []
    keys = sorted({(str(r["controller"]), float(r[factor])) for r in rows if r.get("ok")},
                  key=lambda k: (k[0], k[1]))
    for c, v in keys:
        sel = [r for r in rows if r.get("ok") and r["controller"] == c and float(r[factor]) == v]
        rec: dict[str, Any] = {"controller": c, factor: v, "runs": len(sel)}
        for m in METRICS:
            vals = [float(r[m]) for r in sel if math.isfinite(float(r[m]))]
            rec[m] = float(np.mean(vals)) if vals else float("nan")
        out.append(rec)
    return out


def print_summary(rows: Sequence[Mapping[str, Any]], factor: str, file: Any = None) -> None:
    """Print :func:`summarise` as a table."""
    file = file if file is not None else sys.stdout
    print(f"{'controller':<10} {factor:>18} {'runs':>5} " +
          " ".join(f"{m:>11}" for m in METRICS), file=file)
    for rec in summarise(rows, factor):
        print(f"{rec['controller']:<10} {rec[factor]:>18.6g} {rec['runs']:>5} " +
              " ".join(f"{rec[m]:>11.4g}" for m in METRICS), file=file)
