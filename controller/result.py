"""A closed-loop run's record: :class:`RunResult`, built from the run's arrays by
:func:`make_result`, whichever loop ran it (the compiled loop of :mod:`controller.loop`
or the Python loop of :mod:`controller.experiment`), and written as the log of
:mod:`plant_fmu.logschema` and ``metrics.json``.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from plant_fmu import logschema

from .base import Controller
from .metrics import Metrics, compute_metrics
from .outputs import atomic_open, csv_field
from .plant import Plant
from .references import Reference
from .sensors import SensorLayer


@dataclass(kw_only=True)
class RunResult:
    """One closed-loop run; arrays have one row per sample ``t_k = k Ts``.

    ``y``, ``pa``, ``pb`` are what the controller saw (sensed); ``y_true`` and
    ``ydot_true`` the plant's state. ``valves`` are the commands applied over
    ``[t_k, t_k + Ts)``, ``mode`` their 1-based mode. ``noise_seed`` is the sensor
    noise seed (None without pressure noise) and ``mode_labels`` names each mode of the
    controller's mode set (for the figures' mode axis).
    """

    controller: str
    mass: float
    t: np.ndarray
    y_ref: np.ndarray
    y: np.ndarray
    y_true: np.ndarray
    ydot_true: np.ndarray
    pa: np.ndarray
    pb: np.ndarray
    mode: np.ndarray
    valves: np.ndarray
    metrics: Metrics
    stats: dict[str, float]
    solve_times_us: np.ndarray
    wall_s: float
    noise_seed: int | None = None
    mode_labels: tuple[str, ...] = field(default=())
    #: Hz; the cut-off of the filter in front of the logged pressures (0: none; None:
    #: unknown), written in every row of timeseries.csv and in metrics.json
    sensor_filter_hz: float | None = None

    def write_csv(self, path: str | Path) -> None:
        """Write the time series (SI units: s, m, m/s, Pa) to ``path`` atomically.

        A value the run does not have (``ydot_true`` of a plant that does not report
        its state) is an empty field (:data:`controller.outputs.NA`). The last column,
        :data:`plant_fmu.logschema.SENSOR_FILTER_COLUMN`, records the pressure filter.
        """
        with atomic_open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(logschema.COLUMNS)
            filt = "" if self.sensor_filter_hz is None else repr(float(self.sensor_filter_hz))
            for k in range(self.t.size):
                w.writerow([f"{self.t[k]:.6f}", csv_field(float(self.y_ref[k])),
                            csv_field(float(self.y[k])), csv_field(float(self.y_true[k])),
                            csv_field(float(self.ydot_true[k])), csv_field(float(self.pa[k])),
                            csv_field(float(self.pb[k])), int(self.mode[k]),
                            *(int(v) for v in self.valves[k]), filt])

    def summary(self) -> dict[str, object]:
        """metrics.json content: the five metrics (paper units) plus solve figures."""
        out: dict[str, object] = dict(self.metrics.table())
        out["itae_t0"] = self.metrics.itae_t0_s_mm
        out["units"] = {"itae": "s mm", "itae_t0": "s mm", "rmse": "mm", "os": "mm",
                        "sse": "mm", "sps": "1/s", "solve_time": "us"}
        st = self.solve_times_us
        out["solve_time_p50_us"] = float(np.median(st)) if st.size else None
        out["solve_time_p99_us"] = float(np.percentile(st, 99)) if st.size else None
        out["solve_time_max_us"] = float(st.max()) if st.size else None
        out["solves"] = int(self.stats.get("solves", 0))
        out["infeasible_solves"] = int(self.stats.get("infeasible", 0))
        out["budget_cut_solves"] = int(self.stats.get("budget_cut_solves", 0))
        out["budget_gap_max"] = float(self.stats.get("budget_gap_max", 0.0))
        out["controller"] = self.controller
        out["mass_kg"] = self.mass
        out["segments"] = {"os_mm": list(self.metrics.os_segments_mm),
                           "sse_mm": list(self.metrics.sse_segments_mm)}
        out["wall_s"] = self.wall_s
        out["noise_seed"] = self.noise_seed
        out["sensor_filter_hz"] = self.sensor_filter_hz
        return out


def check_same_ts(reference: Reference, plant: Plant) -> None:
    """ValueError unless the reference is sampled at the plant's period."""
    if abs(reference.ts - plant.ts) > 1e-15:
        raise ValueError(f"reference.ts = {reference.ts!r} s differs from plant.ts = "
                         f"{plant.ts!r} s")


def make_result(*, controller: Controller, sensors: SensorLayer, reference: Reference,
                ts: float, mass: float, y: np.ndarray, pa: np.ndarray, pb: np.ndarray,
                y_true: np.ndarray, ydot_true: np.ndarray, mode: np.ndarray,
                valves: np.ndarray, wall: float) -> RunResult:
    """The :class:`RunResult` of a run's arrays: metrics, the controller's stats and
    solve times, the noise seed and the mode labels (``ts``: the plant's period)."""
    n = reference.n
    t = np.arange(n) * ts
    y_ref = reference.pos[:n].copy()
    metrics = compute_metrics(t, y_ref, y, valves, ts, reference.step_times)
    rec = getattr(controller, "record", None)
    times = (np.asarray(rec.times_ns, dtype=float) / 1e3 if rec is not None
             else np.zeros(0))
    noisy = sensors.config.pressure_noise_pa > 0.0
    mode_set = getattr(controller, "mode_set", None)
    labels = tuple(getattr(mode_set, "labels", ()) or ())
    return RunResult(controller=controller.name, mass=mass, t=t, y_ref=y_ref, y=y,
                     y_true=y_true, ydot_true=ydot_true, pa=pa, pb=pb, mode=mode,
                     valves=valves, metrics=metrics, stats=controller.stats(),
                     solve_times_us=times, wall_s=wall,
                     noise_seed=sensors.config.seed if noisy else None, mode_labels=labels,
                     sensor_filter_hz=(float(sensors.config.cutoff_hz)
                                       if sensors.config.filter_pressures else 0.0))
