"""``pneumatic-servo``: run one controller or the paper's comparison grid.

Commands
--------
``run``
    One closed-loop run through the plant FMU; writes ``timeseries.csv``,
    ``metrics.json`` and ``figure.png`` to ``--out`` and prints the metrics.
``compare``
    The Table 2 grid (3 controllers x 3 masses); prints Table 2 side by side with
    the paper's experimental values and writes ``results.json`` and the figures.
``tune``, ``sweep``
    From :mod:`controller.tuning.cli` when it is importable.

``run`` and ``compare`` check and hold ``--out`` before they simulate
(:func:`controller.outputs.claim_dir`: a file, an unwritable folder or a folder
another live run is writing is refused with one line, exit status 2) and write every
file atomically; an error while writing is one line naming the path (exit status 2).
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from plant_fmu.argtypes import finite_float, int_in, positive_float, seed_int
from plant_fmu.checks import InputError
from plant_fmu.fileio import path_arg
from plant_fmu.params import PlantParams
from plant_fmu.stops import Terminated, check_stop, stop_signals_deferred

from .clock import TS
from .compare import CONTROLLERS, FIGURES, MASSES, format_table, run_grid, run_one
from .config import (
    TRAJECTORY_GRAMMAR,
    ConfigError,
    ExperimentConfig,
    TrajectorySpec,
    list_presets,
    load_config,
    trajectory_from_spec,
)
from .outputs import claim_dir, message, write_json
from .plant import BACKENDS, PlantError, differences, fmu_defaults
from .progress import announce_compilation
from .references import MAX_TOTAL_SAMPLES, ReferenceError
from .sensors import SensorConfig


def check_fmu_file(path: Path | None, option: str = "--fmu") -> None:
    """ConfigError unless ``path`` (if given) is an FMU: a zip with modelDescription.xml."""
    if path is None:
        return
    import zipfile

    if not path.is_file():
        what = "a directory" if path.is_dir() else "no such file"
        raise ConfigError(f"{option} {str(path)!r}: {what}; expected a "
                          "PneumaticCylinder.fmu file (pneumatic-plant build)")
    try:
        with zipfile.ZipFile(path) as zf:
            ok = "modelDescription.xml" in zf.namelist()
    except (zipfile.BadZipFile, OSError):
        ok = False
    if not ok:
        raise ConfigError(f"{option} {str(path)!r}: not an FMU (expected a zip archive with "
                          "modelDescription.xml, as pneumatic-plant build writes)")


def plant_base(args: argparse.Namespace) -> PlantParams | None:
    """The parameters ``[plant]`` applies over: the FMU's own defaults when the run
    uses an FMU given by ``--fmu`` (or ``$PNEUMATIC_SERVO_FMU``), so that an FMU built
    with ``pneumatic-plant build --params`` simulates its baked plant unless the
    parameters file or ``--mass`` overrides a value; None (Table 1) otherwise (the
    cached build of the current sources has Table 1's defaults). ``--fmu`` with
    another backend is refused: it would be ignored."""
    import os

    from plant_fmu.build import FMU_ENV

    if args.backend != "fmu":
        if args.fmu is not None:
            raise ConfigError(f"--fmu {str(args.fmu)!r}: applies to --backend fmu only, "
                              f"not --backend {args.backend}")
        return None
    path = args.fmu if args.fmu is not None else os.environ.get(FMU_ENV) or None
    if path is None:
        return None
    return fmu_defaults(path)


def _load(args: argparse.Namespace) -> ExperimentConfig:
    """The parameters file over :func:`plant_base`."""
    return load_config(args.params, plant_base(args))


def _plant_source(args: argparse.Namespace) -> str:
    """Whose plant the run simulates, for a refusal: the parameters file, the FMU."""
    import os

    from plant_fmu.build import FMU_ENV

    parts = []
    if args.params is not None:
        parts.append(f"--params {str(args.params)!r} [plant]")
    if args.backend == "fmu" and args.fmu is not None:
        parts.append(f"--fmu {str(args.fmu)!r} (its defaults)")
    elif args.backend == "fmu" and os.environ.get(FMU_ENV):
        parts.append(f"{FMU_ENV} = {os.environ[FMU_ENV]!r} (its defaults)")
    return " over ".join(parts) or "Table 1"


def _check_reference(args: argparse.Namespace, cfg: ExperimentConfig) -> None:
    """The reference built once against the plant's stroke: a refusal names whose
    plant it is (a shorter stroke in the parameters file or the FMU) and what to give."""
    try:
        cfg.trajectory.build(TS, cfg.plant.cylinder.stroke)
    except ReferenceError as exc:
        raise ConfigError(f"the trajectory does not fit the plant of {_plant_source(args)} "
                          f"(stroke {cfg.plant.cylinder.stroke:g} m): {exc}; give a "
                          "[trajectory] table or --trajectory that fits") from None


def _plant_line(args: argparse.Namespace, cfg: ExperimentConfig) -> str:
    """Where the simulated plant's parameters come from, for the run's report."""
    changed = differences(cfg.plant)
    source = (f"the defaults of {str(args.fmu)!r}" if args.fmu is not None
              else "Table 1") + (" and the parameters file" if args.params else "")
    shown = ", ".join(f"{k} = {v:g}" for k, v in changed.items()) or "Table 1"
    return f"  plant: {source} ({shown})"


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", metavar="FILE", type=path_arg,
                   help="TOML parameters file (tables plant, model, initial, sensors, smc3, "
                        "dvmpc1, dvmpc2, dvmpc7, trajectory; see docs/controllers.md) or a "
                        "preset "
                        f"name ({', '.join(list_presets())})")
    p.add_argument("--backend", choices=BACKENDS, default="fmu",
                   help="plant backend (default: the FMU through fmpy)")
    p.add_argument("--fmu", metavar="PATH", type=path_arg,
                   help="use this PneumaticCylinder.fmu instead of building one")
    p.add_argument("--preview", choices=("on", "off"),
                   help="DVMPC cost with the future reference y_d(t_j) (on, as written) or "
                        "y_d(t_k) held over the horizon (off); default from the parameters")
    p.add_argument("--noise", choices=("on", "off"),
                   help="pressure noise (1 kPa std) and the 95 Hz filter; default: off for "
                        "run (or as the parameters file says), on for compare")
    p.add_argument("--seed", type=seed_int, help="sensor noise seed (an integer >= 0)")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="pneumatic-servo",
        description="SMC3, DVMPC1, DVMPC2 and DVMPC7 (DVMPC2 over seven modes) position "
                    "control of a pneumatic cylinder with on/off valves, in simulation (the "
                    "plant FMU).")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    r = sub.add_parser("run", help="one closed-loop run",
                       description="Run one controller through the plant and write "
                                   "timeseries.csv, metrics.json and figure.png.")
    r.add_argument("--controller", required=True, choices=CONTROLLERS)
    r.add_argument("--mass", type=positive_float, metavar="KG",
                   help="total moving mass of the plant in kg (the controllers' model stays "
                        "at its nominal mass, 2.14 kg)")
    r.add_argument("--trajectory", default=None, metavar="SPEC",
                   help=f"{TRAJECTORY_GRAMMAR}; default 'multistep' (Section 4). The "
                        "reference must stay within the stroke [0, L] (L = 0.6 m)")
    r.add_argument("--y-start", type=finite_float, metavar="M",
                   help="start position of the multi-step trajectory (m, default 0.2)")
    r.add_argument("--out", type=path_arg, default=Path("out/run"), metavar="DIR",
                   help="output directory (default out/run)")
    _add_common(r)
    c = sub.add_parser("compare", help="the paper's Table 2 grid",
                       description="Run SMC3, DVMPC1, DVMPC2 and DVMPC7 at total masses "
                                   "2.14, 3.36 and 0.95 kg (controller model at 2.14 kg) and "
                                   "print Table 2 next to the paper's experimental values "
                                   "(DVMPC7, the seven-mode extension, has none).")
    c.add_argument("--out", type=path_arg, default=Path("out/compare"), metavar="DIR",
                   help="output directory (default out/compare)")
    c.add_argument("--seeds", type=int_in(1, 1000, "each seed is 9 more runs"), default=5,
                   help="runs averaged per cell when the noise is on (default 5)")
    _add_common(c)
    try:  # tune / sweep live in controller.tuning (optional: NOMAD and friends)
        from .tuning.cli import add_sweep_parser, add_tune_parser
    except ImportError:
        pass
    else:
        add_tune_parser(sub)
        add_sweep_parser(sub)
    return ap


def _trajectory(spec: str | None, y_start: float | None, base: TrajectorySpec) -> TrajectorySpec:
    if spec is None and y_start is None:
        return base
    t = trajectory_from_spec(spec or "multistep", base)
    if y_start is not None:
        if t.kind != "multistep":
            raise ConfigError(f"--y-start {y_start!r}: applies to the multistep trajectory "
                              f"only, not to kind {t.kind!r}")
        t = dataclasses.replace(t, y_start=y_start)
    return t


def _apply_common(args: argparse.Namespace, cfg: ExperimentConfig) -> ExperimentConfig:
    sensors = cfg.sensors
    if args.noise == "on":
        sensors = dataclasses.replace(SensorConfig.testbed(), seed=sensors.seed)
    elif args.noise == "off":
        sensors = dataclasses.replace(sensors, pressure_noise_pa=0.0, filter_pressures=False)
    if args.seed is not None:
        sensors = dataclasses.replace(sensors, seed=args.seed)
    return dataclasses.replace(cfg, sensors=sensors)


def _preview(args: argparse.Namespace) -> bool | None:
    return None if args.preview is None else args.preview == "on"


#: What ``run`` and ``compare`` write into ``--out``.
RUN_FILES = ("timeseries.csv", "metrics.json", "figure.png")
COMPARE_FILES = ("results.json", *(f"{fig}_{name}.png" for fig, name in FIGURES))


def _check_trajectory(args: argparse.Namespace, cfg: ExperimentConfig) -> ExperimentConfig:
    """Apply ``--trajectory`` / ``--y-start`` and build the reference once, so a bad one is
    refused (naming the options) before the run starts."""
    if args.trajectory is None and args.y_start is None:
        return cfg
    spec = _trajectory(args.trajectory, args.y_start, cfg.trajectory)
    try:
        spec.build(TS, cfg.plant.cylinder.stroke)
    except ReferenceError as exc:
        opts = " ".join(f"{o} {v!r}" for o, v in (("--trajectory", args.trajectory),
                                                   ("--y-start", args.y_start)) if v is not None)
        raise ConfigError(f"{opts}: {exc}") from None
    return dataclasses.replace(cfg, trajectory=spec)


def _cmd_run(args: argparse.Namespace) -> int:
    check_fmu_file(args.fmu)
    cfg = _check_trajectory(args, _apply_common(args, _load(args)))
    _check_reference(args, cfg)
    claim = claim_dir(args.out, files=RUN_FILES)  # refused before any simulation; held
    announce_compilation()
    result = run_one(args.controller, cfg, args.mass, args.backend, preview=_preview(args),
                     fmu_path=args.fmu)
    out: Path = claim.path
    result.write_csv(out / "timeseries.csv")
    summary = result.summary()
    write_json(out / "metrics.json", summary)
    from .figures import plot_run

    plot_run(result, out / "figure.png")
    m = result.metrics
    print(f"{args.controller} on the {args.backend} plant, M = {result.mass:g} kg, "
          f"{result.t.size} samples")
    print(_plant_line(args, cfg if args.mass is None else
                      dataclasses.replace(cfg, plant=cfg.plant.with_values(mass=args.mass))))
    print(f"  ITAE {m.itae_s_mm:.3f} s mm (from t = 0: {m.itae_t0_s_mm:.3f})  "
          f"RMSE {m.rmse_mm:.2f} mm  OS {m.os_mm:.3f} mm  SSE {m.sse_mm:.3f} mm  "
          f"SPS {m.sps_per_s:.2f} 1/s")
    if summary["solve_time_p50_us"] is not None:
        print(f"  solve time p50 {summary['solve_time_p50_us']:.1f} us, p99 "
              f"{summary['solve_time_p99_us']:.1f} us, max {summary['solve_time_max_us']:.1f}"
              f" us; {summary['solves']} solves, {summary['infeasible_solves']} infeasible, "
              f"{summary['budget_cut_solves']} cut by the step budget or the deadline")
    print(f"  wrote {out / 'timeseries.csv'}, {out / 'metrics.json'}, {out / 'figure.png'}")
    claim.release()
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    check_fmu_file(args.fmu)
    if args.noise is None:  # the experiments' sensors: noise on, five seeds averaged
        args.noise = "on"
    cfg = _apply_common(args, _load(args))
    _check_reference(args, cfg)
    n = cfg.trajectory.build(TS, cfg.plant.cylinder.stroke).n
    runs = len(CONTROLLERS) * len(MASSES) * args.seeds
    if runs * n > MAX_TOTAL_SAMPLES:
        raise ConfigError(f"--seeds {args.seeds}: {runs} runs x {n} samples = {runs * n:.3g} "
                          f"simulated samples; expected at most {MAX_TOTAL_SAMPLES:.0e} "
                          "(10-100 us each: 20 min to 3 h)")
    claim = claim_dir(args.out, files=COMPARE_FILES)  # before any simulation; held
    out: Path = claim.path
    announce_compilation()
    t0 = time.perf_counter()
    records, first = run_grid(cfg, CONTROLLERS, MASSES, args.seeds, args.backend,
                              _preview(args), args.fmu,
                              progress=lambda s: print("  " + s, flush=True))
    wall = time.perf_counter() - t0
    print()
    print(format_table(records))
    print(f"\ngrid wall time {wall:.1f} s ({len(records)} cells)")
    from .compare import PAPER_TABLE2, metrics_by_cell, relative_changes

    sim = metrics_by_cell(records)
    doc = {"records": records, "wall_s": wall, "backend": args.backend,
           "noise": cfg.sensors.pressure_noise_pa > 0, "units": {
               "itae": "s mm", "itae_t0": "s mm", "rmse": "mm", "os": "mm", "sse": "mm",
               "sps": "1/s", "solve": "us"},
           "relative_changes_sim": relative_changes(sim),
           "relative_changes_paper": relative_changes(PAPER_TABLE2)}
    write_json(out / "results.json", doc)
    from .figures import plot_run

    seeds = {(str(r["controller"]), float(r["mass_kg"])):  # type: ignore[arg-type]
             int(r["seeds"]) for r in records}  # type: ignore[call-overload]
    for fig, name in FIGURES:
        if (name, 2.14) in first:
            plot_run(first[(name, 2.14)], out / f"{fig}_{name}.png",
                     seeds=seeds.get((name, 2.14)))
    print(f"wrote {out / 'results.json'} and {', '.join(COMPARE_FILES[1:])} in {out}")
    claim.release()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``pneumatic-servo`` console script."""
    args = _parser().parse_args(argv)
    if hasattr(args, "tuning_func"):  # tune / sweep handle their own errors
        return int(args.tuning_func(args))
    try:
        with stop_signals_deferred():
            status = _cmd_run(args) if args.command == "run" else _cmd_compare(args)
            check_stop()  # a signal during the last steps (figures, files) ends it too
            return status
    except (InputError, PlantError, ValueError) as exc:  # InputError: every refused input
        print(f"pneumatic-servo {args.command}: error: {exc}", file=sys.stderr)
        return InputError.EXIT_STATUS
    except BrokenPipeError:  # the reader of the progress lines went away (| head)
        import os

        # nothing more reaches it, and Python's own flush at exit would complain
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        print(f"pneumatic-servo {args.command}: standard output closed", file=sys.stderr)
        return 128 + signal.SIGPIPE
    except OSError as exc:  # an output that cannot be claimed or written (names the path)
        print(f"pneumatic-servo {args.command}: error: {message(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"pneumatic-servo {args.command}: interrupted", file=sys.stderr)
        return 130
    except Terminated as stop:  # SIGINT, SIGTERM, SIGHUP: outputs are whole or not there
        words = {int(signal.SIGINT): "interrupted", int(signal.SIGTERM): "terminated"}
        what = words.get(stop.signum, "hung up")
        print(f"pneumatic-servo {args.command}: {what}", file=sys.stderr)
        return stop.exit_status


if __name__ == "__main__":
    sys.exit(main())
