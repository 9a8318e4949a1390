"""``pneumatic-plant fit``: rig logs -> ``fitted.toml`` (a ``[plant]`` table), a
``fit.json`` report and ``fit.png`` (measured against simulated y, pa, pb).

Every input is checked before the fit runs, and the outputs are written atomically
(:mod:`plant_fmu.fileio`) after it succeeded, ``fitted.toml`` last: a failed or
interrupted fit leaves no partial ``fitted.toml``.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import shlex
import sys
from pathlib import Path
from typing import Any

from .checks import InputError, shown_value
from .fileio import (
    OutputError,
    atomic_path,
    atomic_write_text,
    error_text,
    path_arg,
    stderr_line,
    write_json,
)

EXIT_INPUT = InputError.EXIT_STATUS
#: the longest --window (s): a run log's longest (600,000 samples at 1 kHz)
MAX_WINDOW_S = 600.0
#: --sensor-filter-hz other than 0 (off): the fit inverts the filter, which multiplies
#: the noise by about f_sample / (2 pi f_c); below 1 Hz that swamps any signal
FILTER_HZ_RANGE = (1.0, 1.0e5)
MAX_NFEV = 100_000


def _check_options(args: argparse.Namespace, error: Any) -> None:
    """``error(message)`` for an option outside its range, naming it and the range."""
    if not (math.isfinite(args.window) and 0 < args.window <= MAX_WINDOW_S):
        raise error(f"--window {shown_value(args.window)}: expected a duration in "
                    f"(0, {MAX_WINDOW_S:g}] s")
    lo, hi = FILTER_HZ_RANGE
    f = args.sensor_filter_hz
    if f is not None and not (f == 0 or (math.isfinite(f) and lo <= f <= hi)):
        raise error(f"--sensor-filter-hz {shown_value(f)}: expected 0 (unfiltered pressures) or a "
                    f"cut-off in [{lo:g}, {hi:g}] Hz")
    if not (0 < args.tolerance < 1):
        raise error(f"--tolerance {shown_value(args.tolerance)}: expected a fraction in (0, 1)")
    if not 1 <= args.max_nfev <= MAX_NFEV:
        raise error(f"--max-nfev {shown_value(args.max_nfev)}: expected an integer in "
                    f"[1, {MAX_NFEV}]")


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and a.samefile(b)
    except OSError:
        return False


def _check_files(args: argparse.Namespace, out: Path, error: Any) -> None:
    """Each log once (by file, or by content), no log both fitted and validated, and no
    output that would overwrite an input."""
    import hashlib

    given = [("LOG", p) for p in args.logs] + [("--validate", p) for p in args.validate]
    sizes: list[int | None] = []
    for _, p in given:
        try:
            sizes.append(p.stat().st_size)
        except OSError:
            sizes.append(None)  # read_log names the problem
    seen: dict[tuple[int, str], Path] = {}
    for (option, p), size in zip(given, sizes, strict=True):
        # only logs of equal size can be equal: the others are not read twice
        if size is not None and sizes.count(size) > 1:
            try:
                digest = (size, hashlib.sha256(p.read_bytes()).hexdigest())
            except OSError:
                continue
            if digest in seen:
                first = seen[digest]
                what = "the same file as" if _same_file(p, first) else "identical to"
                raise error(f"{option} {str(p)!r} is {what} {str(first)!r}; expected each log "
                            "once (a log given twice counts its windows twice and makes the "
                            "standard errors look smaller than they are; a validation log "
                            "must not be one that is fitted)")
            seen[digest] = p
    inputs = [("--params", args.params)] if args.params is not None else []
    inputs += [("LOG", p) for p in args.logs] + [("--validate", p) for p in args.validate]
    folder = out.parent if str(out.parent) else Path(".")
    for option, p in inputs:
        for target in (out, folder / "fit.json", folder / "fit.png"):
            if _same_file(p, target):
                raise error(f"--out {str(out)!r} would overwrite {option} {str(p)!r} "
                            f"({target.name}); choose another output")


def add_fit_parser(sub: Any) -> None:
    f = sub.add_parser(
        "fit", help="fit the plant's parameters to rig logs",
        description="Replay the logged valve commands through the plant core in short "
                    "windows restarted from the logged state (multiple shooting) and fit "
                    "the parameters by least squares. Writes fitted.toml ([plant], for "
                    "run/compare/tune/sweep --params and build --params), fit.json and "
                    "fit.png beside it.")
    f.add_argument("logs", nargs="+", type=path_arg, metavar="LOG.csv",
                   help="logs with columns t (s), y (m), pa, pb (Pa abs), v1..v4 (0/1)")
    f.add_argument("--params", type=path_arg, metavar="START.toml",
                   help="start values: the [plant] table of a parameters file "
                        "(default Table 1)")
    f.add_argument("--free", metavar="NAME,...",
                   help="parameters to fit (default: every one a log can inform)")
    f.add_argument("--validate", type=path_arg, action="append", default=[], metavar="LOG.csv",
                   help="a log not fitted: RMSE per 0.5 s window, fitted and start "
                        "parameters (repeatable)")
    f.add_argument("--out", type=path_arg, default=Path("out/fit/fitted.toml"),
                   metavar="fitted.toml", help="result file (default %(default)s)")
    f.add_argument("--window", type=float, default=0.5, metavar="S",
                   help="multiple-shooting window (s, default %(default)s)")
    f.add_argument("--sensor-filter-hz", type=float, default=None, metavar="HZ",
                   help="cut-off of the first-order filter in front of the logged "
                        "pressures; 0 for unfiltered pressures. Default: the filter the "
                        "logs record (their sensor_filter_hz column, which pneumatic-servo "
                        "run writes), else the testbed's 95 Hz, checked against the "
                        "pressure noise at rest (a log whose noise contradicts it is "
                        "refused)")
    f.add_argument("--tolerance", type=float, default=0.05, metavar="FRACTION",
                   help="a parameter is identified if 3 standard errors are within this "
                        "fraction of it (delays: 0.2 ms; default %(default)s)")
    f.add_argument("--max-nfev", type=int, default=60, metavar="N",
                   help="least-squares iterations per pass (default %(default)s)")
    f.add_argument("--no-plots", action="store_true", help="skip fit.png")
    f.set_defaults(func=cmd_fit)


def _num(v: float) -> str:
    return repr(float(v))


def fitted_toml(res: Any, command: str) -> str:
    """The result file: provenance comments and the ``[plant]`` table."""
    from .params import PlantParams

    lines = [f"# {command}",
             "# fitted by multiple-shooting least squares (pneumatic-plant fit); "
             "[plant] holds every value",
             "# that differs from Table 1: the identified estimates and the start values "
             "of the rest.",
             "#", f"# {'parameter':<16} {'start':>12} {'estimate':>12} {'SE':>10}  status"]
    if res.not_applied:
        lines.append(f"# NOT APPLIED: {res.not_applied}")
    for p in res.table:
        st = ("identified" + ("; start kept (not applied)" if res.not_applied else "")
              if p.identified else f"NOT identified ({p.reason}); start kept")
        lines.append(f"# {p.name:<16} {p.start:>12.5g} {p.estimate:>12.5g} {p.se:>10.3g}  "
                     f"{st}")
    base = PlantParams().flat()
    flat = res.params.flat()
    lines += ["", "[plant]"]
    for k, v in flat.items():
        if v != base[k]:
            lines.append(f"{k} = {_num(v)}")
    return "\n".join(lines) + "\n"


def _report(res: Any, validation: list[dict[str, Any]], command: str,
            sensor: Any) -> dict[str, Any]:
    return {
        "command": command,
        "sensor_filter": sensor.report(),
        "parameters": [vars(p) for p in res.table],
        "fitted_plant": res.params.flat(),
        "start_plant": res.start.flat(),
        "passes": res.passes, "residual_evaluations": res.evaluations,
        "simulated_steps": res.steps, "wall_s": res.wall_s, "windows": res.windows,
        "samples": res.samples,
        "rms_start": res.rms_start, "rms_fitted": res.rms_fit,
        "applied": not res.not_applied, "not_applied_reason": res.not_applied,
        "validation": [{k: v for k, v in d.items() if not k.startswith("_")}
                       for d in validation],
    }


def plot(path: Path, log: Any, errs: dict[str, Any], title: str) -> None:
    """Measured against simulated (windows restarted) y, pa, pb and the residuals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(6, 1, figsize=(11, 13), sharex=True)
    t = log.t0 + np.arange(log.n) * log.ts
    ax[0].plot(t, log.y * 1e3, "k", lw=0.6, label="measured")
    ax[2].plot(t, log.pa / 1e3, "k", lw=0.6)
    ax[4].plot(t, log.pb / 1e3, "k", lw=0.6)
    for j, (ks, y, pa, pb) in enumerate(errs["_traces"]):
        lab = "simulated (restarted each window)" if j == 0 else None
        ax[0].plot(t[ks], y * 1e3, "r", lw=0.6, label=lab)
        ax[1].plot(t[ks], (y - log.y[ks]) * 1e3, "r", lw=0.5)
        ax[2].plot(t[ks], pa / 1e3, "r", lw=0.6)
        ax[3].plot(t[ks], (pa - log.pa[ks]) / 1e3, "r", lw=0.5)
        ax[4].plot(t[ks], pb / 1e3, "r", lw=0.6)
        ax[5].plot(t[ks], (pb - log.pb[ks]) / 1e3, "r", lw=0.5)
    for a, lab in zip(ax, ("y (mm)", "y error (mm)", "pa (kPa abs)", "pa error (kPa)",
                           "pb (kPa abs)", "pb error (kPa)"), strict=True):
        a.set_ylabel(lab)
        a.grid(alpha=0.3)
    ax[0].legend(loc="upper right")
    ax[-1].set_xlabel("t (s)")
    ax[0].set_title(title)
    fig.tight_layout()
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)


def cmd_fit(args: argparse.Namespace) -> int:
    from . import fit as fitmod

    command = "pneumatic-plant fit " + " ".join(shlex.quote(a) for a in sys.argv[2:]) \
        if sys.argv[1:2] == ["fit"] else "pneumatic-plant fit"
    try:
        _check_options(args, fitmod.FitError)
        out: Path = args.out
        if out.suffix != ".toml":
            raise fitmod.FitError(f"--out {str(out)!r}: expected a .toml file name")
        if out.is_dir():
            raise fitmod.FitError(f"--out {str(out)!r} is a folder; expected a .toml file name")
        _check_files(args, out, fitmod.FitError)
        free = fitmod.parse_free(args.free)
        start = fitmod.read_start(args.params)
        logs = [fitmod.read_log(p) for p in args.logs]
        vlogs = [fitmod.read_log(p) for p in args.validate]
        sensor = fitmod.sensor_filter([*logs, *vlogs], args.sensor_filter_hz)
        hz = sensor.hz
        from .fileio import LOCK_NAME, claim_output_dir

        # held until the process ends: two fits into one folder would mix their files
        folder = out.parent if str(out.parent) else Path(".")
        lock = folder / LOCK_NAME
        had_lock = lock.exists()
        claim = claim_output_dir(folder, "--out")
        res = fitmod.fit(logs, start, free, window_s=args.window,
                    sensor_filter_hz=hz, rel_tol=args.tolerance,
                    max_nfev=args.max_nfev,
                    progress=lambda s: stderr_line(f"  {s}"))
        validation: list[dict[str, Any]] = []
        for g in vlogs:
            ef = fitmod.window_errors(g, res.params, 0.5, hz)
            es = fitmod.window_errors(g, start, 0.5, hz)
            validation.append({"log": g.path, "fitted": {k: v for k, v in ef.items()
                                                         if not k.startswith("_")},
                               "start": {k: v for k, v in es.items() if not k.startswith("_")},
                               "_traces": ef})
    except (fitmod.FitError, fitmod.LogError, OutputError, ValueError) as exc:
        if "claim" in locals():  # a refused fit leaves the folder as it found it
            claim.release()
            if not had_lock:
                with contextlib.suppress(OSError):
                    lock.unlink()
        print(f"pneumatic-plant fit: error: {error_text(exc)}", file=sys.stderr)
        return EXIT_INPUT
    print(f"{len(logs)} log(s), {res.samples} samples, {res.windows} windows of "
          f"{args.window:g} s; {res.evaluations} residual evaluations, {res.steps} "
          f"simulated steps, {res.wall_s:.1f} s")
    print(f"{'parameter':<16}{'unit':<12}{'start':>12}{'estimate':>12}{'SE':>11}  status")
    for p in res.table:
        st = "identified" if p.identified else f"NOT identified: {p.reason}"
        print(f"{p.name:<16}{p.unit:<12}{p.start:>12.5g}{p.estimate:>12.5g}{p.se:>11.3g}  "
              f"{st}")
    if res.not_applied:
        print(f"pneumatic-plant fit: warning: not applied: {res.not_applied}", file=sys.stderr)
    for w in sensor.warnings:
        print(f"pneumatic-plant fit: warning: {w}", file=sys.stderr)
    origin = {"option": "--sensor-filter-hz", "log": "recorded in the log",
              "assumed": "assumed: the testbed's"}[sensor.source]
    print(f"pressure filter: {hz:g} Hz ({origin})")
    print(f"fit logs, unfiltered errors: start y {res.rms_start['y_mm']:.3f} mm, p "
          f"{res.rms_start['p_kpa']:.3f} kPa; fitted y {res.rms_fit['y_mm']:.3f} mm, p "
          f"{res.rms_fit['p_kpa']:.3f} kPa")
    for v in validation:
        f, s = v["fitted"], v["start"]
        print(f"validation {v['log']}: {f['windows']} windows of 0.5 s, position RMSE "
              f"{f['position_rmse_mm']:.3f} mm (start {s['position_rmse_mm']:.3f}), "
              f"pressure RMSE {f['pressure_rmse_kpa']:.3f} kPa (start "
              f"{s['pressure_rmse_kpa']:.3f})")
        for key, unit in (("position_rmse_mm", "mm"), ("pressure_rmse_kpa", "kPa")):
            pairs = zip(f[f"per_window_{key}"], s[f"per_window_{key}"], strict=True)
            print(f"  per window, {unit} (fitted/start): "
                  + " ".join(f"{a:.2f}/{b:.2f}" for a, b in pairs))
    try:
        folder = out.parent
        if not args.no_plots:
            errs = fitmod.window_errors(logs[0], res.params, args.window, hz)
            plot(folder / "fit.png", logs[0], errs, f"fit: {logs[0].path}")
            for i, v in enumerate(validation):
                plot(folder / f"validate{i + 1}.png", vlogs[i], v["_traces"],
                     f"validation: {vlogs[i].path}")
        write_json(folder / "fit.json", _report(res, validation, command, sensor))
        atomic_write_text(out, fitted_toml(res, command))
    except OSError as exc:
        print(f"pneumatic-plant fit: error: cannot write the results: {error_text(exc)}",
              file=sys.stderr)
        return EXIT_INPUT
    claim.release()
    print(f"wrote {out}, {out.parent / 'fit.json'}"
          + ("" if args.no_plots else f", {out.parent / 'fit.png'}"))
    return 0
