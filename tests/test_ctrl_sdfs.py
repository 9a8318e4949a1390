"""The sorted depth-first search returns exactly the exhaustive optimum."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from controller import search
from controller.dvmpc import first_incumbent_work
from controller.modes import PAPER_THREE_MODES, SEVEN_MODES, ModeSet
from plant_fmu.params import PlantParams

PRM = PlantParams().vector()
TS = 1.0e-3


def _random_problem(rng: np.random.Generator, ms: ModeSet, nm: int,
                    nd: int) -> tuple[search.SearchProblem, search.SearchStart]:
    np_ = nm * nd
    y0 = rng.uniform(0.02, 0.58)
    v0 = 0.0 if rng.random() < 0.2 else rng.uniform(-0.8, 0.8)
    x0 = np.array([y0, v0, rng.uniform(1.0e5, 6.0e5), rng.uniform(1.0e5, 6.0e5)])
    target = np.clip(y0 + rng.uniform(-0.2, 0.2), 0.0, 0.6)
    kind = rng.integers(0, 3)
    if kind == 0:  # constant reference
        yd = np.full(np_ + 1, target)
    elif kind == 1:  # a step inside the horizon (preview)
        yd = np.full(np_ + 1, y0 + rng.uniform(-0.005, 0.005))
        yd[rng.integers(1, np_):] = target
    else:  # ramp
        yd = np.linspace(y0, target, np_ + 1)
    vd = np.gradient(yd, TS) if kind == 2 else np.zeros(np_ + 1)
    past = ms.table()[rng.integers(0, ms.n_modes, 4)]
    prev_mode = int(rng.integers(-1, ms.n_modes))
    problem = search.make_problem(
        modes=ms.table(), switches=ms.switch_matrix(), n_moves=nm, n_delta=nd, n_open=4,
        n_close=1, lambda1=float(rng.choice([0.0, 0.0269, rng.uniform(0, 1)])),
        lambda2=float(rng.choice([0.0, 2.5, rng.uniform(0, 50)])),
        constrained=bool(rng.random() < 0.8), v_threshold_mm2=float(10 ** rng.uniform(-1, 3)),
        d_s2=1.94e-5, prm=PRM, ts=TS)
    start = search.SearchStart(x0=x0, past=past, prev_mode=prev_mode, yd=yd, vd=vd)
    return problem, start


def _solve(fn, problem: search.SearchProblem,
           start: search.SearchStart) -> tuple[float, np.ndarray, np.ndarray]:
    seq = np.full(problem.n_moves, -1, dtype=np.int64)
    stats = search.new_stats()
    cost = fn(problem, start, seq, stats)
    return cost, seq, stats


def _same_as_exhaustive(p: search.SearchProblem, st: search.SearchStart) -> np.ndarray:
    """Assert the un-budgeted SDFS returns the exhaustive optimum; its stats."""
    c_s, seq_s, st_s = _solve(search.sdfs_solve, p, st)
    c_e, _seq_e, st_e = _solve(search.exhaustive_solve, p, st)
    assert st_s[search.STAT_FEASIBLE] == st_e[search.STAT_FEASIBLE], "feasibility differs"
    assert st_s[search.STAT_BUDGET_CUT] == 0
    assert c_s == pytest.approx(c_e, rel=1e-10, abs=1e-9)
    c_check, vn, v0 = search.sequence_cost(p, st, seq_s)
    assert c_check == pytest.approx(c_e, rel=1e-10, abs=1e-9)
    if st_s[search.STAT_FEASIBLE] and p.constrained:
        assert vn < v0 or vn < p.v_threshold_mm2
    return st_s


BOUNDS = ["tube", "hybrid", "speed"]


def _bound(rng: np.random.Generator, bound: str) -> dict[str, object]:
    """The SearchProblem fields of ``DvmpcConfig.bound``: the reach tube from the root,
    the speed profiles alone, or both, the tubes starting at a random point of the
    search (from before the warm start's end to after most solves have finished)."""
    if bound == "hybrid":
        return {"tube": True, "tube_after": int(rng.choice([1, 40, 150, 300, 700, 2000]))}
    return {"tube": bound == "tube", "tube_after": 0}


def _check_many(ms: ModeSet, nm: int, nd: int, n: int, seed: int,
                bound: str = "tube") -> dict[str, float]:
    rng = np.random.default_rng(seed)
    nodes = steps = feasible = infeasible = 0
    for _ in range(n):
        p, st = _random_problem(rng, ms, nm, nd)
        p = p._replace(**_bound(rng, bound))
        infeasible += int(p.constrained and not _same_as_exhaustive(p, st)[
            search.STAT_FEASIBLE])
        c_s, seq_s, st_s = _solve(search.sdfs_solve, p, st)
        c_e, _seq_e, st_e = _solve(search.exhaustive_solve, p, st)
        assert st_s[search.STAT_FEASIBLE] == st_e[search.STAT_FEASIBLE], "feasibility differs"
        assert c_s == pytest.approx(c_e, rel=1e-10, abs=1e-9)
        # the sequence the SDFS returns really has that cost (and is feasible if flagged)
        c_check, vn, v0 = search.sequence_cost(p, st, seq_s)
        assert c_check == pytest.approx(c_e, rel=1e-10, abs=1e-9)
        if st_s[search.STAT_FEASIBLE] and p.constrained:
            assert vn < v0 or vn < p.v_threshold_mm2
        nodes += st_s[0]
        steps += st_s[1]
        feasible += st_s[2]
    return {"nodes": nodes / n, "steps": steps / n, "feasible": feasible / n,
            "infeasible": infeasible}


@pytest.mark.parametrize("bound", BOUNDS)
def test_sdfs_equals_exhaustive_paper_modes(bound: str) -> None:
    nm, nd = 4, 32
    r = _check_many(PAPER_THREE_MODES, nm, nd, 1000, seed=2024, bound=bound)
    tree_nodes = sum(3 ** m for m in range(1, nm + 1))  # 120: exhaustive with shared prefixes
    print(f"\nSDFS over 1000 random states (Nm=4, N_delta=32): {r['nodes']:.1f} nodes of "
          f"{tree_nodes}, {r['steps']:.0f} Euler steps vs {tree_nodes * nd} (shared prefixes) "
          f"and {3 ** nm * nm * nd} (from scratch); feasible {100 * r['feasible']:.0f}%")
    # both branches of (38) were exercised, and the search saved work on average
    assert 0.05 < r["feasible"] < 0.999
    assert r["steps"] < tree_nodes * nd


@pytest.mark.parametrize("bound", BOUNDS)
def test_sdfs_equals_exhaustive_seven_modes(bound: str) -> None:
    r = _check_many(SEVEN_MODES, 3, 12, 1000, seed=11, bound=bound)
    assert r["nodes"] <= sum(7 ** m for m in range(1, 4))
    # feasible and infeasible (38) both exercised
    assert 0 < r["feasible"] < 1 and r["infeasible"] > 0


@pytest.mark.parametrize("bound", BOUNDS)
def test_sdfs_equals_exhaustive_with_other_delays_and_warm_starts(bound: str) -> None:
    """Valve delays from none to longer than a block (the children's shared prefixes
    while the delays last), short blocks, and a random warm-start sequence: still the
    exhaustive optimum."""
    rng = np.random.default_rng(99)
    ms = SEVEN_MODES
    for _ in range(300):
        nd = int(rng.choice([1, 2, 3, 8]))
        p, st = _random_problem(rng, ms, 3, nd)
        n_open = int(rng.choice([0, 1, 2, 5]))
        n_close = int(rng.choice([0, 1, 3]))
        h = max(n_open, n_close, 1)
        past = ms.table()[rng.integers(0, ms.n_modes, h)]
        p = p._replace(n_open=n_open, n_close=n_close, **_bound(rng, bound))
        st = st._replace(past=past)
        c_e, _seq_e, st_e = _solve(search.exhaustive_solve, p, st)
        seq = rng.integers(0, ms.n_modes, 3).astype(np.int64)
        stats = search.new_stats()
        c_s = search.sdfs_solve(p, st, seq, stats)
        assert stats[search.STAT_FEASIBLE] == st_e[search.STAT_FEASIBLE]
        assert c_s == pytest.approx(c_e, rel=1e-10, abs=1e-9), (nd, n_open, n_close)
        assert search.sequence_cost(p, st, seq)[0] == pytest.approx(c_e, rel=1e-10, abs=1e-9)


def _bench():
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_ctrl_dvmpc.py"
    spec = importlib.util.spec_from_file_location("bench_ctrl_dvmpc", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
@pytest.mark.parametrize("ms", [PAPER_THREE_MODES, SEVEN_MODES], ids=["three", "seven"])
def test_sdfs_equals_exhaustive_on_every_grid_solve(ms: ModeSet) -> None:
    """Every solve of DVMPC2's Section 4 grid cells (three masses, testbed sensors, noise
    seed 0), replayed without a budget: the exhaustive optimum, (38) both ways."""
    ctl, starts = _bench().grid_problems(ms, seeds=1)
    assert len(starts) == 3 * 1000
    p = ctl._problem._replace(budget_steps=search.NO_BUDGET)
    counts = {0: 0, 1: 0}
    for st in starts:
        counts[int(_same_as_exhaustive(p, st)[search.STAT_FEASIBLE])] += 1
    assert counts[0] > 0 and counts[1] > 0, counts


@pytest.mark.parametrize("bound", BOUNDS)
def test_budget_cut_returns_an_incumbent_with_a_proven_gap(bound: str) -> None:
    """A budgeted solve spends at most its budget; its answer is a real sequence whose
    cost is at least the exact optimum, and cost - gap is a lower bound on it."""
    rng = np.random.default_rng(5)
    cuts = 0
    stats = search.new_stats()
    for _ in range(300):
        p, st = _random_problem(rng, SEVEN_MODES, 3, 12)
        p = p._replace(**_bound(rng, bound))
        c_e, _, st_e = _solve(search.exhaustive_solve, p, st)
        # the first dive, with its reach tubes (no warm start given here)
        first = first_incumbent_work(3, 12, 7, tube=p.tube, root=p.tube_after == 0)
        budget = int(rng.integers(first, 3000))
        pb = p._replace(budget_steps=budget)
        seq = np.full(3, -1, dtype=np.int64)
        c = search.sdfs_solve(pb, st, seq, stats)
        # the budget holds all the work: Euler steps and the tubes' box steps
        assert (stats[search.STAT_STEPS]
                + search.BOX_STEP_WORK * stats[search.STAT_BOX_STEPS]) <= budget
        c_check, _vn, _ = search.sequence_cost(pb, st, seq)
        assert c_check == pytest.approx(c, rel=1e-10, abs=1e-9)
        if not stats[search.STAT_BUDGET_CUT]:
            assert c == pytest.approx(c_e, rel=1e-10, abs=1e-9)
            assert stats[search.STAT_GAP] == 0
            continue
        cuts += 1
        gap = stats[search.STAT_GAP]
        assert gap >= 0
        if stats[search.STAT_FEASIBLE]:  # a feasible answer: against the constrained optimum
            assert st_e[search.STAT_FEASIBLE] == 1
            assert c >= c_e - 1e-9 and c - gap <= c_e + 1e-9
        else:  # no feasible leaf found: against the optimum of all sequences
            unc = p._replace(constrained=False)
            c_u, _, _ = _solve(search.exhaustive_solve, unc, st)
            assert c >= c_u - 1e-9 and c - gap <= c_u + 1e-9
    assert cuts > 20


def test_sdfs_prunes_without_losing_the_optimum_at_rest() -> None:
    # at rest on the target the hold mode is optimal and almost everything is cut
    p, _ = _random_problem(np.random.default_rng(0), PAPER_THREE_MODES, 4, 32)
    p = p._replace(lambda1=0.0269, lambda2=2.5, constrained=True, v_threshold_mm2=93.3)
    st = search.SearchStart(x0=np.array([0.3, 0.0, 2.0e5, 2.0e5]), past=np.zeros((4, 4)),
                             prev_mode=2, yd=np.full(129, 0.3), vd=np.zeros(129))
    c, seq, stats = _solve(search.sdfs_solve, p, st)
    assert list(seq) == [2, 2, 2, 2]
    assert c == 0.0
    assert stats[search.STAT_STEPS] < 3840 // 4


def test_problem_fields_are_named_and_checked() -> None:
    ms = PAPER_THREE_MODES
    kw = dict(modes=ms.table(), switches=ms.switch_matrix(), n_moves=4, n_delta=32, n_open=4,
              n_close=1, lambda1=0.0269, lambda2=2.5, constrained=True, v_threshold_mm2=93.3,
              d_s2=1.94e-5, prm=PRM, ts=TS)
    search.make_problem(**kw)
    with pytest.raises(TypeError):  # keywords only: no order to get wrong
        search.make_problem(*kw.values())
    # a value in the wrong field is refused, naming the field
    for field, bad in (("switches", ms.table()), ("modes", ms.switch_matrix()),
                       ("prm", PRM[:-1]), ("n_moves", 4.0), ("n_delta", 0),
                       ("constrained", 93.3), ("v_threshold_mm2", True), ("ts", 0.0),
                       ("budget_steps", 0), ("budget_steps", -5), ("budget_steps", 1.5)):
        with pytest.raises(ValueError, match=f"SearchProblem.{field}"):
            search.make_problem(**{**kw, field: bad})


@pytest.mark.parametrize("bad", [0, -1, 2.5, True, 10**9])
def test_a_bad_budget_is_refused_naming_the_key(bad: object) -> None:
    from controller.dvmpc import DvmpcConfig

    with pytest.raises(ValueError, match=f"budget_steps = {bad!r}"):
        DvmpcConfig(budget_steps=bad)


def test_a_horizon_the_budget_cannot_hold_is_refused_with_the_figure() -> None:
    from controller.dvmpc import DvmpcConfig, make_dvmpc2

    # 7 modes, N_m = 4, N_delta = 32: 4 x 32 + 4 x 7 x 32 = 1024 Euler steps before any
    # answer, and with the reach tube from the root (bound "tube") 128 + 7 x (96 + 64 +
    # 32) = 1472 box steps, each counted as BOX_STEP_WORK Euler steps; "auto" (hybrid)
    # has no tube of the solve's own: 7 x (96 + 64 + 32) = 1344
    for bound, box in (("tube", 1472), ("auto", 1344), ("hybrid", 1344)):
        need = 1024 + search.BOX_STEP_WORK * box
        with pytest.raises(ValueError, match=f"budget_steps = {need - 1} .* need {need}"):
            make_dvmpc2(DvmpcConfig(budget_steps=need - 1, bound=bound), SEVEN_MODES)
        make_dvmpc2(DvmpcConfig(budget_steps=need, bound=bound), SEVEN_MODES)
    with pytest.raises(ValueError, match="budget_steps = 1000 .* need 1024"):
        make_dvmpc2(DvmpcConfig(budget_steps=1000, bound="speed"), SEVEN_MODES)
    make_dvmpc2(DvmpcConfig(budget_steps=1024, bound="speed"), SEVEN_MODES)
    make_dvmpc2(DvmpcConfig(budget_steps=512, bound="speed"))  # three modes: 128 + 384
    # three modes, bound "auto" (hybrid): no tube of the solve's own, but the dive's
    # children may get theirs: 512 + 3 x (96 + 64 + 32) = 1088
    hybrid = 512 + search.BOX_STEP_WORK * 576
    with pytest.raises(ValueError, match=f"budget_steps = {hybrid - 1} .* need {hybrid}"):
        make_dvmpc2(DvmpcConfig(budget_steps=hybrid - 1))
    make_dvmpc2(DvmpcConfig(budget_steps=hybrid))


# --- the search's arrays, built once (SearchWork) -----------------------------------

def test_a_search_work_reused_gives_each_solve_its_own_answer() -> None:
    """sdfs_solve_in solves in the arrays of one new_work, over and over: each answer,
    sequence and count equals a solve in fresh arrays, whatever the solves before left
    there (problems of the same sizes cycle through the three bounds: the speed
    profiles' rest-of-horizon rows must read zero, also after a hybrid solve wrote some
    once its tubes started)."""
    rng = np.random.default_rng(3)
    p, st = _random_problem(rng, SEVEN_MODES, 3, 12)
    work = search.new_work(p, st.past.shape[0])
    for k in range(80):
        q, s = _random_problem(rng, SEVEN_MODES, 3, 12)
        q = q._replace(**_bound(rng, BOUNDS[k % 3]))
        warm = rng.integers(-1, 7, 3).astype(np.int64)
        seq_in, seq_new = warm.copy(), warm.copy()
        st_in, st_new = search.new_stats(), search.new_stats()
        c_in = search.sdfs_solve_in(q, s, seq_in, st_in, work)
        c_new = search.sdfs_solve(q, s, seq_new, st_new)
        assert c_in == c_new and list(seq_in) == list(seq_new) and list(st_in) == list(st_new)


def test_a_search_work_serves_only_the_problem_it_was_built_for() -> None:
    """Arrays built for other sizes (horizon, modes, commands sent) are refused with a
    clear error, not overrun."""
    p, st = _random_problem(np.random.default_rng(3), SEVEN_MODES, 3, 12)
    work = search.new_work(p, st.past.shape[0])
    for other, start in ((p._replace(n_moves=4, n_delta=9), st),
                         (p._replace(modes=PAPER_THREE_MODES.table(),
                                     switches=PAPER_THREE_MODES.switch_matrix()), st),
                         (p._replace(n_open=2), st),
                         (p, st._replace(past=np.zeros((6, 4))))):
        with pytest.raises(ValueError, match="SearchWork was built for another problem"):
            search.sdfs_solve_in(other, start, np.full(other.n_moves, -1, dtype=np.int64),
                                  search.new_stats(), work)


@pytest.mark.parametrize("field, dtype", [("f", np.float32), ("f", np.int64), ("i", np.float64),
                                          ("b", np.int64), ("dims", np.float64)])
def test_a_search_work_of_other_types_is_refused_not_run(field: str, dtype: type) -> None:
    """A SearchWork built by hand with buffers of other types (a float32 buffer would run
    the search in single precision and return another optimum) is refused, naming the
    buffer, before anything runs."""
    from numba.core.errors import TypingError

    p, st = _random_problem(np.random.default_rng(5), PAPER_THREE_MODES, 2, 8)
    work = search.new_work(p, st.past.shape[0])
    bad = work._replace(**{field: getattr(work, field).astype(dtype)})
    with pytest.raises(TypingError, match=f"SearchWork.{field} is array"):
        search.sdfs_solve_in(p, st, np.full(2, -1, dtype=np.int64), search.new_stats(), bad)
