"""DVMPC1 (23)-(28) and DVMPC2 (29)-(38): discrete-valued model predictive control.

One class, :class:`Dvmpc`, covers both: DVMPC1 is one move (``n_moves = 1``) over
``Np = 61`` samples with cost (23) and exhaustive search; DVMPC2 is ``N_m = 4``
moves of ``N_delta = 32`` samples with cost (30)-(32), constraint (38) and the
sorted depth-first search. The prediction is Algorithm 1
(:func:`controller.predict.euler_step`) on the plant core's physics with the
nominal mass (2.14 kg), started from the sensed position and pressures and the
backward-difference velocity ``(y[k] - y[k-1]) / Ts``.

Zero-order hold: a new mode is chosen every ``hold_samples`` samples
(``round(max(tau_open, tau_close) / Ts) = 4`` by default) and held in between.
The valve delays enter the prediction through the commands already sent
(:mod:`controller.predict`).

Preview: with ``preview=True`` the cost uses the known future reference
``y_d(t_j)`` as (23) and (30) are written; with ``preview=False`` it uses
``y_d(t_k)`` over the whole horizon.

Infeasible (38): the unconstrained optimum is applied and the solve is counted
in ``stats()["infeasible"]``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from plant_fmu import core
from plant_fmu.params import PlantParams

from . import predict
from .base import check_int, check_positive, samples_since
from .modes import PAPER_THREE_MODES, ModeSet, ValveCommand
from .plant import Measurement
from .references import Reference
from .schema import bounds

SEARCHES = ("sdfs", "exhaustive")
LYAPUNOV_REFERENCES = ("time", "terminal")

#: Worst-case Euler steps of one solve (both searches); a configuration that could
#: need more is refused before the run. An Euler step of the search costs 30-50 ns
#: (SDFS) to 100-150 ns (exhaustive, which also evaluates the cost of every sequence)
#: on the 2-core development VM (``python benchmarks/solve_work.py``), so the bound
#: is a worst case of 30-150 ms per solve; a 4 s Section 4 run (1000 solves) then
#: takes at most a few minutes. The paper's DVMPC2 (N_m = 4, N_delta = 32, SDFS) needs 3,840,
#: the largest point of the tuning space (N_m = 6, N_delta = 64) 173,376 (tree, box bounds
#: and warm start; :func:`worst_case_work`).
MAX_EULER_STEPS_PER_SOLVE = 1_000_000
#: N_m above this is refused outright (3^64 sequences is far beyond any budget).
MAX_MOVES = 64


#: Default step budget of one SDFS solve (Euler steps; ``DvmpcConfig.budget_steps``):
#: sized for the 1 ms sample. A search step costs 30-50 ns on the 2-core development
#: VM (``python benchmarks/solve_work.py``), so 20,000 steps are 0.6-1.0 ms.
DEFAULT_BUDGET_STEPS = 20_000


def first_incumbent_work(n_moves: int, n_delta: int, n_modes: int) -> int:
    """Euler steps an SDFS solve spends before it holds an incumbent, in the worst case:
    the warm-start sequence (``Nm N_delta``) and the first dive (``Nm M N_delta``). A
    step budget below this cannot be honoured."""
    return n_moves * n_delta + n_moves * n_modes * n_delta


def worst_case_work(n_moves: int, n_delta: int, n_modes: int, search: str,
                    budget_steps: int | None = None) -> tuple[int, int]:
    """``(nodes, Euler steps)`` of one solve in the worst case (exact integers).

    SDFS without a budget: every node of the tree, ``M + M^2 + ... + M^Nm`` block
    predictions of N_delta steps each (what it visits when nothing is cut), plus the
    box bound of :func:`controller.predict.box_bounds` for every inner node (``M^i``
    nodes at depth ``i`` with ``(Nm - i) N_delta`` box steps each, weighed
    ``BOX_STEP_COST``) and the warm-start
    sequence. With a budget: at most ``budget_steps`` once the first incumbent is held
    (:func:`first_incumbent_work`; a larger figure is refused by :func:`check_work`).
    Exhaustive: ``M^Nm`` sequences, each predicted over the whole horizon
    ``Nm N_delta`` from scratch (no budget).
    """
    if search == "exhaustive":
        seqs = n_modes ** n_moves
        return seqs, seqs * n_moves * n_delta
    nodes = sum(n_modes ** i for i in range(1, n_moves + 1))
    steps = nodes * n_delta + n_moves * n_delta + predict.BOX_STEP_COST * sum(
        n_modes ** i * (n_moves - i) * n_delta for i in range(1, n_moves))
    if budget_steps is not None:
        steps = min(steps, max(budget_steps, first_incumbent_work(n_moves, n_delta, n_modes)))
    return nodes, steps


def check_work(n_moves: int, n_delta: int, n_modes: int, search: str,
               owner: str = "DvmpcConfig", budget_steps: int | None = None) -> None:
    """ValueError unless one solve's worst case fits :data:`MAX_EULER_STEPS_PER_SOLVE`
    and, for the SDFS with a budget, the first incumbent fits ``budget_steps``.

    The first bound is on the search without its budget (the work of an exact solve,
    which the exactness tests and ``search = "exhaustive"`` rely on), so the budget
    never licenses a tree that an exact solve could not finish in 30-150 ms.
    """
    nodes, steps = worst_case_work(n_moves, n_delta, n_modes, search)
    m = n_modes
    if steps > MAX_EULER_STEPS_PER_SOLVE:
        if search == "exhaustive":
            work = (f"{m}^{n_moves} = {float(nodes):.3g} sequences x {n_moves} x {n_delta} "
                    "Euler steps")
        else:
            work = (f"{m} + ... + {m}^{n_moves} = {float(nodes):.3g} nodes x {n_delta} "
                    "Euler steps (and the bounds of the inner nodes)")
        raise ValueError(
            f"{owner}: n_moves = {n_moves}, n_delta = {n_delta} ({search}, {m} modes): "
            f"{work} = {float(steps):.3g} Euler steps per solve in the worst case; expected "
            f"at most {MAX_EULER_STEPS_PER_SOLVE:.0e} (30-150 ms per solve at 30-150 ns per "
            "step, against 3840 for the paper's N_m = 4, N_delta = 32 and its 4 ms hold): "
            "lower n_moves or n_delta")
    if search == "sdfs" and budget_steps is not None:
        first = first_incumbent_work(n_moves, n_delta, m)
        if first > budget_steps:
            raise ValueError(
                f"{owner}: budget_steps = {budget_steps} Euler steps, but n_moves = "
                f"{n_moves}, n_delta = {n_delta} with {m} modes need {first} before the "
                f"search holds any answer ({n_moves} x {n_delta} for the warm start + "
                f"{n_moves} x {m} x {n_delta} for the first dive): the solve cannot fit its "
                "budget (the 1 ms sample by default); lower n_moves or n_delta, or raise "
                "budget_steps")


@dataclass(frozen=True)
class DvmpcConfig:
    """DVMPC parameters.

    Parameters
    ----------
    n_moves : int
        N_m, number of moves (1 for DVMPC1).
    n_delta : int
        N_delta, samples per move; ``Np = n_moves * n_delta`` (29).
    lambda1 : float
        PITAE weight of (30) (cost in mm^2, PITAE in s mm).
    lambda2 : float
        PSPS weight of (30) (PSPS in 1/s).
    constrained : bool
        Impose (38).
    v_threshold_mm2 : float
        V_threshold of (38) (mm^2).
    d_s2 : float
        Weight d of V in (38) (s^2).
    preview : bool
        Use the future reference y_d(t_j) in the cost.
    search : {"sdfs", "exhaustive"}
        Search algorithm (both return the same optimum).
    hold_samples : int or None
        Zero-order hold (samples); None = ``round(max(tau_open, tau_close) / Ts)``.
    nominal_mass : float
        Mass of the prediction model (kg), 2.14 in the paper.
    budget_steps : int
        Euler steps one SDFS solve may spend (the predictor's and the search bounds');
        when the next expansion would pass it the solve returns its best incumbent and
        is counted in ``stats()["budget_cut_solves"]`` with its proven optimality gap.
        The default, :data:`DEFAULT_BUDGET_STEPS`, is sized for the 1 ms sample. The
        exhaustive search ignores it.
    lyapunov_reference : {"time", "terminal"}
        Reference of V in (38). ``"time"`` (as written): ``V(t)`` uses ``y_d(t)``, so
        ``V(t_k)`` uses ``y_d(t_k)`` and ``V(t_k + Np Ts)`` uses ``y_d(t_k + Np Ts)``.
        ``"terminal"``: both use ``y_d(t_k + Np Ts)`` (V measures the distance to the
        reference at the end of the horizon; with preview this removes the
        infeasibility in the Np samples before a reference step).
    warm_start : bool
        Seed the SDFS with the previous optimum as a first incumbent (exactness is
        kept). Off by default: on the Section 4 run it did not reduce the work.
    """

    n_moves: int = field(default=4, metadata=bounds(
        1, MAX_MOVES, unit="moves", why=f"the search grows as 3^n_moves: 3^{MAX_MOVES} = "
                                        f"{3.0 ** MAX_MOVES:.1e} leaves"))
    n_delta: int = field(default=32, metadata=bounds(1, unit="samples"))
    lambda1: float = 0.0269
    lambda2: float = 2.50
    constrained: bool = True
    v_threshold_mm2: float = 93.3
    d_s2: float = 1.94e-5
    preview: bool = True
    search: str = "sdfs"
    hold_samples: int | None = field(default=None, metadata=bounds(1, unit="samples"))
    nominal_mass: float = 2.14
    warm_start: bool = False
    lyapunov_reference: str = "time"
    budget_steps: int = field(default=DEFAULT_BUDGET_STEPS, metadata=bounds(
        1, MAX_EULER_STEPS_PER_SOLVE, unit="Euler steps",
        why="the step budget of one solve (the 1 ms sample: about 20,000)"))

    def __post_init__(self) -> None:
        check_int("DvmpcConfig", "n_moves", self.n_moves)
        check_int("DvmpcConfig", "n_delta", self.n_delta)
        if self.n_moves > MAX_MOVES:
            raise ValueError(f"DvmpcConfig.n_moves = {self.n_moves!r}: expected an integer "
                             f"<= {MAX_MOVES} (the search grows as 3^n_moves)")
        for name in ("lambda1", "lambda2"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    math.isfinite(v) and v >= 0):
                raise ValueError(f"DvmpcConfig.{name} = {v!r}: expected a finite number >= 0")
        check_positive("DvmpcConfig", "v_threshold_mm2", self.v_threshold_mm2, "mm^2")
        check_positive("DvmpcConfig", "d_s2", self.d_s2, "s^2")
        check_positive("DvmpcConfig", "nominal_mass", self.nominal_mass, "kg")
        if self.search not in SEARCHES:
            raise ValueError(f"DvmpcConfig.search = {self.search!r}: expected one of {SEARCHES}")
        if self.lyapunov_reference not in LYAPUNOV_REFERENCES:
            raise ValueError(f"DvmpcConfig.lyapunov_reference = {self.lyapunov_reference!r}: "
                             f"expected one of {LYAPUNOV_REFERENCES}")
        for name in ("constrained", "preview", "warm_start"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"DvmpcConfig.{name} = {getattr(self, name)!r}: expected "
                                 "true or false")
        if self.hold_samples is not None:
            check_int("DvmpcConfig", "hold_samples", self.hold_samples)
        b = self.budget_steps
        if isinstance(b, bool) or not isinstance(b, int) or not (
                1 <= b <= MAX_EULER_STEPS_PER_SOLVE):
            raise ValueError(f"DvmpcConfig.budget_steps = {b!r}: expected an integer number "
                             f"of Euler steps in [1, {MAX_EULER_STEPS_PER_SOLVE}] (a solve's "
                             "step budget; about 20,000 fit the 1 ms sample)")
        # the paper's three modes: the fewest a DVMPC mode set has (Dvmpc re-checks
        # with its own mode set), so a file is refused before any run starts
        check_work(self.n_moves, self.n_delta, len(PAPER_THREE_MODES.valves), self.search,
                   budget_steps=self.budget_steps)

    @property
    def horizon(self) -> int:
        """Np = N_m N_delta, eq. (29)."""
        return self.n_moves * self.n_delta


#: Section 4: Np = 61, one move, cost (23), exhaustive search.
DVMPC1_DEFAULT = DvmpcConfig(n_moves=1, n_delta=61, lambda1=0.0, lambda2=0.0,
                             constrained=False, search="exhaustive", warm_start=False)
#: Section 4: N_m = 4, N_delta = 32, lambda1 = 0.0269, lambda2 = 2.50,
#: V_threshold = 93.3 mm^2, d = 1.94e-5 s^2.
DVMPC2_DEFAULT = DvmpcConfig()


@dataclass
class SolveRecord:
    """Per-run solve statistics."""

    times_ns: list[int] = field(default_factory=list)
    nodes: list[int] = field(default_factory=list)
    steps: list[int] = field(default_factory=list)
    infeasible_times: list[float] = field(default_factory=list)

    @property
    def infeasible(self) -> int:
        """Number of solves in which no sequence satisfied (38)."""
        return len(self.infeasible_times)


class Dvmpc:
    """DVMPC1 / DVMPC2 controller.

    Parameters
    ----------
    config : DvmpcConfig
        Horizon, weights, constraint and search.
    mode_set : ModeSet
        Modes searched over (any number of rows).
    model : PlantParams, optional
        Prediction model; Table 1 with ``config.nominal_mass`` by default.
    ts : float
        Sampling period (s).
    name : str
        Label (``"dvmpc1"`` or ``"dvmpc2"``).
    """

    def __init__(self, config: DvmpcConfig | None = None,
                 mode_set: ModeSet = PAPER_THREE_MODES, model: PlantParams | None = None,
                 ts: float = 1.0e-3, name: str = "dvmpc2") -> None:
        self.config = config if config is not None else DvmpcConfig()
        self.mode_set = mode_set
        self.name = name
        self.ts = check_positive("Dvmpc", "ts", ts, "s")
        base = model if model is not None else PlantParams()
        check_work(self.config.n_moves, self.config.n_delta, len(mode_set.table()),
                   self.config.search, owner=f"Dvmpc({name})",
                   budget_steps=self.config.budget_steps)
        self.model = base.with_values(mass=self.config.nominal_mass)
        self.prm = self.model.vector()
        v = self.model.valves
        self.n_open = int(round(v.tau_open / self.ts))
        self.n_close = int(round(v.tau_close / self.ts))
        self.hold = (self.config.hold_samples if self.config.hold_samples is not None
                     else max(1, int(round(max(v.tau_open, v.tau_close) / self.ts))))
        self.modes = mode_set.table()
        self.switches = mode_set.switch_matrix()
        self._h = max(self.n_open, self.n_close, 1)
        c = self.config
        self._problem = predict.make_problem(
            modes=self.modes, switches=self.switches, n_moves=c.n_moves, n_delta=c.n_delta,
            n_open=self.n_open, n_close=self.n_close, lambda1=c.lambda1, lambda2=c.lambda2,
            constrained=c.constrained, v_threshold_mm2=c.v_threshold_mm2, d_s2=c.d_s2,
            prm=self.prm, ts=self.ts, budget_steps=c.budget_steps)
        self._solver = (predict.sdfs_solve if self.config.search == "sdfs"
                        else predict.exhaustive_solve)
        self.reset()
        # load (or compile) the solver now, so the first timed solve is a real one
        np_ = self.config.horizon
        self.solve(np.array([0.3, 0.0, 1.0e5, 1.0e5]), np.full(np_ + 1, 0.3),
                   np.zeros(np_ + 1), 0)
        self.reset()

    def reset(self) -> None:
        """Forget the sent commands, the hold and the statistics."""
        self._past = np.zeros((self._h, 4))
        self._y_prev: float | None = None
        self._k_prev = -1  # sample index of the previous measurement
        self._k_solve = -1  # sample index of the last solve
        self._seq = np.full(self.config.n_moves, -1, dtype=np.int64)
        self._stats = predict.new_stats()
        self._x0 = np.empty(4)
        self.mode = self.mode_set.mode_of((0, 0, 0, 0)) or self.mode_set.hold
        self.solved = False
        self.cost = 0.0
        self.feasible = True
        self.record = SolveRecord()
        np_ = self.config.horizon
        self._yd = np.empty(np_ + 1)
        self._vd = np.empty(np_ + 1)

    def solve(self, x0: np.ndarray, yd: np.ndarray, vd: np.ndarray,
              prev_mode: int) -> tuple[int, float, bool]:
        """One optimisation from state ``x0 = [y, ydot, pa, pb]`` (SI units).

        ``yd``/``vd`` hold y_d(t_j) (m) and dy_d/dt (m/s) for ``j = 0..Np``;
        ``prev_mode`` is the 1-based mode in force (0 if none). Returns the 1-based
        mode to apply, the optimal cost and whether (38) was satisfiable.
        """
        c = self.config
        if not (c.warm_start and c.search == "sdfs"):
            self._seq[:] = -1
        start = predict.SearchStart(x0=x0, past=self._past, prev_mode=prev_mode - 1, yd=yd,
                                    vd=vd)
        cost = self._solver(self._problem, start, self._seq, self._stats)
        feasible = bool(self._stats[predict.STAT_FEASIBLE])
        return int(self._seq[0]) + 1, float(cost), feasible

    def step(self, measurement: Measurement, reference: Reference) -> ValveCommand:
        """Every ``hold`` samples solve (24)/(33); otherwise hold the mode."""
        y = measurement.y
        # samples since the previous call: 1, or more after samples a rig skipped
        k = int(round(measurement.t / self.ts))
        gap = samples_since(k, self._k_prev)
        self._k_prev = k
        if self._y_prev is None:
            self._y_prev = y
        v_est = (y - self._y_prev) / (gap * self.ts)  # Algorithm 1, step 1
        self._y_prev = y
        if gap > 1:  # the valves kept the last command over the skipped samples
            g = min(gap - 1, self._past.shape[0])
            last = self._past[-1].copy()
            self._past[:-g] = self._past[g:]
            self._past[-g:] = last
        self.solved = self._k_solve < 0 or k - self._k_solve >= self.hold
        if self.solved:
            self._k_solve = k
        if self.solved:
            c = self.config
            np_ = c.horizon
            pos, vel = reference.preview(measurement.t, np_)
            if c.preview:
                self._yd[:] = pos
                self._vd[:] = vel
            else:
                self._yd[:] = pos[0]
                self._vd[:] = vel[0]
            if c.lyapunov_reference == "terminal":  # yd[0], vd[0] enter only V(t_k)
                self._yd[0] = self._yd[np_]
                self._vd[0] = self._vd[np_]
            x0 = self._x0
            x0[0] = y
            x0[1] = v_est
            # sensed pressures clamped into [P_FLOOR, P_s] like every predicted one:
            # the search's exact bounds assume it (noise or a regulator set above
            # P_s would otherwise let it cut a subtree the exhaustive search keeps)
            p_s = self.prm[core.P_SUPPLY]
            x0[2] = min(max(measurement.pa, predict.P_FLOOR), p_s)
            x0[3] = min(max(measurement.pb, predict.P_FLOOR), p_s)
            if c.warm_start and self._seq[0] >= 0:
                # previous optimum shifted by one hold: a candidate incumbent
                shift = self.hold // c.n_delta
                if shift > 0:
                    self._seq[:-shift] = self._seq[shift:].copy()
            t0 = time.perf_counter_ns()
            mode, cost, feasible = self.solve(x0, self._yd, self._vd, self.mode)
            dt = time.perf_counter_ns() - t0
            self.record.times_ns.append(dt)
            self.record.nodes.append(int(self._stats[predict.STAT_NODES]))
            self.record.steps.append(int(self._stats[predict.STAT_STEPS]))
            if not feasible:
                self.record.infeasible_times.append(measurement.t)
            self.mode = mode
            self.cost = cost
            self.feasible = feasible
        cmd = self.mode_set.command(self.mode)
        self._past[:-1] = self._past[1:]
        self._past[-1] = cmd
        return cmd

    def stats(self) -> dict[str, float]:
        """Solve counts and time figures so far (times in us)."""
        t = np.asarray(self.record.times_ns, dtype=float) / 1e3
        out = {"solves": float(t.size), "infeasible": float(self.record.infeasible)}
        # the solver's running totals (zeroed with the stats array by reset())
        s = self._stats
        cuts = float(s[predict.STAT_CUT_SOLVES])
        out.update(budget_cut_solves=cuts, budget_gap_max=float(s[predict.STAT_GAP_MAX]),
                   budget_gap_mean=float(s[predict.STAT_GAP_SUM]) / cuts if cuts else 0.0)
        if t.size:
            out.update(solve_p50_us=float(np.median(t)), solve_p99_us=float(np.percentile(t, 99)),
                       solve_max_us=float(t.max()),
                       nodes_mean=float(np.mean(self.record.nodes)),
                       euler_steps_mean=float(np.mean(self.record.steps)))
        return out


def make_dvmpc1(config: DvmpcConfig | None = None, mode_set: ModeSet = PAPER_THREE_MODES,
                model: PlantParams | None = None, ts: float = 1.0e-3) -> Dvmpc:
    """DVMPC1 with the Section 4 parameters (Np = 61)."""
    return Dvmpc(config or DVMPC1_DEFAULT, mode_set, model, ts, name="dvmpc1")


def make_dvmpc2(config: DvmpcConfig | None = None, mode_set: ModeSet = PAPER_THREE_MODES,
                model: PlantParams | None = None, ts: float = 1.0e-3) -> Dvmpc:
    """DVMPC2 with the Section 4 parameters (N_m = 4, N_delta = 32)."""
    return Dvmpc(config or DVMPC2_DEFAULT, mode_set, model, ts, name="dvmpc2")
