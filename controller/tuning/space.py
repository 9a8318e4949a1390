"""The tuned parameters of each controller: names, units, bounds (X_LB, X_UB of (43)).

A :class:`SearchSpace` maps the physical parameters of a controller (the field
names of :class:`~controller.smc.Smc3Config` / :class:`~controller.dvmpc.DvmpcConfig`)
to NOMAD's variables and back:

* integer parameters (N_p, N_m, N_delta) are NOMAD integer variables (``I``);
* parameters spanning decades (epsilon, V_threshold, d) are searched in
  ``log10`` so that MADS's mesh is relative, not absolute;
* the rest are searched as they are.

The bounds are documented in ``docs/tuning.md`` and in :data:`SPACES`; the paper does
not publish its own. Every bound contains the paper's optimum with room on both sides.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

from controller.config import CONTROLLERS as _CONTROLLERS
from plant_fmu.checks import InputError, check_value


class TuningInputError(InputError):
    """A tuning or sweep input is invalid (the message names the offending value)."""


@dataclass(frozen=True)
class ParamSpec:
    """One tuned parameter.

    Parameters
    ----------
    name : str
        Field name of the controller's config dataclass (also the TOML key).
    lower, upper : float
        Bounds X_LB, X_UB in the parameter's own unit.
    unit : str
        Unit of the value (``"rad/s"``, ``"mm"``, ``"-"``...).
    symbol : str
        The paper's symbol.
    integer : bool
        NOMAD integer variable.
    log : bool
        Search ``log10(value)`` instead of ``value`` (needs ``lower > 0``).
    paper : float
        The paper's Section 4 optimum (the default starting point).
    """

    name: str
    lower: float
    upper: float
    unit: str
    symbol: str
    paper: float
    integer: bool = False
    log: bool = False

    def __post_init__(self) -> None:
        for what in ("lower", "upper"):
            check_value("", f"bound {self.name}.{what}", getattr(self, what), float, self.unit,
                        error=TuningInputError)
        if not self.lower < self.upper:
            raise TuningInputError(
                f"bounds of {self.name}: lower = {self.lower!r} is not below upper = "
                f"{self.upper!r} ({self.unit}); give them as LO:HI with LO < HI")
        if self.log and self.lower <= 0.0:
            raise TuningInputError(f"bounds of {self.name}: lower = {self.lower!r} must be > 0 "
                                   "(the parameter is searched in log10)")
        if self.integer and (self.lower != round(self.lower) or self.upper != round(self.upper)):
            raise TuningInputError(f"bounds of {self.name} = {self.lower!r}:{self.upper!r}: "
                                   "expected integers (the parameter is an integer)")

    # NOMAD coordinates -------------------------------------------------------
    def encode(self, value: float) -> float:
        """The NOMAD coordinate of a physical ``value``."""
        if self.integer:
            return float(int(round(value)))
        return math.log10(value) if self.log else float(value)

    def decode(self, coord: float) -> float | int:
        """The physical value of a NOMAD coordinate."""
        if self.integer:
            return int(round(coord))
        # log10 round trips lose the last digit (0.52 -> 0.520000000000001): keep 12
        return float(f"{10.0 ** coord:.12g}") if self.log else float(coord)

    @property
    def coord_bounds(self) -> tuple[float, float]:
        """``(lb, ub)`` in NOMAD coordinates."""
        return self.encode(self.lower), self.encode(self.upper)

    def contains(self, value: float) -> bool:
        """True if ``lower <= value <= upper`` (with a relative tolerance of 1e-12)."""
        tol = 1e-12 * max(abs(self.lower), abs(self.upper), 1.0)
        return self.lower - tol <= value <= self.upper + tol


@dataclass(frozen=True)
class SearchSpace:
    """The tuned parameters of one controller and the fixed settings around them.

    Parameters
    ----------
    controller : str
        A name of :data:`controller.config.CONTROLLERS`.
    params : tuple of ParamSpec
        The tuned parameters, in NOMAD's variable order.
    fixed : mapping
        Config fields set to a constant (e.g. DVMPC1's ``n_moves = 1``).
    """

    controller: str
    params: tuple[ParamSpec, ...]
    fixed: tuple[tuple[str, object], ...] = ()

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params)

    @property
    def dimension(self) -> int:
        return len(self.params)

    def spec(self, name: str) -> ParamSpec:
        """The :class:`ParamSpec` called ``name`` (TuningInputError if unknown)."""
        for p in self.params:
            if p.name == name:
                return p
        raise TuningInputError(f"unknown parameter {name!r} for {self.controller}: expected "
                               f"one of {list(self.names)}")

    def input_type(self) -> str:
        """NOMAD's ``BB_INPUT_TYPE`` value, e.g. ``(I I R R R R)``."""
        return "(" + " ".join("I" if p.integer else "R" for p in self.params) + ")"

    def bounds(self) -> tuple[list[float], list[float]]:
        """``(lb, ub)`` lists in NOMAD coordinates."""
        lb = [p.coord_bounds[0] for p in self.params]
        ub = [p.coord_bounds[1] for p in self.params]
        return lb, ub

    def encode(self, values: Mapping[str, float]) -> list[float]:
        """NOMAD coordinates of a full set of tuned values (checked against the bounds).

        The coordinates are clipped into the coordinate bounds: PyNomad 4.6.0 segfaults
        on a starting point even 1 ulp outside them (see docs/tuning.md).
        """
        self.check(values)
        out = []
        for p in self.params:
            lo, hi = p.coord_bounds
            out.append(min(max(p.encode(float(values[p.name])), lo), hi))
        return out

    def decode(self, coords: Sequence[float]) -> dict[str, float | int]:
        """Physical values of NOMAD coordinates (tuned parameters only)."""
        if len(coords) != self.dimension:
            raise TuningInputError(f"{self.controller}: expected {self.dimension} coordinates, "
                                   f"got {len(coords)}")
        return {p.name: p.decode(c) for p, c in zip(self.params, coords, strict=True)}

    def check_coords(self, coords: object, what: str = "point") -> list[float]:
        """``coords`` as NOMAD coordinates of this space, or TuningInputError naming
        ``what`` and the coordinate: a list of :attr:`dimension` finite numbers, each
        within its coordinate bounds (exactly: PyNomad 4.6.0 segfaults on a start point
        1 ulp outside them) and integral for an integer variable (the same)."""
        if not isinstance(coords, (list, tuple)):
            raise TuningInputError(f"{what}: expected a list of {self.dimension} NOMAD "
                                   f"coordinates, got {number_text(coords)}")
        if len(coords) != self.dimension:
            raise TuningInputError(f"{what}: {len(coords)} coordinates where "
                                   f"{self.controller} has {self.dimension} "
                                   f"({', '.join(self.names)})")
        out = []
        for p, c in zip(self.params, coords, strict=True):
            if isinstance(c, bool) or not isinstance(c, (int, float)):
                raise TuningInputError(f"{what}: coordinate of {p.name} = {number_text(c)}: "
                                       "expected a number")
            try:
                x = float(c)
            except OverflowError:
                x = math.inf
            if not math.isfinite(x):
                raise TuningInputError(f"{what}: coordinate of {p.name} = {number_text(c)}: "
                                       "expected a finite number")
            lo, hi = p.coord_bounds
            if not lo <= x <= hi:
                of = f"log10 of {p.name}" if p.log else p.name
                raise TuningInputError(
                    f"{what}: coordinate of {p.name} = {number_text(x)} ({of}) is outside "
                    f"the search bounds [{number_text(lo)}, {number_text(hi)}]")
            if p.integer and x != round(x):
                raise TuningInputError(f"{what}: coordinate of {p.name} = {number_text(x)}: "
                                       "expected an integer (an integer parameter)")
            out.append(x)
        return out

    def config_values(self, tuned: Mapping[str, float]) -> dict[str, object]:
        """Fixed settings plus ``tuned``: the keyword arguments of the config dataclass."""
        out: dict[str, object] = dict(self.fixed)
        out.update(tuned)
        return out

    def check(self, values: Mapping[str, float]) -> None:
        """Raise TuningInputError for an unknown name, a missing one or a value out of bounds."""
        unknown = sorted(set(values) - set(self.names))
        if unknown:
            raise TuningInputError(f"unknown parameter(s) {unknown} for {self.controller}: "
                                   f"expected names from {list(self.names)}")
        missing = [n for n in self.names if n not in values]
        if missing:
            raise TuningInputError(f"{self.controller}: missing value(s) for {missing}")
        for p in self.params:
            v = check_value("", f"{self.controller}.{p.name}", values[p.name], float, p.unit,
                            error=TuningInputError)
            if not p.contains(v):  # type: ignore[arg-type]
                unit = f" {p.unit}" if p.unit and p.unit != "-" else ""
                raise TuningInputError(
                    f"{self.controller}.{p.name} = {number_text(values[p.name])}{unit} is "
                    f"outside the tuner's search bounds [{number_text(p.lower)}, "
                    f"{number_text(p.upper)}]; widen them with --bound {p.name}=LO:HI")

    def paper_point(self) -> dict[str, float]:
        """The paper's Section 4 optimum for the tuned parameters."""
        return {p.name: p.paper for p in self.params}

    def with_bounds(self, overrides: Mapping[str, tuple[float, float]]) -> SearchSpace:
        """A copy with some bounds replaced (TuningInputError names a bad one)."""
        known = set(self.names)
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise TuningInputError(f"--bound: unknown parameter(s) {unknown} for "
                                   f"{self.controller}: expected names from {list(self.names)}")
        params = []
        for p in self.params:
            if p.name in overrides:
                lo, hi = overrides[p.name]
                p = replace(p, lower=lo, upper=hi)
            params.append(p)
        return replace(self, params=tuple(params))

    def describe(self) -> list[dict[str, object]]:
        """JSON-able description (history header, docs)."""
        return [{"name": p.name, "symbol": p.symbol, "unit": p.unit, "lower": float(p.lower),
                 "upper": float(p.upper), "integer": p.integer, "log": p.log,
                 "paper": float(p.paper)}
                for p in self.params]


#: DVMPC2's tuned parameters (DVMPC7 tunes the same ones over the seven modes).
_DVMPC2_PARAMS = (
    ParamSpec("n_moves", 1, 6, "-", "N_m", 4, integer=True),
    ParamSpec("n_delta", 4, 64, "samples", "N_delta", 32, integer=True),
    ParamSpec("lambda1", 0.0, 0.5, "mm/s", "lambda_1", 0.0269),
    ParamSpec("lambda2", 0.0, 25.0, "mm^2 s", "lambda_2", 2.50),
    ParamSpec("v_threshold_mm2", 1.0, 1.0e4, "mm^2", "V_threshold", 93.3, log=True),
    ParamSpec("d_s2", 1.0e-7, 1.0e-2, "s^2", "d", 1.94e-5, log=True),
)
#: DVMPC7's N_m <= 4: the search grows as 7^N_m, and 7 + ... + 7^4 = 2800 nodes of
#: N_delta <= 64 Euler steps (179,200) is the largest worst case within the DVMPC work
#: bound's reach that a 1 kHz loop can still hope for (N_m = 5: 19,607 nodes, 1.25e6
#: steps at N_delta = 64, over MAX_EULER_STEPS_PER_SOLVE). See docs/tuning.md.
_DVMPC7_PARAMS = tuple(replace(p, upper=4) if p.name == "n_moves" else p
                       for p in _DVMPC2_PARAMS)

#: Search spaces of the controllers (bounds documented in docs/tuning.md), one per name
#: of :data:`controller.config.CONTROLLERS` (checked below).
SPACES: dict[str, SearchSpace] = {
    "smc3": SearchSpace("smc3", (
        ParamSpec("omega", 10.0, 1000.0, "rad/s", "omega", 86.9),
        ParamSpec("xi", 0.1, 5.0, "-", "xi", 1.77),
        ParamSpec("epsilon_mm", 0.01, 10.0, "mm", "epsilon", 0.52, log=True),
    )),
    "dvmpc1": SearchSpace("dvmpc1", (
        ParamSpec("n_delta", 4, 300, "samples", "N_p", 61, integer=True),
    ), fixed=(("n_moves", 1), ("lambda1", 0.0), ("lambda2", 0.0), ("constrained", False),
              ("search", "exhaustive"))),
    "dvmpc2": SearchSpace("dvmpc2", _DVMPC2_PARAMS),
    "dvmpc7": SearchSpace("dvmpc7", _DVMPC7_PARAMS, fixed=(("modes", "seven"),)),
}

#: The one controller list (:data:`controller.config.CONTROLLERS`), re-exported.
CONTROLLERS = _CONTROLLERS
if tuple(SPACES) != CONTROLLERS:  # a new controller needs its search space here
    raise ImportError(f"controller.tuning.space: SPACES has {tuple(SPACES)}, "
                      f"controller.config.CONTROLLERS {CONTROLLERS}")


def number_text(v: object) -> str:
    """A number as a parameters file writes it (an integral float without '.0'), in at
    most a few dozen characters: an integer of more than 15 digits in ``%.6g`` form (a
    300-digit one from a hand-edited file as ``1e+300``), any other value's ``repr``
    cut at 40 characters."""
    if isinstance(v, bool):
        return repr(v)
    if isinstance(v, float) and v.is_integer() and abs(v) < 1e15:
        return str(int(v))
    if isinstance(v, int) and abs(v) >= 10**15:
        digits = len(str(abs(v)))
        return f"{'-' if v < 0 else ''}{str(abs(v))[0]}e+{digits - 1} (a {digits}-digit integer)"
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def get_space(controller: str) -> SearchSpace:
    """The search space of ``controller`` (TuningInputError names the valid ones)."""
    try:
        return SPACES[controller]
    except KeyError:
        raise TuningInputError(f"unknown controller {controller!r}: expected one of "
                               f"{list(CONTROLLERS)}") from None


def parse_bound(text: str, option: str = "--bound",
                example: str = "omega=20:200") -> tuple[str, tuple[float, float]]:
    """Parse ``NAME=LO:HI`` (a ``--bound`` argument, or ``option`` of another command)."""
    name, sep, rest = text.partition("=")
    parts = rest.split(":")
    if not sep or not name.strip() or len(parts) != 2:
        raise TuningInputError(f"{option} {text!r}: expected NAME=LO:HI, e.g. {example}")
    try:
        lo, hi = float(parts[0]), float(parts[1])
    except ValueError:
        raise TuningInputError(f"{option} {text!r}: LO and HI must be numbers") from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise TuningInputError(f"{option} {text!r}: LO and HI must be finite numbers")
    if not lo < hi:
        raise TuningInputError(f"{option} {text!r}: bounds in the wrong order (LO = {lo!r} is "
                               f"not below HI = {hi!r})")
    return name.strip(), (lo, hi)


def parse_assignment(text: str, what: str = "--x0") -> tuple[str, float]:
    """Parse ``NAME=VALUE`` into ``(name, float)``."""
    name, sep, val = text.partition("=")
    if not sep or not name.strip():
        raise TuningInputError(f"{what} {text!r}: expected NAME=VALUE")
    try:
        v = float(val)
    except ValueError:
        raise TuningInputError(f"{what} {text!r}: VALUE must be a number") from None
    if not math.isfinite(v):
        raise TuningInputError(f"{what} {text!r}: VALUE must be a finite number")
    return name.strip(), v
