"""The FMI 2.0 co-simulation slave: wiring between pythonfmu and :class:`PlantModel`.

No physics here. Inputs and parameters are checked when they are set, the model
is built when initialization ends, and each ``do_step`` is one call of the core.
The build (:mod:`plant_fmu.build`) copies this file into the FMU under a name
unique to the build, next to a copy of the runtime package, whose name it writes
into ``RUNTIME_PACKAGE`` below.
"""

from __future__ import annotations

import importlib
import math
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

RUNTIME_PACKAGE = "plant_fmu"  # replaced by the build


def _use_stable_runtime_copy() -> None:
    """Import the runtime package from a per-user cache instead of the FMU's temp dir.

    Hosts extract the FMU to a new temporary folder each time, which would make numba
    compile the core anew (seconds) in every process. The runtime package's name
    carries a digest of its sources, so a copy under ~/.cache (or
    $PNEUMATIC_FMU_CACHE) is content-addressed and its numba cache stays valid.
    Any failure just leaves the FMU's own copy in use.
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
        if not (dst / "core.py").is_file():
            root.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(dir=root, prefix=".tmp-"))
            shutil.copytree(src, tmp / RUNTIME_PACKAGE,
                            ignore=shutil.ignore_patterns("__pycache__"))
            try:
                os.replace(tmp / RUNTIME_PACKAGE, dst)
            except OSError:
                pass  # another process won the race: its copy is identical
            shutil.rmtree(tmp, ignore_errors=True)
        if (dst / "core.py").is_file():
            sys.path.insert(0, str(root))
    except OSError:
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
        self._phase = "instantiated"
        self._error = ""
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
        if var.causality == "output":
            where, index = _OUTPUT_INDEX[name]
            if var.type == "Boolean":
                def getter(where=where, index=index) -> bool:
                    return bool(getattr(self._plant, where)[index] != 0.0)
            else:
                def getter(where=where, index=index) -> float:
                    return float(getattr(self._plant, where)[index])
            setter = None
        else:
            def getter(name=name) -> Any:
                return self._values[name]

            def setter(value: Any, var=var) -> None:
                self._set_value(var, value)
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
        normally; the next fmi2DoStep returns fmi2Discard with the reason.
        """
        self._error = message
        self._phase = "error"
        self.log(message, Fmi2Status.error)

    def _set_value(self, var: Any, value: Any) -> None:
        if self._phase in ("terminated", "error"):
            self.log(f"set {var.name} = {value!r} ignored: the FMU is {self._phase}",
                     Fmi2Status.error)
            return
        if var.causality == "parameter" and self._phase == "stepping":
            self._fail(f"set {var.name} = {value!r} refused: parameters are fixed after "
                       "initialization (reset the FMU first)")
            return
        if var.type == "Real":
            try:
                number = float(value)
            except (TypeError, ValueError):
                number = math.nan
            if not math.isfinite(number):
                self._fail(f"set {var.name} = {value!r} refused: expected a finite number "
                           f"[{var.unit or '1'}]; {var.name} keeps "
                           f"{self._values[var.name]!r}")
                return
            self._values[var.name] = number
        else:
            self._values[var.name] = bool(value)

    # -- FMI life cycle -------------------------------------------------------
    def enter_initialization_mode(self) -> None:
        if self._phase != "instantiated":
            self._fail(f"enterInitializationMode called while {self._phase}")
            return
        self._phase = "initialization"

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
        except _params.ParameterError as exc:
            self._fail(f"invalid parameter: {exc}")
            return
        self._plant = _model.PlantModel(params, initial)
        self._phase = "stepping"

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self._phase != "stepping":
            reason = f": {self._error}" if self._error else ""
            self.log(f"doStep(t = {current_time!r}) refused: the FMU is {self._phase}"
                     f"{reason}", Fmi2Status.error)
            return False
        v = self._values
        try:
            self._plant.step(current_time, step_size, (v["v1"], v["v2"], v["v3"], v["v4"]),
                             v["f_ext"])
        except (_model.PlantStepError, ValueError, TypeError) as exc:
            self._fail(f"doStep(t = {current_time!r}, h = {step_size!r}) failed: {exc}")
            return False
        return True

    def terminate(self) -> None:
        self._phase = "terminated"

    # -- FMU state: the whole internal state, not only registered variables ---
    def _get_fmu_state(self) -> dict[str, Any]:
        return {"phase": self._phase, "values": dict(self._values),
                "plant": self._plant.state_dict(),
                "params": self._plant.params.flat(),
                "initial": {n: getattr(self._plant.initial, n) for n in _INITIAL_NAMES}}

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        try:
            params = _params.PlantParams.from_flat(state["params"])
            initial = _params.InitialState(**state["initial"])
            plant = _model.PlantModel(params, initial)
            plant.load_state_dict(state["plant"])
            values = dict(state["values"])
            phase = str(state["phase"])
        except (KeyError, TypeError, ValueError, _params.ParameterError) as exc:
            self._fail(f"setFMUstate: malformed state ({exc})")
            return
        self._plant = plant
        self._values = values
        self._phase = phase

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
