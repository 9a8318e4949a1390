"""What ``pneumatic-hil run`` and ``pneumatic-hil identify`` share before and after
their loop: the rig config and the plant read and checked together, the command-line
overrides applied once, the DAQ built, and the run's end turned into one exit status.

Exit status of both commands (docs/hil.md): 0 done; 2 bad input (a refused option,
file or value, and a virtual plant whose parameters leave physics during the run);
3 the safety logic ended the run in the safe state; 4 a rig error or an output that
could not be written; 128 + N when signal N (SIGHUP, SIGINT, SIGTERM; during the run
SIGTSTP and SIGQUIT too) ended the run,
and 141 (128 + SIGPIPE) when standard output was closed (a broken pipe). A signal or a
closed output wins over the trip it causes.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from plant_fmu.checks import InputError

from .config import (
    MAX_LATENESS_S,
    RigConfig,
    RigConfigError,
    check_against_plant,
    load_rig_config,
)

if TYPE_CHECKING:
    from controller.config import ExperimentConfig
    from plant_fmu.params import PlantParams

    from .daq import Daq

EXIT_BAD_INPUT = InputError.EXIT_STATUS
EXIT_TRIP = 3
EXIT_RIG = 4


def rig_where(args: argparse.Namespace) -> str:
    """Where the rig config came from, for a message."""
    cfg = getattr(args, "config", None)
    return f"rig config {str(cfg)!r}" if cfg is not None else "the testbed's rig defaults"


def plant_where(args: argparse.Namespace) -> str:
    """Where the plant came from, for a message."""
    params = getattr(args, "params", None)
    where = (f"parameters file {str(params)!r} [plant]" if params is not None
             else "the plant's Table 1 defaults")
    if getattr(args, "mass", None) is not None:
        where += f", --mass {args.mass!r}"
    return where


def virtual_plant_base(rig: str | None, rig_cfg: RigConfig) -> PlantParams | None:
    """The parameters ``[plant]`` applies over on the virtual rig: the FMU's own defaults
    when its plant is the FMU named by ``$PNEUMATIC_SERVO_FMU`` (as ``pneumatic-servo
    run`` does with it), else None (Table 1; the cached build of the current sources has
    Table 1's defaults)."""
    import os

    from plant_fmu.build import FMU_ENV

    path = os.environ.get(FMU_ENV) or None
    if rig != "virtual" or rig_cfg.virtual.plant != "fmu" or path is None:
        return None
    from controller.config import ConfigError
    from controller.plant import PlantError, fmu_defaults

    try:
        return fmu_defaults(path)
    except PlantError as exc:
        raise ConfigError(f"${FMU_ENV}: {exc}") from None


def rig_inputs(args: argparse.Namespace,
               load_rig: Callable[[str | Path | None], RigConfig] = load_rig_config,
               ) -> tuple[RigConfig, ExperimentConfig, PlantParams]:
    """The rig config (``--config``, with the options that override it), the
    parameters (``--params``) and the plant (``--mass``), each checked, and checked
    against each other (:func:`hil.config.check_against_plant`), before anything is
    made or touched. The options a command lacks count as not given; ``load_rig``
    reads ``--config``.

    Raises ``RigConfigError``, ``ConfigError`` (exit status 2)."""
    from controller.config import ConfigError, load_config
    from plant_fmu.params import ParameterError

    a = vars(args)
    rig_cfg = load_rig(a.get("config"))
    v = rig_cfg.virtual
    if a.get("noise") is not None or a.get("plant") is not None:
        rig_cfg = rig_cfg.replace(virtual=dataclasses.replace(
            v, noise=(a["noise"] == "on") if a.get("noise") else v.noise,
            plant=a.get("plant") or v.plant))
    if a.get("max_lateness") is not None:
        rig_cfg = rig_cfg.replace(safety=dataclasses.replace(
            rig_cfg.safety, max_lateness_s=a["max_lateness"]))
    if a.get("no_realtime"):
        rig_cfg = rig_cfg.replace(loop=dataclasses.replace(rig_cfg.loop, realtime=False))
    if a.get("free_run"):
        if a.get("rig") != "virtual":
            raise ConfigError("--free-run: only for --rig virtual")
        # no pacing: wall-clock watchdogs would only measure the host's scheduling
        rig_cfg = rig_cfg.replace(safety=dataclasses.replace(
            rig_cfg.safety, watchdog_timeout_s=max(rig_cfg.safety.watchdog_timeout_s, 1.0)))
    exp = load_config(a.get("params"), virtual_plant_base(a.get("rig"), rig_cfg))
    plant = exp.plant
    if a.get("mass") is not None:
        try:
            plant = plant.with_values(mass=a["mass"])
        except ParameterError as exc:
            raise ConfigError(f"--mass {a['mass']!r}: {exc}") from None
    check_against_plant(rig_cfg, plant, rig_where(args), plant_where(args))
    return rig_cfg, exp, plant


def make_daq(rig: str, rig_cfg: RigConfig, plant: PlantParams, arm: bool,
             pacing: str = "realtime") -> tuple[Daq, bool]:
    """The DAQ of ``--rig`` and whether to arm after the reset (the virtual rig arms
    itself; the NI rig only with ``--arm``)."""
    if rig == "virtual":
        from .virtual import VirtualDaq

        return VirtualDaq(rig_cfg, params=plant, pacing=pacing), True
    from .nidaq import NidaqDaq

    return NidaqDaq(rig_cfg), bool(arm)


def plant_left_physics(exc: BaseException) -> bool:
    """True for the virtual plant failing inside the loop (its state left physics):
    the parameters' fault, reported as bad input, not a rig error or a traceback."""
    from controller.plant import PlantError

    from .bridge import ArmingError, SafetyTrip

    return isinstance(exc, PlantError) and not isinstance(exc, (SafetyTrip, ArmingError))


def end_status(stopped: BaseException | None, stop_signal: int | None) -> int:
    """The exit status of a run that ended with ``stopped`` (None: it ran to its end)
    after the stop request ``stop_signal`` (a signal number, or None)."""
    from .bridge import ArmingError, SafetyTrip

    if stop_signal is not None:
        return 128 + stop_signal
    if stopped is None:
        return 0
    if isinstance(stopped, (SafetyTrip, ArmingError)):
        return EXIT_TRIP
    if plant_left_physics(stopped):
        return EXIT_BAD_INPUT
    return EXIT_RIG


def max_lateness(text: str) -> float:
    """argparse type of ``--max-lateness`` (``run`` and ``identify``): what
    ``safety.max_lateness_s`` accepts, a finite number of seconds in
    ``(0, MAX_LATENESS_S]``."""
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and 0.0 < v <= MAX_LATENESS_S):
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected a finite number of seconds in (0, {MAX_LATENESS_S:g}] "
            f"(as safety.max_lateness_s; {MAX_LATENESS_S:g} s is the longest run at 1 kHz)")
    return v


__all__ = ["EXIT_BAD_INPUT", "EXIT_RIG", "EXIT_TRIP", "RigConfigError", "end_status",
           "make_daq", "max_lateness", "plant_left_physics", "plant_where", "rig_inputs",
           "rig_where"]
