"""The FMU's variable table, declared once.

It drives the FMU slave (which variables exist, their causality, variability,
unit and start value), the modelDescription.xml fixes in the build, the docs and
the tests, so nothing is kept in sync by hand. The names are a contract that
other tools see: change them only with a new major version.
"""

from __future__ import annotations

from dataclasses import dataclass

from .params import PARAMETER_INFO, InitialState


@dataclass(frozen=True)
class Variable:
    """One FMU scalar variable."""

    name: str
    type: str  # "Real" or "Boolean"
    causality: str  # "input", "output" or "parameter"
    variability: str  # "continuous", "discrete" or "fixed"
    unit: str  # SI unit ("" for Booleans)
    description: str
    start: float | bool | None = None  # inputs and parameters only


def _baked_defaults() -> dict[str, float]:
    """Parameter defaults baked into an FMU (``build --params``), else none."""
    try:
        from .baked import DEFAULTS  # type: ignore[import-not-found]
    except ImportError:
        return {}
    return dict(DEFAULTS)


def _build() -> tuple[Variable, ...]:
    v: list[Variable] = []
    baked = _baked_defaults()
    for i in range(1, 5):
        role = {1: "fills chamber A", 2: "exhausts chamber A", 3: "fills chamber B",
                4: "exhausts chamber B"}[i]
        v.append(Variable(f"v{i}", "Boolean", "input", "discrete", "",
                          f"valve V{i} command (true = energized); V{i} {role}", False))
    v.append(Variable("f_ext", "Real", "input", "continuous", "N",
                      "external force on the piston, positive in +y [N]", 0.0))
    v += [
        Variable("y", "Real", "output", "continuous", "m", "piston position [m]"),
        Variable("ydot", "Real", "output", "continuous", "m/s", "piston velocity [m/s]"),
        Variable("pa", "Real", "output", "continuous", "Pa",
                 "chamber A pressure, absolute [Pa]"),
        Variable("pb", "Real", "output", "continuous", "Pa",
                 "chamber B pressure, absolute [Pa]"),
    ]
    for i in range(1, 5):
        v.append(Variable(f"valve_open_{i}", "Boolean", "output", "discrete", "",
                          f"valve V{i} actually flows (after its energize/de-energize delays)"))
    for i, what in ((1, "into chamber A through V1"), (2, "out of chamber A through V2"),
                    (3, "into chamber B through V3"), (4, "out of chamber B through V4")):
        v.append(Variable(f"mdot_{i}", "Real", "output", "continuous", "kg/s",
                          f"mass flow {what} [kg/s], eqs. (12)-(15)"))
    v.append(Variable("f_friction", "Real", "output", "continuous", "N",
                      "friction force F_f, eq. (19) [N]"))
    v.append(Variable("f_pneumatic", "Real", "output", "continuous", "N",
                      "pneumatic force pa A_a - pb A_b [N]"))
    for name, (default, unit, doc) in PARAMETER_INFO.items():
        v.append(Variable(name, "Real", "parameter", "fixed", _fmi_unit(unit),
                          f"{doc} [{unit}]", baked.get(name, default)))
    init = InitialState()
    v += [
        Variable("y0", "Real", "parameter", "fixed", "m",
                 "initial piston position, within [0, stroke] [m]", init.y0),
        Variable("ydot0", "Real", "parameter", "fixed", "m/s",
                 "initial piston velocity [m/s]", init.ydot0),
        Variable("pa0", "Real", "parameter", "fixed", "Pa",
                 "initial chamber A pressure, absolute [Pa]", init.pa0),
        Variable("pb0", "Real", "parameter", "fixed", "Pa",
                 "initial chamber B pressure, absolute [Pa]", init.pb0),
    ]
    return tuple(v)


def _fmi_unit(unit: str) -> str:
    """Unit names as FMI UnitDefinitions (no spaces; '1' for dimensionless)."""
    return unit.replace(" ", ".").replace("^0.5", "0.5")


VARIABLES: tuple[Variable, ...] = _build()
BY_NAME: dict[str, Variable] = {v.name: v for v in VARIABLES}
INPUTS = tuple(v for v in VARIABLES if v.causality == "input")
OUTPUTS = tuple(v for v in VARIABLES if v.causality == "output")
PARAMETERS = tuple(v for v in VARIABLES if v.causality == "parameter")

#: SI base-unit exponents of the units above, for <UnitDefinitions>. FMI 2.0 allows
#: only integer exponents, so c_fill's (m kg)^0.5 is declared without a BaseUnit.
UNIT_EXPONENTS: dict[str, dict[str, int | float]] = {
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m2": {"m": 2},
    "m3": {"m": 3},
    "Pa": {"kg": 1, "m": -1, "s": -2},
    "N": {"kg": 1, "m": 1, "s": -2},
    "kg": {"kg": 1},
    "kg/s": {"kg": 1, "s": -1},
    "s": {"s": 1},
    "K": {"K": 1},
    "1": {},
    "J/(kg.K)": {"m": 2, "s": -2, "K": -1},
    "(m.kg)0.5": {},
    "m.s": {"m": 1, "s": 1},
    "N.s/m": {"kg": 1, "s": -1},
}
