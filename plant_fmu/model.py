"""A stateful plant around the compiled core: the one object every backend drives.

:class:`PlantModel` owns the state vector, the valve command history and the scratch
space, and advances them with :func:`plant_fmu.core.step_with_commands`. The FMU
slave, the in-process backend and the virtual rig all use it, so they run the same
code on the same numbers. It depends only on numpy, numba and this package's
``core`` and ``params`` (the FMU carries it in its resources).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from . import core
from .params import InitialState, ParameterError, PlantParams

STATUS_TEXT = {
    core.OK: "ok",
    core.ERR_NONFINITE: "the state became NaN or infinite",
    core.ERR_HISTORY_FULL: (
        f"more than {core.HISTORY_LEN} valve command changes within the valve delay"
    ),
    core.ERR_BAD_STEP: "the step size must be positive and finite",
}


class PlantStepError(RuntimeError):
    """The core refused or failed a step; the state is left as it was before it."""


class PlantModel:
    """The plant's state and one method to advance it.

    Parameters
    ----------
    params:
        Physical parameters (SI units), Table 1 by default.
    initial:
        Initial position, velocity and pressures.
    """

    def __init__(self, params: PlantParams | None = None,
                 initial: InitialState | None = None) -> None:
        self.params = params if params is not None else PlantParams()
        self.initial = initial if initial is not None else InitialState()
        self.initial.check(self.params)
        self.prm = self.params.vector()
        self.x = np.empty(core.N_STATE)
        self._x_before = np.empty(core.N_STATE)
        self.hist_t, self.hist_v, self.hist_n = core.new_history()
        self.work, self.iwork = core.new_workspace()
        self.aux = np.zeros(core.N_AUX)
        self.cmd = np.zeros(core.N_VALVES)
        self.time = 0.0
        self.reset()

    def reset(self, initial: InitialState | None = None, time: float = 0.0) -> None:
        """Back to the initial state at ``time`` with all valves de-energized since ever."""
        if initial is not None:
            initial.check(self.params)
            self.initial = initial
        self.x[:] = self.initial.vector()
        core.init_history(self.hist_t, self.hist_v, self.hist_n)
        self.cmd[:] = 0.0
        self.time = float(time)
        core.flows_and_forces(self.x, self.cmd, 0.0, self.prm, self.aux)

    def step(self, t: float, dt: float, valves: Sequence[float], f_ext: float = 0.0) -> None:
        """Apply ``valves`` (4 values, nonzero = energized) at ``t`` and advance by ``dt``.

        Raises :class:`PlantStepError` if the core fails; the state ``x`` is then
        left as it was before the call. The command history keeps ``valves`` unless
        it was full, in which case it is unchanged.
        """
        cmd = self.cmd
        cmd[0] = 1.0 if valves[0] else 0.0
        cmd[1] = 1.0 if valves[1] else 0.0
        cmd[2] = 1.0 if valves[2] else 0.0
        cmd[3] = 1.0 if valves[3] else 0.0
        self._x_before[:] = self.x
        status = core.step_with_commands(self.x, self.hist_t, self.hist_v, self.hist_n,
                                         float(t), float(dt), cmd, float(f_ext), self.prm,
                                         self.aux, self.work, self.iwork)
        if status != core.OK:
            # the core fails before touching x, or (non-finite) after: put x back
            self.x[:] = self._x_before
            raise PlantStepError(
                f"step at t = {t!r} s with dt = {dt!r} s failed: {STATUS_TEXT[status]}"
            )
        self.time = t + dt

    # -- exact state, for FMU get/set/serialize ------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The whole internal state as JSON-able data (floats round-trip exactly)."""
        n = [int(v) for v in self.hist_n]
        return {
            "x": [float(v) for v in self.x],
            "aux": [float(v) for v in self.aux],
            "time": float(self.time),
            "hist_t": [[float(v) for v in self.hist_t[i, :n[i]]] for i in range(core.N_VALVES)],
            "hist_v": [[int(v) for v in self.hist_v[i, :n[i]]] for i in range(core.N_VALVES)],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned; raises ParameterError if malformed."""
        try:
            x = np.asarray(state["x"], dtype=float)
            aux = np.asarray(state["aux"], dtype=float)
            ht = [np.asarray(r, dtype=float) for r in state["hist_t"]]
            hv = [np.asarray(r, dtype=np.int64) for r in state["hist_v"]]
            t = float(state["time"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ParameterError(f"malformed plant state: {exc}") from None
        if x.shape != (core.N_STATE,) or aux.shape != (core.N_AUX,) or len(ht) != core.N_VALVES:
            raise ParameterError("malformed plant state: wrong array sizes")
        for i in range(core.N_VALVES):
            if not 1 <= len(ht[i]) <= core.HISTORY_LEN or len(hv[i]) != len(ht[i]):
                raise ParameterError(f"malformed plant state: history of valve {i + 1}")
        self.x[:] = x
        self.aux[:] = aux
        self.time = t
        for i in range(core.N_VALVES):
            k = len(ht[i])
            self.hist_t[i, :k] = ht[i]
            self.hist_v[i, :k] = hv[i]
            self.hist_n[i] = k

    # -- convenience ---------------------------------------------------------
    @property
    def y(self) -> float:
        return float(self.x[core.X_Y])

    @property
    def ydot(self) -> float:
        return float(self.x[core.X_YDOT])

    @property
    def pa(self) -> float:
        return float(self.x[core.X_PA])

    @property
    def pb(self) -> float:
        return float(self.x[core.X_PB])


def simulate(params: PlantParams, initial: InitialState, commands: np.ndarray,
             step: float = 1e-3, f_ext: np.ndarray | None = None,
             t_start: float = 0.0) -> np.ndarray:
    """Run a whole valve sequence in one compiled call (the fast path for tuning).

    ``commands`` has shape (n, 4). Returns an array of shape (n + 1, 4 + N_AUX):
    the state ``[y, ydot, pa, pb]`` at each communication point followed by the
    aux outputs (``core.AUX_*``). Raises :class:`PlantStepError` on failure.
    """
    initial.check(params)
    cmd = np.ascontiguousarray(commands, dtype=float)
    if cmd.ndim != 2 or cmd.shape[1] != core.N_VALVES:
        raise ParameterError(f"commands: expected shape (n, 4), got {cmd.shape}")
    if not np.all(np.isfinite(cmd)):
        raise ParameterError("commands: expected finite values (0/1 per valve)")
    n = cmd.shape[0]
    fe = np.zeros(n) if f_ext is None else np.ascontiguousarray(f_ext, dtype=float)
    if fe.shape != (n,) or not np.all(np.isfinite(fe)):
        raise ParameterError(f"f_ext: expected {n} finite values in N")
    if not (step > 0.0 and math.isfinite(step)):
        raise ParameterError(f"step = {step!r}: expected a finite number > 0 (s)")
    out = np.empty((n + 1, core.N_STATE + core.N_AUX))
    status = core.simulate(initial.vector(), cmd, fe, float(t_start), float(step),
                           params.vector(), out)
    if status != core.OK:
        raise PlantStepError(f"simulation failed: {STATUS_TEXT[status]}")
    return out
