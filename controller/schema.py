"""One type rule for every TOML table the controller and HIL packages read.

A table is checked against the dataclass it fills: every key must be a field, and
every value must obey the project's one input rule (:mod:`plant_fmu.checks`, which
the plant's own parameters obey too): its declared type, and the range
(:func:`bounds`) or choices (:func:`one_of`) declared in the field's metadata. The
caller may add ranges for a class it does not own. A value that fails is refused
here, before the dataclass is built; the dataclasses' own ``__post_init__`` runs
:func:`check_fields` with the same rule (so values built in code obey it too) and
keeps only the checks that relate several fields.

Every message names ``where`` (the file and the table), the key, the value and what
was expected, e.g. ``parameters file 'p.toml' [trajectory]: y_start = 'abc': expected
a finite number (m), got a string``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

from plant_fmu.checks import (
    Range,
    bounds,
    check_field,
    check_fields,
    check_value,
    coerce,
    kind_of,
    one_of,
    type_hints,
)

__all__ = ["Range", "bounds", "build", "check_fields", "check_table", "check_value",
           "coerce", "one_of"]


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
        out[key] = check_field(where, key, value, flds[key], hints[key], error, extra)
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
