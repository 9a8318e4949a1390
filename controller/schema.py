"""One type rule for every TOML table the controller and HIL packages read.

A table is checked against the dataclass it fills: every key must be a field, and
every value must obey the project's one input rule (:mod:`plant_fmu.checks`, which
the plant's own parameters obey too): its declared type, and the range
(:func:`bounds`) or choices (:func:`one_of`) declared in the field's metadata. The
caller may add ranges for a class it does not own. A value that fails is refused
here, before the dataclass is built; the dataclasses' own ``__post_init__`` runs
:func:`check_fields` with the same rule (so values built in code obey it too) and
keeps only the checks that relate several fields. A rule the type system cannot say
(the ``modes`` of a DVMPC table: a name or rows of 0/1) is declared the same way, as
field metadata (:func:`rule`), and runs in both places.

Every message names ``where`` (the file and the table), the key, the value and what
was expected, e.g. ``parameters file 'p.toml' [trajectory]: y_start = 'abc': expected
a finite number (m), got a string``.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Callable, Mapping
from typing import Any

from plant_fmu import checks
from plant_fmu.checks import (
    Range,
    bounds,
    check_field,
    check_value,
    coerce,
    kind_of,
    one_of,
    type_hints,
)

__all__ = ["Range", "bounds", "build", "check_fields", "check_table", "check_value",
           "coerce", "one_of", "rule"]


def rule(parse: Callable[[Any], Any], unit: str = "") -> dict[str, Any]:
    """Field metadata declaring a value rule the type system cannot say (e.g. the
    ``modes`` of a DVMPC: a name or rows of 0/1): ``parse(value)`` returns the value
    normalised, or raises ``ValueError`` saying what is wrong and what is expected.
    It runs after the declared type's check, in :func:`check_table` and
    :func:`check_fields` alike; the message is prefixed with the key and the value."""
    return {"rule": parse, "unit": unit}


def _apply_rule(f: dataclasses.Field, where: str, key: str, value: Any,
                error: Callable[[str], Exception]) -> Any:
    parse = f.metadata.get("rule")
    if parse is None:
        return value
    try:
        return parse(value)
    except ValueError as exc:
        w = f"{where}: " if where else ""
        raise error(f"{w}{key} = {value!r}: {exc}") from None


def check_fields(obj: Any, owner: str, error: Callable[[str], Exception] = ValueError,
                 skip: tuple[str, ...] = ()) -> None:
    """:func:`plant_fmu.checks.check_fields` (every field's declared type and range,
    converted in place), then each field's :func:`rule`; messages name ``owner.field``.
    ``None`` passes a field declared ``X | None`` (TOML has no null, so only code gives
    it)."""
    hints = type_hints(type(obj))
    none_ok = tuple(f.name for f in dataclasses.fields(obj)
                    if getattr(obj, f.name) is None and type(None) in typing.get_args(
                        hints[f.name]))
    checks.check_fields(obj, owner, error, skip + none_ok)
    for f in dataclasses.fields(obj):
        if f.name not in skip and "rule" in f.metadata:
            v = _apply_rule(f, "", f"{owner}.{f.name}", getattr(obj, f.name), error)
            object.__setattr__(obj, f.name, v)


def check_table(cls: type, table: Mapping[str, Any], where: str,
                error: Callable[[str], Exception] = ValueError,
                ranges: Mapping[str, dict[str, Any]] | None = None,
                units: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The keyword arguments for ``cls`` from a TOML table, every key and value checked.

    Parameters
    ----------
    cls : dataclass type
        Declares the keys (its fields), their types (its annotations) and their
        ranges or choices (its fields' metadata).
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
        raise error(f"{where}: expected a table, got {kind_of(table)}")
    flds = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - set(flds))
    if unknown:
        raise error(f"{where}: unknown key(s) {unknown}; expected some of {sorted(flds)}")
    hints = type_hints(cls)
    out: dict[str, Any] = {}
    for key, value in table.items():
        extra = dict((ranges or {}).get(key, {}))
        if not flds[key].metadata.get("unit") and not extra.get("unit") and units:
            extra["unit"] = units.get(key, "")
        out[key] = _apply_rule(flds[key], where, key,
                               check_field(where, key, value, flds[key], hints[key], error,
                                           extra), error)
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
