"""One type rule for every TOML table the controller and HIL packages read.

A table is checked against the dataclass it fills: every key must be a field, and
every value must have the field's declared type, with one rule everywhere:

* ``float``: an integer or a float, finite (no NaN or inf), never a bool or a string;
* ``int``: an integer (a float only if it is integral, e.g. ``4.0``), never a bool;
* ``bool``: ``true`` or ``false`` only;
* ``str``: a string only;
* ``tuple[float, ...]`` / ``tuple[str, ...]``: an array whose every element obeys the
  element rule (and, for a fixed-length tuple, has that many elements);
* ``X | None``: the rule of ``X`` (TOML has no null).

A field may declare its range in its metadata (``field(metadata=bounds(lo, hi))``), or
the caller may pass ranges for a class it does not own; a value outside it is refused
here, before the dataclass is built. The dataclasses' own ``__post_init__`` checks stay
(they also guard values built in code); their messages are prefixed with ``where``.

Every message names ``where`` (the file and the table), the key, the value and what
was expected, e.g. ``parameters file 'p.toml' [trajectory]: y_start = 'abc': expected
a number (m), got a string``.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable, Mapping
from typing import Any, get_args, get_origin, get_type_hints


def bounds(lo: float | None = None, hi: float | None = None, *, unit: str = "",
           strict_lo: bool = False, why: str = "") -> dict[str, Any]:
    """Field metadata declaring a range ``lo <= v <= hi`` (``lo < v`` if ``strict_lo``)."""
    return {"range": (lo, hi, strict_lo), "unit": unit, "why": why}


def _kind(value: object) -> str:
    if isinstance(value, bool):
        return "a bool"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a float"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, (list, tuple)):
        kinds = sorted({_kind(v) for v in value})
        return f"an array of {len(value)} ({', '.join(kinds)})" if value else "an empty array"
    if isinstance(value, dict):
        return "a table"
    return f"a {type(value).__name__}"


def _describe(tp: Any) -> str:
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
        return " or ".join(_describe(a) for a in inner)
    return getattr(tp, "__name__", str(tp))


def _plural(tp: Any) -> str:
    return {float: "numbers", int: "integers", bool: "booleans", str: "strings"}.get(
        tp, _describe(tp))


class _BadTypeError(Exception):
    """Internal: the value does not fit the type (message: what was expected)."""


def coerce(tp: Any, value: object) -> object:
    """``value`` converted to the declared type ``tp``, or ``_BadTypeError``."""
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _BadTypeError
        v = float(value)
        if not math.isfinite(v):
            raise _BadTypeError
        return v
    if tp is int:
        if isinstance(value, bool):
            raise _BadTypeError
        if isinstance(value, int):
            return value
        if isinstance(value, float) and math.isfinite(value) and value == int(value):
            return int(value)
        raise _BadTypeError
    if tp is bool:
        if not isinstance(value, bool):
            raise _BadTypeError
        return value
    if tp is str:
        if not isinstance(value, str):
            raise _BadTypeError
        return value
    origin = get_origin(tp)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise _BadTypeError
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce(args[0], v) for v in value)
        if len(value) != len(args):
            raise _BadTypeError
        return tuple(coerce(a, v) for a, v in zip(args, value, strict=True))
    if origin in (typing.Union, types.UnionType):
        for a in get_args(tp):
            if a is type(None):
                continue
            try:
                return coerce(a, value)
            except _BadTypeError:
                pass
        raise _BadTypeError
    if tp is Any or tp is object:
        return value
    raise TypeError(f"schema: no rule for the declared type {tp!r}")


def _range_text(lo: float | None, hi: float | None, strict_lo: bool) -> str:
    if lo is not None and hi is not None:
        return f"in ({lo!r}, {hi!r}]" if strict_lo else f"in [{lo!r}, {hi!r}]"
    if lo is not None:
        return f"> {lo!r}" if strict_lo else f">= {lo!r}"
    return f"<= {hi!r}"


def check_value(where: str, key: str, value: object, tp: Any, unit: str = "",
                rng: tuple[float | None, float | None, bool] | None = None,
                why: str = "", error: Callable[[str], Exception] = ValueError) -> object:
    """One value checked against its type and range; ``error(message)`` if it fails.

    Returns the value converted to the type (an int for a float field becomes a
    float, an integral float for an int field an int, an array a tuple).
    """
    u = f" ({unit})" if unit else ""
    where = f"{where}: " if where else ""
    try:
        v = coerce(tp, value)
    except _BadTypeError:
        got = _kind(value)
        if isinstance(value, float) and not math.isfinite(value):
            got = "not finite"
        raise error(f"{where}{key} = {value!r}: expected {_describe(tp)}{u}, got {got}"
                    ) from None
    if rng is not None and hasattr(rng, "contains"):  # a plant_fmu.params.Range
        for x in (v if isinstance(v, tuple) else (v,)):
            if isinstance(x, (int, float)) and not isinstance(x, bool) \
                    and not rng.contains(float(x)):
                w = f"; {rng.why}" if rng.why else ""
                raise error(f"{where}{key} = {value!r}: expected {_describe(tp)} in "
                            f"{rng.text()}{u}{w}")
    elif rng is not None:
        lo, hi, strict_lo = rng
        items = v if isinstance(v, tuple) else (v,)
        for x in items:
            if isinstance(x, (int, float)) and not isinstance(x, bool) and (
                    (lo is not None and (x < lo or (strict_lo and x == lo)))
                    or (hi is not None and x > hi)):
                w = f"; {why}" if why else ""
                raise error(f"{where}{key} = {value!r}: expected {_describe(tp)} "
                            f"{_range_text(lo, hi, strict_lo)}{u}{w}")
    return v


def check_fields(obj: Any, owner: str, error: Callable[[str], Exception] = ValueError,
                 skip: tuple[str, ...] = ()) -> None:
    """Check (and convert in place) every field of a frozen dataclass instance against
    its declared type and :func:`bounds`; for ``__post_init__``, so values built in code
    obey the same rule as a file. Messages name ``owner.field``."""
    hints = get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        if f.name in skip:
            continue
        v = check_value("", f"{owner}.{f.name}", getattr(obj, f.name), hints[f.name],
                        f.metadata.get("unit", ""), f.metadata.get("range"),
                        f.metadata.get("why", ""), error)
        object.__setattr__(obj, f.name, v)


def check_table(cls: type, table: Mapping[str, Any], where: str,
                error: Callable[[str], Exception] = ValueError,
                ranges: Mapping[str, dict[str, Any]] | None = None,
                units: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The keyword arguments for ``cls`` from a TOML table, every key and value checked.

    Parameters
    ----------
    cls : dataclass type
        Declares the keys (its fields) and their types (its annotations); a field's
        ``metadata`` may carry :func:`bounds`.
    table : mapping
        The parsed TOML table.
    where : str
        Prefix of every message: the file and the table, e.g. ``"p.toml [dvmpc2]"``.
    error : callable
        Exception type raised with the message.
    ranges : mapping, optional
        Extra :func:`bounds` per field name (for a class whose fields declare none).
    units : mapping, optional
        Unit per field name for the messages.
    """
    if not isinstance(table, Mapping):
        raise error(f"{where}: expected a table, got {_kind(table)}")
    flds = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - set(flds))
    if unknown:
        raise error(f"{where}: unknown key(s) {unknown}; expected some of {sorted(flds)}")
    hints = get_type_hints(cls)
    out: dict[str, Any] = {}
    for key, value in table.items():
        meta = dict(flds[key].metadata)
        if ranges and key in ranges:
            meta.update(ranges[key])
        unit = meta.get("unit") or (units or {}).get(key, "")
        out[key] = check_value(where, key, value, hints[key], unit, meta.get("range"),
                               meta.get("why", ""), error)
    return out


def build(cls: type, table: Mapping[str, Any], where: str,
          error: Callable[[str], Exception] = ValueError, base: Any = None,
          ranges: Mapping[str, dict[str, Any]] | None = None,
          units: Mapping[str, str] | None = None) -> Any:
    """``cls`` (or ``base`` with the table's keys replaced) from a checked table.

    The dataclass's own checks run after the type checks; a ``ValueError`` or
    ``TypeError`` from them becomes ``error(where: ...)``.
    """
    values = check_table(cls, table, where, error, ranges, units)
    try:
        return dataclasses.replace(base, **values) if base is not None else cls(**values)
    except (TypeError, ValueError) as exc:
        raise error(f"{where}: {exc}") from None
