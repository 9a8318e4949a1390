"""Plant parameters as frozen dataclasses in SI units, Table 1 of the paper as defaults.

One dataclass per physical component; :class:`PlantParams` groups them and builds
the flat vector the compiled core (:mod:`plant_fmu.core`) works on. Every field name
is unique across the components, so the same names serve as FMU parameter names,
TOML keys and CSV columns (see :meth:`PlantParams.flat`).

Every parameter and initial-state value has a physical range, declared once in its
field's metadata (:class:`~plant_fmu.checks.Range`, with the reason for its bounds)
and enforced on construction by the project's one input rule
(:func:`plant_fmu.checks.check_fields`); :func:`range_table` prints them for
docs/plant.md. Numbers must be numbers: strings (TOML's ``"6e5"``) and booleans are
refused, not converted.

Values that are not in the paper are marked as such: the dead volumes, the
critical pressure ratio's name (0.53 is the paper's), the sub-step, gamma and R.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, field, fields, replace
from typing import Any

import numpy as np

from . import core
from .checks import InputError, Range, check_fields, is_number

__all__ = ["PARAMETER_INFO", "RANGES", "CylinderParams", "FrictionParams", "GasParams",
           "InitialState", "ParameterError", "PlantParams", "Range", "SupplyParams",
           "ValveParams", "is_number", "range_table"]


class ParameterError(InputError):
    """A parameter has a value outside its valid range (names the field and value)."""


def _field(default: float, unit: str, doc: str, rng: Range) -> Any:
    return field(default=default, metadata={"unit": unit, "doc": doc, "range": rng})


class _Checked:
    """Mixin: check every field against its declared type and range after construction
    (:func:`plant_fmu.checks.check_fields`, the rule of every table)."""

    def __post_init__(self) -> None:
        check_fields(self, type(self).__name__, ParameterError)


# Ranges shared by several fields; docs/plant.md ("Physical ranges") prints them all.
_AREA = Range(1.0e-6, 0.1, "bores from about 1 mm to beyond ISO 15552's largest, 320 mm")
_DEAD = Range(1.0e-9, 0.01, "> 0: (8)-(9) divide by the chamber volume, which is this at "
              "the stroke end; up to 10 L of tubing")
_DELAY = Range(0.0, 0.1, "solenoid valves switch in 1-50 ms; the 256-event command "
               "history covers 0.1 s of changes every 1 ms")
_FRICTION = Range(0.0, 1.0e4, "seal friction is a few % of the air force; 10 kN is more "
                  "than the largest cylinder's")
_VISCOUS = Range(0.0, 1.0e4, "10 kN at 1 m/s, as for the friction forces")
_STRIBECK = Range(1.0e-6, 10.0, "> 0 (it divides in (19)); Stribeck velocities are mm/s "
                  "to about 1 m/s")


@dataclass(frozen=True)
class GasParams(_Checked):
    """Air as an ideal gas."""

    temperature: float = _field(293.0, "K", "air temperature T (Table 1)",
                                Range(200.0, 400.0, "pneumatic parts are rated for about "
                                      "-20..+80 C; air is an ideal gas there"))
    gamma: float = _field(1.4, "1", "ratio of specific heats of air (not in Table 1)",
                          Range(1.0, 5.0 / 3.0, "an ideal gas has 1 < gamma <= 5/3 "
                                "(monatomic)", lo_open=True))
    gas_constant: float = _field(
        287.0, "J/(kg K)",
        "specific gas constant of air; the paper says 'universal gas constant' but its "
        "units need the specific one",
        Range(50.0, 5000.0, "specific gas constants run from 57 (SF6) to 4124 (H2)"),
    )


@dataclass(frozen=True)
class SupplyParams(_Checked):
    """Pressure sources."""

    p_supply: float = _field(6.0e5, "Pa", "supply pressure P_s, absolute (Table 1)",
                             Range(1.0e4, 2.0e6, "industrial pneumatics run up to about 16 "
                                   "bar gauge; it must also exceed p_atm", lo_open=True))
    p_atm: float = _field(1.0e5, "Pa", "atmospheric pressure P_0, absolute (Table 1)",
                          Range(1.0e4, 2.0e5, "exhaust at altitude or into a vacuum line, "
                                "up to a 2 bar back-pressure"))

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.p_supply <= self.p_atm:
            raise ParameterError(
                f"SupplyParams.p_supply = {self.p_supply!r}: expected more than "
                f"p_atm = {self.p_atm!r} Pa"
            )

    @property
    def p_max(self) -> float:
        """Pa abs; the highest chamber pressure the plant accepts (``core.P_MAX_FACTOR``)."""
        return core.P_MAX_FACTOR * self.p_supply


@dataclass(frozen=True)
class CylinderParams(_Checked):
    """Double-acting cylinder geometry."""

    area_a: float = _field(4.91e-4, "m2", "chamber A cross-sectional area A_a (Table 1)",
                           _AREA)
    area_b: float = _field(4.91e-4, "m2", "chamber B cross-sectional area A_b (Table 1)",
                           _AREA)
    stroke: float = _field(0.6, "m", "cylinder stroke L (Table 1)",
                           Range(1.0e-3, 10.0, "short-stroke to long rodless cylinders"))
    dead_volume_a: float = _field(
        5.0e-6, "m3",
        "dead volume of chamber A at y = 0 (ports, end cap, tubing; not in the paper: "
        "about 10 mm of stroke)",
        _DEAD,
    )
    dead_volume_b: float = _field(
        5.0e-6, "m3", "dead volume of chamber B at y = L (not in the paper)", _DEAD
    )


@dataclass(frozen=True)
class ValveParams(_Checked):
    """Empirical on/off valve flow model, eqs. (12)-(17)."""

    c_fill: float = _field(1.7e-6, "(m kg)^0.5", "chamber filling coefficient c_fill (Table 1)",
                           Range(0.0, 5.0e-3, "0 = blocked; at the top, (16)'s subsonic flow "
                                 "at the choked boundary equals the largest choked flow"))
    c_dis: float = _field(6.1e-9, "m s", "chamber discharging coefficient c_dis (Table 1)",
                          Range(0.0, 1.0e-5, "0 = blocked; at the top, (17)'s linear flow at "
                                "the choked boundary equals the largest choked flow"))
    c_choked: float = _field(2.65e-8, "m s", "choked mass flow rate coefficient c_choked "
                             "(Table 1)",
                             Range(0.0, 3.0e-6, "0 = blocked; 100x Table 1, 1.6 kg/s at "
                                   "6 bar, is beyond any industrial valve"))
    tau_open: float = _field(0.004, "s", "valve energizing delay tau_d,open (Table 1)", _DELAY)
    tau_close: float = _field(0.001, "s", "valve de-energizing delay tau_d,close (Table 1)",
                              _DELAY)
    critical_ratio: float = _field(0.53, "1", "choked/subsonic pressure ratio of (16)-(17)",
                                   Range(0.0, 1.0, "a pressure ratio; 0.528 for air in "
                                         "theory", lo_open=True, hi_open=True))


@dataclass(frozen=True)
class FrictionParams(_Checked):
    """Direction-dependent Stribeck friction, eq. (19)."""

    f_static_pos: float = _field(54.0, "N", "static friction F_s,p (Table 1)", _FRICTION)
    f_static_neg: float = _field(48.0, "N", "static friction F_s,n (Table 1)", _FRICTION)
    f_coulomb_pos: float = _field(81.0, "N", "Coulomb friction F_c,p (Table 1)", _FRICTION)
    f_coulomb_neg: float = _field(78.0, "N", "Coulomb friction F_c,n (Table 1)", _FRICTION)
    c_viscous_pos: float = _field(7.9, "N s/m", "viscous coefficient C_v,p (Table 1)",
                                  _VISCOUS)
    c_viscous_neg: float = _field(23.0, "N s/m", "viscous coefficient C_v,n (Table 1)",
                                  _VISCOUS)
    v_stribeck_pos: float = _field(0.37, "m/s", "Stribeck velocity v_s,p (Table 1)",
                                   _STRIBECK)
    v_stribeck_neg: float = _field(0.36, "m/s", "Stribeck velocity v_s,n (Table 1)",
                                   _STRIBECK)


DEFAULT_SUBSTEP = 2.5e-4  # s; see docs/plant.md for the convergence figure
#: s; the finest sub-step: at most 1e6 RK4 sub-steps per simulated second
MIN_SUBSTEP = 1.0e-6
_MASS = Range(0.01, 1000.0, "a bare 10 g piston to a 1 t sled; Table 1's valves and "
              "friction were identified on 0.95-3.36 kg")
_SUBSTEP = Range(MIN_SUBSTEP, 1.0e-3, "work: 1/substep RK4 sub-steps per simulated second, "
                 "at most 1e6 (about 3 s of CPU at 3.2 us each); at most T_s = 1 ms, "
                 "coarser misses valve events")


@dataclass(frozen=True)
class PlantParams(_Checked):
    """All plant parameters. ``mass`` is the total moving mass M (Table 1: 2.14 kg)."""

    mass: float = _field(2.14, "kg", "total moving mass M (Table 1: 2.14 kg nominal)", _MASS)
    gas: GasParams = field(default_factory=GasParams)
    supply: SupplyParams = field(default_factory=SupplyParams)
    cylinder: CylinderParams = field(default_factory=CylinderParams)
    valves: ValveParams = field(default_factory=ValveParams)
    friction: FrictionParams = field(default_factory=FrictionParams)
    substep: float = _field(DEFAULT_SUBSTEP, "s",
                            "largest internal RK4 sub-step (not in the paper)", _SUBSTEP)

    @property
    def p_max(self) -> float:
        """Pa abs; the highest chamber pressure the plant accepts."""
        return self.supply.p_max

    @property
    def v_max(self) -> float:
        """m/s; the highest piston speed the plant accepts: the speed of sound
        sqrt(gamma R T) (``core.max_speed``)."""
        g = self.gas
        return math.sqrt(g.gamma * g.gas_constant * g.temperature)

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


_PRESSURE0 = Range(0.0, core.P_MAX_FACTOR * 2.0e6,
                   "absolute, > 0; at most 20 p_supply (checked against the plant)",
                   lo_open=True)


@dataclass(frozen=True)
class InitialState(_Checked):
    """Initial conditions: position y0 (m), velocity (m/s), chamber pressures (Pa abs).

    Defaults: mid-stroke, at rest, both chambers vented to atmosphere. The ranges
    here hold for any plant; :meth:`check` applies the bounds of a given plant.
    """

    y0: float = _field(0.3, "m", "initial piston position",
                       Range(0.0, 10.0, "within the stroke [0, L] (checked against the "
                             "plant)"))
    ydot0: float = _field(0.0, "m/s", "initial piston velocity",
                          Range(-2000.0, 2000.0, "below the gas's speed of sound "
                                "sqrt(gamma R T) (checked against the plant)"))
    pa0: float = _field(1.0e5, "Pa", "initial chamber A pressure, absolute", _PRESSURE0)
    pb0: float = _field(1.0e5, "Pa", "initial chamber B pressure, absolute", _PRESSURE0)

    def check(self, params: PlantParams) -> None:
        """Raise :class:`ParameterError` unless the state fits ``params``."""
        stroke = params.cylinder.stroke
        if not 0.0 <= self.y0 <= stroke:
            raise ParameterError(
                f"InitialState.y0 = {self.y0!r}: expected a position within the stroke "
                f"[0, {stroke!r}] m"
            )
        v_max = params.v_max
        if not abs(self.ydot0) <= v_max:
            raise ParameterError(
                f"InitialState.ydot0 = {self.ydot0!r}: expected a speed below the gas's "
                f"speed of sound, |ydot0| <= {v_max:.6g} m/s"
            )
        p_max = params.p_max
        for name in ("pa0", "pb0"):
            value = getattr(self, name)
            if not 0.0 < value <= p_max:
                raise ParameterError(
                    f"InitialState.{name} = {value!r}: expected an absolute pressure in "
                    f"(0, {p_max:.6g}] Pa (0 < p <= {core.P_MAX_FACTOR:g} p_supply)"
                )

    def vector(self) -> np.ndarray:
        x = np.empty(core.N_STATE)
        x[core.X_Y] = self.y0
        x[core.X_YDOT] = self.ydot0
        x[core.X_PA] = self.pa0
        x[core.X_PB] = self.pb0
        return x


def _collect_info() -> dict[str, tuple[float, str, str]]:
    info: dict[str, tuple[float, str, str]] = {}
    for cls in (PlantParams, GasParams, SupplyParams, CylinderParams, ValveParams,
                FrictionParams):
        for f in fields(cls):
            if "range" in f.metadata:
                if f.default is MISSING:
                    raise TypeError(f"{cls.__name__}.{f.name}: a ranged field needs a default")
                info[f.name] = (f.default, f.metadata["unit"], f.metadata["doc"])
    return info


def _collect_ranges() -> dict[str, tuple[Range, str]]:
    out: dict[str, tuple[Range, str]] = {}
    for cls in (PlantParams, GasParams, SupplyParams, CylinderParams, ValveParams,
                FrictionParams, InitialState):
        for f in fields(cls):
            if "range" in f.metadata:
                out[f.name] = (f.metadata["range"], f.metadata["unit"])
    return out


#: name -> (default, unit, description) for every flat plant parameter.
PARAMETER_INFO: dict[str, tuple[float, str, str]] = _collect_info()
#: name -> (range, unit) for every plant parameter and initial-state value.
RANGES: dict[str, tuple[Range, str]] = _collect_ranges()


def range_table() -> str:
    """The Markdown table of :data:`RANGES` that docs/plant.md shows."""
    rows = ["| name | default | range | unit | why |", "|---|---|---|---|---|"]
    defaults = {**{k: v[0] for k, v in PARAMETER_INFO.items()},
                **{f.name: f.default for f in fields(InitialState)}}
    for name, (rng, unit) in RANGES.items():
        rows.append(f"| `{name}` | {defaults[name]:g} | {rng.text()} | {unit} | {rng.why} |")
    return "\n".join(rows) + "\n"
