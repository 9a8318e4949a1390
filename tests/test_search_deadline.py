"""The SDFS's wall-clock deadline (``deadline_us``) and how the rig sets it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller import predict
from controller.config import ExperimentConfig
from controller.dvmpc import DvmpcConfig
from controller.modes import SEVEN_MODES
from hil.cli import rig_controller
from hil.config import RigConfigError, config_from_dict
from plant_fmu.params import PlantParams

PRM = PlantParams().vector()


def _hard_problem(**kw: object) -> tuple[predict.SearchProblem, predict.SearchStart]:
    """Seven modes, the paper's horizon, at rest before a 200 mm step at the horizon's
    end: one of the grid's slowest solves (no leaf satisfies (38))."""
    ms = SEVEN_MODES
    prob = predict.make_problem(modes=ms.table(), switches=ms.switch_matrix(), n_moves=4,
                                n_delta=32, n_open=4, n_close=1, lambda1=0.0269, lambda2=2.5,
                                constrained=True, v_threshold_mm2=93.3, d_s2=1.94e-5, prm=PRM,
                                ts=1.0e-3, **kw)
    yd = np.full(129, 0.4)
    yd[-1] = 0.2
    start = predict.SearchStart(x0=np.array([0.4014, 0.0, 1.87e5, 2.02e5]),
                                past=np.zeros((4, 4)), prev_mode=3, yd=yd, vd=np.zeros(129))
    return prob, start


def _solve(prob: predict.SearchProblem, start: predict.SearchStart):
    seq = np.full(prob.n_moves, -1, dtype=np.int64)
    stats = predict.new_stats()
    cost = predict.sdfs_solve(prob, start, seq, stats)
    return cost, seq, stats


def test_a_deadline_cuts_the_solve_and_returns_a_real_incumbent() -> None:
    exact_p, start = _hard_problem()
    c_exact, _, st_exact = _solve(exact_p, start)
    assert st_exact[predict.STAT_BUDGET_CUT] == 0
    assert st_exact[predict.STAT_STEPS] > 5000  # hard enough to be cut
    prob, _ = _hard_problem(deadline_us=1.0)  # passed at the first check after the dive
    c, seq, st = _solve(prob, start)
    assert st[predict.STAT_BUDGET_CUT] == 1
    assert st[predict.STAT_STEPS] < st_exact[predict.STAT_STEPS]
    # the answer is a real sequence with that cost, no better than the optimum, and the
    # proven gap brackets the optimum
    assert predict.sequence_cost(prob, start, seq)[0] == pytest.approx(c, rel=1e-12)
    assert c >= c_exact - 1e-9
    assert c - st[predict.STAT_GAP] <= c_exact + 1e-9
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
