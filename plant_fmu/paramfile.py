"""The one reader of a parameters file (TOML): every command that takes ``--params``.

``pneumatic-plant build`` and ``fit``, ``pneumatic-servo run``/``compare``/``tune``/
``sweep`` and ``pneumatic-hil`` all read a parameters file through
:func:`read_params_file` (the controller's :func:`controller.config.load_config`
builds on it), so one file is accepted or refused alike by all of them:

* the file must be UTF-8 TOML (:func:`plant_fmu.fileio.reading` names the cause);
* every top-level key must be one of :data:`TABLES` and a table (a misspelt
  ``[plnat]``, a rig config's ``[device]`` or a bare ``mass = 3.36`` is refused,
  never ignored);
* ``[plant]`` and ``[model]`` hold flat plant parameter names
  (:data:`plant_fmu.params.PARAMETER_INFO`), each a finite number in its range;
  they apply over ``plant_base`` (Table 1 unless the caller gives another, e.g. an
  FMU's own defaults);
* ``[initial]`` holds ``y0, ydot0, pa0, pb0``; a given initial state is checked
  against the plant, and a refusal names the file and the table (without one a run
  starts at its reference's first position, which the controller package checks
  against the stroke).

The contents of the controllers' tables (``sensors``, ``smc3``, ``dvmpc*``,
``trajectory``) are the controller package's to check (the plant package does not
import it); the plant commands check their names and that each is a table.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from . import fileio
from .checks import check_field, check_value, shown_value, type_hints
from .params import PARAMETER_INFO, InitialState, ParameterError, PlantParams

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10
    import tomli as tomllib

#: The tables a parameters file may hold (docs/controllers.md describes each).
TABLES = ("plant", "model", "initial", "sensors", "smc3", "dvmpc1", "dvmpc2", "dvmpc7",
          "trajectory")
#: The tables whose contents this module checks.
PLANT_TABLES = ("plant", "model", "initial")


@dataclass(frozen=True)
class ParamsFile:
    """A parameters file, read and checked.

    ``data`` holds every table as read (the controller checks its own); ``plant`` the
    ``[plant]`` table over the base; ``model`` the ``[model]`` table over Table 1 (None
    without one); ``initial`` the ``[initial]`` table (None without one), checked
    against ``plant``; ``where`` names the file for messages.
    """

    path: Path
    where: str
    data: dict[str, dict[str, Any]]
    plant: PlantParams
    model: PlantParams | None
    initial: InitialState | None


def read_toml(path: Path, where: str, error: Callable[[str], Exception],
              missing_hint: str = "") -> dict[str, Any]:
    """A TOML file as a dict; ``error(message)`` naming ``where`` and the cause."""
    with fileio.reading(path, where, error, "a TOML parameters file",  # type: ignore[arg-type]
                        missing_hint=missing_hint):
        text = path.read_bytes().decode()  # what tomllib.load does
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{where} {str(path)!r}: not valid TOML ({exc})") from None


def plant_table(table: Mapping[str, Any], where: str, base: PlantParams,
                error: Callable[[str], Exception]) -> PlantParams:
    """A ``[plant]`` / ``[model]`` table over ``base``: known flat names, each a finite
    number in its range (``error(message)`` naming ``where``, the key and the value)."""
    unknown = sorted(set(table) - set(PARAMETER_INFO))
    if unknown:
        raise error(f"{where}: unknown key(s) {unknown}; expected plant parameter names "
                    f"from {sorted(PARAMETER_INFO)}")
    values = {k: check_value(where, k, v, float, PARAMETER_INFO[k][1], error=error)
              for k, v in table.items()}
    try:
        return PlantParams.from_flat(values, base)  # type: ignore[arg-type]
    except ParameterError as exc:
        raise error(f"{where}: {exc}") from None


def initial_table(table: Mapping[str, Any], where: str,
                  error: Callable[[str], Exception]) -> InitialState:
    """An ``[initial]`` table: known names, each by its field's rule."""
    known = {f.name: f for f in fields(InitialState)}
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise error(f"{where}: unknown key(s) {unknown}; expected some of {list(known)}")
    hints = type_hints(InitialState)
    values = {k: check_field(where, k, v, known[k], hints[k], error) for k, v in table.items()}
    return InitialState(**values)  # type: ignore[arg-type]


def check_initial(initial: InitialState, plant: PlantParams, where: str,
                  error: Callable[[str], Exception]) -> None:
    """``initial`` against ``plant``; the refusal names the file and the table."""
    try:
        initial.check(plant)
    except ParameterError as exc:
        raise error(f"{where} [initial]: {exc}") from None


def read_params_file(path: str | Path, error: Callable[[str], Exception] = ParameterError,
                     plant_base: PlantParams | None = None, what: str = "parameters file",
                     missing_hint: str = "") -> ParamsFile:
    """Read and check the parameters file ``path`` (see the module docstring).

    ``error`` is the exception type (called with one line naming ``what``, the file,
    the table, the key and the value); ``plant_base`` the parameters ``[plant]``
    applies over (Table 1 by default).
    """
    p = Path(path)
    data = read_toml(p, what, error, missing_hint)
    where = f"{what} {str(p)!r}"
    unknown = [k for k in data if k not in TABLES]
    if unknown:
        raise error(f"{where}: unknown table(s) {sorted(unknown)}; expected some of "
                    f"{list(TABLES)}")
    for name, table in data.items():
        if not isinstance(table, dict):
            raise error(f"{where}: [{name}] must be a table, got {name} = "
                        f"{shown_value(table)}")
    base = plant_base if plant_base is not None else PlantParams()
    plant = plant_table(data["plant"], f"{where} [plant]", base, error) \
        if "plant" in data else base
    model = plant_table(data["model"], f"{where} [model]", PlantParams(), error) \
        if "model" in data else None
    initial = initial_table(data["initial"], f"{where} [initial]", error) \
        if "initial" in data else None
    if initial is not None:
        check_initial(initial, plant, where, error)
    return ParamsFile(p, where, data, plant, model, initial)

