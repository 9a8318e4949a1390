"""Conformance checks for :class:`~controller.plant.Plant` backends.

Small named checks, in two families (as Gymnasium's ``env_checker`` splits its own):

Protocol checks, ``check(plant, n_steps)``
    What every backend owes the protocol, whatever its physics: the interface, a
    reset at t = 0 with finite, positive pressures below the supply, the exact time
    grid ``k * ts``, bad commands refused, and (for a simulator) a replay after
    ``reset`` that is identical. They only ever command all valves closed, except
    :func:`check_determinism`, which a real rig skips (``deterministic=False``): they
    are safe on hardware.
Physics checks, ``check(plant, params, n_steps)``
    What a simulated plant with parameters ``params`` must do: stay put when closed
    at rest with balanced chambers, not flow before its own ``tau_open``, and fill,
    empty and move the way its parameters say. The expected figures come from
    ``params`` (the valve delay, and the response of :class:`plant_fmu.model.PlantModel`
    with those parameters from the same measured start), never from Table 1.

:func:`check_protocol` and :func:`check_physics` run one family on plants from a
``factory`` (a callable returning an unused plant at rest, e.g. at mid-stroke with
atmospheric chambers); :func:`check_plant` runs both. A failed check raises
:class:`ConformanceError` naming it. The FMU, in-process and virtual-rig backends run
them in the tests.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from plant_fmu.params import InitialState, PlantParams

from .plant import Measurement, Plant, PlantError

ALL_OFF = (False, False, False, False)
MODE_1 = (True, False, False, True)  # fill A, exhaust B: pushes +y
MODE_2 = (False, True, True, False)  # exhaust A, fill B: pushes -y
#: The least fraction of its parameters' pressure rise and travel a mode must give.
MIN_RESPONSE_FRACTION = 0.5


class ConformanceError(AssertionError):
    """A backend violates the Plant protocol (the message names the check)."""


def _require(ok: bool, check: str, detail: str) -> None:
    if not ok:
        raise ConformanceError(f"{check}: {detail}")


def _finite(m: Measurement) -> bool:
    return all(math.isfinite(v) for v in (m.t, m.y, m.pa, m.pb, m.p_supply))


def _replay_commands(n_steps: int) -> list[tuple[bool, bool, bool, bool]]:
    return [MODE_1 if (k // 37) % 3 == 0 else MODE_2 if (k // 37) % 3 == 1 else ALL_OFF
            for k in range(n_steps)]


# -- protocol checks ----------------------------------------------------------------
def check_interface(plant: Plant, n_steps: int = 200) -> None:
    """The protocol's methods and a float sampling period ``ts > 0``."""
    _require(isinstance(plant, Plant), "protocol",
             f"{type(plant).__name__} lacks reset/step/close/ts or the context manager")
    ts = plant.ts
    _require(isinstance(ts, float) and ts > 0, "ts", f"ts = {ts!r}, expected a float > 0")


def check_reset(plant: Plant, n_steps: int = 200) -> None:
    """``reset`` returns a Measurement at t = 0, finite, with ``0 < pa, pb < p_supply``."""
    m0 = plant.reset()
    _require(isinstance(m0, Measurement), "reset", f"returned {type(m0).__name__}")
    _require(m0.t == 0.0, "reset time", f"t = {m0.t!r}, expected 0.0")
    _require(_finite(m0), "reset values", f"non-finite measurement {m0}")
    _require(m0.pa > 0 and m0.pb > 0 and m0.p_supply > m0.pa, "reset pressures",
             f"pa = {m0.pa}, pb = {m0.pb}, p_supply = {m0.p_supply} Pa")


def check_time_grid(plant: Plant, n_steps: int = 200) -> None:
    """Each step advances time by exactly one period: ``t == k * ts`` (valves closed)."""
    plant.reset()
    for k in range(1, min(n_steps, 20) + 1):
        m = plant.step(ALL_OFF)
        _require(m.t == k * plant.ts, "time grid",
                 f"t = {m.t!r} after {k} steps, expected {k * plant.ts!r}")
        _require(_finite(m), "finite", f"non-finite measurement {m} at step {k}")


def check_bad_commands(plant: Plant, n_steps: int = 200) -> None:
    """A command that is not four valve states raises ValueError."""
    plant.reset()
    for bad in ((True, False, False), (2, 0, 0, 0), "abcd", None):
        try:
            plant.step(bad)  # type: ignore[arg-type]
        except ValueError:
            continue
        raise ConformanceError(f"bad command: step({bad!r}) did not raise ValueError")


def check_determinism(plant: Plant, n_steps: int = 200) -> None:
    """The same commands after ``reset`` give the same measurements (a simulator)."""
    commands = _replay_commands(n_steps)
    plant.reset()
    a = [plant.step(c) for c in commands]
    plant.reset()
    b = [plant.step(c) for c in commands]
    _require(a == b, "determinism", "a replay after reset differs")


#: The protocol checks a real rig passes too.
PROTOCOL_CHECKS: tuple[Callable[[Plant, int], None], ...] = (
    check_interface, check_reset, check_time_grid, check_bad_commands)


def check_close(factory: Callable[[], Plant]) -> None:
    """Use after ``close`` raises PlantError; ``close`` is idempotent; the context
    manager returns the plant and closes it."""
    plant = factory()
    plant.reset()
    plant.close()
    try:
        plant.step(ALL_OFF)
    except PlantError:
        pass
    else:
        raise ConformanceError("closed: step() after close() did not raise PlantError")
    plant.close()  # idempotent

    other = factory()
    with other as p:
        _require(p is other, "context manager", "__enter__ did not return the plant")
        p.reset()
    try:
        other.step(ALL_OFF)
    except PlantError:
        pass
    else:
        raise ConformanceError("context manager: the plant is usable after the with block")


def check_protocol(factory: Callable[[], Plant], n_steps: int = 200,
                   deterministic: bool = True) -> None:
    """Every protocol check on plants from ``factory`` (``deterministic=False``: no
    replay check, for a real rig)."""
    checks: Sequence[Callable[[Plant, int], None]] = (
        (*PROTOCOL_CHECKS, check_determinism) if deterministic else PROTOCOL_CHECKS)
    plant = factory()
    try:
        for check in checks:
            check(plant, n_steps)
    finally:
        plant.close()
    check_close(factory)


# -- physics checks -----------------------------------------------------------------
def _expected(params: PlantParams, m0: Measurement, ts: float,
              commands: Sequence[tuple[bool, bool, bool, bool]]) -> list[tuple[float, ...]]:
    """``(y, pa, pb)`` after each command for a plant with ``params`` started at rest
    where ``m0`` was measured (the plant core, :class:`plant_fmu.model.PlantModel`)."""
    from plant_fmu.model import PlantModel

    model = PlantModel(params, InitialState(y0=m0.y, ydot0=0.0, pa0=m0.pa, pb0=m0.pb))
    out: list[tuple[float, ...]] = []
    for k, c in enumerate(commands):
        model.step(k * ts, ts, c, 0.0)
        out.append((float(model.x[0]), float(model.x[2]), float(model.x[3])))
    return out


def check_rest(plant: Plant, params: PlantParams, n_steps: int = 200) -> None:
    """All valves closed, at rest, balanced chambers: nothing moves."""
    m0 = plant.reset()
    for _ in range(min(n_steps, 20)):
        m = plant.step(ALL_OFF)
        _require(m.y == m0.y and m.pa == m0.pa and m.pb == m0.pb, "rest",
                 f"closed plant at rest moved at t = {m.t}: {m} vs {m0}")


def check_valve_delay(plant: Plant, params: PlantParams, n_steps: int = 200) -> None:
    """No flow in the samples before ``params``' ``tau_open``; flow one sample after it."""
    tau = params.valves.tau_open
    m0 = plant.reset()
    ts = plant.ts
    still = max(0, math.ceil(tau / ts - 1e-9) - 1)  # samples wholly before tau_open
    trace = [plant.step(MODE_1) for _ in range(still + 2)]
    for k, m in enumerate(trace[:still], start=1):
        _require(m.pa == m0.pa and m.pb == m0.pb, "valve delay",
                 f"pa or pb changed {k * ts * 1e3:g} ms after the command, before tau_open "
                 f"= {tau * 1e3:g} ms ({m.pa} vs {m0.pa} Pa)")
    _require(trace[-1].pa != m0.pa, "valve delay",
             f"pa unchanged {(still + 2) * ts * 1e3:g} ms after the command, later than "
             f"tau_open = {tau * 1e3:g} ms")


def _check_mode(plant: Plant, params: PlantParams, n_steps: int, mode: int) -> None:
    command, fills, sign = (MODE_1, "pa", 1.0) if mode == 1 else (MODE_2, "pb", -1.0)
    empties = "pb" if fills == "pa" else "pa"
    m0 = plant.reset()
    trace = [plant.step(command) for _ in range(n_steps)]
    _require(all(_finite(m) for m in trace), "finite", f"non-finite values in mode {mode}")
    y, pa, pb = _expected(params, m0, plant.ts, [command] * n_steps)[-1]
    want = {"y": y - m0.y, "pa": pa - m0.pa, "pb": pb - m0.pb}
    got = {"y": trace[-1].y - m0.y, "pa": trace[-1].pa - m0.pa, "pb": trace[-1].pb - m0.pb}
    f = MIN_RESPONSE_FRACTION
    _require(got[fills] >= f * want[fills] > 0, f"mode {mode} fills {fills[1].upper()}",
             f"{fills} rose {got[fills]:.6g} Pa in {n_steps} steps; its parameters give "
             f"{want[fills]:.6g} Pa (at least {f:g} of it expected)")
    _require(getattr(trace[-1], empties) < getattr(trace[-1], fills),
             f"mode {mode} pressure difference",
             f"{empties} = {getattr(trace[-1], empties)} Pa not below {fills} = "
             f"{getattr(trace[-1], fills)} Pa")
    _require(sign * got["y"] >= f * sign * want["y"] > 0,
             f"mode {mode} moves {'+' if sign > 0 else '-'}y",
             f"y moved {got['y']:.6g} m in {n_steps} steps; its parameters give "
             f"{want['y']:.6g} m (at least {f:g} of it expected)")


def check_mode_1(plant: Plant, params: PlantParams, n_steps: int = 200) -> None:
    """Mode 1 fills A, empties B and moves +y, as much as ``params`` say (within
    :data:`MIN_RESPONSE_FRACTION`)."""
    _check_mode(plant, params, n_steps, 1)


def check_mode_2(plant: Plant, params: PlantParams, n_steps: int = 200) -> None:
    """Mode 2 fills B, empties A and moves -y, as much as ``params`` say."""
    _check_mode(plant, params, n_steps, 2)


PHYSICS_CHECKS: tuple[Callable[[Plant, PlantParams, int], None], ...] = (
    check_rest, check_valve_delay, check_mode_1, check_mode_2)


def check_physics(factory: Callable[[], Plant], params: PlantParams,
                  n_steps: int = 200) -> None:
    """Every physics check, with the figures of ``params`` (the plant's own)."""
    plant = factory()
    try:
        for check in PHYSICS_CHECKS:
            check(plant, params, n_steps)
    finally:
        plant.close()


def check_plant(factory: Callable[[], Plant], n_steps: int = 200,
                params: PlantParams | None = None) -> None:
    """The protocol checks and the physics checks of ``params`` (Table 1 by default)
    on plants from ``factory``; raise ConformanceError on the first failure."""
    check_protocol(factory, n_steps)
    check_physics(factory, params if params is not None else PlantParams(), n_steps)
