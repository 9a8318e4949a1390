"""Plant parameters as frozen dataclasses in SI units, Table 1 of the paper as defaults.

One dataclass per physical component; :class:`PlantParams` groups them and builds
the flat vector the compiled core (:mod:`plant_fmu.core`) works on. Every field name
is unique across the components, so the same names serve as FMU parameter names,
TOML keys and CSV columns (see :meth:`PlantParams.flat`).

Values that are not in the paper are marked as such: the dead volumes, the
critical pressure ratio's name (0.53 is the paper's), the sub-step, gamma and R.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from . import core


class ParameterError(ValueError):
    """A parameter has a value outside its valid range (names the field and value)."""


def _positive(v: float) -> bool:
    return v > 0.0


def _non_negative(v: float) -> bool:
    return v >= 0.0


def _fraction(v: float) -> bool:
    return 0.0 < v < 1.0


_RULES: dict[str, tuple[Callable[[float], bool], str]] = {
    "positive": (_positive, "a finite number > 0"),
    "non_negative": (_non_negative, "a finite number >= 0"),
    "fraction": (_fraction, "a number strictly between 0 and 1"),
}


def _field(default: float, unit: str, doc: str, rule: str = "positive") -> Any:
    return field(default=default, metadata={"unit": unit, "doc": doc, "rule": rule})


class _Checked:
    """Mixin: validate every float field against its rule after construction."""

    def __post_init__(self) -> None:
        for f in fields(self):  # type: ignore[arg-type]
            if "rule" not in f.metadata:
                continue
            value = getattr(self, f.name)
            check, expected = _RULES[f.metadata["rule"]]
            try:
                number = float(value)
            except (TypeError, ValueError):
                raise ParameterError(
                    f"{type(self).__name__}.{f.name} = {value!r}: expected {expected} "
                    f"({f.metadata['unit']})"
                ) from None
            if isinstance(value, bool) or not math.isfinite(number) or not check(number):
                raise ParameterError(
                    f"{type(self).__name__}.{f.name} = {value!r}: expected {expected} "
                    f"({f.metadata['unit']})"
                )
            object.__setattr__(self, f.name, number)


@dataclass(frozen=True)
class GasParams(_Checked):
    """Air as an ideal gas."""

    temperature: float = _field(293.0, "K", "air temperature T (Table 1)")
    gamma: float = _field(1.4, "1", "ratio of specific heats of air (not in Table 1)")
    gas_constant: float = _field(
        287.0, "J/(kg K)",
        "specific gas constant of air; the paper says 'universal gas constant' but its "
        "units need the specific one",
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.gamma <= 1.0:
            raise ParameterError(f"GasParams.gamma = {self.gamma!r}: expected a number > 1")


@dataclass(frozen=True)
class SupplyParams(_Checked):
    """Pressure sources."""

    p_supply: float = _field(6.0e5, "Pa", "supply pressure P_s, absolute (Table 1)")
    p_atm: float = _field(1.0e5, "Pa", "atmospheric pressure P_0, absolute (Table 1)")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.p_supply <= self.p_atm:
            raise ParameterError(
                f"SupplyParams.p_supply = {self.p_supply!r}: expected more than "
                f"p_atm = {self.p_atm!r} Pa"
            )


@dataclass(frozen=True)
class CylinderParams(_Checked):
    """Double-acting cylinder geometry."""

    area_a: float = _field(4.91e-4, "m2", "chamber A cross-sectional area A_a (Table 1)")
    area_b: float = _field(4.91e-4, "m2", "chamber B cross-sectional area A_b (Table 1)")
    stroke: float = _field(0.6, "m", "cylinder stroke L (Table 1)")
    dead_volume_a: float = _field(
        5.0e-6, "m3",
        "dead volume of chamber A at y = 0 (ports, end cap, tubing; not in the paper: "
        "about 10 mm of stroke)",
        "non_negative",
    )
    dead_volume_b: float = _field(
        5.0e-6, "m3", "dead volume of chamber B at y = L (not in the paper)", "non_negative"
    )


@dataclass(frozen=True)
class ValveParams(_Checked):
    """Empirical on/off valve flow model, eqs. (12)-(17)."""

    c_fill: float = _field(1.7e-6, "(m kg)^0.5", "chamber filling coefficient c_fill (Table 1)",
                           "non_negative")
    c_dis: float = _field(6.1e-9, "m s", "chamber discharging coefficient c_dis (Table 1)",
                          "non_negative")
    c_choked: float = _field(2.65e-8, "m s", "choked mass flow rate coefficient c_choked "
                             "(Table 1)", "non_negative")
    tau_open: float = _field(0.004, "s", "valve energizing delay tau_d,open (Table 1)",
                             "non_negative")
    tau_close: float = _field(0.001, "s", "valve de-energizing delay tau_d,close (Table 1)",
                              "non_negative")
    critical_ratio: float = _field(0.53, "1", "choked/subsonic pressure ratio of (16)-(17)",
                                   "fraction")


@dataclass(frozen=True)
class FrictionParams(_Checked):
    """Direction-dependent Stribeck friction, eq. (19)."""

    f_static_pos: float = _field(54.0, "N", "static friction F_s,p (Table 1)", "non_negative")
    f_static_neg: float = _field(48.0, "N", "static friction F_s,n (Table 1)", "non_negative")
    f_coulomb_pos: float = _field(81.0, "N", "Coulomb friction F_c,p (Table 1)", "non_negative")
    f_coulomb_neg: float = _field(78.0, "N", "Coulomb friction F_c,n (Table 1)", "non_negative")
    c_viscous_pos: float = _field(7.9, "N s/m", "viscous coefficient C_v,p (Table 1)",
                                  "non_negative")
    c_viscous_neg: float = _field(23.0, "N s/m", "viscous coefficient C_v,n (Table 1)",
                                  "non_negative")
    v_stribeck_pos: float = _field(0.37, "m/s", "Stribeck velocity v_s,p (Table 1)")
    v_stribeck_neg: float = _field(0.36, "m/s", "Stribeck velocity v_s,n (Table 1)")


DEFAULT_SUBSTEP = 2.5e-4  # s; see docs/plant.md for the convergence figure


@dataclass(frozen=True)
class PlantParams:
    """All plant parameters. ``mass`` is the total moving mass M (Table 1: 2.14 kg)."""

    mass: float = 2.14
    gas: GasParams = field(default_factory=GasParams)
    supply: SupplyParams = field(default_factory=SupplyParams)
    cylinder: CylinderParams = field(default_factory=CylinderParams)
    valves: ValveParams = field(default_factory=ValveParams)
    friction: FrictionParams = field(default_factory=FrictionParams)
    substep: float = DEFAULT_SUBSTEP

    def __post_init__(self) -> None:
        for name, unit in (("mass", "kg"), ("substep", "s")):
            value = getattr(self, name)
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            if not ok or not math.isfinite(value) or value <= 0.0:
                raise ParameterError(
                    f"PlantParams.{name} = {value!r}: expected a finite number > 0 ({unit})"
                )
            object.__setattr__(self, name, float(value))

    # -- flat views ---------------------------------------------------------
    def flat(self) -> dict[str, float]:
        """All parameters by their unique field names, e.g. ``{'mass': 2.14, ...}``."""
        out: dict[str, float] = {"mass": self.mass, "substep": self.substep}
        for comp in _COMPONENTS:
            obj = getattr(self, comp)
            for f in fields(obj):
                out[f.name] = getattr(obj, f.name)
        return out

    @classmethod
    def from_flat(cls, values: Mapping[str, float], base: PlantParams | None = None) -> PlantParams:
        """Build from flat names (any subset; the rest from ``base`` or Table 1).

        Raises :class:`ParameterError` for an unknown name or an invalid value.
        """
        base = base if base is not None else cls()
        known = PARAMETER_INFO
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise ParameterError(
                f"unknown plant parameter(s) {unknown}: expected names from {sorted(known)}"
            )
        top: dict[str, Any] = {}
        for name in ("mass", "substep"):
            if name in values:
                top[name] = values[name]
        for comp in _COMPONENTS:
            obj = getattr(base, comp)
            sub = {f.name: values[f.name] for f in fields(obj) if f.name in values}
            if sub:
                top[comp] = replace(obj, **sub)
        return replace(base, **top)

    def with_values(self, **values: float) -> PlantParams:
        """A copy with some flat-named parameters changed."""
        return PlantParams.from_flat(values, base=self)

    def vector(self) -> np.ndarray:
        """The flat float64 vector of the compiled core (layout ``core.P_*``)."""
        p = np.empty(core.N_PARAMS)
        g, s, c, v, f = self.gas, self.supply, self.cylinder, self.valves, self.friction
        p[core.P_AREA_A] = c.area_a
        p[core.P_AREA_B] = c.area_b
        p[core.P_STROKE] = c.stroke
        p[core.P_TEMPERATURE] = g.temperature
        p[core.P_SUPPLY] = s.p_supply
        p[core.P_ATM] = s.p_atm
        p[core.P_MASS] = self.mass
        p[core.P_TAU_OPEN] = v.tau_open
        p[core.P_TAU_CLOSE] = v.tau_close
        p[core.P_C_FILL] = v.c_fill
        p[core.P_C_DIS] = v.c_dis
        p[core.P_C_CHOKED] = v.c_choked
        p[core.P_FS_POS] = f.f_static_pos
        p[core.P_FS_NEG] = f.f_static_neg
        p[core.P_FC_POS] = f.f_coulomb_pos
        p[core.P_FC_NEG] = f.f_coulomb_neg
        p[core.P_CV_POS] = f.c_viscous_pos
        p[core.P_CV_NEG] = f.c_viscous_neg
        p[core.P_VS_POS] = f.v_stribeck_pos
        p[core.P_VS_NEG] = f.v_stribeck_neg
        p[core.P_GAMMA] = g.gamma
        p[core.P_GAS_CONSTANT] = g.gas_constant
        p[core.P_DEAD_VOLUME_A] = c.dead_volume_a
        p[core.P_DEAD_VOLUME_B] = c.dead_volume_b
        p[core.P_CRITICAL_RATIO] = v.critical_ratio
        p[core.P_SUBSTEP] = self.substep
        return p


_COMPONENTS = ("gas", "supply", "cylinder", "valves", "friction")


@dataclass(frozen=True)
class InitialState:
    """Initial conditions: position y0 (m), velocity (m/s), chamber pressures (Pa abs).

    Defaults: mid-stroke, at rest, both chambers vented to atmosphere.
    """

    y0: float = 0.3
    ydot0: float = 0.0
    pa0: float = 1.0e5
    pb0: float = 1.0e5

    def check(self, params: PlantParams) -> None:
        """Raise :class:`ParameterError` unless the state fits ``params``."""
        for name in ("y0", "ydot0", "pa0", "pb0"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ParameterError(f"InitialState.{name} = {value!r}: expected a finite number")
        stroke = params.cylinder.stroke
        if not 0.0 <= self.y0 <= stroke:
            raise ParameterError(
                f"InitialState.y0 = {self.y0!r}: expected a position within the stroke "
                f"[0, {stroke!r}] m"
            )
        for name in ("pa0", "pb0"):
            if getattr(self, name) <= 0.0:
                raise ParameterError(
                    f"InitialState.{name} = {getattr(self, name)!r}: expected an absolute "
                    "pressure > 0 Pa"
                )

    def vector(self) -> np.ndarray:
        x = np.empty(core.N_STATE)
        x[core.X_Y] = self.y0
        x[core.X_YDOT] = self.ydot0
        x[core.X_PA] = self.pa0
        x[core.X_PB] = self.pb0
        return x


def _collect_info() -> dict[str, tuple[float, str, str]]:
    info: dict[str, tuple[float, str, str]] = {
        "mass": (2.14, "kg", "total moving mass M (Table 1: 2.14 kg nominal)"),
        "substep": (DEFAULT_SUBSTEP, "s", "largest internal RK4 sub-step (not in the paper)"),
    }
    for cls in (GasParams, SupplyParams, CylinderParams, ValveParams, FrictionParams):
        for f in fields(cls):
            info[f.name] = (f.default, f.metadata["unit"], f.metadata["doc"])
    return info


#: name -> (default, unit, description) for every flat plant parameter.
PARAMETER_INFO: dict[str, tuple[float, str, str]] = _collect_info()
