"""Experiment configuration from TOML parameter files (tomllib; no eval, no pickle).

A parameters file may contain any of these tables; every key is optional and
unknown tables or keys are errors::

    [plant]       # the real plant: flat PlantParams names (SI), e.g. mass = 3.36
    [model]       # the controllers' prediction model: flat PlantParams names;
                  # its mass is the nominal mass (default 2.14 kg)
    [initial]     # y0 (m), ydot0 (m/s), pa0, pb0 (Pa abs); default: at rest at
                  # the trajectory's start, atmospheric chambers
    [sensors]     # quantise, resolution_m, pressure_noise_pa, filter_pressures,
                  # cutoff_hz, seed
    [smc3]        # omega (rad/s), xi, epsilon_mm, f_vel_hz, f_acc_hz, hold_samples
    [dvmpc1]      # DvmpcConfig fields: n_moves, n_delta, lambda1, lambda2, constrained,
    [dvmpc2]      # v_threshold_mm2, d_s2, preview, search, hold_samples, warm_start
    [trajectory]  # kind = "multistep" | "sine" | "csv" and its fields (see below)

``[trajectory]``: multistep: ``y_start`` (m), ``steps_mm``, ``step_period`` (s);
sine: ``offset``, ``amplitude`` (m), ``frequency_hz``, ``duration`` (s); csv:
``file`` (columns t, y_ref; relative to the parameters file).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser from PyPI
    import tomli as tomllib  # type: ignore[no-redef]

from plant_fmu.params import InitialState, ParameterError, PlantParams

from .dvmpc import DVMPC1_DEFAULT, DVMPC2_DEFAULT, DvmpcConfig
from .references import Reference, ReferenceError, from_csv, multistep, sinusoid
from .sensors import SensorConfig
from .smc import Smc3Config


class ConfigError(ValueError):
    """A parameters file or value is invalid (names the file, table and key)."""


TRAJECTORY_KINDS = ("multistep", "sine", "csv")


@dataclass(frozen=True)
class TrajectorySpec:
    """How to build the desired trajectory (see the module docstring)."""

    kind: str = "multistep"
    y_start: float = 0.2
    steps_mm: tuple[float, ...] = (200.0, -200.0, 100.0, 10.0)
    step_period: float = 1.0
    offset: float = 0.3
    amplitude: float = 0.1
    frequency_hz: float = 0.5
    duration: float = 4.0
    file: str = ""

    def build(self, ts: float, stroke: float) -> Reference:
        """The sampled reference."""
        if self.kind == "multistep":
            return multistep(self.y_start, tuple(self.steps_mm), self.step_period, ts, stroke)
        if self.kind == "sine":
            return sinusoid(self.offset, self.amplitude, self.frequency_hz, self.duration, ts)
        if self.kind == "csv":
            if not self.file:
                raise ReferenceError("trajectory kind 'csv' needs a file")
            return from_csv(self.file, ts)
        raise ReferenceError(f"trajectory kind = {self.kind!r}: expected one of "
                             f"{TRAJECTORY_KINDS}")


@dataclass(frozen=True)
class ExperimentConfig:
    """Everything a run needs besides the controller name."""

    plant: PlantParams = field(default_factory=PlantParams)
    model: PlantParams = field(default_factory=PlantParams)
    initial: InitialState | None = None
    sensors: SensorConfig = field(default_factory=SensorConfig)
    smc3: Smc3Config = field(default_factory=Smc3Config)
    dvmpc1: DvmpcConfig = DVMPC1_DEFAULT
    dvmpc2: DvmpcConfig = DVMPC2_DEFAULT
    trajectory: TrajectorySpec = field(default_factory=TrajectorySpec)


_TABLES = ("plant", "model", "initial", "sensors", "smc3", "dvmpc1", "dvmpc2", "trajectory")


def _build_dc(cls: type, base: Any, table: dict[str, Any], where: str) -> Any:
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(table) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; expected some of {sorted(names)}")
    values = dict(table)
    for f in fields(cls):
        if f.name in values and isinstance(values[f.name], list):
            values[f.name] = tuple(values[f.name])
    try:
        return dataclasses.replace(base, **values) if base is not None else cls(**values)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None


def read_toml(path: str | Path, what: str, error: type[Exception]) -> dict[str, Any]:
    """Read a TOML file; ``error(message)`` names ``what``, the path and the cause."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise error(f"{what} {str(p)!r}: no such file") from None
    except OSError as exc:
        raise error(f"{what} {str(p)!r}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{what} {str(p)!r}: not valid TOML ({exc})") from None


def load_config(path: str | Path | None) -> ExperimentConfig:
    """Read a TOML parameters file (None: the paper's defaults).

    Raises
    ------
    ConfigError
        For a missing or malformed file, an unknown table or key, or a bad value.
    """
    if path is None:
        return ExperimentConfig()
    p = Path(path)
    data = read_toml(p, "parameters file", ConfigError)
    unknown = sorted(set(data) - set(_TABLES))
    if unknown:
        raise ConfigError(f"parameters file {str(p)!r}: unknown table(s) {unknown}; "
                          f"expected some of {list(_TABLES)}")
    for name, table in data.items():
        if not isinstance(table, dict):
            raise ConfigError(f"parameters file {str(p)!r}: [{name}] must be a table")
    cfg = ExperimentConfig()
    changes: dict[str, Any] = {}
    where = f"{p}"
    for name in ("plant", "model"):
        if name in data:
            try:
                changes[name] = PlantParams.from_flat(data[name])
            except (ParameterError, TypeError) as exc:
                raise ConfigError(f"{where} [{name}]: {exc}") from None
    if "initial" in data:
        changes["initial"] = _build_dc(InitialState, InitialState(), data["initial"],
                                       f"{where} [initial]")
    if "sensors" in data:
        changes["sensors"] = _build_dc(SensorConfig, cfg.sensors, data["sensors"],
                                       f"{where} [sensors]")
    if "smc3" in data:
        changes["smc3"] = _build_dc(Smc3Config, cfg.smc3, data["smc3"], f"{where} [smc3]")
    for name in ("dvmpc1", "dvmpc2"):
        if name in data:
            changes[name] = _build_dc(DvmpcConfig, getattr(cfg, name), data[name],
                                      f"{where} [{name}]")
    if "trajectory" in data:
        table = dict(data["trajectory"])
        if "file" in table and isinstance(table["file"], str):
            table["file"] = str((p.parent / table["file"]).resolve())
        spec = _build_dc(TrajectorySpec, cfg.trajectory, table, f"{where} [trajectory]")
        if spec.kind not in TRAJECTORY_KINDS:
            raise ConfigError(f"{where} [trajectory]: kind = {spec.kind!r}, expected one of "
                              f"{TRAJECTORY_KINDS}")
        changes["trajectory"] = spec
    return dataclasses.replace(cfg, **changes)


def trajectory_from_spec(spec: str | None, base: TrajectorySpec) -> TrajectorySpec:
    """Apply a ``--trajectory`` option to ``base``.

    ``spec`` is ``multistep``, ``sine[:AMPLITUDE_M[:FREQ_HZ]]`` or the path of a CSV
    file; ``None`` keeps ``base``. Raises :class:`ConfigError` for anything else.
    """
    if spec is None:
        return base
    if spec == "multistep":
        return dataclasses.replace(base, kind="multistep")
    if spec.startswith("sine"):
        parts = spec.split(":")
        if len(parts) > 3:
            raise ConfigError(f"--trajectory {spec!r}: expected sine:AMPLITUDE_M:FREQ_HZ")
        values: dict[str, float] = {}
        try:
            if len(parts) > 1:
                values["amplitude"] = float(parts[1])
            if len(parts) > 2:
                values["frequency_hz"] = float(parts[2])
        except ValueError:
            raise ConfigError(f"--trajectory {spec!r}: expected sine:AMPLITUDE_M:FREQ_HZ "
                              "with numbers") from None
        return dataclasses.replace(base, kind="sine", **values)
    p = Path(spec)
    if not p.is_file():
        raise ConfigError(f"--trajectory {spec!r}: expected 'multistep', 'sine[:A:F]' or "
                          "an existing CSV file")
    return dataclasses.replace(base, kind="csv", file=str(p))
