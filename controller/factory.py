"""The one controller factory: ``run``, ``compare``, ``tune``, ``sweep`` and the HIL CLI
all build their controller here.

A controller is its name (``"smc3"``, ``"dvmpc1"``, ``"dvmpc2"``, ``"dvmpc7"``: the one list
:data:`controller.config.CONTROLLERS`), the experiment
configuration (:class:`~controller.config.ExperimentConfig`: its ``[<name>]`` table and,
for the DVMPCs, the ``[model]`` prediction model) and, for tuning and sweeps, a few
config-field values over that table (``params``). The DVMPC model's mass is reconciled
in one place (:func:`model_mass`), so a mass given in either table reaches every path.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from .base import Controller
from .clock import TS
from .config import CONTROLLERS, DVMPC_CONTROLLERS, ConfigError, ExperimentConfig
from .dvmpc import DvmpcConfig, make_dvmpc1, make_dvmpc2, make_dvmpc7
from .smc import Smc3, Smc3Config

__all__ = ["CONTROLLERS", "DVMPC_CONTROLLERS", "config_class", "controller_config",
           "make_controller", "model_mass"]

_MAKERS = {"dvmpc1": make_dvmpc1, "dvmpc2": make_dvmpc2, "dvmpc7": make_dvmpc7}


def config_class(name: str) -> type:
    """The config dataclass of controller ``name`` (ConfigError for another name)."""
    if name == "smc3":
        return Smc3Config
    if name in DVMPC_CONTROLLERS:
        return DvmpcConfig
    raise ConfigError(f"controller = {name!r}: expected one of {CONTROLLERS}")


def model_mass(name: str, nominal_mass: float, model_mass: float) -> float:
    """The DVMPC model's mass (kg): ``[<name>] nominal_mass`` when it was changed from
    its default, else ``[model] mass``; both changed and different is an error."""
    default = DvmpcConfig().nominal_mass
    if nominal_mass != default and model_mass != default and nominal_mass != model_mass:
        raise ConfigError(f"[{name}] nominal_mass = {nominal_mass!r} kg conflicts with "
                          f"[model] mass = {model_mass!r} kg: set one of them")
    return nominal_mass if nominal_mass != default else model_mass


def controller_config(name: str, cfg: ExperimentConfig | None = None,
                      params: Mapping[str, Any] | None = None,
                      preview: bool | None = None) -> Any:
    """The config of controller ``name``: ``cfg``'s ``[<name>]`` table with ``params``
    (config-field names, any subset) and ``preview`` (DVMPC only) over it.

    Raises ConfigError for an unknown controller or parameter name, or a value the
    config refuses.
    """
    cls = config_class(name)
    cfg = cfg if cfg is not None else ExperimentConfig()
    names = [f.name for f in dataclasses.fields(cls)]
    changes = dict(params or {})
    unknown = sorted(set(changes) - set(names))
    if unknown:
        raise ConfigError(f"unknown parameter(s) {unknown} for {name}: expected names from "
                          f"{names}")
    if preview is not None and name != "smc3":
        changes["preview"] = preview
    base = getattr(cfg, name)
    try:
        return dataclasses.replace(base, **changes) if changes else base
    except (TypeError, ValueError) as exc:
        raise ConfigError(str(exc)) from None


def make_controller(name: str, cfg: ExperimentConfig | None = None, ts: float = TS,
                    preview: bool | None = None,
                    params: Mapping[str, Any] | None = None) -> Controller:
    """Controller ``name`` from the configuration (Section 4's defaults without one).

    Parameters
    ----------
    name : {"smc3", "dvmpc1", "dvmpc2", "dvmpc7"}
    cfg : ExperimentConfig, optional
        Its ``[<name>]`` table and the ``[model]`` of the DVMPCs' prediction.
    ts : float
        Sampling period (s).
    preview : bool, optional
        Overrides the DVMPC config's ``preview`` flag when given.
    params : mapping, optional
        Config-field values over the ``[<name>]`` table (tuning, sweeps).
    """
    cfg = cfg if cfg is not None else ExperimentConfig()
    conf = controller_config(name, cfg, params, preview)
    if name == "smc3":
        return Smc3(conf, ts=ts)
    conf = dataclasses.replace(conf, nominal_mass=model_mass(name, conf.nominal_mass,
                                                             cfg.model.mass))
    # the mode set is the config's ``modes`` ([dvmpc7]: the seven modes by default)
    return _MAKERS[name](conf, model=cfg.model, ts=ts)
