"""The one input rule of the project: a value checked against its declared type, range
and choices, declared once in a dataclass field's metadata.

The plant's parameters (:mod:`plant_fmu.params`), the controllers' and the rig's
tables (:mod:`controller.schema`, which builds on this module: the plant must not
import the controller) and the tuning inputs all go through :func:`check_value`:

* ``float``: a real number (int or float; not a bool, not a string), finite;
* ``int``: an integer (a float only if it is integral, e.g. ``4.0``), never a bool;
* ``bool``: ``True`` or ``False`` only; ``str``: a string only;
* ``tuple[float, ...]`` / ``tuple[str, ...]``: a sequence whose every element obeys
  the element rule (and, for a fixed-length tuple, has that many elements);
* ``X | None``: the rule of ``X``; a dataclass type: an instance of it;
* a :class:`Range` (``lo``/``hi``, open or closed, with the reason for the bounds)
  and a set of choices (:func:`one_of`), from the field's metadata.

Every message names the place, the key, the value and what was expected, e.g.
``PlantParams.mass = -1.0: expected a finite number in [0.01, 1000] (kg); a bare 10 g
piston to a 1 t sled...``.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, get_args, get_origin, get_type_hints

import numpy as np

#: The longest text of a value in a message; a longer one is cut with "...".
SHOWN_MAX = 120
#: Integers with more digits than this are shown in scientific notation.
_INT_DIGITS = 16


def shown_value(value: object) -> str:
    """A value as every message shows it: its ``repr``, but an integer of more than 16
    digits in scientific notation (``1.00000e+300``, never 300 digits), inside arrays
    too, and any text cut to :data:`SHOWN_MAX` characters."""
    text = _shown(value)
    return text if len(text) <= SHOWN_MAX else text[:SHOWN_MAX - 3] + "..."


def _shown(value: object) -> str:
    if isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_)):
        digits = str(abs(int(value)))
        if len(digits) > _INT_DIGITS:
            sign = "-" if int(value) < 0 else ""
            return f"{sign}{digits[0]}.{digits[1:6]}e+{len(digits) - 1}"
        return repr(value)
    if isinstance(value, list):
        return "[" + ", ".join(_shown(v) for v in value) + "]"
    if isinstance(value, tuple):
        inner = ", ".join(_shown(v) for v in value)
        return f"({inner},)" if len(value) == 1 else f"({inner})"
    return repr(value)


def _fmt(v: float) -> str:
    """A bound as text: ``%g``, or every digit of an integral bound ``%g`` would round."""
    g = f"{v:g}"
    if float(g) != v and float(v).is_integer():
        return str(int(v))
    return g


@dataclass(frozen=True)
class Range:
    """The range of one value, with the reason for its bounds.

    ``lo``/``hi`` in the field's unit (infinite: no bound on that side);
    ``lo_open``/``hi_open`` make a bound strict. ``why`` is printed in the messages
    and in docs/plant.md beside Table 1.
    """

    lo: float = -math.inf
    hi: float = math.inf
    why: str = ""
    lo_open: bool = False
    hi_open: bool = False

    def contains(self, v: float) -> bool:
        above = v > self.lo if self.lo_open else v >= self.lo
        below = v < self.hi if self.hi_open else v <= self.hi
        return above and below

    def text(self) -> str:
        """``[lo, hi]`` (``(`` / ``)`` for an open bound); one-sided: ``> lo`` etc."""
        if math.isfinite(self.lo) and math.isfinite(self.hi):
            left = "(" if self.lo_open else "["
            right = ")" if self.hi_open else "]"
            return f"{left}{_fmt(self.lo)}, {_fmt(self.hi)}{right}"
        if math.isfinite(self.lo):
            return f"{'>' if self.lo_open else '>='} {_fmt(self.lo)}"
        if math.isfinite(self.hi):
            return f"{'<' if self.hi_open else '<='} {_fmt(self.hi)}"
        return "any"

    def phrase(self) -> str:
        """The range in a sentence: ``in [lo, hi]`` or ``> lo``."""
        t = self.text()
        return f"in {t}" if t[0] in "[(" else t


def bounds(lo: float | None = None, hi: float | None = None, *, unit: str = "",
           strict_lo: bool = False, why: str = "") -> dict[str, Any]:
    """Field metadata declaring ``lo <= v <= hi`` (``lo < v`` if ``strict_lo``)."""
    rng = Range(-math.inf if lo is None else lo, math.inf if hi is None else hi, why,
                lo_open=strict_lo)
    return {"range": rng, "unit": unit}


def one_of(*choices: object, unit: str = "") -> dict[str, Any]:
    """Field metadata declaring the allowed values."""
    return {"choices": tuple(choices), "unit": unit}


def is_number(value: Any) -> bool:
    """A real number, not a bool or a string (TOML's ``"6e5"`` is refused)."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def kind_of(value: object) -> str:
    """What ``value`` is, for a message (``a string``, ``an array of 2 (a float)``)."""
    if isinstance(value, (bool, np.bool_)):
        return "a bool"
    if isinstance(value, numbers.Integral):
        return "an integer"
    if isinstance(value, numbers.Real):
        return "a float"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, (list, tuple)):
        kinds = sorted({kind_of(v) for v in value})
        return f"an array of {len(value)} ({', '.join(kinds)})" if value else "an empty array"
    if isinstance(value, dict):
        return "a table"
    return f"a {type(value).__name__}"


def describe(tp: Any) -> str:
    """What the type rule of ``tp`` accepts, for a message."""
    if tp is float:
        return "a finite number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    origin = get_origin(tp)
    if origin is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"an array of {_plural(args[0])}"
        return f"an array of {len(args)} {_plural(args[0])}"
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in get_args(tp) if a is not type(None)]
        return " or ".join(describe(a) for a in inner)
    return f"a {getattr(tp, '__name__', str(tp))}"


def _plural(tp: Any) -> str:
    return {float: "numbers", int: "integers", bool: "booleans", str: "strings"}.get(
        tp, describe(tp))


class InputError(ValueError):
    """Bad input, whatever refused it: the base of every error whose message names a
    refused file, table, key, option or value (a parameters file, a rig config, a log,
    a trajectory, a tuning history...). Every command's ``main`` catches it once and
    exits with :data:`EXIT_STATUS` after printing the message on one line."""

    #: the exit status of a command refused for bad input
    EXIT_STATUS = 2


class BadTypeError(Exception):
    """Internal to the checkers: the value does not fit the declared type."""


#: The largest float magnitude the type rule takes as an integer: 2^53.
_EXACT_INT = float(2**53)


def coerce(tp: Any, value: object) -> object:
    """``value`` converted to the declared type ``tp``, or :class:`BadTypeError`."""
    if tp is float:
        if not is_number(value) or not math.isfinite(float(value)):  # type: ignore[arg-type]
            raise BadTypeError
        return float(value)  # type: ignore[arg-type]
    if tp is int:
        if not is_number(value):
            raise BadTypeError
        if isinstance(value, numbers.Integral):
            return int(value)
        v = float(value)  # type: ignore[arg-type]
        # an integral float, within the range where a float is one exact integer (past
        # 2^53 neighbouring integers share a float, so 1e20 is no integer anyone wrote)
        if math.isfinite(v) and v == int(v) and abs(v) <= _EXACT_INT:
            return int(v)
        raise BadTypeError
    if tp is bool:
        if not isinstance(value, bool):
            raise BadTypeError
        return value
    if tp is str:
        if not isinstance(value, str):
            raise BadTypeError
        return value
    origin = get_origin(tp)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise BadTypeError
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce(args[0], v) for v in value)
        if len(value) != len(args):
            raise BadTypeError
        return tuple(coerce(a, v) for a, v in zip(args, value, strict=True))
    if origin in (typing.Union, types.UnionType):
        for a in get_args(tp):
            if a is type(None):
                continue
            try:
                return coerce(a, value)
            except BadTypeError:
                pass
        raise BadTypeError
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if not isinstance(value, tp):
            raise BadTypeError
        return value
    if tp is Any or tp is object:
        return value
    raise TypeError(f"checks: no rule for the declared type {tp!r}")


def check_value(where: str, key: str, value: object, tp: Any, unit: str = "",
                rng: Range | None = None, choices: tuple[object, ...] = (),
                error: Callable[[str], Exception] = ValueError) -> object:
    """One value checked against its type, range and choices; ``error(message)`` if it
    fails. Returns the value converted to the type (an int for a float field becomes a
    float, an integral float for an int field an int, an array a tuple)."""
    u = f" ({unit})" if unit else ""
    where = f"{where}: " if where else ""
    try:
        v = coerce(tp, value)
    except BadTypeError:
        got = kind_of(value)
        if is_number(value) and not math.isfinite(float(value)):  # type: ignore[arg-type]
            got = "not finite"
        raise error(f"{where}{key} = {shown_value(value)}: expected {describe(tp)}{u}, got "
                    f"{got}") from None
    if choices and v not in choices:
        raise error(f"{where}{key} = {shown_value(value)}: expected one of {choices}")
    if rng is not None:
        for x in v if isinstance(v, tuple) else (v,):
            if is_number(x) and not rng.contains(float(x)):
                w = f"; {rng.why}" if rng.why else ""
                raise error(f"{where}{key} = {shown_value(value)}: expected {describe(tp)} "
                            f"{rng.phrase()}{u}{w}")
    return v


def check_field(where: str, key: str, value: object, f: dataclasses.Field, tp: Any,
                error: Callable[[str], Exception] = ValueError,
                extra: dict[str, Any] | None = None) -> object:
    """:func:`check_value` with the rule declared in the field's metadata (``extra``
    metadata, e.g. a caller's ranges for a class it does not own, over it)."""
    meta = {**f.metadata, **(extra or {})}
    return check_value(where, key, value, tp, meta.get("unit", ""), meta.get("range"),
                       tuple(meta.get("choices", ())), error)


_HINTS: dict[type, dict[str, Any]] = {}


def type_hints(cls: type) -> dict[str, Any]:
    """``typing.get_type_hints(cls)``, once per class (dataclasses are checked often)."""
    if cls not in _HINTS:
        _HINTS[cls] = get_type_hints(cls)
    return _HINTS[cls]


def check_fields(obj: Any, owner: str, error: Callable[[str], Exception] = ValueError,
                 skip: tuple[str, ...] = ()) -> None:
    """Check (and convert in place) every field of a frozen dataclass instance against
    its declared type and metadata; for ``__post_init__``, so values built in code obey
    the rule a file obeys. Messages name ``owner.field``."""
    hints = type_hints(type(obj))
    for f in dataclasses.fields(obj):
        if f.name in skip:
            continue
        v = check_field("", f"{owner}.{f.name}", getattr(obj, f.name), f, hints[f.name],
                        error)
        object.__setattr__(obj, f.name, v)
