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
from .params import InitialState, ParameterError, PlantParams, is_number

STATUS_TEXT = {
    core.OK: "ok",
    core.ERR_NONFINITE: "the state became NaN or infinite",
    core.ERR_HISTORY_FULL: (
        f"more than {core.HISTORY_LEN} valve command changes within the valve delay"
    ),
    core.ERR_BAD_STEP: "the step size must be positive and finite",
    core.ERR_PHYSICS: "the state left physics",
    core.ERR_TOO_MUCH_WORK: (
        f"the step needs more than {core.MAX_SUBSTEPS_PER_CALL:.0e} RK4 sub-steps "
        "(about 3 s of CPU); use shorter communication steps"
    ),
}

#: |f_ext| is refused above this many times the largest air force p_supply * max(A_a, A_b).
F_EXT_FACTOR = 10.0
#: Rows of :func:`simulate`'s result (14 float64 each): 5e6 rows are 560 MB, 5000 s at 1 ms.
MAX_SIMULATE_ROWS = 5_000_000
#: Largest |time| a plant state may carry: at 1e9 s a double still resolves 1e-7 s,
#: ten times finer than the smallest sub-step (1e-6 s).
MAX_STATE_TIME = 1e9


class PlantStepError(RuntimeError):
    """The core refused or failed a step; the state is left as it was before it."""


def describe_state(x: np.ndarray, params: PlantParams) -> str:
    """Why the state ``x = [y, ydot, pa, pb]`` is not physical ("" if it is)."""
    names = ("y", "ydot", "pa", "pb")
    units = ("m", "m/s", "Pa", "Pa")
    for i in range(core.N_STATE):
        if not math.isfinite(float(x[i])):
            return f"{names[i]} = {float(x[i])!r} {units[i]} is not finite"
    y, ydot, pa, pb = (float(v) for v in x[:core.N_STATE])
    stroke = params.cylinder.stroke
    if not 0.0 <= y <= stroke:
        return f"y = {y!r} m is outside the stroke [0, {stroke!r}] m"
    if abs(ydot) > params.v_max:
        return (f"ydot = {ydot!r} m/s runs away: faster than the gas's speed of sound "
                f"{params.v_max:.6g} m/s")
    p_max = params.p_max
    for name, p in (("pa", pa), ("pb", pb)):
        if p <= 0.0:
            return f"{name} = {p!r} Pa: an absolute pressure must be > 0"
        if p > p_max:
            return (f"{name} = {p!r} Pa is above {core.P_MAX_FACTOR:g} p_supply = "
                    f"{p_max:.6g} Pa")
    return ""


def _failure_text(status: int, x_end: np.ndarray, params: PlantParams) -> str:
    text = STATUS_TEXT.get(status, f"status {status}")
    if status in (core.ERR_PHYSICS, core.ERR_NONFINITE):
        why = describe_state(x_end, params)
        if why:
            text = f"{text}: {why}"
        text += (" (check the parameters: a valve coefficient, delay or mass far from "
                 "Table 1, or a sub-step too coarse for them)")
    return text


def check_f_ext(f_ext: float, params: PlantParams) -> float:
    """``f_ext`` (N) as a float, or ParameterError: finite and within
    ``F_EXT_FACTOR`` times the largest air force ``p_supply * max(A_a, A_b)``."""
    if not is_number(f_ext) or not math.isfinite(float(f_ext)):
        raise ParameterError(f"f_ext = {f_ext!r}: expected a finite force in N")
    c = params.cylinder
    bound = F_EXT_FACTOR * params.supply.p_supply * max(c.area_a, c.area_b)
    if abs(float(f_ext)) > bound:
        raise ParameterError(f"f_ext = {f_ext!r} N: expected |f_ext| <= {bound:.6g} N "
                             f"({F_EXT_FACTOR:g} times the largest air force "
                             "p_supply max(A_a, A_b))")
    return float(f_ext)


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
        self._f_ext_ok = 0.0  # the last f_ext check_f_ext passed (the parameters are fixed)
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
        if f_ext != 0.0 and not (f_ext == self._f_ext_ok and isinstance(f_ext, float)):
            # true for NaN and non-numbers too; a force is checked once, not every step
            f_ext = self._f_ext_ok = check_f_ext(f_ext, self.params)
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
            # the core fails before touching x, or (non-physical) after: put x back
            text = _failure_text(status, self.x.copy(), self.params)
            self.x[:] = self._x_before
            raise PlantStepError(f"step at t = {t!r} s with dt = {dt!r} s failed: {text}")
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

    def load_state_dict(self, state: Any) -> None:
        """Restore what :meth:`state_dict` returned; ParameterError if it is not one.

        Checked as strictly as a parameter, before anything is changed: the right
        keys and sizes, numbers that are numbers, a physical state
        (:func:`describe_state`), valve histories that start at the beginning of
        time and increase, commands 0/1, and a finite time.
        """
        x, aux, ht, hv, t = _parse_state(state, self.params)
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


def _numbers(value: Any, what: str, n: int | None = None) -> np.ndarray:
    if not isinstance(value, list) or not all(is_number(v) for v in value):
        raise ParameterError(f"malformed plant state: {what} must be a list of numbers")
    if n is not None and len(value) != n:
        raise ParameterError(f"malformed plant state: {what} has {len(value)} values, "
                             f"expected {n}")
    return np.asarray(value, dtype=float)


def _parse_state(state: Any, params: PlantParams) -> tuple:
    """The checked arrays of a :meth:`PlantModel.state_dict`; ParameterError otherwise."""
    keys = {"x", "aux", "time", "hist_t", "hist_v"}
    if not isinstance(state, dict) or set(state) != keys:
        got = sorted(state) if isinstance(state, dict) else type(state).__name__
        raise ParameterError(f"malformed plant state: expected the keys {sorted(keys)}, "
                             f"got {got}")
    x = _numbers(state["x"], "x", core.N_STATE)
    why = describe_state(x, params)
    if why:
        raise ParameterError(f"plant state refused: {why}")
    aux = _numbers(state["aux"], "aux", core.N_AUX)
    if not np.all(np.isfinite(aux)):
        raise ParameterError("plant state refused: aux holds non-finite values")
    t = state["time"]
    if not is_number(t) or not abs(float(t)) <= MAX_STATE_TIME:
        raise ParameterError(f"plant state refused: time = {t!r}, expected a finite number "
                             f"of seconds within +-{MAX_STATE_TIME:g} (beyond it a 1 us "
                             "sub-step no longer changes the time)")
    rows_t, rows_v = state["hist_t"], state["hist_v"]
    if (not isinstance(rows_t, list) or not isinstance(rows_v, list)
            or len(rows_t) != core.N_VALVES or len(rows_v) != core.N_VALVES):
        raise ParameterError(f"malformed plant state: hist_t and hist_v need "
                             f"{core.N_VALVES} rows")
    ht, hv = [], []
    for i in range(core.N_VALVES):
        rt = _numbers(rows_t[i], f"hist_t[{i}]")
        rv = rows_v[i]
        if not 1 <= len(rt) <= core.HISTORY_LEN:
            raise ParameterError(f"malformed plant state: valve {i + 1}'s history has "
                                 f"{len(rt)} events, expected 1..{core.HISTORY_LEN}")
        if (not isinstance(rv, list) or len(rv) != len(rt)
                or any(isinstance(v, bool) or v not in (0, 1) for v in rv)):
            raise ParameterError(f"malformed plant state: hist_v[{i}] must hold "
                                 f"{len(rt)} commands 0 or 1")
        if not np.all(np.isfinite(rt)) or not np.all(np.diff(rt) > 0.0) \
                or rt[0] < core.NEG_INF_TIME:
            raise ParameterError(f"malformed plant state: hist_t[{i}] must hold finite, "
                                 f"increasing times from {core.NEG_INF_TIME:g} s on")
        if len(rt) > 1 and rt[-1] > float(t):
            raise ParameterError(f"malformed plant state: hist_t[{i}] holds a command at "
                                 f"{rt[-1]!r} s, after the state's time {float(t)!r} s")
        ht.append(rt)
        hv.append(np.asarray(rv, dtype=np.int64))
    return x, aux, ht, hv, float(t)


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
    if n + 1 > MAX_SIMULATE_ROWS:
        raise ParameterError(
            f"commands: {n} steps need {(n + 1) * (core.N_STATE + core.N_AUX) * 8 / 1e6:.0f} "
            f"MB of results; at most {MAX_SIMULATE_ROWS - 1} steps "
            f"({MAX_SIMULATE_ROWS * (core.N_STATE + core.N_AUX) * 8 / 1e6:.0f} MB) per call"
        )
    fe = np.zeros(n) if f_ext is None else np.ascontiguousarray(f_ext, dtype=float)
    if fe.shape != (n,) or not np.all(np.isfinite(fe)):
        raise ParameterError(f"f_ext: expected {n} finite values in N")
    if n and np.max(np.abs(fe)) > 0.0:
        check_f_ext(float(fe[np.argmax(np.abs(fe))]), params)
    if not (isinstance(step, (int, float)) and step > 0.0 and math.isfinite(step)):
        raise ParameterError(f"step = {step!r}: expected a finite number > 0 (s)")
    if not (isinstance(t_start, (int, float)) and math.isfinite(t_start)):
        raise ParameterError(f"t_start = {t_start!r}: expected a finite time (s)")
    out = np.empty((n + 1, core.N_STATE + core.N_AUX))
    status, k = core.simulate(initial.vector(), cmd, fe, float(t_start), float(step),
                              params.vector(), out)
    if status != core.OK:
        t = t_start + k * step
        raise PlantStepError(f"simulation failed at step {k} (t = {t:.6g} s): "
                             f"{_failure_text(status, out[k + 1, :core.N_STATE], params)}")
    return out
