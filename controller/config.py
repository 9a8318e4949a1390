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

Every value is checked by :mod:`controller.schema` against the field it fills (its
declared type and range: no strings for numbers, no bools for numbers, no fractions
for integers, no NaN/inf), every size that sets the work of a run is bounded
(:data:`controller.dvmpc.MAX_EULER_STEPS_PER_SOLVE`,
:data:`controller.references.MAX_SAMPLES`), and the trajectory is built once while
loading, so a reference outside the stroke is refused before any run starts. Every
message names the file, the table, the key and the value.

A parameters file is a path or the name of a shipped preset (:func:`resolve_params`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser from PyPI
    import tomli as tomllib  # type: ignore[no-redef]

from plant_fmu.params import PARAMETER_INFO, InitialState, ParameterError, PlantParams

from . import schema
from .dvmpc import DVMPC1_DEFAULT, DVMPC2_DEFAULT, DvmpcConfig
from .references import (
    Reference,
    ReferenceError,
    check_range,
    from_csv,
    multistep,
    sinusoid,
)
from .sensors import SensorConfig
from .smc import Smc3Config


class ConfigError(ValueError):
    """A parameters file or value is invalid (names the file, table and key)."""


TRAJECTORY_KINDS = ("multistep", "sine", "csv")

#: The shipped parameter presets (``--params sim-sps15`` etc.).
PRESET_DIR = Path(__file__).resolve().parent / "presets"

#: Sampling period of the simulated experiments (s), Table 1.
TS = 1.0e-3


@dataclass(frozen=True)
class TrajectorySpec:
    """How to build the desired trajectory (see the module docstring).

    The sine is ``offset + amplitude sin(2 pi frequency_hz t)``: centred on ``offset``
    (0.3 m, the middle of the 0.6 m stroke, by default).
    """

    kind: str = "multistep"
    y_start: float = field(default=0.2, metadata=schema.bounds(unit="m"))
    steps_mm: tuple[float, ...] = field(default=(200.0, -200.0, 100.0, 10.0),
                                        metadata=schema.bounds(unit="mm"))
    step_period: float = field(default=1.0, metadata=schema.bounds(0.0, strict_lo=True,
                                                                   unit="s"))
    offset: float = field(default=0.3, metadata=schema.bounds(unit="m"))
    amplitude: float = field(default=0.1, metadata=schema.bounds(0.0, unit="m"))
    frequency_hz: float = field(default=0.5, metadata=schema.bounds(0.0, strict_lo=True,
                                                                    unit="Hz"))
    duration: float = field(default=4.0, metadata=schema.bounds(0.0, strict_lo=True,
                                                                unit="s"))
    file: str = ""

    def __post_init__(self) -> None:
        schema.check_fields(self, "TrajectorySpec", ConfigError)
        if self.kind not in TRAJECTORY_KINDS:
            raise ConfigError(f"kind = {self.kind!r}: expected one of {TRAJECTORY_KINDS}")
        if self.kind == "multistep" and not self.steps_mm:
            raise ConfigError("steps_mm = []: expected at least one step (mm)")

    def build(self, ts: float, stroke: float) -> Reference:
        """The sampled reference; ReferenceError if it leaves the stroke ``[0, stroke]``
        (m) or its duration needs more than ``references.MAX_SAMPLES`` samples."""
        if self.kind == "multistep":
            ref = multistep(self.y_start, tuple(self.steps_mm), self.step_period, ts, stroke)
        elif self.kind == "sine":
            lo, hi = self.offset - self.amplitude, self.offset + self.amplitude
            if not (lo >= 0.0 and hi <= stroke):
                raise ReferenceError(
                    f"sine: offset {self.offset:g} m +- amplitude {self.amplitude:g} m spans "
                    f"[{lo:g}, {hi:g}] m, outside the stroke [0, {stroke:g}] m (the sine is "
                    f"centred on offset; here the amplitude may be at most "
                    f"{max(0.0, min(self.offset, stroke - self.offset)):g} m)")
            ref = sinusoid(self.offset, self.amplitude, self.frequency_hz, self.duration, ts)
        else:
            if not self.file:
                raise ReferenceError("trajectory kind 'csv' needs a file")
            ref = from_csv(self.file, ts)
        check_range(ref, 0.0, stroke, "the stroke")
        return ref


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

#: Ranges of fields whose classes declare none (the seed feeds numpy's generator).
_SENSOR_RANGES = {"seed": schema.bounds(0, 2**32 - 1),
                  "resolution_m": schema.bounds(0.0, strict_lo=True, unit="m"),
                  "cutoff_hz": schema.bounds(0.0, strict_lo=True, unit="Hz"),
                  "pressure_noise_pa": schema.bounds(0.0, unit="Pa")}
_INITIAL_UNITS = {"y0": "m", "ydot0": "m/s", "pa0": "Pa abs", "pb0": "Pa abs"}


def _plant_table(table: Any, where: str) -> dict[str, float]:
    """A [plant] / [model] table: known flat names, each a finite number."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table")
    unknown = sorted(set(table) - set(PARAMETER_INFO))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; expected plant parameter names "
                          f"from {sorted(PARAMETER_INFO)}")
    return {k: schema.check_value(where, k, v, float, error=ConfigError)  # type: ignore[misc]
            for k, v in table.items()}


def resolve_params(path: str | Path) -> Path:
    """A parameters file: ``path`` itself if it exists, else the shipped preset it names.

    ``sim-sps15``, ``sim-sps15.toml`` and ``controller/presets/sim-sps15.toml`` (the
    repository path, from any directory) all name ``controller/presets/sim-sps15.toml``
    of the installed package. Anything else is returned unchanged (the reader then
    reports it missing, with the preset names).
    """
    p = Path(path)
    if p.exists():
        return p
    name = p.name if p.suffix == ".toml" else p.name + ".toml"
    preset = PRESET_DIR / name
    parent = p.parent.parts
    if preset.is_file() and (not parent or tuple(parent[-2:]) == ("controller", "presets")):
        return preset
    return p


def list_presets() -> list[str]:
    """Names of the shipped presets (``controller/presets/*.toml``)."""
    return sorted(q.stem for q in PRESET_DIR.glob("*.toml"))


def read_toml(path: str | Path, what: str, error: type[Exception]) -> dict[str, Any]:
    """Read a TOML file; ``error(message)`` names ``what``, the path and the cause."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        hint = ""
        if what == "parameters file":
            hint = f" (nor a preset: {', '.join(list_presets())})"
        raise error(f"{what} {str(p)!r}: no such file{hint}") from None
    except IsADirectoryError:
        raise error(f"{what} {str(p)!r}: is a directory, expected a TOML file") from None
    except OSError as exc:
        raise error(f"{what} {str(p)!r}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise error(f"{what} {str(p)!r}: not a UTF-8 text file ({exc.reason} at byte "
                    f"{exc.start}); expected TOML") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{what} {str(p)!r}: not valid TOML ({exc})") from None


def load_config(path: str | Path | None) -> ExperimentConfig:
    """Read a TOML parameters file or preset name (None: the paper's defaults).

    Raises
    ------
    ConfigError
        For a missing or malformed file, an unknown table or key, a value of the
        wrong type or outside its range, a search or trajectory too large, or a
        trajectory outside the plant's stroke.
    """
    if path is None:
        return ExperimentConfig()
    p = resolve_params(path)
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
    where = f"parameters file {str(p)!r}"
    for name in ("plant", "model"):
        if name in data:
            w = f"{where} [{name}]"
            try:
                changes[name] = PlantParams.from_flat(_plant_table(data[name], w))
            except (ParameterError, TypeError) as exc:
                raise ConfigError(f"{w}: {exc}") from None
    if "initial" in data:
        changes["initial"] = schema.build(InitialState, data["initial"], f"{where} [initial]",
                                          ConfigError, units=_INITIAL_UNITS)
        try:
            changes["initial"].check(changes.get("plant", cfg.plant))
        except ParameterError as exc:
            raise ConfigError(f"{where} [initial]: {exc}") from None
    if "sensors" in data:
        changes["sensors"] = schema.build(SensorConfig, data["sensors"], f"{where} [sensors]",
                                          ConfigError, base=cfg.sensors, ranges=_SENSOR_RANGES)
    if "smc3" in data:
        changes["smc3"] = schema.build(Smc3Config, data["smc3"], f"{where} [smc3]", ConfigError,
                                       base=cfg.smc3)
    for name in ("dvmpc1", "dvmpc2"):
        if name in data:
            changes[name] = schema.build(DvmpcConfig, data[name], f"{where} [{name}]",
                                         ConfigError, base=getattr(cfg, name))
    if "trajectory" in data:
        table = dict(data["trajectory"])
        if "file" in table and isinstance(table["file"], str):
            table["file"] = str((p.parent / table["file"]).resolve())
        spec = schema.build(TrajectorySpec, table, f"{where} [trajectory]", ConfigError,
                            base=cfg.trajectory)
        stroke = changes.get("plant", cfg.plant).cylinder.stroke
        try:  # built once now: a bad or oversized reference fails before any run
            spec.build(TS, stroke)
        except ReferenceError as exc:
            raise ConfigError(f"{where} [trajectory]: {exc}") from None
        changes["trajectory"] = spec
    return dataclasses.replace(cfg, **changes)


TRAJECTORY_GRAMMAR = ("'multistep', 'multistep:S1,S2,...' (steps in mm, 1 s each), "
                      "'sine[:AMPLITUDE_M[:FREQ_HZ]]' (centred on [trajectory] offset, "
                      "0.3 m = mid-stroke by default) or an existing CSV file with columns "
                      "t (s), y_ref (m)")


def _spec_number(spec: str, text: str, what: str, lo: float, strict: bool,
                 option: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not math.isfinite(v) or v < lo or (strict and v == lo):
        op = ">" if strict else ">="
        raise ConfigError(f"{option} {spec!r}: {what} = {text!r}: expected a finite number "
                          f"{op} {lo:g}; the grammar is {TRAJECTORY_GRAMMAR}")
    return v


def trajectory_from_spec(spec: str | None, base: TrajectorySpec,
                         option: str = "--trajectory") -> TrajectorySpec:
    """Apply a ``--trajectory`` option to ``base``.

    ``spec`` is ``multistep``, ``multistep:S1,S2,...`` (steps in mm, 1 s each),
    ``sine[:AMPLITUDE_M[:FREQ_HZ]]`` (centred on ``base.offset``) or the path of a CSV
    file; ``None`` keeps ``base``. Anything else (``sinex``, ``sine:0.1:``,
    ``sine:1:2:3``, ``sine:nan``, a negative frequency...) raises :class:`ConfigError`
    naming ``option``.
    """
    if spec is None:
        return base
    head, sep, rest = spec.partition(":")
    if head == "multistep":
        if not sep:
            return dataclasses.replace(base, kind="multistep")
        steps = tuple(_spec_number(spec, v, "step", -math.inf, False, option)
                      for v in rest.split(","))
        return dataclasses.replace(base, kind="multistep", steps_mm=steps, step_period=1.0)
    if head == "sine":
        values: dict[str, float] = {}
        if sep:
            parts = rest.split(":")
            if len(parts) > 2:
                raise ConfigError(f"{option} {spec!r}: too many fields; the grammar is "
                                  f"{TRAJECTORY_GRAMMAR}")
            values["amplitude"] = _spec_number(spec, parts[0], "AMPLITUDE_M", 0.0, False,
                                               option)
            if len(parts) > 1:
                values["frequency_hz"] = _spec_number(spec, parts[1], "FREQ_HZ", 0.0, True,
                                                      option)
        return dataclasses.replace(base, kind="sine", **values)
    p = Path(spec)
    if not p.is_file():
        raise ConfigError(f"{option} {spec!r}: unknown trajectory (no such file either); "
                          f"expected {TRAJECTORY_GRAMMAR}")
    return dataclasses.replace(base, kind="csv", file=str(p))
