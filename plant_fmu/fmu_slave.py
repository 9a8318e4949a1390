"""The FMI 2.0 co-simulation slave: wiring between pythonfmu and :class:`PlantModel`.

No physics here. Inputs and parameters are checked when they are set, the model
is built when initialization ends, and each ``do_step`` is one call of the core.
The build (:mod:`plant_fmu.build`) copies this file into the FMU under a name
unique to the build, next to a copy of the runtime package, whose name it writes
into ``RUNTIME_PACKAGE`` below.
"""

from __future__ import annotations

import functools
import importlib
import json
import math
import os
import shutil
import sys
import tempfile
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

RUNTIME_PACKAGE = "plant_fmu"  # replaced by the build

#: True while pythonfmu 0.7.0 runs this script again. Its fmi2Instantiate (findClass)
#: executes the module's source once more, with the module's globals and fresh
#: locals, and keeps every class of that run alive (it leaks a list of each one's
#: MRO): a new slave class with all its methods per instance, about 60 kB a cycle.
#: That run ends by leaving only the class defined at import in its locals (see the
#: end of this file), so nothing it creates outlives it.
_RERUN = globals() is not locals() and isinstance(globals().get("PneumaticCylinder"), type)


#: Set when the cached runtime copy differed from the FMU's own and was replaced (or
#: could not be): the first instance logs it as a warning.
_CACHE_NOTE: list[str] = []


def _package_files(folder: Path) -> dict[str, bytes] | None:
    """The files of a runtime package folder (name -> bytes), ``__pycache__`` aside;
    None if it holds anything but regular files there."""
    files: dict[str, bytes] = {}
    for entry in os.scandir(folder):
        if entry.name == "__pycache__" and entry.is_dir(follow_symlinks=False):
            continue
        if not entry.is_file(follow_symlinks=False):
            return None
        with open(entry.path, "rb") as f:
            files[entry.name] = f.read()
    return files


def _cache_differs(src: Path, dst: Path) -> str:
    """Why the cached copy ``dst`` is not the FMU's runtime package ``src`` ("" if it is)."""
    want = _package_files(src)
    have = _package_files(dst)
    if want is None:
        return "the FMU's own copy is unreadable"
    if have is None:
        return "it holds something other than the package's files"
    for name in sorted(set(want) | set(have)):
        if want.get(name) != have.get(name):
            what = ("is missing" if name not in have else "is not the FMU's"
                    if name in want else "is not in the FMU")
            return f"{name} {what}"
    return ""


def _unpack(src: Path, root: Path, dst: Path) -> None:
    """Copy ``src`` to ``dst`` (in ``root``) through a temporary folder and a rename; a
    differing ``dst`` is moved aside first and removed."""
    root.mkdir(mode=0o700, parents=True, exist_ok=True)  # this user's only
    tmp = Path(tempfile.mkdtemp(dir=root, prefix=".tmp-"))
    try:
        shutil.copytree(src, tmp / RUNTIME_PACKAGE,
                        ignore=shutil.ignore_patterns("__pycache__"))
        if dst.exists():
            os.replace(dst, tmp / "stale")
        try:
            os.replace(tmp / RUNTIME_PACKAGE, dst)
        except OSError:
            pass  # another process won the race: its copy is checked below
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _use_stable_runtime_copy() -> None:
    """Import the runtime package from a per-user cache instead of the FMU's temp dir.

    Hosts extract the FMU to a new temporary folder each time, which would make numba
    compile the core anew (seconds) in every process. The runtime package's name
    carries a digest of its sources, so a copy under ~/.cache (or
    $PNEUMATIC_FMU_CACHE) is content-addressed and its numba cache stays valid.

    The cached copy is used only if its files are byte for byte the FMU's own (an
    edited file there would change the physics of every FMU with that digest): a copy
    that differs is replaced by the FMU's; if that fails too, the FMU's own copy is
    used (numba then compiles in this process). Either is noted in ``_CACHE_NOTE``.
    Reading both copies costs about a millisecond, once per process and FMU.
    """
    if RUNTIME_PACKAGE == "plant_fmu" or RUNTIME_PACKAGE in sys.modules:
        return
    src = next((Path(p) / RUNTIME_PACKAGE for p in sys.path
                if p and (Path(p) / RUNTIME_PACKAGE / "core.py").is_file()), None)
    if src is None:
        return
    root = Path(os.environ.get("PNEUMATIC_FMU_CACHE")
                or Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
                / "pneumatic-cylinder-fmu")
    dst = root / RUNTIME_PACKAGE
    try:
        why = _cache_differs(src, dst) if dst.is_dir() else "absent"
        if why:
            _unpack(src, root, dst)
            if why != "absent":
                _CACHE_NOTE.append(f"the cached runtime copy {dst} differed from the FMU's "
                                   f"({why}): replaced by the FMU's")
            why = _cache_differs(src, dst)
        if why:
            _CACHE_NOTE[:] = [f"the cached runtime copy {dst} differs from the FMU's ({why}) "
                              "and could not be replaced: the FMU's own copy is used"]
            return
        sys.path.insert(0, str(root))
    except OSError as exc:
        _CACHE_NOTE[:] = [f"the cached runtime copy {dst} could not be checked or written "
                          f"({exc.strerror or exc}): the FMU's own copy is used"]
        return


_use_stable_runtime_copy()

_rt = importlib.import_module(RUNTIME_PACKAGE)
_interface = importlib.import_module(RUNTIME_PACKAGE + ".interface")
_params = importlib.import_module(RUNTIME_PACKAGE + ".params")
_model = importlib.import_module(RUNTIME_PACKAGE + ".model")
_core = importlib.import_module(RUNTIME_PACKAGE + ".core")

_CAUSALITY = {"input": Fmi2Causality.input, "output": Fmi2Causality.output,
              "parameter": Fmi2Causality.parameter}
_VARIABILITY = {"continuous": Fmi2Variability.continuous,
                "discrete": Fmi2Variability.discrete, "fixed": Fmi2Variability.fixed}
_OUTPUT_INDEX = {
    "y": ("x", _core.X_Y), "ydot": ("x", _core.X_YDOT), "pa": ("x", _core.X_PA),
    "pb": ("x", _core.X_PB),
    "valve_open_1": ("aux", _core.AUX_OPEN_1), "valve_open_2": ("aux", _core.AUX_OPEN_2),
    "valve_open_3": ("aux", _core.AUX_OPEN_3), "valve_open_4": ("aux", _core.AUX_OPEN_4),
    "mdot_1": ("aux", _core.AUX_MDOT_1), "mdot_2": ("aux", _core.AUX_MDOT_2),
    "mdot_3": ("aux", _core.AUX_MDOT_3), "mdot_4": ("aux", _core.AUX_MDOT_4),
    "f_friction": ("aux", _core.AUX_F_FRICTION),
    "f_pneumatic": ("aux", _core.AUX_F_PNEUMATIC),
}
_INITIAL_NAMES = ("y0", "ydot0", "pa0", "pb0")
_PHASES = ("instantiated", "initialization", "stepping", "terminated", "error")
#: A serialized state is a few kB (at most 4 x 256 valve events); anything far
#: larger is not one of ours and is refused before it is parsed.
_MAX_STATE_BYTES = 1 << 20
#: Tolerance of a communication point against the FMU's time (see communication_tolerance).
TIME_RTOL = 1e-9
STEP_RTOL = 1e-6
#: Key of the placeholder that _fmu_state_from_bytes returns for bytes it refuses:
#: pythonfmu calls it on the class (no instance to log through), so the reason
#: travels in the state; the C shim spots the key, logs the reason and returns
#: fmi2Error, and without the shim fmi2SetFMUstate refuses it.
INVALID_STATE_KEY = "__invalid_state__"


#: The C shim's framing of a serialized state (fmi2SerializeFMUstate): the magic, the
#: payload's length (8 bytes) and CRC-32 (4 bytes), 4 zero bytes, all little-endian,
#: then the slave's JSON (see plant_fmu/native/fmi2_status_shim.c).
STATE_MAGIC = b"PCYLST\x00\x01"
STATE_HEADER = 24


def frame_state(payload: bytes) -> bytes:
    """``payload`` (the slave's state bytes) framed as the shim serializes it."""
    return (STATE_MAGIC + len(payload).to_bytes(8, "little")
            + zlib.crc32(payload).to_bytes(4, "little") + bytes(4) + payload)


def unframe_state(blob: bytes) -> bytes:
    """The slave's bytes inside a state serialized by the shim; ValueError if ``blob``
    is not one (wrong magic, length or checksum)."""
    if len(blob) < STATE_HEADER or blob[:8] != STATE_MAGIC:
        raise ValueError("not a serialized state of this FMU (no header)")
    payload = blob[STATE_HEADER:]
    if int.from_bytes(blob[8:16], "little") != len(payload):
        raise ValueError("the length in the header is not the payload's")
    if int.from_bytes(blob[16:20], "little") != zlib.crc32(payload):
        raise ValueError("the checksum in the header is not the payload's")
    return payload


def communication_tolerance(t: float, h: float) -> float:
    """How far (s) a communication point may lie from the FMU's time ``t`` for a step ``h``.

    ``TIME_RTOL * max(1 s, |t|) + STEP_RTOL * h``. The FMU starts each step at the
    importer's point, so rounding never accumulates between the two clocks: an
    importer that adds t += h computes exactly the FMU's t + h, one that counts
    (start + n h: fmpy, fmusim) differs by a few ulps (2.2e-16 |t| each); 1e-9 |t|
    is 10^6 times that, and still admits an importer whose clock drifts by its own
    rounding for up to ~10^7 steps. The 1e-6 h term admits a step size handed over
    with less precision than the time (single precision is off by 6e-8 h per step).
    What the check is for stays far outside: a repeated, skipped or backward step is
    off by a whole step. What it lets through is negligible: at the 1 ms sample time
    and t < 1 s, 2 ns, 500 times less than the core's smallest sub-step (1 us).
    ``h`` that is not positive and finite counts as 0 (the core refuses that step).
    """
    if not 0.0 < h < math.inf:
        h = 0.0
    return TIME_RTOL * max(1.0, abs(t)) + STEP_RTOL * h


def _never_raise(default: Any = None) -> Any:
    """Decorate an FMI entry point: any exception is logged and refused, never raised.

    pythonfmu 0.7.0 answers a Python exception by releasing the slave while
    keeping its pointer (the next call uses freed memory), so nothing may escape;
    ``default`` is returned instead (``False`` for ``do_step``).
    """
    def wrap(method: Any) -> Any:
        @functools.wraps(method)
        def guarded(self: PneumaticCylinder, *args: Any) -> Any:
            try:
                return method(self, *args)
            except Exception as exc:  # noqa: BLE001 - the whole point
                self._fail(f"{method.__name__} failed: {type(exc).__name__}: {exc}")
                return default(*args) if callable(default) else default
        return guarded
    return wrap


def check_fmu_state(state: Any) -> tuple[Any, Any, dict[str, Any], str, str]:
    """Validate a state of :meth:`PneumaticCylinder._get_fmu_state` as strictly as a
    parameter: ``(plant, params, values, phase, error)``, or ParameterError.

    Pure: builds a new :class:`PlantModel` and changes nothing else.
    """
    err = _params.ParameterError
    if isinstance(state, dict) and INVALID_STATE_KEY in state:
        raise err(str(state[INVALID_STATE_KEY]))
    keys = {"phase", "error", "values", "plant", "params", "initial"}
    if not isinstance(state, dict) or set(state) != keys:
        got = sorted(state) if isinstance(state, dict) else type(state).__name__
        raise err(f"expected a state with the keys {sorted(keys)}, got {got}")
    phase, error = state["phase"], state["error"]
    if phase not in _PHASES or not isinstance(error, str):
        raise err(f"phase = {phase!r}: expected one of {_PHASES}")
    for name in ("values", "params", "initial"):
        if not isinstance(state[name], dict):
            raise err(f"{name} must be a table, got {type(state[name]).__name__}")
    values = state["values"]
    expected = {v.name for v in _interface.VARIABLES if v.causality != "output"}
    if set(values) != expected:
        raise err(f"values: expected the inputs and parameters {sorted(expected)}")
    for name, value in values.items():
        var = _interface.BY_NAME[name]
        if var.type == "Boolean":
            if not isinstance(value, bool):
                raise err(f"values.{name} = {value!r}: expected true or false")
        elif not _params.is_number(value) or not math.isfinite(value):
            raise err(f"values.{name} = {value!r}: expected a finite number")
    params = _params.PlantParams.from_flat(state["params"])
    initial = _params.InitialState(**state["initial"])
    plant = _model.PlantModel(params, initial)
    plant.load_state_dict(state["plant"])
    if phase in ("stepping", "terminated"):
        set_now = {n: values[n] for n in _params.PARAMETER_INFO}
        if _params.PlantParams.from_flat(set_now) != params:
            raise err("the parameter values differ from the plant's parameters")
    _model.check_f_ext(values["f_ext"], params)
    return plant, params, values, phase, error


def _forget_repeated_path(resources: Any) -> None:
    """Drop the copies of ``resources`` from ``sys.path`` after its first entry.

    pythonfmu 0.7.0 inserts the resource folder at the front of ``sys.path`` at every
    fmi2Instantiate and never removes it: one more entry per instance.
    """
    try:
        if sys.path and sys.path[0] == resources:
            sys.path[1:] = [p for p in sys.path[1:] if p != resources]
    except Exception:  # noqa: BLE001 - never into pythonfmu
        pass


class _NoSuchType:
    """The FMU has no Integer or String variables: every reference of those is refused."""


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number of a valid state")


class PneumaticCylinder(Fmi2Slave):
    """Double-acting cylinder with four on/off valves (Table 1 defaults)."""

    author = "pneumatic-servo developers"
    description = ("Pneumatic cylinder with four two-way on/off poppet valves, adiabatic "
                   "chambers, valve delays and direction-dependent Stribeck friction")
    version = _rt.__version__
    license = "MIT"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=4.0, step_size=1e-3)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        _forget_repeated_path(self.resources)
        while _CACHE_NOTE:
            self.log(_CACHE_NOTE.pop(), Fmi2Status.warning)
        self._phase = "instantiated"
        self._error = ""
        #: setupExperiment's stopTime, or None. The start time is kept as the time of
        #: the plant (a placeholder until initialization ends), so FMU states carry it.
        self._stop_time: float | None = None
        self._values: dict[str, Any] = {}
        for var in _interface.VARIABLES:
            if var.start is not None:
                self._values[var.name] = var.start
        self._plant = _model.PlantModel()
        for var in _interface.VARIABLES:
            self._register(var)

    # -- variable wiring ------------------------------------------------------
    def _register(self, var: Any) -> None:
        name = var.name
        getter: Callable[[], Any]
        setter: Callable[[Any], None] | None
        if var.causality == "output":
            where, index = _OUTPUT_INDEX[name]
            if var.type == "Boolean":
                def get_bool(where: str = where, index: int = index) -> bool:
                    return bool(getattr(self._plant, where)[index] != 0.0)
                getter = get_bool
            else:
                def get_real(where: str = where, index: int = index) -> float:
                    return float(getattr(self._plant, where)[index])
                getter = get_real
            setter = None
        else:
            def get_value(name: str = name) -> Any:
                return self._values[name]

            def set_value(value: Any, var: Any = var) -> None:
                self._set_value(var, value)
            getter, setter = get_value, set_value
        cls = Boolean if var.type == "Boolean" else Real
        self.register_variable(cls(name, causality=_CAUSALITY[var.causality],
                                   variability=_VARIABILITY[var.variability],
                                   description=var.description, getter=getter,
                                   setter=setter))

    def _fail(self, message: str) -> None:
        """Refuse: log at error level and make the FMU unusable until reset.

        Never raise here: pythonfmu 0.7.0 answers a Python exception by releasing
        the slave object while keeping its pointer, so the next FMI call (even
        fmi2FreeInstance) would use freed memory. Refused calls therefore return
        normally; with the status shim they return fmi2Error (without it the next
        fmi2DoStep returns fmi2Discard with the reason).

        The first refusal is the root cause: it is kept, and every later message
        repeats it.
        """
        try:
            if self._error and message != self._error:
                message = f"{message} (the FMU is in error since: {self._error})"
            else:
                self._error = message
            self._phase = "error"
            self.log(message, Fmi2Status.error)
        except Exception:  # noqa: BLE001 - logging must not raise into pythonfmu either
            pass

    def _set_value(self, var: Any, value: Any) -> None:
        if self._phase in ("terminated", "error"):
            cause = f" since: {self._error}" if self._error else ""
            self.log(f"set {var.name} = {value!r} ignored: the FMU is {self._phase}{cause}",
                     Fmi2Status.error)
            return
        if var.causality == "parameter" and self._phase == "stepping":
            self._fail(f"set {var.name} = {value!r} refused: parameters are fixed after "
                       "initialization (reset the FMU first)")
            return
        if var.type == "Real":
            number = float(value) if _params.is_number(value) else math.nan
            if not math.isfinite(number):
                self._fail(f"set {var.name} = {value!r} refused: expected a finite number "
                           f"[{var.unit or '1'}]; {var.name} keeps "
                           f"{self._values[var.name]!r}")
                return
            if var.name == "f_ext" and self._phase == "stepping":
                try:
                    _model.check_f_ext(number, self._plant.params)
                except _params.ParameterError as exc:
                    self._fail(f"set f_ext refused: {exc}; f_ext keeps "
                               f"{self._values['f_ext']!r}")
                    return
            self._values[var.name] = number
        else:
            self._values[var.name] = bool(value)

    # -- getters and setters that never raise (pythonfmu's raise TypeError/KeyError) --
    # Written out (no decorator, no intermediate lists): they run on every step.
    def _bad_ref(self, what: str, vr: Any, var: Any, cls: type) -> None:
        kind = type(var).__name__ if var is not None else "no variable"
        self._fail(f"{what}: value reference {vr!r} is {kind}, expected {cls.__name__}")

    def _get(self, what: str, vrs: Any, cls: type[Any], zero: Any, conv: Any) -> list[Any]:
        try:
            out = []
            for vr in vrs:
                var = self.vars.get(vr)
                if not isinstance(var, cls):
                    self._bad_ref(what, vr, var, cls)
                    return [zero] * len(vrs)
                out.append(conv(var.getter()))
            return out
        except Exception as exc:  # noqa: BLE001 - never into pythonfmu
            self._fail(f"{what} failed: {type(exc).__name__}: {exc}")
            return [zero] * len(vrs)

    def _set(self, what: str, vrs: Any, values: Any, cls: type[Any]) -> None:
        try:
            for vr, value in zip(vrs, values, strict=True):
                var = self.vars.get(vr)
                if not isinstance(var, cls):
                    self._bad_ref(what, vr, var, cls)
                    return
                if var.setter is None:
                    self._fail(f"{what}: {var.name} is an output and cannot be set")
                    return
                var.setter(value)
        except Exception as exc:  # noqa: BLE001 - never into pythonfmu
            self._fail(f"{what} failed: {type(exc).__name__}: {exc}")

    def get_real(self, vrs: Any) -> list[float]:
        return self._get("getReal", vrs, Real, 0.0, float)

    def get_boolean(self, vrs: Any) -> list[bool]:
        return self._get("getBoolean", vrs, Boolean, False, bool)

    def set_real(self, vrs: Any, values: Any) -> None:
        self._set("setReal", vrs, values, Real)

    def set_boolean(self, vrs: Any, values: Any) -> None:
        self._set("setBoolean", vrs, values, Boolean)

    @_never_raise(lambda vrs: [0] * len(vrs))
    def get_integer(self, vrs: Any) -> list[int]:
        return self._get("getInteger", vrs, _NoSuchType, 0, int)

    @_never_raise(lambda vrs: [""] * len(vrs))
    def get_string(self, vrs: Any) -> list[str]:
        return self._get("getString", vrs, _NoSuchType, "", str)

    @_never_raise()
    def set_integer(self, vrs: Any, values: Any) -> None:
        self._set("setInteger", vrs, values, _NoSuchType)

    @_never_raise()
    def set_string(self, vrs: Any, values: Any) -> None:
        self._set("setString", vrs, values, _NoSuchType)

    # -- FMI life cycle -------------------------------------------------------
    @_never_raise()
    def setup_experiment(self, start_time: float, stop_time: float | None,
                         tolerance: float | None) -> None:
        if self._phase != "instantiated":
            self._fail(f"setupExperiment called while {self._phase}")
            return
        start = float(start_time) if _params.is_number(start_time) else math.nan
        if not abs(start) <= _model.MAX_STATE_TIME:
            self._fail(f"setupExperiment(startTime = {start_time!r}) refused: expected a "
                       f"finite time within +-{_model.MAX_STATE_TIME:g} s")
            return
        stop = None
        if stop_time is not None:
            stop = float(stop_time) if _params.is_number(stop_time) else math.nan
            if not stop >= start:  # NaN too
                self._fail(f"setupExperiment(startTime = {start_time!r}, stopTime = "
                           f"{stop_time!r}) refused: expected a stopTime >= startTime (s)")
                return
        self._plant.time = start
        self._stop_time = stop

    @_never_raise()
    def enter_initialization_mode(self) -> None:
        if self._phase != "instantiated":
            self._fail(f"enterInitializationMode called while {self._phase}")
            return
        self._phase = "initialization"

    @_never_raise()
    def exit_initialization_mode(self) -> None:
        if self._phase != "initialization":
            self._fail(f"exitInitializationMode called while {self._phase}")
            return
        flat = {n: self._values[n] for n in _params.PARAMETER_INFO}
        init = {n: self._values[n] for n in _INITIAL_NAMES}
        try:
            params = _params.PlantParams.from_flat(flat)
            initial = _params.InitialState(**init)
            initial.check(params)
            _model.check_f_ext(self._values["f_ext"], params)
        except _params.ParameterError as exc:
            self._fail(f"invalid parameter: {exc}")
            return
        start = self._plant.time  # setupExperiment's startTime (0 by default)
        self._plant = _model.PlantModel(params, initial)
        self._plant.reset(time=start)
        self._phase = "stepping"

    def do_step(self, current_time: float, step_size: float) -> bool:
        try:
            return self._do_step(current_time, step_size)
        except Exception as exc:  # noqa: BLE001 - never into pythonfmu
            self._fail(f"doStep failed: {type(exc).__name__}: {exc}")
            return False

    def _do_step(self, current_time: float, step_size: float) -> bool:
        if self._phase != "stepping":
            reason = f": {self._error}" if self._error else ""
            self.log(f"doStep(t = {current_time!r}) refused: the FMU is {self._phase}"
                     f"{reason}", Fmi2Status.error)
            return False
        # FMI 2.0 lets a co-simulation FMU refuse a step that does not start at its
        # time; this one has no rollback except setFMUstate, which restores the time.
        now = self._plant.time
        tol = communication_tolerance(now, step_size)
        if not abs(current_time - now) <= tol:  # NaN too
            self._fail(f"doStep(t = {current_time!r}, h = {step_size!r}) refused: "
                       f"currentCommunicationPoint = {current_time!r} s is not the FMU's "
                       f"time {now!r} s (tolerance {tol:.3g} s); the state is unchanged "
                       "(restore a state with setFMUstate, or reset)")
            return False
        stop = self._stop_time
        if stop is not None:
            # FMI 2.0, fmi2SetupExperiment: "if the environment tries to compute past
            # stopTime the FMU has to return fmi2Error"
            tol = communication_tolerance(stop, step_size)
            if current_time + step_size > stop + tol:
                self._fail(f"doStep(t = {current_time!r}, h = {step_size!r}) refused: it "
                           f"would end at {current_time + step_size!r} s, past the stopTime "
                           f"{stop!r} s of setupExperiment (tolerance {tol:.3g} s); the "
                           "state is unchanged")
                return False
        v = self._values
        try:
            self._plant.step(current_time, step_size, (v["v1"], v["v2"], v["v3"], v["v4"]),
                             v["f_ext"])
        except (_model.PlantStepError, ValueError, TypeError) as exc:
            self._fail(f"doStep(t = {current_time!r}, h = {step_size!r}) failed: {exc}")
            return False
        return True

    @_never_raise()
    def terminate(self) -> None:
        if self._phase != "error":
            self._phase = "terminated"

    # -- FMU state: the whole internal state, not only registered variables ---
    @_never_raise()
    def _get_fmu_state(self) -> dict[str, Any]:
        return {"phase": self._phase, "error": self._error, "values": dict(self._values),
                "plant": self._plant.state_dict(),
                "params": self._plant.params.flat(),
                "initial": {n: getattr(self._plant.initial, n) for n in _INITIAL_NAMES}}

    @_never_raise()
    def _set_fmu_state(self, state: Any) -> None:
        try:
            plant, _, values, phase, error = check_fmu_state(state)
        except (_params.ParameterError, TypeError, ValueError) as exc:
            self._fail(f"setFMUstate refused: {exc}; the plant state is unchanged "
                       "(set a valid state or reset)")
            return
        self._plant = plant
        self._values = dict(values)
        self._phase = phase
        self._error = error

    @staticmethod
    def _fmu_state_to_bytes(state: Any) -> bytes:
        try:
            return json.dumps(state, allow_nan=False).encode("utf-8")
        except (TypeError, ValueError) as exc:
            return json.dumps({INVALID_STATE_KEY: f"the state could not be serialized "
                                                  f"({exc})"}).encode("utf-8")
        except Exception:  # noqa: BLE001 - never into pythonfmu
            return json.dumps({INVALID_STATE_KEY: "the state could not be serialized"}
                              ).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(data: Any) -> dict[str, Any]:
        """The state in ``data``, or a placeholder naming why it is refused (see
        INVALID_STATE_KEY): never an exception, whatever the bytes."""
        try:
            n = len(data)
            if n == 0:
                raise ValueError("0 bytes")
            if n > _MAX_STATE_BYTES:
                raise ValueError(f"{n} bytes, more than {_MAX_STATE_BYTES}")
            state = json.loads(bytes(data).decode("utf-8"),
                               parse_constant=_refuse_constant)
            check_fmu_state(state)
            return state
        except RecursionError:
            why = "nested too deeply"
        except Exception as exc:  # noqa: BLE001 - never into pythonfmu
            why = f"{type(exc).__name__}: {exc}"
        return {INVALID_STATE_KEY: f"fmi2DeSerializeFMUstate refused: the bytes are not a "
                                   f"serialized state of this FMU ({why[:300]})"}

    # -- modelDescription.xml: what pythonfmu 0.7.0 leaves out ---------------
    def to_xml(self, model_options: dict[str, str] | None = None) -> Element:
        root = super().to_xml(model_options or {})
        units = _interface.UNIT_EXPONENTS
        used = sorted({v.unit for v in _interface.VARIABLES if v.unit})
        defs = Element("UnitDefinitions")
        for u in used:
            unit = SubElement(defs, "Unit", {"name": u})
            if units.get(u):
                SubElement(unit, "BaseUnit", {k: str(e) for k, e in units[u].items()})
        children = list(root)
        at = next(i for i, c in enumerate(children) if c.tag in ("LogCategories",
                                                                  "DefaultExperiment",
                                                                  "ModelVariables"))
        root.insert(at, defs)
        by_name = _interface.BY_NAME
        outputs: list[int] = []
        for index, sv in enumerate(root.find("ModelVariables"), start=1):
            var = by_name[sv.get("name")]
            if var.type == "Real" and var.unit:
                sv.find("Real").set("unit", var.unit)
            if var.causality == "output":
                outputs.append(index)
        structure = root.find("ModelStructure")
        initial = SubElement(structure, "InitialUnknowns")
        for index in outputs:
            SubElement(initial, "Unknown", {"index": str(index)})
        return root


def _end_of_rerun(module_globals: dict[str, Any], rerun_locals: dict[str, Any]) -> None:
    """Leave in pythonfmu's locals only the slave class defined at import.

    The same findClass also releases one reference to the module's globals per run
    that it never took (``Py_DECREF`` of ``PyModule_GetDict``'s borrowed result). The
    classes it used to leak held references to those globals and hid that; with
    nothing leaked, the globals would be freed after some hundred instances, so the
    reference is given back here.
    """
    try:
        import ctypes

        ctypes.pythonapi.Py_IncRef(ctypes.py_object(module_globals))
    except Exception:  # noqa: BLE001 - never into pythonfmu; the class then stays
        return
    rerun_locals.clear()
    rerun_locals["PneumaticCylinder"] = module_globals["PneumaticCylinder"]


if _RERUN:
    _end_of_rerun(globals(), locals())
