"""Closed-loop runs: plant -> sensors -> controller -> plant, one sample at a time.

Depends only on the :class:`~controller.plant.Plant` and
:class:`~controller.base.Controller` protocols.
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from plant_fmu.params import InitialState

from .base import Controller
from .metrics import Metrics, compute_metrics
from .outputs import atomic_open, csv_field
from .plant import Measurement, Plant
from .references import Reference
from .sensors import SensorLayer

TIMESERIES_COLUMNS = ("t", "y_ref", "y", "y_true", "ydot_true", "pa", "pb", "mode",
                      "v1", "v2", "v3", "v4")
#: The run log's column after :data:`TIMESERIES_COLUMNS`: the cut-off (Hz) of the
#: first-order filter in front of the logged pa, pb (0: unfiltered; empty: unknown),
#: the same in every row, so that ``pneumatic-plant fit`` reads it
#: (:data:`plant_fmu.fitlog.FILTER_COLUMN`) instead of assuming the testbed's 95 Hz.
SENSOR_FILTER_COLUMN = "sensor_filter_hz"


@dataclass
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
        :data:`SENSOR_FILTER_COLUMN`, records the pressure filter.
        """
        with atomic_open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow((*TIMESERIES_COLUMNS, SENSOR_FILTER_COLUMN))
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


def warm_up(controller: Controller, sensors: SensorLayer, reference: Reference,
            p_atm: float, p_supply: float, samples: int = 3) -> None:
    """Call every compiled per-sample function once, before a real-time loop starts.

    numba loads each compiled function from its cache on its first call: about 5 ms for
    the sensor kernel alone, so a 1 kHz loop that starts cold misses its first
    deadlines (measured on the virtual rig: sample 0 took 5.5-6.4 ms, and one run
    stopped in the safe state on it). This runs the controller on the sensors' reading
    of a piston at rest at ``reference.y_start`` (chambers at ``p_atm``, supply
    ``p_supply``, Pa) for ``samples`` samples, then resets both.
    """
    at_rest = Measurement(0.0, reference.y_start, p_atm, p_atm, p_supply)
    controller.reset()
    sensors.reset()
    for _ in range(samples):
        controller.step(sensors.measure(at_rest), reference)
    controller.reset()
    sensors.reset()


def run_closed_loop(plant: Plant, controller: Controller, reference: Reference,
                    sensors: SensorLayer | None = None, initial: InitialState | None = None,
                    mass: float = float("nan")) -> RunResult:
    """Run ``reference.n`` samples from ``initial`` and compute the metrics.

    An :class:`~controller.plant.InProcessPlant` with the project's SMC3 or DVMPC and
    sensor layer runs in one compiled call (:func:`controller.loop.run_compiled`, the
    same arrays bit for bit); any other backend or controller one sample at a time
    here.

    Parameters
    ----------
    plant : Plant
        Any backend; it is reset here.
    controller : Controller
        Reset here.
    reference : Reference
        Desired trajectory (its ``ts`` must equal ``plant.ts``).
    sensors : SensorLayer, optional
        Sensor model (encoder quantisation only by default); reset here.
    initial : InitialState, optional
        Plant initial state; defaults to at rest at ``reference.y_start`` with
        atmospheric chambers.
    mass : float
        The plant's total mass (kg), recorded in the result.
    """
    from .loop import compiled_run_possible, run_compiled

    sensors = sensors if sensors is not None else SensorLayer(ts=plant.ts)
    if compiled_run_possible(plant, controller, sensors):
        return run_compiled(plant, controller, reference, sensors,  # type: ignore[arg-type]
                            initial, mass)
    return run_python_loop(plant, controller, reference, sensors, initial, mass)


def run_python_loop(plant: Plant, controller: Controller, reference: Reference,
                    sensors: SensorLayer | None = None, initial: InitialState | None = None,
                    mass: float = float("nan")) -> RunResult:
    """:func:`run_closed_loop` one sample at a time through the protocols (any plant
    backend, any controller: the FMU and HIL paths)."""
    check_same_ts(reference, plant)
    sensors = sensors if sensors is not None else SensorLayer(ts=plant.ts)
    n = reference.n
    y = np.empty(n)
    y_true = np.empty(n)
    yd_true = np.empty(n)
    pa = np.empty(n)
    pb = np.empty(n)
    mode = np.empty(n, dtype=np.int64)
    valves = np.empty((n, 4), dtype=np.int64)
    if initial is None:
        initial = InitialState(y0=reference.y_start)
    controller.reset()
    sensors.reset()
    t_wall = time.perf_counter()
    meas = plant.reset(initial)
    for k in range(n):
        true_state = getattr(plant, "true_state", None)
        sensed = sensors.measure(meas)
        cmd = controller.step(sensed, reference)
        y[k] = sensed.y
        pa[k] = sensed.pa
        pb[k] = sensed.pb
        if true_state is not None:
            y_true[k] = true_state[0]
            yd_true[k] = true_state[1]
        else:
            y_true[k] = meas.y
            yd_true[k] = np.nan
        mode[k] = controller.mode
        valves[k] = cmd
        meas = plant.step(cmd)
    wall = time.perf_counter() - t_wall
    return make_result(controller, sensors, reference, plant.ts, mass, y, pa, pb, y_true,
                       yd_true, mode, valves, wall)


def make_result(controller: Controller, sensors: SensorLayer, reference: Reference,
                ts: float, mass: float, y: np.ndarray, pa: np.ndarray, pb: np.ndarray,
                y_true: np.ndarray, yd_true: np.ndarray, mode: np.ndarray,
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
    return RunResult(controller.name, mass, t, y_ref, y, y_true, yd_true, pa, pb, mode, valves,
                     metrics, controller.stats(), times, wall,
                     noise_seed=sensors.config.seed if noisy else None, mode_labels=labels,
                     sensor_filter_hz=(float(sensors.config.cutoff_hz)
                                       if sensors.config.filter_pressures else 0.0))
