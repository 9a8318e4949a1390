"""Controller parameter files (TOML): what ``tune`` writes and ``run``/``compare`` read.

The layout is the one :func:`controller.config.load_config` reads (``--params``): one
table per controller, keys = config fields; a missing key keeps the Section 4 default::

    # provenance (tune command, ITAE/SPS in-process and through the FMU, evaluations...)
    [dvmpc2]
    n_moves = 4
    n_delta = 32
    lambda1 = 0.0269
    lambda2 = 2.5
    v_threshold_mm2 = 93.3
    d_s2 = 1.94e-05

    [trajectory]        # only if the tune did not use the Section 4 trajectory
    kind = "multistep"
    steps_mm = [200.0, -200.0]

A file may hold any of the controller tables (``compare`` uses all).
The keys of ``[smc3]`` are the fields of :class:`controller.smc.Smc3Config`, those of
``[dvmpc1]``/``[dvmpc2]``/``[dvmpc7]`` the fields of :class:`controller.dvmpc.DvmpcConfig`
(``modes``: a mode-set name or rows of valve states).
Shipped presets live in ``controller/presets`` and :func:`resolve` finds them by name
(the one resolver, :func:`controller.config.resolve_params`, that every ``--params``
uses). Values are checked by :mod:`controller.schema`, as ``load_config`` checks them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from controller import schema
from controller.config import PRESET_DIR, list_presets, read_toml, resolve_params

from .space import CONTROLLERS, TuningInputError

__all__ = ["PRESET_DIR", "check_file", "dumps", "list_presets", "load_controller_params", "read",
           "resolve", "write"]


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} ({type(v).__name__}) to TOML")


def dumps(data: Mapping[str, Any], comment: str = "") -> str:
    """TOML text of ``data``: top-level scalars, then one level of tables."""
    lines = [f"# {ln}" if ln else "#" for ln in comment.splitlines()]
    scalars = {k: v for k, v in data.items() if not isinstance(v, Mapping)}
    tables = {k: v for k, v in data.items() if isinstance(v, Mapping)}
    lines += [f"{k} = {_toml_value(v)}" for k, v in scalars.items()]
    for name, table in tables.items():
        lines += ["", f"[{name}]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def write(path: str | Path, data: Mapping[str, Any], comment: str = "") -> Path:
    """Write ``data`` as TOML to ``path`` atomically and return the path.

    A unique temporary name per writer (:func:`controller.outputs.write_text`), so two
    concurrent writers never mix their files; an error names the path.
    """
    from ..outputs import write_text

    return write_text(path, dumps(data, comment))


def read(path: str | Path) -> dict[str, Any]:
    """Parse a parameters file or preset; TuningInputError for a missing or malformed one."""
    return read_toml(resolve(path), "parameters file", TuningInputError)


def check_file(path: str | Path) -> None:
    """Every table of a parameters file checked as ``run``/``compare --params`` check it
    (:func:`controller.config.load_config`: unknown tables and keys, every value, the
    trajectory), so ``tune`` and ``sweep`` refuse what the other commands refuse, even in
    a table they do not use. TuningInputError names the file, the table, the key and the
    value."""
    from controller.config import ConfigError, load_config

    read(path)  # a missing or malformed file: TuningInputError naming it
    try:
        load_config(resolve(path))
    except ConfigError as exc:
        raise TuningInputError(str(exc)) from None


def resolve(path: str | Path) -> Path:
    """``path`` itself, or the shipped preset of that name (``sim-sps15`` etc.)."""
    return resolve_params(path)


def load_model(path: str | Path) -> dict[str, float]:
    """The ``[model]`` table of a parameters file (the DVMPCs' prediction model: the
    flat plant names that differ from Table 1; empty without one), checked as ``run
    --params`` checks it, its mass reconciled with each DVMPC table's ``nominal_mass``
    as :func:`controller.factory.model_mass` does for every command."""
    from controller.config import DVMPC_CONTROLLERS, ConfigError, load_config
    from controller.factory import model_mass
    from plant_fmu.params import PlantParams

    if "model" not in read(path):
        return {}
    try:
        cfg = load_config(resolve(path))
        for name in DVMPC_CONTROLLERS:
            model_mass(name, getattr(cfg, name).nominal_mass, cfg.model.mass)
    except ConfigError as exc:
        raise TuningInputError(str(exc)) from None
    base = PlantParams().flat()
    return {k: v for k, v in cfg.model.flat().items() if v != base[k]}


def load_controller_params(path: str | Path, controller: str) -> dict[str, Any]:
    """The ``[controller]`` table of a parameters file, keys checked against the config.

    Raises TuningInputError if the table is missing or holds an unknown key.
    """
    from controller.config import ConfigError
    from controller.factory import config_class, controller_config

    if controller not in CONTROLLERS:
        raise TuningInputError(f"unknown controller {controller!r}: expected one of "
                               f"{list(CONTROLLERS)}")
    data = read(path)
    table = data.get(controller)
    if not isinstance(table, Mapping):
        have = [k for k in data if k in CONTROLLERS]
        raise TuningInputError(f"parameters file {str(path)!r} has no [{controller}] table "
                               f"(it has {have})")
    where = f"parameters file {str(resolve(path))!r} [{controller}]"
    values = schema.check_table(config_class(controller), table, where, TuningInputError)
    try:  # the config's own checks (ranges, the search's size) before any run, over
        controller_config(controller, params=values)  # the base every evaluation uses
    except ConfigError as exc:
        raise TuningInputError(f"{where}: {exc}") from None
    return values
