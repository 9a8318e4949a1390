"""The identification experiment: a designed valve sequence on the rig.

``pneumatic-hil identify`` runs :class:`ExcitationController` through the same
bridge, safety logic and sample log as ``pneumatic-hil run``
(:class:`hil.bridge.RigPlant` driven by :func:`controller.experiment.run_closed_loop`).
The controller plays a list of open-loop *segments* (:func:`design`), each preceded
by a recentering phase: SMC3 (Section 3, eqs. (20)-(21)) brings the piston to the
segment's start position and holds it there, so the experiment never relies on the
end stops. A segment that brings the piston within ``guard_m`` of a soft limit or
above ``guard_speed_m_per_s`` is cut short and the recentering takes over.

Which segment informs which parameter group is in docs/identification.md.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import numbers
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from controller.base import BackwardDifference
from controller.modes import PAPER_THREE_MODES, ValveCommand
from controller.plant import Measurement
from controller.references import MAX_SAMPLES, PAD, Reference, ReferenceError, check_samples
from controller.smc import Smc3

if TYPE_CHECKING:
    from plant_fmu.params import PlantParams

    from .config import RigConfig
    from .signals import CommandSignals

Valves = tuple[int, int, int, int]
CLOSED: Valves = (0, 0, 0, 0)
M1: Valves = (1, 0, 0, 1)  # fill A, exhaust B, eq. (1)
M2: Valves = (0, 1, 1, 0)  # exhaust A, fill B
VENT: Valves = (0, 1, 0, 1)  # both chambers to atmosphere
CHARGE: Valves = (1, 0, 1, 0)  # both chambers to supply
#: s, the longest recentering before a segment (SMC3 gives up settling after it)
RECENTER_MAX_S = 1.5
#: the largest --seed, as controller.cli.seed_int (numpy's generator, NOMAD's int32)
SEED_MAX = 2**31 - 1


@dataclass(frozen=True)
class Segment:
    """One open-loop piece of the experiment.

    ``pattern`` is a sequence of ``(duration_s, valves)``; ``y_start`` the position
    (m) the recentering brings the piston to first; ``group`` the parameters it
    informs (for the docs and the log's segment table).
    """

    name: str
    group: str
    y_start: float
    pattern: tuple[tuple[float, Valves], ...]

    @property
    def duration(self) -> float:
        return float(sum(d for d, _ in self.pattern))


def _pulses(valves: Valves, widths_ms: tuple[float, ...], gap_ms: float,
            base: Valves = CLOSED) -> tuple[tuple[float, Valves], ...]:
    out: list[tuple[float, Valves]] = []
    for w in widths_ms:
        out += [(w * 1e-3, valves), (gap_ms * 1e-3, base)]
    return tuple(out)


def design(duration: float = 60.0, seed: int = 0, stroke: float = 0.6) -> list[Segment]:
    """The segment list; recentering takes about 1 s per segment, so the list is
    cut to fit ``duration`` (PRBS segments fill any time left)."""
    rng = np.random.default_rng(seed)
    lo, mid, hi = 0.25 * stroke, 0.5 * stroke, 0.75 * stroke
    segs: list[Segment] = []
    short = (1.0, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0, 8.0, 12.0)  # ms; tau_o - tau_c = 3 ms
    # delays and flows without motion: both chambers pulsed together keep the force
    # balanced (equal areas), so the piston stays put and only pressures respond
    segs.append(Segment("charge pulses", "delays, c_fill, c_choked, dead volumes", mid,
                        ((0.2, VENT),) + _pulses(CHARGE, short, 40.0)))
    segs.append(Segment("vent pulses", "delays, c_dis, c_choked, dead volumes", mid,
                        ((0.25, CHARGE),) + _pulses(VENT, short, 40.0)))
    # the same near each end: one chamber small, so its dead volume weighs in (8)-(9)
    ends = (0.17 * stroke, 0.83 * stroke)
    for y0 in ends:
        segs.append(Segment(f"charge pulses at {y0:.2f} m", "dead volumes, c_fill, c_choked",
                            y0, ((0.2, VENT),) + _pulses(CHARGE, short[4:], 40.0)))
        segs.append(Segment(f"vent pulses at {y0:.2f} m", "dead volumes, c_dis, c_choked",
                            y0, ((0.25, CHARGE),) + _pulses(VENT, short[4:], 40.0)))
    # every valve alone, from vented (fill) or charged (exhaust) chambers, at three
    # positions (the chamber volumes differ, so the dead volumes separate from flow)
    for y0 in (lo, hi):
        segs.append(Segment(f"V1 alone at {y0:.2f} m", "c_fill, c_choked, dead_volume_a, "
                            "friction +", y0, ((0.2, VENT), (0.06, (1, 0, 0, 0)),
                                               (0.15, CLOSED))))
        segs.append(Segment(f"V3 alone at {y0:.2f} m", "c_fill, c_choked, dead_volume_b, "
                            "friction -", y0, ((0.2, VENT), (0.06, (0, 0, 1, 0)),
                                               (0.15, CLOSED))))
        segs.append(Segment(f"V2 alone at {y0:.2f} m", "c_dis, c_choked, dead_volume_a, "
                            "friction -", y0, ((0.25, CHARGE), (0.08, (0, 1, 0, 0)),
                                               (0.15, CLOSED))))
        segs.append(Segment(f"V4 alone at {y0:.2f} m", "c_dis, c_choked, dead_volume_b, "
                            "friction +", y0, ((0.25, CHARGE), (0.08, (0, 0, 0, 1)),
                                               (0.15, CLOSED))))
    # the paper's modes: pushes of several lengths in both directions (speeds),
    # each followed by the opposite mode (braking: mass against friction)
    for ms in (15.0, 30.0, 50.0):
        segs.append(Segment(f"mode 1 {ms:g} ms", "mass, friction +, Stribeck, viscous", lo,
                            ((0.2, CHARGE), (ms * 1e-3, M1), (0.5 * ms * 1e-3, CLOSED),
                             (0.6 * ms * 1e-3, M2), (0.2, CLOSED))))
        segs.append(Segment(f"mode 2 {ms:g} ms", "mass, friction -, Stribeck, viscous", hi,
                            ((0.2, CHARGE), (ms * 1e-3, M2), (0.5 * ms * 1e-3, CLOSED),
                             (0.6 * ms * 1e-3, M1), (0.2, CLOSED))))
    # breakaway: from balanced charged chambers, small fill pulses on one side raise
    # the force step by step through the static friction (holds near and away from it)
    for side, valves, y0 in (("+", (1, 0, 0, 0), lo), ("-", (0, 0, 1, 0), hi)):
        segs.append(Segment(f"breakaway {side}", f"static friction {side}", y0,
                            ((0.15, CHARGE), (0.05, (0, 1, 0, 1)), (0.1, CLOSED))
                            + _pulses(valves, (5.0,) * 14, 35.0)))
    # PRBS in the paper's three modes: broad-band motion over the stroke
    budget = duration - sum(s.duration for s in segs) - 0.9 * (len(segs) + 1)
    i = 0
    while budget > 1.5:
        pat: list[tuple[float, Valves]] = [(0.1, CHARGE)]
        t = 0.1
        while t < 1.2:
            d = float(rng.choice((0.005, 0.01, 0.02, 0.03, 0.05)))
            m = (M1, M2, CLOSED)[int(rng.integers(0, 3))]
            pat.append((d, m))
            t += d
        y0 = (lo, mid, hi)[i % 3]
        segs.append(Segment(f"PRBS {i + 1}", "all groups (mass, friction, flows)", y0,
                            tuple(pat)))
        budget -= t + 0.9
        i += 1
    return segs


@dataclass
class SegmentRecord:
    name: str
    group: str
    t_start: float = float("nan")  # s, open-loop part
    t_end: float = float("nan")
    cut_short: bool = False


class ExcitationController:
    """Plays the segments of :func:`design`, recentering with SMC3 in between.

    Follows the :class:`controller.base.Controller` protocol.
    """

    name = "identify"

    def __init__(self, segments: list[Segment], ts: float, n_samples: int,
                 soft_min_m: float, soft_max_m: float, guard_m: float = 0.05,
                 guard_speed_m_per_s: float = 1.0, settle_tol_m: float = 0.005,
                 settle_s: float = 0.15, recenter_max_s: float = RECENTER_MAX_S) -> None:
        self.segments = segments
        self.ts = ts
        self.n = n_samples
        self.mode_set = PAPER_THREE_MODES
        self.lo = soft_min_m + guard_m
        self.hi = soft_max_m - guard_m
        self.v_max = guard_speed_m_per_s
        self.settle_tol = settle_tol_m
        self.settle_n = int(round(settle_s / ts))
        self.recenter_n = int(round(recenter_max_s / ts))
        self.smc = Smc3(ts=ts)
        self.reset()

    def reset(self) -> None:
        self.smc.reset()
        self.mode = self.mode_set.hold
        self.solved = False
        self.i_seg = 0
        self.phase = "recenter"
        self.k_phase = 0
        self.settled = 0
        self.records = [SegmentRecord(s.name, s.group) for s in self.segments]
        self._ref = self._target_ref(self.segments[0].y_start if self.segments else 0.3)
        self._steps: list[tuple[int, Valves]] = []
        self._difference = BackwardDifference(self.ts)
        self._v = 0.0

    def _target_ref(self, y: float) -> Reference:
        n = self.n
        return Reference("recenter", self.ts, n, np.full(n + 1 + PAD, y),
                         np.zeros(n + 1 + PAD), (0.0,), y)

    def _start_play(self, k: int) -> None:
        seg = self.segments[self.i_seg]
        self.phase = "play"
        self.k_phase = k
        ends, acc = [], 0
        for d, v in seg.pattern:
            acc += max(int(round(d / self.ts)), 1)
            ends.append((acc, v))
        self._steps = ends
        self.records[self.i_seg].t_start = k * self.ts

    def _next_segment(self, k: int, cut: bool) -> None:
        rec = self.records[self.i_seg]
        rec.t_end = k * self.ts
        rec.cut_short = cut
        self.i_seg += 1
        self.phase = "recenter" if self.i_seg < len(self.segments) else "done"
        self.k_phase = k
        self.settled = 0
        self.smc.reset()
        y = self.segments[self.i_seg].y_start if self.i_seg < len(self.segments) else \
            0.5 * (self.lo + self.hi)
        self._ref = self._target_ref(y)

    def step(self, measurement: Measurement, reference: Reference) -> ValveCommand:
        y = measurement.y
        k, _, v_raw = self._difference(y, measurement.t)  # the laws' own sample clock
        self._v += 0.2 * (v_raw - self._v)
        self.solved = True
        if self.phase == "play":
            outside = y < self.lo or y > self.hi or abs(self._v) > self.v_max
            j = k - self.k_phase
            if outside:
                self._next_segment(k, cut=True)
            elif j >= self._steps[-1][0]:
                self._next_segment(k, cut=False)
            else:
                for end, v in self._steps:
                    if j < end:
                        self.mode = self.mode_set.mode_of(v)
                        return ValveCommand(*(bool(b) for b in v))
        if self.phase == "recenter":
            cmd = self.smc.step(measurement, self._ref)
            self.mode = self.smc.mode
            target = self._ref.y_start
            if abs(y - target) < self.settle_tol and abs(self._v) < 0.01:
                self.settled += 1
            else:
                self.settled = 0
            waited = k - self.k_phase
            inside = self.lo + 0.02 < y < self.hi - 0.02
            if self.settled >= self.settle_n or (waited >= self.recenter_n and inside):
                self._start_play(k)
                return self.step(measurement, reference)
            return cmd
        # done: hold the piston where it is with SMC3
        cmd = self.smc.step(measurement, self._ref)
        self.mode = self.smc.mode
        return cmd

    def stats(self) -> dict[str, float]:
        done = sum(1 for r in self.records if r.t_end == r.t_end)
        return {"solves": 0.0, "infeasible": 0.0, "segments_done": float(done),
                "segments_cut": float(sum(1 for r in self.records if r.cut_short))}


def min_samples(ts: float, stroke: float = 0.6) -> int:
    """The fewest samples (at ``ts``, s) of an experiment that plays a segment: the
    longest recentering and the first segment of :func:`design`, counted as
    :class:`ExcitationController` counts them (every step at least one sample)."""
    first = design(0.0, 0, stroke)[0]
    return int(round(RECENTER_MAX_S / ts)) + sum(max(int(round(d / ts)), 1)
                                                  for d, _ in first.pattern)


def check_inputs(duration: float, seed: int, ts: float, stroke: float = 0.6,
                 duration_name: str = "duration", seed_name: str = "seed") -> int:
    """The number of samples of the experiment; before anything runs or is written.

    ReferenceError unless ``duration`` (s) is a finite number of at least
    :func:`min_samples` and at most :data:`controller.references.MAX_SAMPLES` samples
    at ``ts`` (s); ValueError unless ``seed`` is an integer in ``0..SEED_MAX``. The
    messages name ``duration_name`` and ``seed_name`` (the options of the command).
    """
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or not (
            0 <= seed <= SEED_MAX):
        raise ValueError(f"{seed_name} = {seed!r}: expected an integer in 0..{SEED_MAX}")
    n_min = min_samples(ts, stroke)
    if (not isinstance(duration, bool) and isinstance(duration, numbers.Real)
            and math.isfinite(duration) and duration > 0.0 and duration / ts < n_min - 0.5):
        raise ReferenceError(
            f"{duration_name} = {duration!r} s: expected at least {n_min * ts:g} s, "
            f"{n_min} samples at Ts = {ts:g} s (the longest recentering, "
            f"{RECENTER_MAX_S:g} s, and the first segment), and at most "
            f"{MAX_SAMPLES * ts:g} s ({MAX_SAMPLES} samples)")
    return check_samples(duration, ts, duration_name)  # finite, > 0, <= MAX_SAMPLES


def segment_table(ctrl: ExcitationController) -> list[dict[str, object]]:
    """The segments as run (JSON-able)."""
    return [dataclasses.asdict(r) for r in ctrl.records]


def run_identify(rig: str, rig_cfg: RigConfig, plant_params: PlantParams, duration: float,
                 seed: int, out: str | Path, arm: bool = False, pacing: str = "realtime",
                 progress: Callable[[str], object] = print,
                 stops: CommandSignals | None = None) -> dict[str, object]:
    """Run the experiment; write ``timeseries.csv`` and ``identify.json`` in ``out``.

    Returns the summary written to ``identify.json``. Raises what
    :func:`check_inputs` and :func:`hil.config.check_against_plant` raise before
    anything is written, and what :class:`hil.bridge.RigPlant` raises
    (``SafetyTrip``, ``ArmingError``, RigError, the virtual plant's PlantError) after
    the log is closed; a stop request (:mod:`hil.signals`) that came in the last sample
    is a ``SafetyTrip`` too.
    """
    from controller.experiment import run_closed_loop
    from controller.sensors import SensorConfig, SensorLayer
    from plant_fmu.fileio import write_json
    from plant_fmu.params import InitialState

    from .bridge import RigPlant, SafetyTrip
    from .config import check_against_plant
    from .session import make_daq
    from .signals import signal_name

    cfg = rig_cfg
    ts = cfg.device.ts
    stroke = plant_params.cylinder.stroke
    n = check_inputs(duration, seed, ts, stroke)
    check_against_plant(cfg, plant_params, "rig config", "plant")
    segs = design(duration, seed, stroke)
    s = cfg.safety
    ctrl = ExcitationController(segs, ts, n, s.stroke_min_m, s.stroke_max_m)
    y_mid = 0.5 * (s.stroke_min_m + s.stroke_max_m)
    ref = Reference("identify", ts, n, np.full(n + 1 + PAD, y_mid), np.zeros(n + 1 + PAD),
                    (0.0,), y_mid)
    daq, arm = make_daq(rig, cfg, plant_params, arm, pacing)
    out_p = Path(str(out))
    out_p.mkdir(parents=True, exist_ok=True)
    plant = RigPlant(daq, cfg, reference=ref, mode_set=ctrl.mode_set,
                     log_path=out_p / "timeseries.csv", arm_after_reset=arm)
    if stops is not None:  # a first signal now stops the run; the outputs are written
        stops.defer(plant.signals)
    stopped = None
    try:
        with plant:
            run_closed_loop(plant, ctrl, ref,
                            sensors=SensorLayer(SensorConfig(quantise=False), ts=ts),
                            initial=InitialState(y0=y_mid))
    except Exception as exc:  # noqa: BLE001 - re-raised once the summary is written
        stopped = exc
    signum = plant.signals.signum
    if stopped is None and signum is not None:  # a stop request in the last sample
        stopped = SafetyTrip(plant.signals.pending or signal_name(signum), plant.k, signum)
    summary: dict[str, object] = {
        "rig": rig, "duration_s": duration, "seed": seed, "samples": n,
        "segments": segment_table(ctrl), "timing": plant.timing(),
        "sensor_filter_hz": plant.daq.pressure_filter_hz,
        "stopped_by": None if stopped is None else str(stopped),
        "stop_signal": None if signum is None else signal_name(signum),
        "warnings": list(plant.warnings)}
    write_json(out_p / "identify.json", summary)
    if stopped is not None:
        raise stopped
    return summary


def add_identify_parser(sub: argparse._SubParsersAction) -> None:
    """The ``pneumatic-hil identify`` subcommand."""
    from plant_fmu.argtypes import positive_float, seed_int
    from plant_fmu.fileio import path_arg

    from .config import MAX_LATENESS_S
    from .session import max_lateness

    r = sub.add_parser(
        "identify", help="the identification experiment on a rig",
        description="Run the designed excitation (every valve alone and the paper's "
                    "modes, pulses from below tau_open - tau_close to long, pushes in "
                    "both directions, breakaway ramps, PRBS), recentering with SMC3 "
                    "between segments, through the same bridge, safety and log as run. "
                    "Writes timeseries.csv (for pneumatic-plant fit) and identify.json.")
    r.add_argument("--rig", required=True, choices=("virtual", "nidaq"))
    r.add_argument("--config", type=path_arg, metavar="RIG.TOML",
                   help="rig configuration (default: the paper's testbed)")
    r.add_argument("--params", type=path_arg, metavar="FILE",
                   help="virtual rig: its plant from the [plant] table of a parameters "
                        "file (e.g. a perturbed truth)")
    r.add_argument("--duration", type=positive_float, default=60.0, metavar="S",
                   help="experiment length (s, default %(default)s); at least one "
                        f"recentering and the first segment ({min_samples(1e-3) * 1e-3:g} s "
                        f"at 1 kHz), at most {MAX_SAMPLES} samples (600 s at 1 kHz)")
    r.add_argument("--seed", type=seed_int, default=0,
                   help=f"seed of the PRBS segments (an integer in 0..{SEED_MAX})")
    r.add_argument("--arm", action="store_true",
                   help="nidaq rig: arm the valves (without it: a dry run)")
    r.add_argument("--out", type=path_arg, default=Path("out/identify"), metavar="DIR")
    r.add_argument("--noise", choices=("on", "off"), help="virtual rig: sensor noise")
    r.add_argument("--free-run", action="store_true",
                   help="virtual rig: no pacing, as fast as the machine allows (same "
                        "samples; the timing figures are then meaningless)")
    r.add_argument("--no-realtime", action="store_true",
                   help="skip SCHED_FIFO, mlockall, pinning, idle polling, GC freeze")
    r.add_argument("--max-lateness", type=max_lateness, metavar="S",
                   help=f"override safety.max_lateness_s (at most {MAX_LATENESS_S:g} s)")


def cmd_identify(args: argparse.Namespace, stops: CommandSignals | None = None) -> int:
    """The ``pneumatic-hil identify`` command (exit codes as ``run``'s:
    :func:`hil.session.end_status`). ``stops``: the command's signal handlers
    (:func:`hil.cli.main`), told when the rig starts."""
    from controller.config import ConfigError
    from controller.outputs import OutputError, message
    from controller.plant import PlantError
    from plant_fmu.fileio import check_output_dir

    from .bridge import ArmingError, SafetyTrip
    from .session import end_status, plant_left_physics, plant_where, rig_inputs
    from .signals import Interrupted

    a = args
    # the overrides, the rig config against the plant: what run checks, in one place
    rig_cfg, _, plant = rig_inputs(a)
    # every option checked before the output folder is made or the rig is touched
    check_inputs(a.duration, a.seed, rig_cfg.device.ts, plant.cylinder.stroke,
                 "--duration", "--seed")
    made = not Path(a.out).exists()
    try:
        check_output_dir(a.out, "--out")
    except OutputError as exc:  # bad input: exit status 2, as run's
        raise ConfigError(message(exc)) from None
    if a.rig == "nidaq" and not a.arm:
        print("nidaq rig NOT armed (no --arm): the valves stay in the safe state (dry run)")
    print(f"identify on the {a.rig} rig, {a.duration:g} s", flush=True)
    try:
        s = run_identify(a.rig, rig_cfg, plant, a.duration, a.seed,
                         a.out, arm=bool(a.arm),
                         pacing="free" if a.free_run else "realtime", stops=stops)
    except Interrupted as exc:  # before the rig ran: leave no folder this run made
        if made and not exc.after_run:
            with contextlib.suppress(OSError):
                Path(a.out).rmdir()
        raise
    except (SafetyTrip, ArmingError) as exc:
        signum = getattr(exc, "signum", None)
        status = end_status(exc, signum if signum is not None else
                            (None if stops is None else stops.signum))
        why = exc.reason if isinstance(exc, SafetyTrip) else str(exc)
        print(f"  STOPPED in the safe state ({rig_cfg.valves.safe_state}): {why}")
        print(f"  wrote {a.out}/timeseries.csv, {a.out}/identify.json")
        return status
    except PlantError as exc:
        if not plant_left_physics(exc):
            raise
        print(f"  STOPPED in the safe state ({rig_cfg.valves.safe_state})")
        print(f"  wrote {a.out}/timeseries.csv, {a.out}/identify.json")
        print(f"pneumatic-hil: error: {plant_where(a)}: the virtual rig's plant left "
              f"physics, the run stopped in the safe state: {exc}", file=sys.stderr)
        return end_status(exc, stops.signum if stops is not None else None)
    segs = s["segments"]
    assert isinstance(segs, list)
    done = sum(1 for r in segs if r["t_end"] == r["t_end"])
    cut = sum(1 for r in segs if r["cut_short"])
    print(f"  {done} of {len(segs)} segments played ({cut} cut short by the guard)")
    print(f"  wrote {a.out}/timeseries.csv, {a.out}/identify.json "
          f"(next: pneumatic-plant fit {a.out}/timeseries.csv)")
    return end_status(None, stops.signum if stops is not None else None)
