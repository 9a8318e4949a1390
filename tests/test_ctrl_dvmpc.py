"""DVMPC1/DVMPC2 closed-loop behaviour: hold, preview, (38) infeasibility, mass."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controller.dvmpc import DVMPC2_DEFAULT, make_dvmpc1, make_dvmpc2
from controller.experiment import run_closed_loop
from controller.plant import InProcessPlant
from controller.references import multistep
from plant_fmu.params import PlantParams

REF = multistep(0.25, (150.0, -150.0), 0.6)  # steps at 0 and 0.6 s, 1.2 s in all


def _run(ctl, mass: float = 2.14):
    with InProcessPlant(PlantParams(mass=mass)) as plant:
        return run_closed_loop(plant, ctl, REF, mass=mass)


def test_zero_order_hold_of_max_tau() -> None:
    ctl = make_dvmpc2()
    r = _run(ctl)
    assert ctl.hold == 4
    assert r.stats["solves"] == REF.n // 4
    # the mode can only change at multiples of 4 samples
    changes = np.nonzero(np.diff(r.mode))[0] + 1
    assert changes.size > 0 and np.all(changes % 4 == 0)


def test_preview_starts_moving_before_the_step() -> None:
    k_step = REF.index(0.6)
    on = _run(make_dvmpc2(dataclasses.replace(DVMPC2_DEFAULT, preview=True)))
    off = _run(make_dvmpc2(dataclasses.replace(DVMPC2_DEFAULT, preview=False)))
    level = on.y[k_step - 200]
    assert on.y[k_step] < level - 0.002  # already on its way down at the step
    assert off.y[k_step] == pytest.approx(off.y[k_step - 200], abs=2e-5)
    assert on.metrics.rmse_mm < off.metrics.rmse_mm


def test_infeasible_solves_are_counted_and_terminal_reference_removes_them() -> None:
    t_step = 0.6
    ctl = make_dvmpc2()
    r = _run(ctl)
    times = np.asarray(ctl.record.infeasible_times)
    assert r.stats["infeasible"] == times.size > 0
    # only while the horizon already sees the next level
    assert np.all((times >= t_step - 0.128 - 1e-9) & (times < t_step))
    ctl_t = make_dvmpc2(dataclasses.replace(DVMPC2_DEFAULT, lyapunov_reference="terminal"))
    _run(ctl_t)
    assert ctl_t.stats()["infeasible"] == 0


def test_dvmpc1_single_move_exhaustive() -> None:
    ctl = make_dvmpc1()
    assert ctl.config.horizon == 61 and ctl.config.search == "exhaustive"
    r = _run(ctl)
    assert np.mean(ctl.record.nodes) == 3  # one mode over the horizon: three candidates
    assert abs(r.y[-1] - 0.25) < 3e-3


def test_sdfs_and_exhaustive_controllers_agree_in_closed_loop() -> None:
    cfg = dataclasses.replace(DVMPC2_DEFAULT, n_moves=3, n_delta=20)
    a = _run(make_dvmpc2(cfg))
    b = _run(make_dvmpc2(dataclasses.replace(cfg, search="exhaustive")))
    assert np.array_equal(a.mode, b.mode)


def test_heavier_plant_is_slower_with_the_nominal_model() -> None:
    nominal = _run(make_dvmpc2())
    heavy = _run(make_dvmpc2(), mass=3.36)
    assert heavy.metrics.itae_s_mm > nominal.metrics.itae_s_mm


def test_skipped_samples_use_the_real_time_step():
    """On a rig a late loop skips samples: the velocity estimate, the delay history
    and the hold must count samples, not calls."""
    from controller.plant import Measurement
    from controller.smc import Smc3

    ctl = make_dvmpc2()
    ctl.reset()
    m0 = Measurement(0.0, 0.2, 1e5, 1e5, 6e5)
    ctl.step(m0, REF)
    cmd0 = np.array(ctl.state.past[-1])
    m1 = Measurement(0.004, 0.2004, 1e5, 1e5, 6e5)  # samples 1-3 were skipped
    ctl.step(m1, REF)
    assert ctl.solved  # 4 samples after the last solve, although only 2 calls
    assert ctl.state.x0[1] == pytest.approx(0.1)  # 0.4 mm over 4 ms, not over 1 ms
    assert np.array_equal(ctl.state.past[-4:-1], np.tile(cmd0, (3, 1)))  # held meanwhile

    smc = Smc3()
    smc.reset()
    smc.step(m0, REF)
    smc.step(m1, REF)
    fast = Smc3()
    fast.reset()
    fast.step(m0, REF)
    fast.step(Measurement(0.001, 0.2004, 1e5, 1e5, 6e5), REF)
    assert 0.0 < smc.velocity < fast.velocity  # same displacement over 4x the time


def test_budget_cut_solves_reach_the_run_summary() -> None:
    """A solve cut short by ``budget_steps`` is counted in metrics.json's summary (and so
    in compare's results.json), not only in the controller's stats."""
    from controller.modes import SEVEN_MODES

    ref = multistep(steps_mm=(200.0,), step_period=0.3)
    tight = dataclasses.replace(DVMPC2_DEFAULT, modes="seven", budget_steps=2600)
    ctl = make_dvmpc2(tight, mode_set=SEVEN_MODES)
    with InProcessPlant() as plant:
        res = run_closed_loop(plant, ctl, ref)
    summary = res.summary()
    assert summary["budget_cut_solves"] == ctl.stats()["budget_cut_solves"] > 0
    assert summary["budget_gap_max"] > 0.0
    roomy = make_dvmpc2(dataclasses.replace(tight, budget_steps=1_000_000),
                        mode_set=SEVEN_MODES)
    with InProcessPlant() as plant:
        assert run_closed_loop(plant, roomy, ref).summary()["budget_cut_solves"] == 0
