"""The one adapter between tuning/sweeps and the controller package.

Everything that knows how :mod:`controller.experiment`, :mod:`controller.plant`,
:mod:`controller.sensors` and :mod:`controller.references` are called lives here, so an
API change there is fixed in one place; the controller comes from the one factory of
every command, :func:`controller.factory.make_controller`.

An *evaluation* is a JSON-able task dict (so it travels to a process pool or a Dask
worker without pickling any project object)::

    {"controller": "dvmpc2", "params": {"n_moves": 4, ...},
     "plant": {"mass": 2.14, "friction_scale": 1.0, ...},
     "model": {"mass": 2.5, ...},  # optional: the DVMPCs' [model], flat plant names
     "trajectory": "multistep", "backend": "inprocess"}

and :func:`evaluate` returns a JSON-able dict with the metrics (paper units) or
``ok = False`` and an ``error`` message.
"""

from __future__ import annotations

import functools
import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from plant_fmu.checks import Range, check_value

from .space import TuningInputError, get_space, number_text

#: Plant-condition keys that are not flat :class:`~plant_fmu.params.PlantParams` names.
CONDITION_KEYS: dict[str, str] = {
    "friction_scale": "factor on every friction force and viscous coefficient of (19) (-)",
    "valve_delay_scale": "factor on both valve delays tau_open and tau_close (-)",
    "noise_seed": "sensor noise seed; >= 0 turns on the testbed sensors (1 kPa noise, "
                  "95 Hz filter), < 0 = encoder quantisation only",
    "pressure_noise_pa": "pressure noise std with noise_seed >= 0 (Pa, default 1000)",
}

_FRICTION_FORCES = ("f_static_pos", "f_static_neg", "f_coulomb_pos", "f_coulomb_neg",
                    "c_viscous_pos", "c_viscous_neg")

_REF_CACHE: dict[tuple[str, float], Any] = {}


def plant_keys() -> list[str]:
    """Every key a plant-condition dict may hold."""
    from plant_fmu.params import PARAMETER_INFO

    return sorted(set(PARAMETER_INFO) | set(CONDITION_KEYS))


def check_conditions(cond: Mapping[str, object]) -> None:
    """Raise TuningInputError for an unknown plant-condition key."""
    unknown = sorted(set(cond) - set(plant_keys()))
    if unknown:
        raise TuningInputError(f"unknown plant condition(s) {unknown}: expected names from "
                               f"{list(CONDITION_KEYS)} or a plant parameter "
                               "(plant_fmu.params.PARAMETER_INFO, e.g. mass, p_supply)")


def make_plant_params(cond: Mapping[str, float]) -> Any:
    """The :class:`~plant_fmu.params.PlantParams` of a plant-condition dict (SI units)."""
    from plant_fmu.params import PlantParams

    check_conditions(cond)
    base = PlantParams()
    flat = {k: float(v) for k, v in cond.items() if k not in CONDITION_KEYS}
    fs = float(cond.get("friction_scale", 1.0))
    if fs != 1.0:
        for k in _FRICTION_FORCES:
            flat[k] = flat.get(k, getattr(base.friction, k)) * fs
    vs = float(cond.get("valve_delay_scale", 1.0))
    if vs != 1.0:
        for k in ("tau_open", "tau_close"):
            flat[k] = flat.get(k, getattr(base.valves, k)) * vs
    return base.with_values(**flat) if flat else base


def trajectory_spec(spec: str) -> Any:
    """The :class:`~controller.config.TrajectorySpec` of a ``--trajectory`` text, in
    the one grammar of every command (:func:`controller.config.trajectory_from_spec`)."""
    from controller.config import ConfigError, TrajectorySpec

    try:
        return TrajectorySpec.parse(spec)
    except ConfigError as exc:
        raise TuningInputError(str(exc)) from None


def make_reference(spec: str, stroke: float) -> Any:
    """The reference of a ``--trajectory`` text on a plant of stroke ``stroke`` (m),
    sampled at 1 ms (cached per process). TuningInputError (naming ``--trajectory``)
    for a bad text or a reference that leaves ``[0, stroke]``."""
    from controller.clock import TS
    from controller.references import ReferenceError

    key = (spec, float(stroke))
    if key not in _REF_CACHE:
        try:
            _REF_CACHE[key] = trajectory_spec(spec).build(TS, stroke)
        except ReferenceError as exc:
            raise TuningInputError(f"--trajectory {spec!r}: {exc}") from None
    return _REF_CACHE[key]


#: The rule of each plant-condition key that is not a plant parameter (whose rule is
#: its field's, :mod:`plant_fmu.params`): type and range, as a field declares them.
_CONDITION_RULES: dict[str, tuple[type, Any]] = {
    "friction_scale": (float, Range(0.0)),
    "valve_delay_scale": (float, Range(0.0)),
    "pressure_noise_pa": (float, Range(0.0)),
    "noise_seed": (int, Range(-math.inf, 2**32 - 1, "a numpy seed; < 0: no noise")),
}


def check_plant_values(cond: Mapping[str, float], option: str = "--plant",
                       show: bool = True) -> Any:
    """The plant of a plant-condition dict, every value checked before any run.

    Names, then each value by the project's one input rule (:mod:`plant_fmu.checks`):
    a finite number (``noise_seed`` an integer) within its range, then the plant's own
    ranges (:class:`~plant_fmu.params.PlantParams`): a bad value is a TuningInputError
    naming ``option``, the key and the value (``option`` followed by every condition
    unless ``show`` is False: ``option`` names them), not a failed evaluation.
    """
    from plant_fmu.params import ParameterError

    check_conditions(cond)
    for k, v in cond.items():
        tp, rng = _CONDITION_RULES.get(k, (float, None))
        check_value(option, k, v, tp, rng=rng, error=TuningInputError)
    try:
        return make_plant_params(cond)
    except (ParameterError, TypeError, ValueError) as exc:
        shown = ", ".join(f"{k}={number_text(v)}" for k, v in cond.items())
        scaled = [f"{k} multiplies {what}" for k, what in _SCALES.items()
                  if float(cond.get(k, 1.0)) != 1.0]
        why = f" ({'; '.join(scaled)} in this run)" if scaled else ""
        raise TuningInputError(f"{option} {shown if show else ''}".rstrip()
                               + f": {exc}{why}") from None


#: The condition keys that scale plant parameters, and what they scale.
_SCALES = {"friction_scale": "every friction force and viscous coefficient",
           "valve_delay_scale": "tau_open and tau_close"}


def make_sensors(cond: Mapping[str, float], ts: float) -> Any:
    """The sensor layer of a plant-condition dict."""
    from controller.sensors import SensorConfig, SensorLayer

    seed = int(cond.get("noise_seed", -1))
    if seed < 0:
        return SensorLayer(SensorConfig(), ts=ts)
    noise = float(cond.get("pressure_noise_pa", 1000.0))
    return SensorLayer(SensorConfig.testbed(seed=seed, noise_pa=noise), ts=ts)


def _key(cond: Mapping[str, Any]) -> tuple | None:
    """A hashable key of a flat condition dict (None if a value is not hashable)."""
    try:
        key = tuple(sorted(cond.items()))
        hash(key)
    except TypeError:
        return None
    return key


@functools.lru_cache(maxsize=256)
def _cached_plant_params(key: tuple) -> Any:
    return make_plant_params(dict(key))


@functools.lru_cache(maxsize=64)
def _cached_experiment(key: tuple) -> Any:
    from controller.config import ExperimentConfig
    from plant_fmu.params import PlantParams

    return ExperimentConfig(model=PlantParams.from_flat(dict(key))) if key else \
        ExperimentConfig()


def _build(task: Mapping[str, Any]) -> tuple[Any, Any, Any]:
    """``(plant parameters, reference, controller)`` of a task: what :func:`run_task`
    runs, built in one place so that :func:`check_tasks` checks exactly it."""
    from controller.factory import make_controller
    from plant_fmu.params import PlantParams

    controller = str(task["controller"])
    cond = dict(task.get("plant", {}))
    key = _key(cond)
    params = _cached_plant_params(key) if key is not None else make_plant_params(cond)
    ref = make_reference(str(task.get("trajectory", "multistep")), params.cylinder.stroke)
    get_space(controller)
    model = dict(task.get("model") or {})
    mkey = _key(model)
    if mkey is not None:
        cfg = _cached_experiment(mkey)
    else:
        from controller.config import ExperimentConfig

        cfg = ExperimentConfig(model=PlantParams.from_flat(model))
    ctrl = make_controller(controller, cfg, ts=ref.ts, params=dict(task.get("params", {})))
    return params, ref, ctrl


def check_tasks(tasks: Sequence[Mapping[str, Any]],
                where: Callable[[int], str]) -> None:
    """Check every task before any runs: its plant by :func:`check_plant_values` (the
    values the run will use: a point's factors over the base plant, a scale factor
    applied to the value it scales in that run), then the task as :func:`run_task`
    builds it (the reference on that plant's stroke, the controller with its
    parameters and model). TuningInputError names ``where(i)`` of the first bad task
    (which should say its plant conditions).
    Each distinct plant and controller is checked once."""
    seen: set[str] = set()
    for i, t in enumerate(tasks):
        plant = dict(t.get("plant", {}))
        pkey = json.dumps(plant, sort_keys=True, default=str)
        if pkey not in seen:
            check_plant_values(plant, where(i), show=False)
            seen.add(pkey)
        ckey = json.dumps([t.get("controller"), t.get("params"), t.get("model"),
                           t.get("trajectory"), pkey], sort_keys=True, default=str)
        if ckey in seen:
            continue
        try:
            _build(t)
        except (ValueError, TypeError) as exc:  # TuningInputError included
            raise TuningInputError(f"{where(i)}: {exc}") from None
        seen.add(ckey)


def run_task(task: Mapping[str, Any]) -> dict[str, Any]:
    """Run one closed-loop simulation; raise on any error (see :func:`evaluate`).

    The plant and the experiment configuration of a condition are built once per
    process (they are frozen), so a tuning worker does not re-check the same plant
    for every point; the in-process backend runs the compiled loop
    (:func:`controller.loop.run_compiled`).
    """
    from controller.experiment import run_closed_loop
    from controller.plant import make_plant
    from plant_fmu.params import InitialState

    cond = dict(task.get("plant", {}))
    params, ref, ctrl = _build(task)
    backend = str(task.get("backend", "inprocess"))
    initial = InitialState(y0=ref.y_start)
    plant = make_plant(backend, params=params, initial=initial, ts=ref.ts)
    try:
        res = run_closed_loop(plant, ctrl, ref, sensors=make_sensors(cond, ref.ts),
                              initial=initial, mass=params.mass)
    finally:
        plant.close()
    m = res.metrics
    return {"itae_s_mm": m.itae_s_mm, "itae_t0_s_mm": m.itae_t0_s_mm, "rmse_mm": m.rmse_mm,
            "os_mm": m.os_mm, "sse_mm": m.sse_mm, "sps_per_s": m.sps_per_s,
            "infeasible_solves": int(res.stats.get("infeasible", 0)),
            "solves": int(res.stats.get("solves", 0)), "loop_s": res.wall_s}


def evaluate(task: Mapping[str, Any]) -> dict[str, Any]:
    """Evaluate one task; never raises for a bad point (``ok = False`` and ``error``)."""
    t0 = time.perf_counter()
    out: dict[str, Any] = {"ok": True, "error": "", "pid": os.getpid()}
    try:
        out.update(run_task(task))
    except Exception as exc:  # noqa: BLE001 - blackbox boundary: any failure fails the point
        text = (exc.strerror + (f": {str(exc.filename)!r}" if exc.filename else "")
                if isinstance(exc, OSError) and exc.strerror else str(exc))
        out.update(ok=False, error=f"{type(exc).__name__}: {text}")
    else:
        bad = [k for k in ("itae_s_mm", "sps_per_s") if not math.isfinite(out[k])]
        if bad:
            out.update(ok=False, error=f"non-finite metric(s) {bad}")
    out["eval_s"] = time.perf_counter() - t0
    return out
