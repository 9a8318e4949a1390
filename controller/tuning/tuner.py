"""Section 4's tuning, eqs. (41)-(43): minimise ITAE s.t. SPS <= SPS_max, X_LB <= X <= X_UB.

NOMAD (MADS, through PyNomad) sees two outputs per point, ``OBJ = ITAE`` (s mm) and
``PB = SPS - SPS_max`` (1/s): the SPS bound is a progressive-barrier constraint, so
infeasible points still guide the search. A simulation that fails is reported to
NOMAD as a failed evaluation.

Crash safety
------------
NOMAD runs in a spawned child process (:mod:`controller.tuning.nomad_child`); this
process evaluates the points the child asks for (inline, on a process pool or on
Dask) and appends each finished evaluation to the history file before answering.
If the child dies (a native segfault, ``os._exit``...), nothing finished is lost:
NOMAD is restarted (up to ``max_restarts`` times) from the best feasible point so
far (else the least infeasible one, else a random point), with a new seed and the
remaining budget, and every point it asks for that is already in the history is
answered from there without simulating. ``--resume`` does the same across
invocations.

The evaluation budget (``max_evals``) counts simulations actually run by this call,
never answers from the history.

Processes and outputs
---------------------
The NOMAD child and the pool workers die with this process, ``kill -9`` included
(:mod:`controller.lifeline`). The result file (``out``) and the history are claimed
before anything is evaluated (:func:`controller.outputs.claim_file`: a folder, an
unwritable place or a file another live tune is writing is refused) and the result
TOML and its JSON sidecar are written atomically; the sidecar is strict JSON, a
number that was not computed is ``null`` and ``notes`` says why.
"""

from __future__ import annotations

import errno
import json
import math
import multiprocessing as mp
import os
import signal
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from plant_fmu.checks import Range, check_value
from plant_fmu.fileio import stderr_line

from ..lifeline import stop_signals_held
from ..outputs import OutputError, claim_file, write_json, write_text
from ..progress import announce_compilation
from . import paramfile
from .evaluators import InlineEvaluator, PoolEvaluator
from .history import History
from .nomad_child import child_main
from .objective import (
    check_plant_values,
    evaluate,
    make_plant_params,
    make_reference,
    trajectory_spec,
)
from .owned import check_distinct, check_replaceable
from .space import SearchSpace, TuningInputError, get_space

#: SPS_max of (42): SPS is never negative, and 0 would be a controller that never switches.
_SPS_MAX = Range(0.0, why="SPS is never negative and 0 means a controller that never "
                 "switches", lo_open=True)


class NoFeasiblePointError(RuntimeError):
    """No evaluated point met SPS <= SPS_max (the history is kept)."""


class OptimizerCrashError(RuntimeError):
    """NOMAD kept crashing after every allowed restart (the history is kept)."""


@dataclass
class Attempt:
    """One NOMAD process: where it started and how it ended."""

    start: dict[str, float]
    seed: int
    evaluations: int = 0
    answered_from_history: int = 0
    exit: str = ""
    nomad_best: dict[str, float] | None = None


@dataclass
class TuneResult:
    """Outcome of :func:`tune` (metrics in the paper's units)."""

    controller: str
    tuned: dict[str, float]
    config: dict[str, object]
    itae_s_mm: float
    sps_per_s: float
    sps_max_per_s: float
    evaluations: int
    history_evaluations: int
    wall_s: float
    stop_reason: str
    attempts: list[Attempt]
    history_path: Path
    fmu_itae_s_mm: float = float("nan")
    fmu_sps_per_s: float = float("nan")
    paper: dict[str, float] = field(default_factory=dict)
    paper_itae_s_mm: float = float("nan")
    paper_sps_per_s: float = float("nan")
    paper_fmu_itae_s_mm: float = float("nan")
    paper_fmu_sps_per_s: float = float("nan")
    fmu_error: str = ""
    bound_overrides: dict[str, list[float]] = field(default_factory=dict)
    nomad_extra: list[str] = field(default_factory=list)
    evaluator: str = ""
    out_path: Path | None = None

    def as_toml(self, trajectory: str, plant: Mapping[str, float] | None = None
                ) -> dict[str, Any]:
        """The result file: ``[<controller>]``, plus ``[trajectory]``, ``[plant]`` and
        ``[sensors]`` where the tune did not use the defaults.

        Only tables that ``controller.config.load_config`` accepts are written, so the
        file works as ``run``/``compare --params`` and reproduces the tune's conditions;
        the provenance goes in comments and in the JSON sidecar (:meth:`as_json`).
        """
        out: dict[str, Any] = {self.controller: dict(self.config)}
        table = trajectory_table(trajectory)
        if table:
            out["trajectory"] = table
        out.update(condition_tables(plant or {}))
        return out

    def as_json(self) -> dict[str, Any]:
        """Everything about the run, JSON-able (the ``.json`` sidecar of ``--out``).

        A figure that was not computed is NaN here (``null`` in the file) and
        ``notes[key]`` says why.
        """
        d = asdict(self)
        d["history_path"] = str(self.history_path)
        d["out_path"] = str(self.out_path) if self.out_path else None
        notes = {}
        for k, v in d.items():
            if isinstance(v, float) and not math.isfinite(v):
                if "fmu" in k:
                    notes[k] = (f"the FMU re-run failed: {self.fmu_error}" if self.fmu_error
                                else "the FMU re-run was not done (--no-fmu-check)")
                elif k.startswith("paper_"):
                    notes[k] = "the paper's parameters were not evaluated in this run"
                else:
                    notes[k] = "not computed"
        d["notes"] = notes
        return d

    def comment(self, trajectory: str, seed: int = 0) -> str:
        """Provenance lines for the TOML header."""
        return (f"pneumatic-servo tune --controller {self.controller} --sps-max "
                f"{self.sps_max_per_s:g} --trajectory {trajectory} --seed {seed}"
                + "".join(f" --bound {k}={lo:g}:{hi:g}"
                          for k, (lo, hi) in self.bound_overrides.items())
                + "".join(f" --nomad '{e}'" for e in self.nomad_extra) + "\n"
                f"minimise ITAE s.t. SPS <= SPS_max (Section 4, (41)-(43)) with NOMAD (MADS)\n"
                f"in-process: ITAE {_g(self.itae_s_mm)} s mm, SPS {_g(self.sps_per_s)} 1/s; "
                f"FMU: ITAE {_g(self.fmu_itae_s_mm)} s mm, SPS {_g(self.fmu_sps_per_s)} 1/s\n"
                f"paper's parameters here: ITAE {_g(self.paper_itae_s_mm)} s mm, SPS "
                f"{_g(self.paper_sps_per_s)} 1/s\n"
                f"{self.evaluations} evaluations ({self.history_evaluations} in the history), "
                f"{self.wall_s:.1f} s on {self.evaluator}, {len(self.attempts) - 1} restart(s); "
                f"stop: {self.stop_reason}\n"
                f"history: {self.history_path}")


def _g(v: float) -> str:
    """``%.6g``, or ``n/a`` for a figure that was not computed (NaN)."""
    return f"{v:.6g}" if math.isfinite(v) else "n/a"


def condition_tables(cond: Mapping[str, float]) -> dict[str, dict[str, Any]]:
    """``[plant]`` (flat plant parameters that differ from Table 1) and ``[sensors]``
    (testbed sensors if ``noise_seed >= 0``) of ``controller.config`` for a
    plant-condition dict."""
    from plant_fmu.params import PlantParams

    out: dict[str, dict[str, Any]] = {}
    if not cond:
        return out
    base = PlantParams().flat()
    flat = make_plant_params(cond).flat()
    changed = {k: v for k, v in flat.items() if v != base[k]}
    if changed:
        out["plant"] = changed
    seed = int(cond.get("noise_seed", -1))
    if seed >= 0:
        out["sensors"] = {"quantise": True, "filter_pressures": True, "seed": seed,
                          "pressure_noise_pa": float(cond.get("pressure_noise_pa", 1000.0))}
    return out


def trajectory_table(spec: str) -> dict[str, Any]:
    """The ``[trajectory]`` table of ``controller.config`` for a trajectory spec
    (empty for the Section 4 default): :meth:`~controller.config.TrajectorySpec.table`
    of the one parser's spec."""
    return trajectory_spec(spec).table()


def _outputs(rec: Mapping[str, Any], sps_max: float) -> str | None:
    if not rec.get("ok"):
        return None
    return f"{rec['itae_s_mm']!r} {rec['sps_per_s'] - sps_max!r}"


def nomad_params(space: SearchSpace, max_bb_eval: int, seed: int, block: int,
                 extra: Sequence[str] = ()) -> list[str]:
    """The NOMAD parameter lines of one attempt.

    The Nelder-Mead search is off: it proposes one point at a time, which would starve
    the workers; the poll then comes in blocks of up to ``block`` points. The
    quadratic-model search is off (about 5x less optimizer overhead here). A
    one-variable integer problem polls in ORTHO 2N directions (see below).
    The settings do not depend on the number of workers, so a seed gives the same
    run on 1, 2 or N workers.
    """
    lines = ["BB_OUTPUT_TYPE OBJ PB", f"BB_INPUT_TYPE {space.input_type()}",
             f"MAX_BB_EVAL {max_bb_eval}", f"SEED {seed}", "DISPLAY_DEGREE 0",
             "QUAD_MODEL_SEARCH no", "NM_SEARCH no", f"BB_MAX_BLOCK_SIZE {block}"]
    if (space.dimension == 1 and space.params[0].integer
            and not any(e.split()[:1] == ["DIRECTION_TYPE"] for e in extra)):
        # PyNomad 4.6.0 segfaults ("ArrayOfDouble: Array is not defined") when the
        # mesh of a one-variable integer problem (DVMPC1) reaches its minimum with the
        # default ORTHO N+1 QUAD directions; ORTHO 2N does not (docs/tuning.md)
        lines.append("DIRECTION_TYPE ORTHO 2N")
    if (space.dimension == 1 and space.params[0].integer
            and not any(e.split()[:1] in (["INITIAL_FRAME_SIZE"], ["INITIAL_MESH_SIZE"])
                        for e in extra)):
        # one integer variable: the first polls sample a quarter of the range (with the
        # default tenth, DVMPC1 stopped at N_p = 41 instead of the global optimum 45)
        lo, hi = space.params[0].coord_bounds
        lines.append(f"INITIAL_FRAME_SIZE ({max(1, round((hi - lo) / 4))})")
    return [*lines, *extra]


def _start_point(space: SearchSpace, history: History, x0: list[float],
                 attempt: int, seed: int) -> list[float]:
    if attempt == 0 and not len(history):
        return x0
    rec = history.best_feasible() or history.least_infeasible()
    if rec is not None:
        return [float(c) for c in rec["coords"]]
    if attempt == 0:
        return x0
    rng = np.random.default_rng(seed + 7919 * attempt)
    lb, ub = space.bounds()
    pt = [float(rng.uniform(a, b)) for a, b in zip(lb, ub, strict=True)]
    return [float(round(c)) if p.integer else c for c, p in zip(pt, space.params, strict=True)]


def _signal_name(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by signal {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


#: Default progress sink: one line on stderr.
stderr_progress = stderr_line


def tune(controller: str, *, sps_max: float = 15.0, max_evals: int = 500, seed: int = 0,
         trajectory: str = "multistep", plant: Mapping[str, float] | None = None,
         bounds: Mapping[str, tuple[float, float]] | None = None,
         x0: Mapping[str, float] | None = None, evaluator: Any = None,
         history_path: str | Path = "tune-history.jsonl", resume: bool = False,
         max_restarts: int = 3, progress: Callable[[str], None] | None = stderr_progress,
         progress_every_s: float = 2.0, fmu_check: bool = True, compare_paper: bool = True,
         out: str | Path | None = None, extra_nomad: Sequence[str] = (),
         block_size: int | None = None,
         nomad_target: Callable[[Any, str], None] = child_main) -> TuneResult:
    """Tune one controller with NOMAD; see the module docstring.

    Parameters
    ----------
    controller : {"smc3", "dvmpc1", "dvmpc2", "dvmpc7"}
        Controller to tune.
    sps_max : float
        SPS_max of (42) (1/s).
    max_evals : int
        Simulations to run (budget of this call).
    seed : int
        NOMAD's seed (restarts use ``seed + attempt``).
    trajectory : str
        Reference spec (the grammar of :func:`controller.config.trajectory_from_spec`).
    plant : mapping, optional
        Plant conditions (e.g. ``{"mass": 2.14}``), Table 1 by default.
    bounds : mapping, optional
        ``name -> (lower, upper)`` overrides of :data:`~controller.tuning.space.SPACES`.
    x0 : mapping, optional
        Starting values (the paper's optimum by default; clipped into the bounds).
    evaluator : optional
        An evaluator of :mod:`controller.tuning.evaluators`; a pool on every core by
        default (closed here if created here).
    history_path : path
        The JSON-lines history (see :mod:`controller.tuning.history`).
    resume : bool
        Continue an existing history of the same problem.
    max_restarts : int
        NOMAD restarts allowed after crashes.
    progress : callable, optional
        Receives one progress line per ``progress_every_s`` seconds.
    fmu_check : bool
        Re-run the best point (and the paper's point) through the FMU.
    compare_paper : bool
        Also evaluate the paper's parameters in this simulation.
    out : path, optional
        Write the result TOML there.
    extra_nomad : sequence of str
        More NOMAD parameter lines.
    block_size : int, optional
        BB_MAX_BLOCK_SIZE (default ``2 * dimension``, at least 2).
    nomad_target : callable
        The NOMAD process's entry point, ``target(connection, spec_json)``
        (:func:`~controller.tuning.nomad_child.child_main`); a module-level callable,
        since the process is spawned. Where evaluations run is ``evaluator``'s choice.

    Raises
    ------
    TuningInputError
        Bad input (message names it); nothing is evaluated.
    NoFeasiblePointError
        No point met the SPS bound (history kept).
    OptimizerCrashError
        NOMAD crashed more than ``max_restarts`` times (history kept).
    """
    t_start = time.perf_counter()
    space = get_space(controller)
    if bounds:
        space = space.with_bounds(bounds)
    check_value("", "--sps-max", sps_max, float, "1/s", _SPS_MAX, error=TuningInputError)
    check_value("", "--max-evals", max_evals, int, rng=Range(1), error=TuningInputError)
    plant = dict(plant or {})
    stroke = check_plant_values(plant).cylinder.stroke
    make_reference(trajectory, stroke)  # fail early: the text, and within this stroke
    start = space.paper_point()
    for p in space.params:  # clip the paper's point into user bounds
        start[p.name] = min(max(start[p.name], p.lower), p.upper)
    if x0:
        unknown = sorted(set(x0) - set(space.names))
        if unknown:
            raise TuningInputError(f"--x0: unknown parameter(s) {unknown} for {controller}: "
                                   f"expected names from {list(space.names)}")
        start.update(x0)
    x0_coords = space.encode(start)
    header = {"controller": controller, "space": space.describe(),
              "fixed": [list(kv) for kv in space.fixed], "sps_max_per_s": float(sps_max),
              "trajectory": trajectory, "plant": plant, "seed": seed,
              "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    # only what the tuner wrote is replaced: a file of one's own at --out or its sidecar,
    # or two outputs on one path, are refused before anything runs (the history: History)
    if out is not None and Path(out).suffix == ".json":
        raise TuningInputError(f"--out {str(out)!r}: a .json name is its JSON sidecar's; "
                               "give the result (TOML) another name, e.g. .toml")
    sidecar = Path(out).with_suffix(".json") if out is not None else None
    check_distinct({"--out": out, "the JSON sidecar of --out": sidecar,
                    "--history": history_path})
    if out is not None and sidecar is not None:
        check_replaceable(out, "tune-result", "--out")
        check_replaceable(sidecar, "tune-sidecar", "the JSON sidecar of --out,")
    # claimed before anything runs: a bad or busy --out / --history costs no simulation
    claims = []
    try:
        if out is not None:
            if Path(out).with_suffix(".json").is_dir():
                raise OutputError(errno.EISDIR, f"--out {str(out)!r}: its JSON sidecar "
                                  f"{str(Path(out).with_suffix('.json'))!r} is a folder")
            claims.append(claim_file(out, "--out"))
        claims.append(claim_file(history_path, "--history"))
        try:
            history = History(history_path, header, resume=resume, space=space)
        except OSError as exc:
            raise OutputError(exc.errno or errno.EIO, f"--history {str(history_path)!r}: cannot "
                              f"open it ({exc.strerror or exc})") from None
    except BaseException:
        for c in claims:
            c.release()
        raise
    try:
        return _tune_claimed(
            controller, space=space, sps_max=sps_max, max_evals=max_evals, seed=seed,
            trajectory=trajectory, plant=plant, bounds=bounds, evaluator=evaluator,
            history=history, max_restarts=max_restarts, progress=progress,
            progress_every_s=progress_every_s, fmu_check=fmu_check,
            compare_paper=compare_paper, out=out, extra_nomad=extra_nomad,
            block_size=block_size, t_start=t_start, x0_coords=x0_coords,
            nomad_target=nomad_target)
    finally:
        for c in claims:
            c.release()


def _tune_claimed(controller: str, *, space: SearchSpace, sps_max: float, max_evals: int,
                  seed: int, trajectory: str, plant: dict[str, float],
                  bounds: Mapping[str, tuple[float, float]] | None, evaluator: Any,
                  history: History, max_restarts: int,
                  progress: Callable[[str], None] | None, progress_every_s: float,
                  fmu_check: bool, compare_paper: bool, out: str | Path | None,
                  extra_nomad: Sequence[str], block_size: int | None, t_start: float,
                  x0_coords: list[float],
                  nomad_target: Callable[[Any, str], None]) -> TuneResult:
    """:func:`tune` once its outputs are claimed and the history is open."""
    if progress is not None:
        announce_compilation(progress)  # the in-process paper run and re-runs compile here
    own_eval = evaluator is None
    if evaluator is None:
        evaluator = PoolEvaluator()
    block = block_size or max(2, 2 * space.dimension)
    attempts: list[Attempt] = []
    new_evals = 0
    stop_reason = ""
    last_print = [0.0]

    def report(force: bool = False) -> None:
        now = time.perf_counter()
        if progress is None or (not force and now - last_print[0] < progress_every_s):
            return
        last_print[0] = now
        best = history.best_feasible()
        el = now - t_start
        rate = new_evals / el if el > 0 else 0.0
        if best:
            b = (f"best feasible ITAE {best['itae_s_mm']:.4g} s mm at SPS "
                 f"{best['sps_per_s']:.4g} 1/s")
        else:
            b = "no feasible point yet"
        progress(f"[tune {controller}] {new_evals}/{max_evals} evals, {el:.1f} s "
                 f"({rate:.2f}/s), {b}")

    def task(tuned: Mapping[str, float]) -> dict[str, Any]:
        return {"controller": controller, "params": space.config_values(tuned),
                "plant": plant, "trajectory": trajectory, "backend": "inprocess"}

    ctx = mp.get_context("spawn")
    try:
        while new_evals < max_evals:
            a = len(attempts)
            if a > max_restarts:
                raise OptimizerCrashError(
                    f"NOMAD crashed {a} times ({'; '.join(x.exit for x in attempts)}); "
                    f"{len(history)} evaluations are kept in {str(history.path)!r}: rerun "
                    "with --resume to continue from them")
            s = seed + a
            # what NOMAD is given is checked as NOMAD needs it: PyNomad segfaults on a
            # start outside the bounds or a non-integer one for an integer variable
            x_start = space.check_coords(_start_point(space, history, x0_coords, a, seed),
                                         "NOMAD's start point")
            att = Attempt(start=dict(space.decode(x_start)), seed=s)
            attempts.append(att)
            spec = {"x0": x_start, "lb": space.bounds()[0], "ub": space.bounds()[1],
                    # NOMAD may resend a point it has seen (answered from the
                    # history, not counted): give it slack, this loop enforces the budget
                    "params": nomad_params(space, 2 * (max_evals - new_evals) + len(history),
                                           s, block, extra_nomad),
                    "attempt": a, "parent_pid": os.getpid()}
            if a > 0 and progress is not None:
                progress(f"[tune {controller}] restarting NOMAD (attempt {a + 1}) from "
                         f"{att.start}, seed {s}")
            parent_conn, child_conn = ctx.Pipe()
            proc = ctx.Process(target=nomad_target, args=(child_conn, json.dumps(spec)),
                               name=f"nomad-{controller}-{a}", daemon=True)
            with stop_signals_held():  # the child leaves the stop signals to this process
                proc.start()
            child_conn.close()
            finished = False
            try:
                while True:
                    try:
                        msg = json.loads(parent_conn.recv_bytes())
                    except (EOFError, OSError):
                        break
                    if msg["type"] == "done":
                        stop_reason = str(msg["result"].get("stop_reason", "")).strip()
                        xbf = msg["result"].get("x_best_feas") or []
                        if xbf and isinstance(xbf[0], list) and len(xbf[0]) == space.dimension:
                            att.nomad_best = dict(space.decode(xbf[0]))
                        finished = True
                        break
                    if msg["type"] == "error":
                        raise OptimizerCrashError(msg["message"])
                    points = msg["points"]
                    outputs: list[str | None] = [None] * len(points)
                    todo: list[int] = []
                    for i, c in enumerate(points):
                        rec = history.lookup(c)
                        if rec is not None:
                            outputs[i] = _outputs(rec, sps_max)
                            att.answered_from_history += 1
                        else:
                            todo.append(i)
                    todo = todo[: max_evals - new_evals]
                    tuned = [space.decode(points[i]) for i in todo]
                    tasks = [task(t) for t in tuned]
                    for j, res in evaluator.map_unordered(tasks):
                        i = todo[j]
                        ok = bool(res.get("ok"))
                        rec = {"coords": points[i], "params": tuned[j], "ok": ok,
                               "itae_s_mm": res.get("itae_s_mm", float("nan")),
                               "sps_per_s": res.get("sps_per_s", float("nan")),
                               "feasible": ok and res["sps_per_s"] <= sps_max,
                               "rmse_mm": res.get("rmse_mm"), "os_mm": res.get("os_mm"),
                               "sse_mm": res.get("sse_mm"), "eval_s": res.get("eval_s"),
                               "error": res.get("error", ""), "attempt": a,
                               "pid": res.get("pid"),
                               "t_s": round(time.perf_counter() - t_start, 4)}
                        if res.get("worker_died"):
                            rec["worker_died"] = True
                            if progress is not None:
                                progress(f"[tune {controller}] {res['error']}: {tuned[j]}")
                        history.append(rec)
                        outputs[i] = _outputs(rec, sps_max)
                        new_evals += 1
                        att.evaluations += 1
                        report()  # periodic (every progress_every_s), also inside a block
                    report()
                    if new_evals >= max_evals:
                        stop_reason = f"evaluation budget spent ({max_evals})"
                        finished = True
                        try:
                            parent_conn.send_bytes(b'{"type": "stop"}')
                        except OSError:
                            pass
                        break
                    try:
                        parent_conn.send_bytes(json.dumps({"type": "values",
                                                           "outputs": outputs}).encode())
                    except OSError:  # the child died while we evaluated its block
                        break
            except BaseException:  # a signal (or an error): NOMAD ends now, quietly
                proc.kill()
                raise
            finally:
                parent_conn.close()
                proc.join(timeout=10)
                if proc.is_alive():
                    proc.kill()
                    proc.join()
            if finished:
                att.exit = "finished"
                break
            att.exit = f"NOMAD process {_signal_name(proc.exitcode)}"
            if progress is not None:
                progress(f"[tune {controller}] {att.exit} after {att.evaluations} evaluations "
                         f"in this attempt; {len(history)} evaluations kept in "
                         f"{str(history.path)!r}")
        report(force=True)
        best = history.best_feasible()
        if best is None:
            close = history.least_infeasible()
            hint = (f"; the lowest SPS seen was {close['sps_per_s']:.4g} 1/s (ITAE "
                    f"{close['itae_s_mm']:.4g} s mm) at {close['params']}" if close else
                    "; no simulation succeeded (see the 'error' fields)")
            raise NoFeasiblePointError(
                f"no evaluated point of {controller} met SPS <= {sps_max:g} 1/s in "
                f"{len(history)} evaluations{hint}. The evaluations are kept in "
                f"{str(history.path)!r}; raise --sps-max or widen the bounds")
        best_params = {k: best["params"][k] for k in space.names}
        result = TuneResult(
            controller=controller, tuned=best_params, config=space.config_values(best_params),
            itae_s_mm=best["itae_s_mm"], sps_per_s=best["sps_per_s"],
            sps_max_per_s=float(sps_max), evaluations=new_evals,
            history_evaluations=len(history), wall_s=0.0, stop_reason=stop_reason,
            attempts=attempts, history_path=history.path, paper=space.paper_point(),
            bound_overrides={k: list(v) for k, v in (bounds or {}).items()},
            nomad_extra=list(extra_nomad),
            evaluator=getattr(evaluator, "label", type(evaluator).__name__))
    except BaseException:
        if own_eval:  # a signal or an error: the running evaluations are not waited for
            evaluator.abort()
        raise
    finally:
        history.close()
        if own_eval:
            evaluator.close()
    result.wall_s = time.perf_counter() - t_start
    if compare_paper:
        r = evaluate(task(result.paper))
        result.paper_itae_s_mm = r.get("itae_s_mm", float("nan"))
        result.paper_sps_per_s = r.get("sps_per_s", float("nan"))
    if fmu_check:
        checks = [task(result.tuned)] + ([task(result.paper)] if compare_paper else [])
        for t in checks:
            t["backend"] = "fmu"
        res = fmu_evaluate(checks)
        result.fmu_error = "; ".join(r["error"] for r in res if not r.get("ok"))
        result.fmu_itae_s_mm = res[0].get("itae_s_mm", float("nan"))
        result.fmu_sps_per_s = res[0].get("sps_per_s", float("nan"))
        if compare_paper:
            result.paper_fmu_itae_s_mm = res[1].get("itae_s_mm", float("nan"))
            result.paper_fmu_sps_per_s = res[1].get("sps_per_s", float("nan"))
    if out is not None:
        result.out_path = Path(out)
        note = result.comment(trajectory, seed)
        if plant:
            note += f"\ntuned on the plant conditions {plant} ([plant], [sensors] below)"
        write_text(out, paramfile.dumps(result.as_toml(trajectory, plant), comment=note))
        write_json(Path(out).with_suffix(".json"), result.as_json())
    return result


def fmu_evaluate(tasks: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Evaluate FMU tasks in a spawned process (the FMU's native teardown stays there)."""
    ev = PoolEvaluator(1)
    try:
        res = dict(ev.map_unordered(tasks))
    except BaseException:
        ev.abort()
        raise
    finally:
        ev.close()
    return [res[i] for i in range(len(tasks))]


__all__ = [
    "Attempt",
    "InlineEvaluator",
    "NoFeasiblePointError",
    "OptimizerCrashError",
    "TuneResult",
    "fmu_evaluate",
    "tune",
]
