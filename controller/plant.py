"""One Plant protocol for every backend, and the FMU and in-process backends.

A :class:`Plant` is sampled at ``ts`` (1 ms, Table 1): :meth:`Plant.reset` returns the
first :class:`Measurement`, each :meth:`Plant.step` applies a :class:`ValveCommand`
for one sample period and returns the measurement at the end of it. Experiments
depend only on this protocol; :func:`controller.conformance.check_plant` checks a
backend against it.

Backends
--------
:class:`FmuPlant`
    The ``PneumaticCylinder.fmu`` through fmpy's ``FMU2Slave`` (default for
    experiments).
:class:`InProcessPlant`
    :class:`plant_fmu.model.PlantModel` in this process (the fast path). Both run
    :func:`plant_fmu.core.step_with_commands` on the same numbers, so they agree
    bit for bit.

Time is counted as ``n * ts`` (no accumulated drift). Units: s, m, Pa absolute.
"""

from __future__ import annotations

import threading
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Protocol, TypeVar, runtime_checkable

from plant_fmu.model import PlantModel, PlantStepError
from plant_fmu.params import PARAMETER_INFO, InitialState, ParameterError, PlantParams

from .clock import TS, check_ts


class PlantError(RuntimeError):
    """A plant backend failed (names the backend, the time and the cause)."""


class PlantClosedError(PlantError):
    """The plant was used after :meth:`Plant.close`."""


@dataclass(frozen=True, slots=True)
class Measurement:
    """What the rig's sensors give at one sample.

    Attributes
    ----------
    t : float
        Time of the sample (s).
    y : float
        Piston position (m), encoder.
    pa, pb : float
        Chamber pressures (Pa absolute).
    p_supply : float
        Supply pressure (Pa absolute), the third pressure sensor.
    """

    t: float
    y: float
    pa: float
    pb: float
    p_supply: float


@runtime_checkable
class Plant(Protocol):
    """The protocol every plant backend implements."""

    ts: float

    def reset(self, initial: InitialState | None = None) -> Measurement:
        """Back to ``initial`` (or the construction-time state) at t = 0."""
        ...

    def step(self, command: Sequence[bool]) -> Measurement:
        """Apply ``command`` (v1..v4) at the current time for one period ``ts``."""
        ...

    def close(self) -> None:
        """Release resources; further use raises :class:`PlantClosedError`."""
        ...

    def __enter__(self) -> Plant: ...

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None: ...


def check_command(command: Sequence[bool], backend: str) -> tuple[bool, bool, bool, bool]:
    """``command`` as four bools (v1..v4); ValueError naming ``backend`` and the value."""
    try:
        n = len(command)
    except TypeError:
        raise ValueError(f"{backend}: command = {command!r}, expected 4 valve states") from None
    if n != 4:
        raise ValueError(f"{backend}: command = {command!r}, expected 4 valve states (v1..v4)")
    out = []
    for i, v in enumerate(command):
        if v not in (0, 1, True, False):
            raise ValueError(f"{backend}: command v{i + 1} = {v!r}, expected a bool or 0/1")
        out.append(bool(v))
    return out[0], out[1], out[2], out[3]


_B = TypeVar("_B", bound="_Base")


class _Base:
    ts: float
    _closed: bool = False

    def __enter__(self: _B) -> _B:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:  # each backend releases its own resources
        raise NotImplementedError

    def _check_open(self) -> None:
        if self._closed:
            raise PlantClosedError(f"{type(self).__name__} is closed")


def _mid_stroke(params: PlantParams) -> InitialState:
    """A plant's default initial state: at rest mid-stroke (InitialState's defaults,
    y0 = 0.3 m, for Table 1's 0.6 m stroke, so a shorter stroke does not refuse the
    plant's own default; a run resets to its reference's first position anyway)."""
    return InitialState(y0=0.5 * params.cylinder.stroke)


class InProcessPlant(_Base):
    """The plant core in this process (:class:`plant_fmu.model.PlantModel`).

    Parameters
    ----------
    params : PlantParams, optional
        Plant parameters (Table 1 by default).
    initial : InitialState, optional
        Initial state used by :meth:`reset` without argument.
    ts : float
        Sampling period (s).
    """

    def __init__(self, params: PlantParams | None = None, initial: InitialState | None = None,
                 ts: float = TS) -> None:
        self.params = params if params is not None else PlantParams()
        self.initial = initial if initial is not None else _mid_stroke(self.params)
        self.ts = check_ts("", ts, ParameterError)
        self._model = PlantModel(self.params, self.initial)
        self._n = 0
        self._closed = False

    def _measure(self) -> Measurement:
        x = self._model.x
        return Measurement(self._n * self.ts, float(x[0]), float(x[2]), float(x[3]),
                           self.params.supply.p_supply)

    def reset(self, initial: InitialState | None = None) -> Measurement:
        """Back to ``initial`` (or the construction-time state) at t = 0."""
        self._check_open()
        if initial is not None:
            initial.check(self.params)
            self.initial = initial
        self._model.reset(self.initial, 0.0)
        self._n = 0
        return self._measure()

    def step(self, command: Sequence[bool]) -> Measurement:
        """Apply ``command`` for one sample period and return the next measurement."""
        self._check_open()
        cmd = check_command(command, "InProcessPlant")
        t = self._n * self.ts
        try:
            self._model.step(t, self.ts, cmd, 0.0)
        except PlantStepError as exc:
            raise PlantError(f"InProcessPlant: step at t = {t:.6f} s failed: {exc}") from exc
        self._n += 1
        return self._measure()

    @property
    def model(self) -> PlantModel:
        """The model this backend advances (the compiled loop, :mod:`controller.loop`,
        advances it in place and then calls :meth:`advanced`)."""
        return self._model

    def advanced(self, n: int) -> None:
        """``n`` samples were applied to :attr:`model` since :meth:`reset`."""
        self._n = n

    @property
    def true_state(self) -> tuple[float, float, float, float]:
        """The exact plant state ``(y, ydot, pa, pb)`` (m, m/s, Pa, Pa), for logging."""
        x = self._model.x
        return float(x[0]), float(x[1]), float(x[2]), float(x[3])

    def close(self) -> None:
        """Release the model (idempotent)."""
        self._closed = True


# ---------------------------------------------------------------------------
# FMU backend
# ---------------------------------------------------------------------------
_FMU_LOCK = threading.Lock()
_EXTRACTED: dict[str, str] = {}


def default_fmu_path() -> Path:
    """:func:`plant_fmu.build.default_fmu_path` (the cached build of the current plant
    sources, ``$PNEUMATIC_SERVO_FMU`` overriding it), a failure as :class:`PlantError`."""
    try:
        from plant_fmu.build import BuildError
        from plant_fmu.build import default_fmu_path as build_default
    except ImportError as exc:  # pythonfmu (the FMU build) is not installed
        raise PlantError(f"cannot build the plant FMU: {exc}") from exc
    try:
        return build_default()
    except BuildError as exc:
        raise PlantError(str(exc)) from exc


def _md_defaults(md: object, where: str) -> PlantParams:
    """The plant parameters of a model description's start values (:func:`fmu_defaults`)."""
    values: dict[str, float] = {}
    for v in md.modelVariables:  # type: ignore[attr-defined]
        if v.name in PARAMETER_INFO and v.causality == "parameter" and v.start is not None:
            try:
                values[v.name] = float(v.start)
            except (TypeError, ValueError):
                raise PlantError(f"{where}: parameter {v.name} has start value {v.start!r}, "
                                 "expected a number") from None
    try:
        return PlantParams.from_flat(values)
    except ParameterError as exc:
        raise PlantError(f"{where}: its parameter defaults are not a valid plant ({exc})"
                         ) from None


def fmu_defaults(fmu_path: str | Path) -> PlantParams:
    """The plant an FMU simulates unless told otherwise: the start values of its
    parameters in its ``modelDescription.xml`` (Table 1 for a plain build; the baked
    values for one of ``pneumatic-plant build --params``). A name the FMU lacks takes
    Table 1's value. :class:`PlantError` names the file if it cannot be read or its
    defaults are not a valid plant."""
    from fmpy import read_model_description

    path = Path(fmu_path)
    where = f"FMU {str(path)!r}"
    if not path.is_file():
        raise PlantError(f"{where}: no such file")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # noqa: BLE001 - fmpy raises plain Exception; zip, XML errors
        raise PlantError(f"{where} cannot be read as an FMU ({type(exc).__name__}: {exc})"
                         ) from None
    return _md_defaults(md, where)


def differences(params: PlantParams, base: PlantParams | None = None) -> dict[str, float]:
    """The flat parameters of ``params`` that differ from ``base`` (Table 1)."""
    ref = (base if base is not None else PlantParams()).flat()
    return {k: v for k, v in params.flat().items() if v != ref[k]}


class FmuPlant(_Base):
    """The plant FMU (FMI 2.0 co-simulation) through fmpy's ``FMU2Slave``.

    Parameters
    ----------
    fmu_path : path, optional
        The ``PneumaticCylinder.fmu``; built by :func:`default_fmu_path` if omitted.
    params : PlantParams, optional
        Set on the FMU's parameters (every flat name of :meth:`PlantParams.flat`).
        Omitted: the FMU's own defaults (:func:`fmu_defaults`: an FMU built with
        ``pneumatic-plant build --params`` simulates its baked plant, not Table 1);
        :attr:`params` is then what the FMU simulates, :attr:`fmu_defaults` always
        its defaults.
    initial : InitialState, optional
        Set on ``y0, ydot0, pa0, pb0``.
    ts : float
        Communication step = sampling period (s).
    """

    def __init__(self, fmu_path: str | Path | None = None, params: PlantParams | None = None,
                 initial: InitialState | None = None, ts: float = TS) -> None:
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        if params is not None and initial is not None:
            initial.check(params)
        self.ts = check_ts("", ts, ParameterError)
        self._instantiated = False
        self._closed = True  # until instantiated: close() has nothing to free
        self._root_cause = ""
        self._messages: list[str] = []
        path = Path(fmu_path) if fmu_path is not None else default_fmu_path()
        if not path.is_file():
            raise PlantError(f"FmuPlant: fmu_path = {str(path)!r}: no such file")
        expected = ("expected an FMI 2.0 FMU (a ZIP archive with modelDescription.xml, "
                    "as `pneumatic-plant build` writes)")
        if not zipfile.is_zipfile(path):
            raise PlantError(f"FmuPlant: fmu_path = {str(path)!r} is not an FMU: {expected}")
        key = str(path.resolve())
        try:
            md = read_model_description(key, validate=False)
            with _FMU_LOCK:
                if key not in _EXTRACTED or not Path(_EXTRACTED[key]).is_dir():
                    _EXTRACTED[key] = extract(key)
        except Exception as exc:  # noqa: BLE001 - fmpy raises plain Exception; zip, XML errors
            raise PlantError(f"FmuPlant: fmu_path = {str(path)!r} cannot be read as an FMU "
                             f"({type(exc).__name__}: {exc}); {expected}") from None
        if md.coSimulation is None:
            raise PlantError(f"FmuPlant: fmu_path = {str(path)!r} has no co-simulation "
                             f"interface; {expected}")
        self.fmu_defaults = _md_defaults(md, f"FmuPlant: fmu_path = {str(path)!r}")
        self.params = params if params is not None else self.fmu_defaults
        self.initial = initial if initial is not None else _mid_stroke(self.params)
        self.initial.check(self.params)
        self._vr = {v.name: v.valueReference for v in md.modelVariables}
        missing = [n for n in ("v1", "v2", "v3", "v4", "y", "pa", "pb", "ydot")
                   if n not in self._vr]
        if missing:
            raise PlantError(f"FmuPlant: {path.name} lacks the variables {missing}")
        self._vr_in = [self._vr[f"v{i}"] for i in range(1, 5)]
        self._vr_out = [self._vr["y"], self._vr["pa"], self._vr["pb"], self._vr["ydot"]]
        self._fmu = FMU2Slave(guid=md.guid, unzipDirectory=_EXTRACTED[key],
                              modelIdentifier=md.coSimulation.modelIdentifier,
                              instanceName="plant")
        self._n = 0
        self._last = (self.initial.y0, self.initial.pa0, self.initial.pb0, self.initial.ydot0)
        self._callbacks = self._make_callbacks()
        try:
            self._fmu.instantiate(callbacks=self._callbacks)
        except Exception as exc:  # fmpy raises plain Exception subclasses
            said = "; ".join(self._messages) or str(exc)
            raise PlantError(f"FmuPlant: instantiate {str(path)!r} failed: {said}") from exc
        self._closed = False
        self._instantiated = True

    def _make_callbacks(self):
        """fmpy callbacks whose logger keeps the FMU's error messages (the cause of
        a refused call) instead of only printing them."""
        from fmpy.fmi2 import defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

        def log(env, instance, status, category, message):
            if status >= 3:  # fmi2Error, fmi2Fatal
                text = message.decode("utf-8", "replace") if message else ""
                self._messages.append(text)

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(log)
        cb.allocateMemory = defaultCallbacks.allocateMemory
        cb.freeMemory = defaultCallbacks.freeMemory
        try:
            from ctypes import byref

            from fmpy.logging import addLoggerProxy

            addLoggerProxy(byref(cb))  # formats the C varargs message for Python
        except Exception:  # noqa: BLE001 - the shim passes preformatted messages anyway
            pass
        self._log = log
        return cb

    def _call(self, what: str, fn, *args):
        """Call the FMU; on a refusal raise PlantError with the FMU's own message.

        The first refusal's message is the root cause: it is kept and repeated in
        every later error of this plant.
        """
        self._messages.clear()
        try:
            return fn(*args)
        except Exception as exc:
            t = self._n * self.ts
            said = next((m for m in self._messages if m), str(exc))
            if not self._root_cause:
                self._root_cause = said
            elif self._root_cause not in said:
                said = f"{said} (first error: {self._root_cause})"
            raise PlantError(f"FmuPlant: {what} at t = {t:.6f} s failed: {said}") from exc

    def _initialise(self) -> None:
        values = dict(self.params.flat())
        values.update(y0=self.initial.y0, ydot0=self.initial.ydot0, pa0=self.initial.pa0,
                      pb0=self.initial.pb0)
        unknown = [n for n in values if n not in self._vr]
        if unknown:
            raise PlantError(f"FmuPlant: the FMU has no parameters {unknown}")
        self._call("setupExperiment", self._fmu.setupExperiment, None, 0.0)
        self._call("enterInitializationMode", self._fmu.enterInitializationMode)
        self._call("setReal(parameters)", self._fmu.setReal,
                   [self._vr[n] for n in values], [float(v) for v in values.values()])
        self._call("exitInitializationMode", self._fmu.exitInitializationMode)

    def _measure(self) -> Measurement:
        y, pa, pb, ydot = self._call("getReal", self._fmu.getReal, self._vr_out)
        self._last = (y, pa, pb, ydot)
        return Measurement(self._n * self.ts, y, pa, pb, self.params.supply.p_supply)

    def reset(self, initial: InitialState | None = None) -> Measurement:
        """Reset the FMU (``fmi2Reset``) and initialise it at t = 0."""
        self._check_open()
        if initial is not None:
            initial.check(self.params)
            self.initial = initial
        if self._n > 0 or getattr(self, "_initialised", False):
            self._call("reset", self._fmu.reset)
            self._root_cause = ""  # fmi2Reset clears the FMU's error state
        self._n = 0
        self._initialise()
        self._initialised = True
        return self._measure()

    def step(self, command: Sequence[bool]) -> Measurement:
        """Set v1..v4, ``doStep`` one period, read y, pa, pb."""
        self._check_open()
        if not getattr(self, "_initialised", False):
            raise PlantError("FmuPlant: call reset() before step()")
        cmd = check_command(command, "FmuPlant")
        self._call("setBoolean", self._fmu.setBoolean, self._vr_in, list(cmd))
        self._call("doStep", self._fmu.doStep, self._n * self.ts, self.ts)
        self._n += 1
        return self._measure()

    @property
    def true_state(self) -> tuple[float, float, float, float]:
        """The FMU's ``(y, ydot, pa, pb)`` at the last sample (m, m/s, Pa, Pa)."""
        y, pa, pb, ydot = self._last
        return y, ydot, pa, pb

    def close(self) -> None:
        """Terminate and free the FMU instance (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._instantiated:
            try:
                if getattr(self, "_initialised", False):
                    self._fmu.terminate()
            finally:
                self._fmu.freeInstance()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - never raise from a finaliser
            pass


BACKENDS = ("fmu", "inprocess")


def make_plant(backend: str, params: PlantParams | None = None,
               initial: InitialState | None = None, ts: float = TS,
               fmu_path: str | Path | None = None) -> Plant:
    """Construct a plant by backend name (``"fmu"`` or ``"inprocess"``)."""
    if backend == "fmu":
        return FmuPlant(fmu_path, params, initial, ts)
    if backend == "inprocess":
        return InProcessPlant(params, initial, ts)
    raise ValueError(f"backend = {backend!r}: expected one of {BACKENDS}")
