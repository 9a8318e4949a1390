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
    [dvmpc2]      # v_threshold_mm2, d_s2, preview, search, hold_samples, warm_start,
    [dvmpc7]      # nominal_mass, lyapunov_reference, modes (a mode-set name or rows),
                  # budget_steps, bound, deadline_us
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
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser from PyPI
    import tomli as tomllib

from plant_fmu import fileio
from plant_fmu.checks import InputError
from plant_fmu.paramfile import TABLES as PARAMS_FILE_TABLES
from plant_fmu.paramfile import read_params_file
from plant_fmu.params import InitialState, PlantParams

from . import schema
from .clock import TS
from .dvmpc import DVMPC1_DEFAULT, DVMPC2_DEFAULT, DVMPC7_DEFAULT, DvmpcConfig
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


class ConfigError(InputError):
    """A parameters file or value is invalid (names the file, table and key)."""


TRAJECTORY_KINDS = ("multistep", "sine", "csv")

#: The controllers, in the grid's order: the one list every command takes its
#: ``--controller`` choices, the ``compare`` rows and the parameter tables from
#: (:mod:`controller.factory`, the tuning spaces and the HIL CLI import it). DVMPC7 is
#: DVMPC2 over the seven modes. Each name is a field of :class:`ExperimentConfig`.
CONTROLLERS = ("smc3", "dvmpc1", "dvmpc2", "dvmpc7")
#: The DVMPCs (their tables take the fields of :class:`~controller.dvmpc.DvmpcConfig`).
DVMPC_CONTROLLERS = tuple(c for c in CONTROLLERS if c.startswith("dvmpc"))

#: The shipped parameter presets (``--params sim-sps15`` etc.).
PRESET_DIR = Path(__file__).resolve().parent / "presets"



#: The fields each trajectory kind uses.
_KIND_FIELDS = {"multistep": ("y_start", "steps_mm", "step_period"),
                "sine": ("offset", "amplitude", "frequency_hz", "duration"),
                "csv": ("file",)}


def _num(v: float) -> str:
    """``v`` as text that reads back as exactly ``v`` (``repr``, without a bare ``.0``)."""
    r = repr(float(v))
    return r[:-2] if r.endswith(".0") else r


@dataclass(frozen=True)
class TrajectorySpec:
    """How to build the desired trajectory (see the module docstring).

    The sine is ``offset + amplitude sin(2 pi frequency_hz t)``: centred on ``offset``
    (0.3 m, the middle of the 0.6 m stroke, by default).
    """

    kind: str = field(default="multistep", metadata=schema.one_of(*TRAJECTORY_KINDS))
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
        if self.kind == "multistep" and not self.steps_mm:
            raise ConfigError("steps_mm = []: expected at least one step (mm)")

    @classmethod
    def parse(cls, spec: str, base: TrajectorySpec | None = None,
              option: str = "--trajectory") -> TrajectorySpec:
        """``spec`` in the trajectory grammar over ``base`` (the defaults):
        :func:`trajectory_from_spec`."""
        return trajectory_from_spec(spec, base if base is not None else cls(), option)

    def fields_used(self) -> tuple[str, ...]:
        """The fields that shape this kind's reference (the others are ignored)."""
        return _KIND_FIELDS[self.kind]

    def to_spec(self) -> str:
        """This trajectory in the grammar of :func:`trajectory_from_spec`: parsing it
        over the defaults gives back every field this kind uses (:meth:`fields_used`;
        all fields when the others are the defaults, as a parsed spec's are)."""
        d = TrajectorySpec()
        if self.kind == "csv":
            return self.file
        parts = [self.kind]
        if self.kind == "multistep":
            if self.steps_mm != d.steps_mm or self.step_period != d.step_period:
                parts.append(",".join(_num(v) for v in self.steps_mm))
                if self.step_period != 1.0:  # the grammar's steps are 1 s each
                    parts.append(f"step_period={_num(self.step_period)}")
            if self.y_start != d.y_start:
                parts.append(f"y_start={_num(self.y_start)}")
        else:
            if self.amplitude != d.amplitude or self.frequency_hz != d.frequency_hz:
                parts.append(_num(self.amplitude))
            if self.frequency_hz != d.frequency_hz:
                parts.append(_num(self.frequency_hz))
            parts += [f"{k}={_num(getattr(self, k))}" for k in ("offset", "duration")
                      if getattr(self, k) != getattr(d, k)]
        return ":".join(parts)

    def __str__(self) -> str:
        return self.to_spec()

    def table(self) -> dict[str, Any]:
        """The ``[trajectory]`` TOML table of this spec: the fields its kind uses that
        differ from the defaults, with ``kind`` (empty for the Section 4 default); a CSV
        file as an absolute path."""
        if self == TrajectorySpec():
            return {}
        if self.kind == "csv":
            return {"kind": "csv", "file": str(Path(self.file).resolve())}
        d = TrajectorySpec()
        out: dict[str, Any] = {"kind": self.kind}
        for k in self.fields_used():
            v = getattr(self, k)
            if v != getattr(d, k):
                out[k] = list(v) if isinstance(v, tuple) else v
        return out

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
    dvmpc7: DvmpcConfig = DVMPC7_DEFAULT
    trajectory: TrajectorySpec = field(default_factory=TrajectorySpec)


_TABLES = ("plant", "model", "initial", "sensors", *CONTROLLERS, "trajectory")
if _TABLES != PARAMS_FILE_TABLES:  # import-time guard: one list of tables
    raise ImportError(f"controller.config tables {_TABLES} differ from "
                      f"plant_fmu.paramfile.TABLES {PARAMS_FILE_TABLES}")

#: Ranges of fields whose classes declare none (the seed feeds numpy's generator).
_SENSOR_RANGES = {"seed": schema.bounds(0, 2**32 - 1),
                  "resolution_m": schema.bounds(0.0, strict_lo=True, unit="m"),
                  "cutoff_hz": schema.bounds(0.0, strict_lo=True, unit="Hz"),
                  "pressure_noise_pa": schema.bounds(0.0, unit="Pa")}
_INITIAL_UNITS = {"y0": "m", "ydot0": "m/s", "pa0": "Pa abs", "pb0": "Pa abs"}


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
    hint = f" (nor a preset: {', '.join(list_presets())})" if what == "parameters file" else ""
    with fileio.reading(p, what, error, "TOML", missing_hint=hint):
        text = p.read_bytes().decode()  # what tomllib.load does
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{what} {str(p)!r}: not valid TOML ({exc})") from None


def load_config(path: str | Path | None,
                plant_base: PlantParams | None = None) -> ExperimentConfig:
    """Read a TOML parameters file or preset name (None: the paper's defaults).

    The file is read and its plant tables checked by the one reader of parameters
    files (:func:`plant_fmu.paramfile.read_params_file`, which ``pneumatic-plant
    build``/``fit`` use too); the controllers' tables are checked here. ``[plant]``
    applies over ``plant_base`` (Table 1 by default; an FMU's own parameter defaults
    when the run uses that FMU, :func:`controller.plant.fmu_defaults`).

    Raises
    ------
    ConfigError
        For a missing or malformed file, an unknown table or key, a value of the
        wrong type or outside its range, an initial state outside the plant, a
        search or trajectory too large, or a trajectory outside the plant's stroke.
    """
    base_plant = plant_base if plant_base is not None else PlantParams()
    if path is None:
        return ExperimentConfig(plant=base_plant)
    p = resolve_params(path)
    hint = f" (nor a preset: {', '.join(list_presets())})"
    pf = read_params_file(p, ConfigError, base_plant, "parameters file", hint)
    data, where = pf.data, pf.where
    cfg = ExperimentConfig()
    changes: dict[str, Any] = {"plant": pf.plant}
    if pf.model is not None:
        changes["model"] = pf.model
    if pf.initial is not None:
        changes["initial"] = pf.initial
    if "sensors" in data:
        changes["sensors"] = schema.build(SensorConfig, data["sensors"], f"{where} [sensors]",
                                          ConfigError, base=cfg.sensors, ranges=_SENSOR_RANGES)
    if "smc3" in data:
        changes["smc3"] = schema.build(Smc3Config, data["smc3"], f"{where} [smc3]", ConfigError,
                                       base=cfg.smc3)
    for name in DVMPC_CONTROLLERS:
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


TRAJECTORY_GRAMMAR = ("'multistep[:S1,S2,...]' (steps in mm, 1 s each), 'short' (steps of "
                      "200 and -200 mm, 0.5 s each), 'sine[:AMPLITUDE_M[:FREQ_HZ]]' "
                      "(centred on offset, 0.3 m = mid-stroke by default), each optionally "
                      "followed by ':NAME=VALUE' fields of [trajectory] (multistep: "
                      "y_start, step_period; sine: offset, duration), or an existing CSV "
                      "file with columns t (s), y_ref (m)")

#: Per kind: the fields given by position, and the fields that may be named.
_POSITIONAL = {"multistep": ("steps_mm",), "sine": ("amplitude", "frequency_hz")}
_NAMED = {"multistep": ("y_start", "step_period"),
          "sine": ("amplitude", "frequency_hz", "offset", "duration")}
#: ``short``: the tests' and quick tunes' trajectory, as a multistep.
_SHORT_STEPS_MM = (200.0, -200.0)
_SHORT_STEP_PERIOD = 0.5


def _number_or_text(text: str) -> object:
    """``text`` as a float where it reads as one (the schema then rules on it)."""
    try:
        return float(text)
    except ValueError:
        return text


def trajectory_from_spec(spec: str | None, base: TrajectorySpec,
                         option: str = "--trajectory") -> TrajectorySpec:
    """Apply a ``--trajectory`` option to ``base``: the one trajectory grammar
    (:data:`TRAJECTORY_GRAMMAR`) of run, compare, tune, sweep and the HIL CLI.

    ``spec`` is ``multistep`` (``base``'s steps), ``multistep:S1,S2,...`` (steps in
    mm, 1 s each unless ``step_period=`` is named), ``short``, ``sine[:A[:F]]``
    (centred on ``base.offset``), any of these with ``:NAME=VALUE`` fields, or the
    path of a CSV file; ``None`` keeps ``base``. Values obey the ``[trajectory]``
    table's own types and ranges (:mod:`controller.schema`). Anything else
    (``sinex``, ``sine:0.1:``, ``sine:1:2:3``, ``sine:nan``, a negative frequency,
    an unknown or repeated name...) raises :class:`ConfigError` naming ``option``.
    :meth:`TrajectorySpec.to_spec` writes a spec back in this grammar.
    """
    if spec is None:
        return base
    where = f"{option} {spec!r}"
    grammar = f"; the grammar is {TRAJECTORY_GRAMMAR}"
    head, sep, rest = spec.partition(":")
    if head == "short":
        if sep:
            raise ConfigError(f"{where}: 'short' takes no fields{grammar}")
        return dataclasses.replace(base, kind="multistep", steps_mm=_SHORT_STEPS_MM,
                                   step_period=_SHORT_STEP_PERIOD)
    if head not in _POSITIONAL:
        p = Path(spec)
        if not p.is_file():
            raise ConfigError(f"{where}: unknown trajectory (no such file either); "
                              f"expected {TRAJECTORY_GRAMMAR}")
        return dataclasses.replace(base, kind="csv", file=str(p))
    table: dict[str, object] = {}
    positional = list(_POSITIONAL[head])
    for part in rest.split(":") if sep else []:
        name, eq, text = part.partition("=")
        if eq:
            if name not in _NAMED[head]:
                raise ConfigError(f"{where}: unknown field {name!r} for {head}; expected "
                                  f"one of {list(_NAMED[head])}{grammar}")
        elif positional:
            name, text = positional.pop(0), part
        else:
            raise ConfigError(f"{where}: too many fields{grammar}")
        if name in table:
            raise ConfigError(f"{where}: {name} given twice{grammar}")
        table[name] = ([_number_or_text(v) for v in text.split(",")] if name == "steps_mm"
                       else _number_or_text(text))
        if name in positional:  # named before its turn: later positions move on
            positional.remove(name)
    try:
        values = schema.check_table(TrajectorySpec, table, where, ConfigError)
        if "steps_mm" in values and "step_period" not in values:
            values["step_period"] = 1.0  # the grammar's steps are 1 s each
        return dataclasses.replace(base, kind=head, **values)
    except ConfigError as exc:
        raise ConfigError(f"{exc}{grammar}") from None
