"""DVMPC1 (23)-(28) and DVMPC2 (29)-(38): discrete-valued model predictive control.

One class, :class:`Dvmpc`, covers both: DVMPC1 is one move (``n_moves = 1``) over
``Np = 61`` samples with cost (23) and exhaustive search; DVMPC2 is ``N_m = 4``
moves of ``N_delta = 32`` samples with cost (30)-(32), constraint (38) and the
sorted depth-first search. The prediction is Algorithm 1
(:func:`controller.search.euler_step`) on the plant core's physics with the
nominal mass (2.14 kg), started from the sensed position and pressures and the
backward-difference velocity ``(y[k] - y[k-1]) / Ts``.

Zero-order hold: a new mode is chosen every ``hold_samples`` samples
(``round(max(tau_open, tau_close) / Ts) = 4`` by default) and held in between.
The valve delays enter the prediction through the commands already sent
(:mod:`controller.search`).

Preview: with ``preview=True`` the cost uses the known future reference
``y_d(t_j)`` as (23) and (30) are written; with ``preview=False`` it uses
``y_d(t_k)`` over the whole horizon.

Infeasible (38): the unconstrained optimum is applied and the solve is counted
in ``stats()["infeasible"]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from plant_fmu.params import PlantParams

from . import kernels
from .clock import TS, check_ts
from .modes import ModeSet, ValveCommand, mode_set_of, parse_modes
from .plant import Measurement
from .references import Reference
from .schema import bounds, check_fields, one_of, rule
from .search import (
    BOX_STEP_WORK,
    STAT_BOX_STEPS,
    STAT_BUDGET_CUT,
    STAT_FEASIBLE,
    STAT_GAP,
    STAT_NODES,
    STAT_STEPS,
    SearchProblem,
    make_problem,
    new_stats,
)

SEARCHES = ("sdfs", "exhaustive")
LYAPUNOV_REFERENCES = ("time", "terminal")
#: What ``DvmpcConfig.bound`` accepts.
BOUNDS = ("auto", "tube", "speed", "hybrid")
#: ``bound = "hybrid"`` (and ``"auto"``): the work (Euler steps plus box steps, as the
#: budget counts them) after which a solve adds the children's reach tubes to the speed
#: profiles. The warm start takes 128 of it at the paper's horizon, so the easy solves
#: (most of them) never compute a tube and the hard ones get it early. Measured on
#: 15,000 recorded Section 4 grid solves per mode set (docs/controllers.md, "Tubes
#: late"), work mean / p99 per solve: three modes 833 / 1572 at 1 (tubes from the start,
#: none at the root), 690 / 1534 at 300, 634 / 1484 at 600, 654 / 1772 at 1000, against
#: 957 / 1700 with the tube from the root and 657 / 1965 with the speed profiles alone;
#: seven modes 1845 / 9523 at 300, 1780 / 9758 at 600, 1784 / 9970 at 1000, against
#: 2049 / 9505 from the root. 600 is the least mean work for both sets (the largest
#: seven-mode solve: 14,387 Euler steps, 14,351 from the root).
TUBE_AFTER_WORK = 600

#: Worst-case Euler steps of one solve (both searches); a configuration that could
#: need more is refused before the run. An Euler step of the search costs 30-50 ns
#: (SDFS) to 100-150 ns (exhaustive, which also evaluates the cost of every sequence)
#: on the 2-core development VM (``python benchmarks/solve_work.py``), so the bound
#: is a worst case of 30-150 ms per solve; a 4 s Section 4 run (1000 solves) then
#: takes at most a few minutes. The paper's DVMPC2 (N_m = 4, N_delta = 32, SDFS) needs 3,840,
#: the largest point of the tuning space (N_m = 6, N_delta = 64) 70,272 (tree and warm
#: start; :func:`worst_case_work`).
MAX_EULER_STEPS_PER_SOLVE = 1_000_000
#: N_m above this is refused outright (3^64 sequences is far beyond any budget).
MAX_MOVES = 64


#: Default step budget of one SDFS solve (``DvmpcConfig.budget_steps``; Euler steps, a
#: box step of the reach tube counting ``search.BOX_STEP_WORK``), sized for the 1 ms
#: sample: a unit of work costs about 30 ns in the grid's replayed solves
#: (``python benchmarks/bench_ctrl_dvmpc.py``) and 35-60 ns in the closed loops, whose
#: solves run with caches the plant or the bridge used in between; seven-mode solves
#: cut at 16,000 took at most 0.63-0.73 ms in compare's FMU runs (0.84-0.97 ms before
#: DVMPC7's warm start). Three-mode solves
#: never reach it on the Section 4 grid (at most 2,808 Euler steps). On the rig the
#: wall-clock ``deadline_us`` guards the sample as well (``[loop] solve_deadline_us``).
DEFAULT_BUDGET_STEPS = 16_000
#: The shortest wall-clock deadline of one solve (us) a config may set
#: (``DvmpcConfig.deadline_us``, the rig's ``[loop] solve_deadline_us``): below it no
#: solve gets past its first dive on the machines measured (the paper's DVMPC2 needs
#: 512 Euler steps for it, 15-25 us), so every solve would be cut.
MIN_DEADLINE_US = 10.0
#: Cost of one Euler step of the exhaustive search (ns) assumed when checking that it
#: fits a deadline it cannot honour (:func:`exhaustive_fits`): the slow end of the
#: 100-150 ns measured on the 2-core development VM (``bench_ctrl_dvmpc.py``: 948 us
#: for the 10,368 steps of the paper's DVMPC2 tree).
EXHAUSTIVE_NS_PER_STEP = 150.0


def first_incumbent_work(n_moves: int, n_delta: int, n_modes: int, tube: bool = False,
                         root: bool = True) -> int:
    """Work (Euler steps; a box step counts ``search.BOX_STEP_WORK``) an SDFS solve
    spends before it holds an incumbent, in the worst case: the warm-start sequence
    (``Nm N_delta``) and the first dive (``Nm M N_delta``); with the reach tube also
    the solve's tube (``Np`` box steps; ``root``: ``bound = "tube"``, not
    ``"hybrid"``) and a tube from every child of the dive above the leaves
    (``M (Nm - 1 - m) N_delta`` at depth m). A step budget below this cannot be
    honoured."""
    work = n_moves * n_delta + n_moves * n_modes * n_delta
    if tube:
        box = (n_moves * n_delta if root else 0) + sum(n_modes * (n_moves - 1 - m) * n_delta
                                                       for m in range(n_moves - 1))
        work += BOX_STEP_WORK * box
    return work


def worst_case_work(n_moves: int, n_delta: int, n_modes: int, search: str,
                    budget_steps: int | None = None) -> tuple[int, int]:
    """``(nodes, Euler steps)`` of one solve in the worst case (exact integers).

    SDFS without a budget: every node of the tree, ``M + M^2 + ... + M^Nm`` block
    predictions of N_delta steps each (what it visits when nothing is cut), plus the
    warm-start sequence. With a budget: at most ``budget_steps`` once the first incumbent is held
    (:func:`first_incumbent_work`; a larger figure is refused by :func:`check_work`).
    Exhaustive: ``M^Nm`` sequences, each predicted over the whole horizon
    ``Nm N_delta`` from scratch (no budget).
    """
    if search == "exhaustive":
        seqs = n_modes ** n_moves
        return seqs, seqs * n_moves * n_delta
    nodes = sum(n_modes ** i for i in range(1, n_moves + 1))
    steps = nodes * n_delta + n_moves * n_delta
    if budget_steps is not None:
        steps = min(steps, max(budget_steps, first_incumbent_work(n_moves, n_delta, n_modes)))
    return nodes, steps


def exhaustive_fits(conf: DvmpcConfig, deadline_us: float, where: str) -> None:
    """ValueError unless the exhaustive search of ``conf`` fits ``deadline_us`` in the
    worst case. It cannot stop early (no budget, no deadline), so on a rig its whole
    tree, at :data:`EXHAUSTIVE_NS_PER_STEP`, must fit the time a solve may take; the
    SDFS is guarded by its budget and deadline instead. ``where`` names the table."""
    if conf.search != "exhaustive":
        return
    m = conf.mode_set().n_modes
    seqs, steps = worst_case_work(conf.n_moves, conf.n_delta, m, "exhaustive")
    t_us = steps * EXHAUSTIVE_NS_PER_STEP * 1e-3
    if t_us > deadline_us:
        raise ValueError(
            f"{where}: search = 'exhaustive' with {m} modes, n_moves = {conf.n_moves}, "
            f"n_delta = {conf.n_delta}: {m}^{conf.n_moves} = {seqs} sequences x "
            f"{conf.n_moves * conf.n_delta} = {steps} Euler steps per solve, about "
            f"{t_us:.0f} us at {EXHAUSTIVE_NS_PER_STEP:.0f} ns per step; expected at most "
            f"the {deadline_us:g} us a solve may take on the rig. The exhaustive search "
            "cannot stop early: use search = 'sdfs' (exact, with a budget and a deadline), "
            "or lower n_moves or n_delta")


def check_stopping(search: str, budget_steps: int, deadline_us: float | None) -> None:
    """ValueError for a step budget or a deadline given to the exhaustive search, which
    enumerates every sequence and cannot stop early (they would be ignored). The budget
    is checked against its default, the value every config carries."""
    if search != "exhaustive":
        return
    if deadline_us is not None:
        raise ValueError(f"deadline_us = {deadline_us!r} us with search = 'exhaustive': the "
                         "exhaustive search cannot stop early; a deadline applies to "
                         "search = 'sdfs'")
    if budget_steps != DEFAULT_BUDGET_STEPS:
        raise ValueError(f"budget_steps = {budget_steps!r} with search = 'exhaustive': the "
                         "exhaustive search cannot stop early; a step budget applies to "
                         "search = 'sdfs'")


def check_work(n_moves: int, n_delta: int, n_modes: int, search: str,
               owner: str = "DvmpcConfig", budget_steps: int | None = None,
               tube: bool = False, root_tube: bool = True) -> None:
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
                    "Euler steps (and the warm start)")
        raise ValueError(
            f"{owner}: n_moves = {n_moves}, n_delta = {n_delta} ({search}, {m} modes): "
            f"{work} = {float(steps):.3g} Euler steps per solve in the worst case; expected "
            f"at most {MAX_EULER_STEPS_PER_SOLVE:.0e} (30-150 ms per solve at 30-150 ns per "
            "step, against 3840 for the paper's N_m = 4, N_delta = 32 and its 4 ms hold): "
            "lower n_moves or n_delta")
    if search == "sdfs" and budget_steps is not None:
        first = first_incumbent_work(n_moves, n_delta, m, tube, root_tube)
        if first > budget_steps:
            box = (first - first_incumbent_work(n_moves, n_delta, m)) // BOX_STEP_WORK
            tubes = (f" + {BOX_STEP_WORK} x {box} box steps of the reach tubes"
                     if tube else "")
            raise ValueError(
                f"{owner}: budget_steps = {budget_steps} Euler steps, but n_moves = "
                f"{n_moves}, n_delta = {n_delta} with {m} modes need {first} before the "
                f"search holds any answer ({n_moves} x {n_delta} for the warm start + "
                f"{n_moves} x {m} x {n_delta} for the first dive{tubes}): the solve cannot "
                "fit its budget (the 1 ms sample by default); lower n_moves or n_delta, or "
                "raise budget_steps")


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
        Work one SDFS solve may spend, in Euler steps of the predictor (a box step of the
        reach tube counts as ``search.BOX_STEP_WORK`` of them);
        when the next expansion would pass it the solve returns its best incumbent and
        is counted in ``stats()["budget_cut_solves"]`` with its proven optimality gap.
        The default, :data:`DEFAULT_BUDGET_STEPS`, is meant for the 1 ms sample (see there). The
        exhaustive search ignores it.
    lyapunov_reference : {"time", "terminal"}
        Reference of V in (38). ``"time"`` (as written): ``V(t)`` uses ``y_d(t)``, so
        ``V(t_k)`` uses ``y_d(t_k)`` and ``V(t_k + Np Ts)`` uses ``y_d(t_k + Np Ts)``.
        ``"terminal"``: both use ``y_d(t_k + Np Ts)`` (V measures the distance to the
        reference at the end of the horizon; with preview this removes the
        infeasibility in the Np samples before a reference step).
    warm_start : bool
        Seed the SDFS with the previous optimum as a first incumbent (exactness is
        kept). On by default: on the Section 4 grid's solves it cuts the work of three
        modes by a sixth and of seven by a third, and makes both faster
        (docs/controllers.md, "Warm start").
    modes : str or tuple of rows
        The mode set searched over: a name of :data:`controller.modes.MODE_SETS`
        (``"paper-3"``, eq. (1), the default; ``"seven"``, DVMPC7's) or rows of valve
        states ``(v1, v2, v3, v4)`` of 0/1 (:func:`controller.modes.parse_modes`).
    deadline_us : float or None
        Wall-clock time one SDFS solve may take (us; None, the default: no deadline, so
        a run depends only on its inputs). Past it the solve returns its best
        incumbent, counted with the budget cuts. ``pneumatic-hil run`` sets it from the
        rig's ``[loop] solve_deadline_us`` when the controller's table does not.
    bound : {"auto", "tube", "speed", "hybrid"}
        The SDFS's lower bounds on the rest of the horizon and its proof that no leaf
        below a node satisfies (38): ``"tube"``, the reach tube of
        :mod:`controller.search.bounds` (boxes on position, speed and both pressures) from the
        root; ``"speed"``, the speed profiles alone; ``"hybrid"``, the speed profiles
        first and the children's tubes once the solve's work passes
        :data:`TUBE_AFTER_WORK`; ``"auto"`` (default): hybrid, for any mode set (the
        least work per solve, mean and tail, on the Section 4 grid for three modes and
        seven). The optimum is the same either way; only the work differs
        (docs/controllers.md has the measurements).

    Every field is checked by its declaration (type, range or choices in its metadata,
    :mod:`controller.schema`); the message names the field and the value.
    """

    n_moves: int = field(default=4, metadata=bounds(
        1, MAX_MOVES, unit="moves", why=f"the search grows as M^n_moves over M >= 2 modes: "
                                        f"at least 2^{MAX_MOVES} = {2.0 ** MAX_MOVES:.1e} "
                                        "leaves"))
    n_delta: int = field(default=32, metadata=bounds(1, unit="samples"))
    lambda1: float = field(default=0.0269, metadata=bounds(0.0, unit="mm/s"))
    lambda2: float = field(default=2.50, metadata=bounds(0.0, unit="mm^2 s"))
    constrained: bool = True
    v_threshold_mm2: float = field(default=93.3, metadata=bounds(0.0, strict_lo=True,
                                                                 unit="mm^2"))
    d_s2: float = field(default=1.94e-5, metadata=bounds(0.0, strict_lo=True, unit="s^2"))
    preview: bool = True
    search: str = field(default="sdfs", metadata=one_of(*SEARCHES))
    hold_samples: int | None = field(default=None, metadata=bounds(1, unit="samples"))
    nominal_mass: float = field(default=2.14, metadata=bounds(0.0, strict_lo=True, unit="kg"))
    warm_start: bool = True
    lyapunov_reference: str = field(default="time", metadata=one_of(*LYAPUNOV_REFERENCES))
    modes: object = field(default="paper-3", metadata=rule(parse_modes))
    budget_steps: int = field(default=DEFAULT_BUDGET_STEPS, metadata=bounds(
        1, MAX_EULER_STEPS_PER_SOLVE, unit="Euler steps",
        why="the step budget of one solve, meant for the 1 ms sample"))
    bound: str = field(default="auto", metadata=one_of(*BOUNDS))
    deadline_us: float | None = field(default=None, metadata=bounds(
        MIN_DEADLINE_US, 1.0e6, unit="us",
        why=f"the wall-clock deadline of one solve; below {MIN_DEADLINE_US:g} us no solve "
            "gets past its first dive"))

    def __post_init__(self) -> None:
        # every field by its declaration (type, range, choices, the modes rule) ...
        check_fields(self, "DvmpcConfig")
        # ... and the one check that relates several fields: the search's worst case
        # over this config's own mode set, so a file is refused before any run starts
        check_work(self.n_moves, self.n_delta, self.mode_set().n_modes, self.search,
                   budget_steps=self.budget_steps, tube=self.uses_tube(),
                   root_tube=self.tube_after() == 0)
        check_stopping(self.search, self.budget_steps, self.deadline_us)

    def uses_tube(self) -> bool:
        """Whether the SDFS may bound with the reach tube (every ``bound`` but
        ``"speed"``; when it starts: :meth:`tube_after`)."""
        return self.bound != "speed"

    def tube_after(self) -> int:
        """The work after which the SDFS adds the reach tubes
        (``search.SearchProblem.tube_after``): 0 for ``bound = "tube"`` (from the root),
        :data:`TUBE_AFTER_WORK` for ``"hybrid"`` and ``"auto"``; unused with
        ``"speed"``."""
        return TUBE_AFTER_WORK if self.bound in ("auto", "hybrid") else 0

    def mode_set(self) -> ModeSet:
        """The :class:`~controller.modes.ModeSet` the ``modes`` field names or gives."""
        return mode_set_of(self.modes)  # type: ignore[arg-type]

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
#: DVMPC2's Section 4 parameters over the seven modes (the paper's closing extension).
DVMPC7_DEFAULT = DvmpcConfig(modes="seven")


@dataclass
class SolveRecord:
    """Per-run solve statistics: one entry per solve.

    Each solve's whole stats vector (:func:`controller.search.new_stats`, read by
    ``search.STAT_*``) is kept, so a counter the search adds is recorded too; ``blocks``
    holds them as ``(k, N_STATS)`` arrays (one row per solve from :meth:`append`, a
    whole run's from :meth:`extend`).
    """

    times_ns: list[int] = field(default_factory=list)
    blocks: list[np.ndarray] = field(default_factory=list)
    infeasible_times: list[float] = field(default_factory=list)

    def append(self, time_ns: int, stats: np.ndarray, t: float, feasible: bool) -> None:
        """Record one solve at ``t`` (s) that took ``time_ns``."""
        self.times_ns.append(int(time_ns))
        self.blocks.append(stats[None, :].copy())
        if not feasible:
            self.infeasible_times.append(float(t))

    def extend(self, times_ns: np.ndarray, stats: np.ndarray, t: np.ndarray) -> None:
        """Record solves at times ``t`` (s) with durations ``times_ns`` and stats rows."""
        self.times_ns.extend(np.asarray(times_ns).tolist())
        self.blocks.append(np.array(stats, copy=True))
        infeasible = stats[:, STAT_FEASIBLE] == 0
        self.infeasible_times.extend(np.asarray(t, dtype=float)[infeasible].tolist())

    def stats_array(self) -> np.ndarray:
        """``(n_solves, N_STATS)``: the stats vector of every solve."""
        if not self.blocks:
            empty = new_stats()
            return np.zeros((0, empty.size), dtype=empty.dtype)
        return np.concatenate(self.blocks)

    @property
    def nodes(self) -> list[int]:
        """Nodes expanded per solve."""
        return self.stats_array()[:, STAT_NODES].tolist()

    @property
    def steps(self) -> list[int]:
        """Euler steps per solve."""
        return self.stats_array()[:, STAT_STEPS].tolist()

    @property
    def infeasible(self) -> int:
        """Number of solves in which no sequence satisfied (38)."""
        return len(self.infeasible_times)


def solve_stats(times_ns: np.ndarray, rows: np.ndarray, infeasible: int) -> dict[str, float]:
    """``Dvmpc.stats()`` from the solve times (ns) and the ``(n_solves, N_STATS)`` stats
    of a run (times in us)."""
    t = np.asarray(times_ns, dtype=float) / 1e3
    out = {"solves": float(t.size), "infeasible": float(infeasible)}
    if t.size:
        out.update(solve_p50_us=float(np.median(t)), solve_p99_us=float(np.percentile(t, 99)),
                   solve_max_us=float(t.max()),
                   nodes_mean=float(np.mean(rows[:, STAT_NODES])),
                   euler_steps_mean=float(np.mean(rows[:, STAT_STEPS])),
                   box_steps_mean=float(np.mean(rows[:, STAT_BOX_STEPS])))
    # solves the step budget cut short, with their proven optimality gaps
    cut = rows[:, STAT_BUDGET_CUT] != 0 if t.size else np.zeros(0, dtype=bool)
    gaps = rows[cut, STAT_GAP] if t.size else np.zeros(0)
    out.update(budget_cut_solves=float(cut.sum()),
               budget_gap_max=float(gaps.max()) if gaps.size else 0.0,
               budget_gap_mean=float(gaps.mean()) if gaps.size else 0.0)
    return out


class Dvmpc:
    """DVMPC1 / DVMPC2 controller, a wrapper of :mod:`controller.kernels`'
    ``dvmpc_prepare`` / ``dvmpc_solve`` / ``dvmpc_finish``.

    Parameters
    ----------
    config : DvmpcConfig
        Horizon, weights, constraint and search.
    mode_set : ModeSet, optional
        Modes searched over (any number of rows); default: ``config.modes``.
    model : PlantParams, optional
        Prediction model; Table 1 with ``config.nominal_mass`` by default.
    ts : float
        Sampling period (s).
    name : str
        Label (``"dvmpc1"``, ``"dvmpc2"`` or ``"dvmpc7"``).
    """

    def __init__(self, config: DvmpcConfig | None = None,
                 mode_set: ModeSet | None = None, model: PlantParams | None = None,
                 ts: float = TS, name: str = "dvmpc2") -> None:
        self.config = config if config is not None else DvmpcConfig()
        if mode_set is None:
            mode_set = self.config.mode_set()
        self.mode_set = mode_set
        self.name = name
        self.ts = check_ts("Dvmpc", ts)
        base = model if model is not None else PlantParams()
        tube = self.config.uses_tube()
        check_work(self.config.n_moves, self.config.n_delta, len(mode_set.table()),
                   self.config.search, owner=f"Dvmpc({name})",
                   budget_steps=self.config.budget_steps, tube=tube,
                   root_tube=self.config.tube_after() == 0)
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
        self._problem = make_problem(
            modes=self.modes, switches=self.switches, n_moves=c.n_moves, n_delta=c.n_delta,
            n_open=self.n_open, n_close=self.n_close, lambda1=c.lambda1, lambda2=c.lambda2,
            constrained=c.constrained, v_threshold_mm2=c.v_threshold_mm2, d_s2=c.d_s2,
            prm=self.prm, ts=self.ts, budget_steps=c.budget_steps, tube=tube,
            deadline_us=c.deadline_us, tube_after=c.tube_after())
        self.pi = np.zeros(kernels.N_DV_PI, dtype=np.int64)
        self.pi[kernels.DV_HOLD] = self.hold
        self.pi[kernels.DV_PREVIEW] = int(c.preview)
        self.pi[kernels.DV_TERMINAL] = int(c.lyapunov_reference == "terminal")
        self.pi[kernels.DV_WARM] = int(c.warm_start)
        self.pi[kernels.DV_SDFS] = int(c.search == "sdfs")
        self._commands = [mode_set.command(m) for m in range(1, mode_set.n_modes + 1)]
        self._load_kernels()
        self.reset()

    def _load_kernels(self) -> None:
        """Load (or compile) the compiled code :meth:`step` calls, by one sample that
        solves from rest at mid-stroke and atmospheric pressure, so that the first sample
        of a run (on the rig: of its 1 kHz loop) costs what a sample costs. The state is
        reset afterwards."""
        self.reset()
        st = self.state
        mid = 0.5 * self.model.cylinder.stroke
        p_atm = self.model.supply.p_atm
        np_ = self.config.horizon
        kernels.dvmpc_prepare(self._problem, self.pi, st, mid, p_atm, p_atm, 0.0,
                              np.full(np_ + 1, mid), np.zeros(np_ + 1), 0)
        self.solve(st.x0, st.yd, st.vd, self.mode)
        kernels.dvmpc_finish(self._problem, st, self.mode)

    @property
    def problem(self) -> SearchProblem:
        """The search problem (fixed between solves)."""
        return self._problem

    def reset(self) -> None:
        """Forget the sent commands, the hold and the statistics."""
        first = self.mode_set.mode_of((0, 0, 0, 0)) or self.mode_set.hold
        self.state = kernels.new_dvmpc_state(self._h, self.config.n_moves,
                                             self.config.horizon, first, self._problem)
        self.record = SolveRecord()

    # the state as attributes (views of the kernel's arrays)
    @property
    def mode(self) -> int:
        """1-based mode of the last command."""
        return int(self.state.i[kernels.DV_MODE])

    @property
    def solved(self) -> bool:
        """True if the last ``step`` ran an optimisation."""
        return bool(self.state.i[kernels.DV_SOLVED])

    @property
    def cost(self) -> float:
        """Optimal cost of the last solve."""
        return float(self.state.f[kernels.DV_COST])

    @property
    def feasible(self) -> bool:
        """Whether (38) was satisfiable in the last solve."""
        return bool(self.state.i[kernels.DV_FEASIBLE])

    def solve(self, x0: np.ndarray, yd: np.ndarray, vd: np.ndarray,
              prev_mode: int) -> tuple[int, float, bool]:
        """One optimisation from state ``x0 = [y, ydot, pa, pb]`` (SI units).

        ``yd``/``vd`` hold y_d(t_j) (m) and dy_d/dt (m/s) for ``j = 0..Np``;
        ``prev_mode`` is the 1-based mode in force (0 if none). Returns the 1-based
        mode to apply, the optimal cost and whether (38) was satisfiable.
        """
        st = self.state
        if x0 is not st.x0:
            st.x0[:] = x0
        if yd is not st.yd:
            st.yd[:] = yd
        if vd is not st.vd:
            st.vd[:] = vd
        mode = kernels.dvmpc_solve(self._problem, self.pi, st, prev_mode)
        return int(mode), self.cost, self.feasible

    def step(self, measurement: Measurement, reference: Reference) -> ValveCommand:
        """Every ``hold`` samples solve (24)/(33); otherwise hold the mode."""
        st = self.state
        mode = self.mode
        t = measurement.t
        if kernels.dvmpc_prepare(self._problem, self.pi, st, measurement.y, measurement.pa,
                                 measurement.pb, t, reference.pos, reference.vel,
                                 reference.index(t)):
            mode, _, feasible = self.solve(st.x0, st.yd, st.vd, mode)
            self.record.append(int(st.i[kernels.DV_SOLVE_NS]), st.stats, t, feasible)
        kernels.dvmpc_finish(self._problem, st, mode)
        return self._commands[mode - 1]

    def stats(self) -> dict[str, float]:
        """Solve counts and time figures so far (times in us)."""
        return solve_stats(np.asarray(self.record.times_ns), self.record.stats_array(),
                           self.record.infeasible)


def make_dvmpc1(config: DvmpcConfig | None = None, mode_set: ModeSet | None = None,
                model: PlantParams | None = None, ts: float = TS) -> Dvmpc:
    """DVMPC1 with the Section 4 parameters (Np = 61); modes: ``config.modes``."""
    return Dvmpc(config or DVMPC1_DEFAULT, mode_set, model, ts, name="dvmpc1")


def make_dvmpc2(config: DvmpcConfig | None = None, mode_set: ModeSet | None = None,
                model: PlantParams | None = None, ts: float = TS) -> Dvmpc:
    """DVMPC2 with the Section 4 parameters (N_m = 4, N_delta = 32); modes:
    ``config.modes`` (the paper's three by default) unless ``mode_set`` is given."""
    return Dvmpc(config or DVMPC2_DEFAULT, mode_set, model, ts, name="dvmpc2")


def make_dvmpc7(config: DvmpcConfig | None = None, mode_set: ModeSet | None = None,
                model: PlantParams | None = None, ts: float = TS) -> Dvmpc:
    """DVMPC7: DVMPC2's formulation (move blocking, (30)-(31), (38)) over the seven
    modes (:data:`controller.modes.SEVEN_MODES`, the default ``config.modes`` of
    :data:`DVMPC7_DEFAULT`), the Section 4 parameters otherwise."""
    return Dvmpc(config or DVMPC7_DEFAULT, mode_set, model, ts, name="dvmpc7")
