"""The paper's experiment grid (Section 5, Table 2) in simulation.

The paper's three controllers and DVMPC7 (DVMPC2 over the seven modes, the paper's
closing extension; no experimental values) x total masses 2.14, 3.36 and 0.95 kg, the
controllers' model kept at the nominal 2.14 kg, Section 4 parameters. With sensor noise
on, each cell is the mean over several seeds (the paper averaged five experiments).
"""

from __future__ import annotations

import numbers
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TypedDict

import numpy as np

from plant_fmu.stops import check_stop

from .clock import TS
from .config import ExperimentConfig
from .experiment import run_closed_loop
from .factory import CONTROLLERS, make_controller
from .modes import modes_value
from .plant import Plant, make_plant
from .result import RunResult
from .sensors import SensorLayer

MASSES = (2.14, 3.36, 0.95)
METRICS = ("sps", "rmse", "itae", "sse", "os")
METRIC_UNITS = {"sps": "1/s", "rmse": "mm", "itae": "s mm", "sse": "mm", "os": "mm"}

#: The figures ``compare`` draws (the 2.14 kg run of each controller): the paper's
#: Figs 5-7, and a Fig. 7-like one of DVMPC7 beside DVMPC2's.
FIGURES = (("fig5", "smc3"), ("fig6", "dvmpc1"), ("fig7", "dvmpc2"), ("fig7", "dvmpc7"))
#: The relative changes printed and written, ``(new, baseline)``: the abstract's
#: DVMPC2 vs SMC3 (with the paper's figures beside), and DVMPC7 vs DVMPC2 (what the
#: seven modes change against the paper's best controller; simulation only).
REDUCTIONS = (("dvmpc2", "smc3"), ("dvmpc7", "dvmpc2"))

#: Table 2 of the paper (experimental means of five runs).
PAPER_TABLE2: dict[tuple[str, float], dict[str, float]] = {
    ("smc3", 2.14): dict(sps=7.75, rmse=64.7, itae=15.81, sse=0.876, os=8.02),
    ("dvmpc1", 2.14): dict(sps=22.08, rmse=51.3, itae=7.98, sse=1.145, os=4.16),
    ("dvmpc2", 2.14): dict(sps=5.70, rmse=32.2, itae=2.95, sse=0.578, os=3.78),
    ("smc3", 3.36): dict(sps=7.80, rmse=63.3, itae=16.99, sse=1.637, os=12.56),
    ("dvmpc1", 3.36): dict(sps=25.43, rmse=51.0, itae=9.07, sse=1.778, os=8.71),
    ("dvmpc2", 3.36): dict(sps=7.25, rmse=32.3, itae=3.81, sse=1.172, os=8.11),
    ("smc3", 0.95): dict(sps=7.20, rmse=60.9, itae=11.71, sse=0.326, os=1.92),
    ("dvmpc1", 0.95): dict(sps=36.23, rmse=48.5, itae=6.78, sse=0.968, os=0.67),
    ("dvmpc2", 0.95): dict(sps=5.15, rmse=26.7, itae=2.34, sse=0.782, os=1.03),
}


def run_one(name: str, cfg: ExperimentConfig, mass: float | None = None, backend: str = "fmu",
            seed: int | None = None, preview: bool | None = None,
            fmu_path: str | Path | None = None,
            plant_factory: Callable[..., Plant] | None = None) -> RunResult:
    """One closed-loop run of controller ``name`` on a plant of total mass ``mass`` (kg)."""
    ts = TS
    plant_params = cfg.plant if mass is None else cfg.plant.with_values(mass=mass)
    reference = cfg.trajectory.build(ts, plant_params.cylinder.stroke)
    sensors_cfg = cfg.sensors if seed is None else cfg.sensors.with_seed(seed)
    controller = make_controller(name, cfg, ts, preview)
    factory = plant_factory or (lambda p: make_plant(backend, p, None, ts, fmu_path))
    with factory(plant_params) as plant:
        return run_closed_loop(plant, controller, reference, SensorLayer(sensors_cfg, ts),
                               cfg.initial, mass=plant_params.mass)


def _noisy(cfg: ExperimentConfig) -> bool:
    return cfg.sensors.pressure_noise_pa > 0.0


def run_grid(cfg: ExperimentConfig, controllers: Sequence[str] = CONTROLLERS,
             masses: Sequence[float] = MASSES, seeds: int = 5, backend: str = "fmu",
             preview: bool | None = None, fmu_path: str | Path | None = None,
             progress: Callable[[str], None] | None = None
             ) -> tuple[list[dict[str, object]], dict[tuple[str, float], RunResult]]:
    """Run the grid. Returns one record per (controller, mass) and the first run of each.

    Seeds ``0 .. seeds-1`` are averaged when the sensor noise is on; otherwise every
    run would be identical and one seed is used.
    """
    n_seeds = seeds if _noisy(cfg) else 1
    records: list[dict[str, object]] = []
    first: dict[tuple[str, float], RunResult] = {}
    for name in controllers:
        for mass in masses:
            check_stop()  # a stop signal during a compiled run ends the grid after it
            runs = [run_one(name, cfg, mass, backend, seed=cfg.sensors.seed + s,
                            preview=preview, fmu_path=fmu_path) for s in range(n_seeds)]
            first[(name, mass)] = runs[0]
            rec: dict[str, object] = {"controller": name, "mass_kg": mass,
                                      "seeds": n_seeds}
            for key in METRICS:
                rec[key] = float(np.mean([r.metrics.table()[key] for r in runs]))
            rec["itae_t0"] = float(np.mean([r.metrics.itae_t0_s_mm for r in runs]))
            times = np.concatenate([r.solve_times_us for r in runs])
            rec["solve_p50_us"] = float(np.median(times)) if times.size else None
            rec["solve_p99_us"] = float(np.percentile(times, 99)) if times.size else None
            rec["solve_max_us"] = float(times.max()) if times.size else None
            rec["solves"] = int(sum(r.stats.get("solves", 0) for r in runs))
            rec["infeasible_solves"] = int(sum(r.stats.get("infeasible", 0) for r in runs))
            # solves the step budget cut short (DvmpcConfig.budget_steps), their largest gap
            rec["budget_cut_solves"] = int(sum(r.stats.get("budget_cut_solves", 0) for r in runs))
            rec["budget_gap_max"] = max(float(r.stats.get("budget_gap_max", 0.0)) for r in runs)
            rec["preview"] = (None if name == "smc3" else
                              bool(getattr(cfg, name).preview if preview is None else preview))
            # the mode set searched (a name, or the rows of a [<name>] modes key)
            rec["modes"] = (None if name == "smc3" else modes_value(getattr(cfg, name).modes))
            rec["paper"] = PAPER_TABLE2.get((name, mass))
            records.append(rec)
            if progress is not None:
                progress(f"{name:7s} M = {mass:4.2f} kg: ITAE {rec['itae']:.2f} s mm, "
                         f"RMSE {rec['rmse']:.1f} mm ({n_seeds} seed(s))")
    return records, first


class RelativeChanges(TypedDict):
    """:func:`relative_changes`: each figure by metric (or controller), with its notes."""

    dvmpc2_vs_smc3_reduction_pct: dict[str, float]
    dvmpc2_vs_smc3_reduction_notes: dict[str, str]
    dvmpc7_vs_dvmpc2_reduction_pct: dict[str, float]
    dvmpc7_vs_dvmpc2_reduction_notes: dict[str, str]
    itae_mass_effect_pct: dict[str, dict[str, float]]
    itae_mass_effect_notes: dict[str, str]


def _reduction(table: dict[tuple[str, float], dict[str, float]], new: str, base: str
               ) -> tuple[dict[str, float], dict[str, str]]:
    """``1 - mean_M(new) / mean_M(base)`` per metric in %, NaN with a note where it is
    undefined (a base mean of 0, or no cells of either controller)."""
    red: dict[str, float] = {}
    notes: dict[str, str] = {}
    for key in METRICS:
        a_vals = [table[(new, m)][key] for m in MASSES if (new, m) in table]
        b_vals = [table[(base, m)][key] for m in MASSES if (base, m) in table]
        if not a_vals or not b_vals:
            missing = new if not a_vals else base
            red[key] = float("nan")
            notes[key] = f"no {missing.upper()} cells in the table"
            continue
        a, b = np.mean(a_vals), np.mean(b_vals)
        red[key] = float(100.0 * (1.0 - a / b)) if b > 0 else float("nan")
        if not b > 0:
            notes[key] = (f"{base.upper()}'s mean {key.upper()} over the masses is "
                          f"{float(b):g} {METRIC_UNITS[key]}: a relative change is undefined")
    return red, notes


def relative_changes(table: dict[tuple[str, float], dict[str, float]]) -> RelativeChanges:
    """The abstract's figures for a table keyed by (controller, mass), and DVMPC7's.

    ``dvmpc2_vs_smc3_reduction_pct``: ``1 - mean_M(DVMPC2) / mean_M(SMC3)`` per metric,
    in % (positive = DVMPC2 lower; the paper: ITAE 80, RMSE 52, OS 43, SPS 20).
    ``dvmpc7_vs_dvmpc2_reduction_pct``: the same of DVMPC7 against DVMPC2 (positive =
    the seven modes lower; NaN with a note for a table without DVMPC7, e.g. the paper's).
    ``itae_mass_effect_pct``: ITAE change from 2.14 kg to 3.36 and 0.95 kg per
    controller, in % (the paper: +7/+14/+29 and -26/-15/-21).

    A relative change against a reference of 0 is undefined: it is NaN here (None in
    the JSON files) and the ``..._notes`` entries say why, keyed like the value.
    """
    out: dict[str, object] = {}
    for new, base in REDUCTIONS:
        red, notes = _reduction(table, new, base)
        out[f"{new}_vs_{base}_reduction_pct"] = red
        out[f"{new}_vs_{base}_reduction_notes"] = notes
    eff: dict[str, dict[str, float]] = {}
    eff_notes: dict[str, str] = {}
    for name in CONTROLLERS:
        if (name, 2.14) not in table:
            continue
        nom = table[(name, 2.14)]["itae"]
        if not nom > 0:
            eff_notes[name] = (f"{name.upper()}'s ITAE at 2.14 kg is {float(nom):g} s mm: a "
                               "relative change is undefined")
        eff[name] = {f"{m:g}": (float(100.0 * (table[(name, m)]["itae"] / nom - 1.0))
                                if nom > 0 else float("nan"))
                     for m in (3.36, 0.95) if (name, m) in table}
    out["itae_mass_effect_pct"] = eff
    out["itae_mass_effect_notes"] = eff_notes
    return out  # type: ignore[return-value]


def _number(record: Mapping[str, object], key: str) -> float:
    value = record[key]
    if not isinstance(value, numbers.Real):
        raise TypeError(f"grid record {key} = {value!r}: expected a number")
    return float(value)


def metrics_by_cell(records: Sequence[Mapping[str, object]]
                    ) -> dict[tuple[str, float], dict[str, float]]:
    """The metrics of each (controller, mass) cell of :func:`run_grid`'s records."""
    return {(str(r["controller"]), _number(r, "mass_kg")): {k: _number(r, k) for k in METRICS}
            for r in records}


def format_table(records: list[dict[str, object]]) -> str:
    """Table 2 side by side: simulation | paper (experiment), plus the relative changes."""
    head = (f"{'controller':10s} {'M/kg':>5s} | " + " ".join(f"{k.upper() + ' sim':>9s}"
                                                             for k in METRICS)
            + " | " + " ".join(f"{k.upper() + ' exp':>9s}" for k in METRICS))
    units = (f"{'':10s} {'':>5s} | " + " ".join(f"{METRIC_UNITS[k]:>9s}" for k in METRICS)
             + " | " + " ".join(f"{METRIC_UNITS[k]:>9s}" for k in METRICS))
    lines = [head, units, "-" * len(head)]
    sim = metrics_by_cell(records)
    for key in sim:
        paper = PAPER_TABLE2.get(key)
        lines.append(f"{key[0]:10s} {key[1]:5.2f} | "
                     + " ".join(f"{sim[key][k]:9.3f}" for k in METRICS) + " | "
                     + " ".join(f"{paper[k]:9.3f}" if paper else f"{'n/a':>9s}"
                                for k in METRICS))
    rs = relative_changes(sim)
    rp = relative_changes(PAPER_TABLE2)
    lines.append("")
    lines.append("DVMPC2 vs SMC3, reduction of the mean over the three masses (%):")

    def pct(v: float) -> str:
        return f"{v:7.1f}" if np.isfinite(v) else "    n/a"

    for k in METRICS:
        lines.append(f"  {k.upper():5s} sim {pct(rs['dvmpc2_vs_smc3_reduction_pct'][k])}   "
                     f"paper {pct(rp['dvmpc2_vs_smc3_reduction_pct'][k])}"
                     + ("   (SMC3's simulated mean is 0)" if not np.isfinite(
                         rs['dvmpc2_vs_smc3_reduction_pct'][k]) else ""))
    lines.append("Effect of mass on ITAE relative to 2.14 kg (%):")

    def signed(v: float) -> str:
        return f"{v:+7.1f}" if np.isfinite(v) else "    n/a"

    for name in CONTROLLERS:
        if (name, 2.14) not in sim:
            continue
        es = rs["itae_mass_effect_pct"].get(name, {})
        ep = rp["itae_mass_effect_pct"].get(name, {})
        lines.append(f"  {name:7s} 3.36 kg: sim {signed(es.get('3.36', float('nan')))} paper "
                     f"{signed(ep.get('3.36', float('nan')))} | 0.95 kg: sim "
                     f"{signed(es.get('0.95', float('nan')))} paper "
                     f"{signed(ep.get('0.95', float('nan')))}")
    if any(c == "dvmpc7" for c, _ in sim):
        red7 = rs["dvmpc7_vs_dvmpc2_reduction_pct"]
        lines.append("DVMPC7 (seven modes) vs DVMPC2 (three), reduction of the mean over the "
                     "three masses (%; the paper has no DVMPC7 experiment):")
        lines.append("  " + "  ".join(f"{k.upper()} {pct(red7[k]).strip()}" for k in METRICS))
    return "\n".join(lines)
