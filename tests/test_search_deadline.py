"""The SDFS's wall-clock deadline (``deadline_us``) and how the rig sets it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller import search
from controller.config import ExperimentConfig
from controller.dvmpc import DvmpcConfig
from controller.modes import SEVEN_MODES
from hil.cli import rig_controller
from hil.config import RigConfigError, config_from_dict
from plant_fmu.params import PlantParams

PRM = PlantParams().vector()


def _hard_problem(**kw: object) -> tuple[search.SearchProblem, search.SearchStart]:
    """Seven modes, the paper's horizon, at rest before a 200 mm step at the horizon's
    end: one of the grid's slowest solves (no leaf satisfies (38))."""
    ms = SEVEN_MODES
    prob = search.make_problem(modes=ms.table(), switches=ms.switch_matrix(), n_moves=4,
                                n_delta=32, n_open=4, n_close=1, lambda1=0.0269, lambda2=2.5,
                                constrained=True, v_threshold_mm2=93.3, d_s2=1.94e-5, prm=PRM,
                                ts=1.0e-3, **kw)
    yd = np.full(129, 0.4)
    yd[-1] = 0.2
    start = search.SearchStart(x0=np.array([0.4014, 0.0, 1.87e5, 2.02e5]),
                                past=np.zeros((4, 4)), prev_mode=3, yd=yd, vd=np.zeros(129))
    return prob, start


def _solve(prob: search.SearchProblem, start: search.SearchStart):
    seq = np.full(prob.n_moves, -1, dtype=np.int64)
    stats = search.new_stats()
    cost = search.sdfs_solve(prob, start, seq, stats)
    return cost, seq, stats


def test_a_deadline_cuts_the_solve_and_returns_a_real_incumbent() -> None:
    exact_p, start = _hard_problem()
    c_exact, _, st_exact = _solve(exact_p, start)
    assert st_exact[search.STAT_BUDGET_CUT] == 0
    assert st_exact[search.STAT_STEPS] > 5000  # hard enough to be cut
    prob, _ = _hard_problem(deadline_us=1.0)  # passed at the first check after the dive
    c, seq, st = _solve(prob, start)
    assert st[search.STAT_BUDGET_CUT] == 1
    assert st[search.STAT_STEPS] < st_exact[search.STAT_STEPS]
    # the answer is a real sequence with that cost, no better than the optimum, and the
    # proven gap brackets the optimum
    assert search.sequence_cost(prob, start, seq)[0] == pytest.approx(c, rel=1e-12)
    assert c >= c_exact - 1e-9
    assert c - st[search.STAT_GAP] <= c_exact + 1e-9
    # a roomy deadline changes nothing
    roomy, _ = _hard_problem(deadline_us=1.0e6)
    assert _solve(roomy, start)[0] == c_exact


@pytest.mark.parametrize("bad", [0.0, -5.0, math.nan, math.inf, 2.0e6, True])
def test_a_bad_deadline_is_refused_naming_the_key(bad: object) -> None:
    with pytest.raises(ValueError, match="deadline_us"):
        _hard_problem(deadline_us=bad)
    with pytest.raises(ValueError, match="deadline_us"):
        DvmpcConfig(deadline_us=bad)


def test_the_rig_sets_its_deadline_unless_the_table_does() -> None:
    rig = config_from_dict({"loop": {"solve_deadline_us": 450.0}})
    exp = ExperimentConfig()
    ctl = rig_controller("dvmpc7", exp, rig)
    assert ctl._problem.deadline_ns == 450_000
    own = ExperimentConfig(dvmpc7=DvmpcConfig(modes="seven", deadline_us=300.0))
    assert rig_controller("dvmpc7", own, rig)._problem.deadline_ns == 300_000
    assert not hasattr(rig_controller("smc3", exp, rig), "_problem")
    # simulation has none: a run depends only on its inputs
    from controller.factory import make_controller

    assert make_controller("dvmpc7", exp)._problem.deadline_ns == 0


@pytest.mark.parametrize("bad", [0.0, -1.0, "600", 5.0e6])
def test_a_bad_rig_deadline_is_refused_naming_the_key(bad: object) -> None:
    with pytest.raises(RigConfigError, match="solve_deadline_us"):
        config_from_dict({"loop": {"solve_deadline_us": bad}})


@pytest.mark.parametrize(("rig", "table", "key"), [
    ({"loop": {"solve_deadline_us": 1000.0}}, {}, "solve_deadline_us = 1000 us"),
    ({"loop": {"solve_deadline_us": 5.0e5}}, {}, "solve_deadline_us = 500000 us"),
    ({}, {"deadline_us": 1.0e6}, "[dvmpc7] deadline_us = 1e+06 us"),
    ({}, {"deadline_us": 1000.0}, "[dvmpc7] deadline_us = 1000 us"),
    ({"device": {"rate_hz": 2000.0}}, {}, "solve_deadline_us = 600 us"),  # 500 us period
])
def test_the_rig_refuses_a_solve_deadline_past_its_sample(rig: dict, table: dict,
                                                         key: str) -> None:
    from controller.config import ConfigError

    exp = ExperimentConfig(dvmpc7=DvmpcConfig(modes="seven", **table))
    with pytest.raises(ConfigError) as exc:
        rig_controller("dvmpc7", exp, config_from_dict(rig))
    assert key in str(exc.value) and "sample period" in str(exc.value)


def test_the_rig_takes_a_deadline_inside_its_sample() -> None:
    exp = ExperimentConfig(dvmpc7=DvmpcConfig(modes="seven", deadline_us=999.0))
    assert rig_controller("dvmpc7", exp, config_from_dict({}))._problem.deadline_ns == 999_000
    slow = config_from_dict({"device": {"rate_hz": 500.0}, "loop": {"solve_deadline_us": 1500.0}})
    assert rig_controller("dvmpc7", ExperimentConfig(), slow)._problem.deadline_ns == 1_500_000


@pytest.mark.parametrize(("name", "conf", "steps"), [
    ("dvmpc7", DvmpcConfig(modes="seven", search="exhaustive"), "307328 Euler steps"),
    ("dvmpc2", DvmpcConfig(search="exhaustive"), "10368 Euler steps"),
    ("dvmpc1", DvmpcConfig(n_moves=2, n_delta=61, search="exhaustive", constrained=False,
                           warm_start=False), "1098 Euler steps"),  # 9 x 122: 165 us < 600
])
def test_the_rig_refuses_an_exhaustive_search_that_cannot_fit_its_deadline(
        name: str, conf: DvmpcConfig, steps: str) -> None:
    """No deadline can cut the exhaustive search, so its whole tree must fit the time a
    solve may take on the rig (at 150 ns per Euler step)."""
    from controller.config import ConfigError

    exp = ExperimentConfig(**{name: conf})
    rig = config_from_dict({"loop": {"solve_deadline_us": 100.0}})
    with pytest.raises(ConfigError) as exc:
        rig_controller(name, exp, rig)
    assert steps in str(exc.value) and "search = 'sdfs'" in str(exc.value)
    if name == "dvmpc1":  # the same search fits a longer deadline; it gets none itself
        ctl = rig_controller(name, exp, config_from_dict({}))
        assert ctl.config.deadline_us is None
    # the paper's DVMPC1 (exhaustive, 3 x 61 steps) fits any rig deadline allowed
    assert rig_controller("dvmpc1", ExperimentConfig(), rig).config.deadline_us is None
