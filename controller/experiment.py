"""Closed-loop runs: plant -> sensors -> controller -> plant, one sample at a time.

Depends only on the :class:`~controller.plant.Plant` and
:class:`~controller.base.Controller` protocols.
"""

from __future__ import annotations

import time

import numpy as np

from plant_fmu.params import InitialState
from plant_fmu.stops import check_stop

from .base import Controller
from .plant import Measurement, Plant
from .references import Reference
from .result import RunResult, check_same_ts, make_result
from .sensors import SensorLayer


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
        check_stop()  # a stop signal ends the run between samples, never inside the FMU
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
    return make_result(controller=controller, sensors=sensors, reference=reference,
                       ts=plant.ts, mass=mass, y=y, pa=pa, pb=pb, y_true=y_true,
                       ydot_true=yd_true, mode=mode, valves=valves, wall=wall)
