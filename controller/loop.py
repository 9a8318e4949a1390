"""The in-process closed loop in one compiled call: plant -> sensors -> controller.

:func:`run_compiled` runs a whole experiment of :class:`~controller.plant.InProcessPlant`,
:class:`~controller.sensors.SensorLayer` and :class:`~controller.smc.Smc3` or
:class:`~controller.dvmpc.Dvmpc` without returning to Python between samples. Per
sample it calls exactly what the Python loop (:func:`controller.experiment.run_closed_loop`
with the FMU or the in-process plant) calls: the plant core's
:func:`plant_fmu.core.step_with_commands` at ``t = k Ts``, the sensor law
:func:`controller.kernels.sensors_measure` and the controller's law
(:func:`controller.kernels.smc3_step`, :func:`controller.kernels.dvmpc_step`), on the
same state arrays, so the two paths produce the same arrays bit for bit
(``tests/test_compiled_loop.py``).

Sensor noise: the whole ``(n, 3)`` block is drawn up front from the same
:class:`numpy.random.Generator` stream (:meth:`SensorConfig.noise_block`); numpy
fills it in order, so row ``k`` is the draw the Python loop makes at sample ``k``.
Solve times are read inside the compiled code (:func:`controller.kernels.now_ns`).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from plant_fmu import core
from plant_fmu.jit import jit as _jit
from plant_fmu.jit import jit_inline as _jit_inline
from plant_fmu.jit import stamp_with_physics
from plant_fmu.model import PlantModel
from plant_fmu.model import _failure_text as failure_text
from plant_fmu.params import InitialState

from . import kernels, search
from .dvmpc import Dvmpc
from .plant import InProcessPlant, PlantError
from .references import Reference
from .result import RunResult, check_same_ts, make_result
from .sensors import SensorLayer
from .smc import Smc3

stamp_with_physics(__file__, kernels.__file__, *search.FILES)


class PlantArrays(NamedTuple):
    """A :class:`~plant_fmu.model.PlantModel`'s arrays, advanced in place."""

    x: np.ndarray
    hist_t: np.ndarray
    hist_v: np.ndarray
    hist_n: np.ndarray
    prm: np.ndarray
    aux: np.ndarray
    work: np.ndarray
    iwork: np.ndarray
    cmd: np.ndarray
    x_before: np.ndarray


class Trace(NamedTuple):
    """One row per sample: sensed y/pa/pb, true y/ydot, mode and valves; per solve:
    its time (s), duration (ns) and stats vector."""

    y: np.ndarray
    pa: np.ndarray
    pb: np.ndarray
    y_true: np.ndarray
    yd_true: np.ndarray
    mode: np.ndarray
    valves: np.ndarray
    solve_t: np.ndarray
    solve_ns: np.ndarray
    solve_stats: np.ndarray


class Sensing(NamedTuple):
    """The sensor layer's parameters and state, the noise block, the supply pressure."""

    sp: np.ndarray
    z: np.ndarray
    noise: np.ndarray
    p_supply: float
    meas: np.ndarray


@_jit_inline
def _sense(k: int, x: np.ndarray, sp: np.ndarray, z: np.ndarray, p_supply: float,
           noise: np.ndarray, meas: np.ndarray, y: np.ndarray, pa: np.ndarray,
           pb: np.ndarray, y_true: np.ndarray, yd_true: np.ndarray) -> None:
    """Sample ``k``: the plant's outputs through the sensor law, both recorded."""
    kernels.sensors_measure(sp, z, x[0], x[2], x[3], p_supply, noise[k], meas)
    y[k] = meas[0]
    pa[k] = meas[1]
    pb[k] = meas[2]
    y_true[k] = x[0]
    yd_true[k] = x[1]


@_jit_inline
def _actuate(k: int, t: float, ts: float, mode: int, modes: np.ndarray, x: np.ndarray,
             x_before: np.ndarray, hist_t: np.ndarray, hist_v: np.ndarray,
             hist_n: np.ndarray, prm: np.ndarray, aux: np.ndarray, work: np.ndarray,
             iwork: np.ndarray, cmd: np.ndarray, mode_out: np.ndarray,
             valves: np.ndarray) -> int:
    """Apply ``mode``'s valves over ``[t, t + Ts)`` (as PlantModel.step); the status."""
    mode_out[k] = mode
    for j in range(4):
        on = modes[mode - 1, j] != 0.0
        cmd[j] = 1.0 if on else 0.0
        valves[k, j] = 1 if on else 0
    for j in range(x.shape[0]):
        x_before[j] = x[j]
    return core.step_with_commands(x, hist_t, hist_v, hist_n, t, ts, cmd, 0.0, prm, aux, work,
                                   iwork)


# The loops take their arrays out of the records once: used through the records inside
# the loop, each access counted a reference (about 25 % of an SMC3 run).
@_jit
def smc3_loop(n: int, ts: float, ref_ts: float, pl: PlantArrays, se: Sensing, pf: np.ndarray,
              pi: np.ndarray, st: kernels.SmcState, modes: np.ndarray, ref_pos: np.ndarray,
              ref_vel: np.ndarray, tr: Trace) -> tuple:
    """``n`` samples of plant, sensors and SMC3; ``(status, samples done, solves)``."""
    x, hist_t, hist_v, hist_n, prm, aux, work, iwork, cmd, x_before = pl
    sp, z, noise, p_supply, meas = se
    y, pa, pb, y_true, yd_true, mode_out, valves = tr.y, tr.pa, tr.pb, tr.y_true, \
        tr.yd_true, tr.mode, tr.valves
    for k in range(n):
        t = k * ts
        _sense(k, x, sp, z, p_supply, noise, meas, y, pa, pb, y_true, yd_true)
        mode = kernels.smc3_step(pf, pi, st, meas[0], t, ref_pos, ref_vel, round(t / ref_ts))
        status = _actuate(k, t, ts, mode, modes, x, x_before, hist_t, hist_v, hist_n, prm,
                          aux, work, iwork, cmd, mode_out, valves)
        if status != core.OK:
            return status, k, 0
    return core.OK, n, 0


@_jit
def dvmpc_loop(n: int, ts: float, ref_ts: float, pl: PlantArrays, se: Sensing,
               problem: search.SearchProblem, pi: np.ndarray, st: kernels.DvmpcState,
               ref_pos: np.ndarray, ref_vel: np.ndarray, tr: Trace) -> tuple:
    """``n`` samples of plant, sensors and DVMPC; ``(status, samples done, solves)``."""
    x, hist_t, hist_v, hist_n, prm, aux, work, iwork, cmd, x_before = pl
    sp, z, noise, p_supply, meas = se
    y, pa, pb, y_true, yd_true, mode_out, valves, solve_t, solve_ns, solve_stats = tr
    modes = problem.modes
    st_i = st.i
    stats = st.stats
    n_solves = 0
    for k in range(n):
        t = k * ts
        _sense(k, x, sp, z, p_supply, noise, meas, y, pa, pb, y_true, yd_true)
        mode = kernels.dvmpc_step(problem, pi, st, meas[0], meas[1], meas[2], t, ref_pos,
                                  ref_vel, round(t / ref_ts))
        if st_i[kernels.DV_SOLVED] != 0:
            solve_t[n_solves] = t
            solve_ns[n_solves] = st_i[kernels.DV_SOLVE_NS]
            for j in range(stats.shape[0]):
                solve_stats[n_solves, j] = stats[j]
            n_solves += 1
        status = _actuate(k, t, ts, mode, modes, x, x_before, hist_t, hist_v, hist_n, prm,
                          aux, work, iwork, cmd, mode_out, valves)
        if status != core.OK:
            return status, k, n_solves
    return core.OK, n, n_solves


def compiled_run_possible(plant: object, controller: object, sensors: object) -> bool:
    """True for the exact classes the compiled loop reproduces (a subclass may change
    a method, e.g. a recording ``solve``, so it takes the Python loop)."""
    return (type(plant) is InProcessPlant and type(controller) in (Smc3, Dvmpc)
            and type(sensors) is SensorLayer)


def _plant_arrays(model: PlantModel) -> PlantArrays:
    return PlantArrays(model.x, model.hist_t, model.hist_v, model.hist_n, model.prm,
                       model.aux, model.work, model.iwork, model.cmd,
                       np.empty(core.N_STATE))


def run_compiled(plant: InProcessPlant, controller: Smc3 | Dvmpc, reference: Reference,
                 sensors: SensorLayer | None = None, initial: InitialState | None = None,
                 mass: float = float("nan")) -> RunResult:
    """:func:`controller.experiment.run_closed_loop` in one compiled call.

    Same arguments and result (the plant, controller and sensors are reset here and
    left in their end state). Raises :class:`~controller.plant.PlantError` with the
    in-process plant's message if a plant step fails.
    """
    check_same_ts(reference, plant)
    sensors = sensors if sensors is not None else SensorLayer(ts=plant.ts)
    if not compiled_run_possible(plant, controller, sensors):
        raise TypeError("run_compiled: expected an InProcessPlant, an Smc3 or Dvmpc and a "
                        "SensorLayer")
    n = reference.n
    ts = plant.ts
    if initial is None:
        initial = InitialState(y0=reference.y_start)
    controller.reset()
    sensors.reset()
    noise = sensors.config.noise_block(n)
    t_wall = time.perf_counter()
    plant.reset(initial)
    model = plant.model
    pl = _plant_arrays(model)
    se = Sensing(sensors.params, sensors.state, noise, float(plant.params.supply.p_supply),
                 np.empty(4))
    dv = isinstance(controller, Dvmpc)
    n_rec = n if dv else 0
    stats_dtype = search.new_stats().dtype
    tr = Trace(np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n),
               np.empty(n, dtype=np.int64), np.empty((n, 4), dtype=np.int64),
               np.empty(n_rec), np.empty(n_rec, dtype=np.int64),
               np.empty((n_rec, search.new_stats().size), dtype=stats_dtype))
    ref_pos = np.ascontiguousarray(reference.pos, dtype=np.float64)
    ref_vel = np.ascontiguousarray(reference.vel, dtype=np.float64)
    if isinstance(controller, Dvmpc):
        status, done, n_solves = dvmpc_loop(n, ts, reference.ts, pl, se, controller.problem,
                                            controller.pi, controller.state, ref_pos,
                                            ref_vel, tr)
        controller.record.extend(tr.solve_ns[:n_solves], tr.solve_stats[:n_solves],
                                 tr.solve_t[:n_solves])
    else:
        status, done, n_solves = smc3_loop(n, ts, reference.ts, pl, se, controller.pf,
                                           controller.pi, controller.state,
                                           controller.mode_set.table(), ref_pos, ref_vel, tr)
    plant.advanced(int(done))
    if status != core.OK:
        # as PlantModel.step: the state goes back to the one before the failed step
        x_end = model.x.copy()
        model.x[:] = pl.x_before
        t = done * ts
        text = failure_text(int(status), x_end, plant.params)
        raise PlantError(f"InProcessPlant: step at t = {t:.6f} s failed: step at t = {t!r} "
                         f"s with dt = {ts!r} s failed: {text}")
    wall = time.perf_counter() - t_wall
    return make_result(controller=controller, sensors=sensors, reference=reference, ts=ts,
                       mass=mass, y=tr.y, pa=tr.pa, pb=tr.pb, y_true=tr.y_true,
                       ydot_true=tr.yd_true, mode=tr.mode, valves=tr.valves, wall=wall)
