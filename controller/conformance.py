"""Conformance suite for :class:`~controller.plant.Plant` backends.

``check_plant(factory)`` runs the checks against fresh plants from ``factory`` (a
callable returning an unused plant at rest at mid-stroke with atmospheric chambers,
Table 1 parameters) and raises :class:`ConformanceError` naming the first failed
check. The FMU and in-process backends run it in the tests; the HIL bridge's
virtual rig and DAQ test double can run the same function.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from .plant import Measurement, Plant, PlantError

ALL_OFF = (False, False, False, False)
MODE_1 = (True, False, False, True)  # fill A, exhaust B: pushes +y
MODE_2 = (False, True, True, False)  # exhaust A, fill B: pushes -y


class ConformanceError(AssertionError):
    """A backend violates the Plant protocol (the message names the check)."""


def _require(ok: bool, check: str, detail: str) -> None:
    if not ok:
        raise ConformanceError(f"{check}: {detail}")


def _finite(m: Measurement) -> bool:
    return all(math.isfinite(v) for v in (m.t, m.y, m.pa, m.pb, m.p_supply))


def check_plant(factory: Callable[[], Plant], n_steps: int = 200) -> None:
    """Run every check on plants from ``factory``; raise ConformanceError on failure.

    Checks: the protocol's methods; ``reset`` gives t = 0 and a finite, physical
    measurement; time advances by exactly ``k * ts``; a closed plant at rest with
    balanced chambers stays put; mode 1 moves +y and mode 2 -y, filling the right
    chamber; the valves do not flow before tau_open (4 ms);
    a replay after ``reset`` is identical; bad commands raise ValueError; use after
    ``close`` raises PlantError; the context manager closes the plant.
    """
    plant = factory()
    try:
        _require(isinstance(plant, Plant), "protocol",
                 f"{type(plant).__name__} lacks reset/step/close/ts or the context manager")
        ts = plant.ts
        _require(isinstance(ts, float) and ts > 0, "ts", f"ts = {ts!r}, expected a float > 0")
        m0 = plant.reset()
        _require(isinstance(m0, Measurement), "reset", f"returned {type(m0).__name__}")
        _require(m0.t == 0.0, "reset time", f"t = {m0.t!r}, expected 0.0")
        _require(_finite(m0), "reset values", f"non-finite measurement {m0}")
        _require(m0.pa > 0 and m0.pb > 0 and m0.p_supply > m0.pa, "reset pressures",
                 f"pa = {m0.pa}, pb = {m0.pb}, p_supply = {m0.p_supply} Pa")

        # at rest, all valves closed, equal pressures: nothing moves
        trace_off = [plant.step(ALL_OFF) for _ in range(20)]
        for k, m in enumerate(trace_off, start=1):
            _require(m.t == k * ts, "time grid", f"t = {m.t!r} after {k} steps, expected "
                                                 f"{k * ts!r}")
            _require(m.y == m0.y and m.pa == m0.pa and m.pb == m0.pb, "rest",
                     f"closed plant at rest moved at t = {m.t}: {m} vs {m0}")

        # mode 1: no flow before tau_open, then A fills, B empties, piston moves +y
        m_start = plant.reset()
        trace1 = [plant.step(MODE_1) for _ in range(n_steps)]
        _require(trace1[2].pa == m_start.pa, "valve delay",
                 f"pa changed within 3 ms of the command ({trace1[2].pa} vs {m_start.pa})")
        _require(trace1[-1].pa > m_start.pa + 1e4, "mode 1 fills A",
                 f"pa = {trace1[-1].pa} Pa after {n_steps} steps")
        _require(trace1[-1].pb < trace1[-1].pa, "mode 1 pressure difference",
                 f"pb = {trace1[-1].pb} Pa not below pa = {trace1[-1].pa} Pa")
        _require(trace1[-1].y > m_start.y + 1e-3, "mode 1 moves +y",
                 f"y = {trace1[-1].y} m from {m_start.y} m")
        _require(all(_finite(m) for m in trace1), "finite", "non-finite values in mode 1")

        # determinism: the same commands after reset give the same measurements
        commands = [MODE_1 if (k // 37) % 3 == 0 else MODE_2 if (k // 37) % 3 == 1
                    else ALL_OFF for k in range(n_steps)]
        plant.reset()
        a = [plant.step(c) for c in commands]
        plant.reset()
        b = [plant.step(c) for c in commands]
        _require(a == b, "determinism", "a replay after reset differs")

        # mode 2 moves -y
        m_start = plant.reset()
        trace2 = [plant.step(MODE_2) for _ in range(n_steps)]
        _require(trace2[-1].y < m_start.y - 1e-3, "mode 2 moves -y",
                 f"y = {trace2[-1].y} m from {m_start.y} m")
        _require(trace2[-1].pb > m_start.pb + 1e4, "mode 2 fills B",
                 f"pb = {trace2[-1].pb} Pa")

        for bad in ((True, False, False), (2, 0, 0, 0), "abcd", None):
            try:
                plant.step(bad)  # type: ignore[arg-type]
            except ValueError:
                continue
            raise ConformanceError(f"bad command: step({bad!r}) did not raise ValueError")
    finally:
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
