"""Mode sets are data: the paper's three modes, seven modes, any table."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controller.dvmpc import DVMPC2_DEFAULT, make_dvmpc2
from controller.experiment import run_closed_loop
from controller.modes import PAPER_THREE_MODES, SEVEN_MODES, ModeError, ModeSet
from controller.plant import InProcessPlant
from controller.references import multistep
from controller.smc import Smc3


def test_switch_matrix_reproduces_eq_32() -> None:
    s = PAPER_THREE_MODES.switch_matrix()
    assert s.tolist() == [[0, 4, 2], [4, 0, 2], [2, 2, 0]]


def test_mode_lookup() -> None:
    assert PAPER_THREE_MODES.mode_of((True, False, False, True)) == 1
    assert PAPER_THREE_MODES.mode_of((1, 1, 1, 1)) == 0
    assert SEVEN_MODES.n_modes == 7
    assert SEVEN_MODES.mode_of(SEVEN_MODES.command(5)) == 5


@pytest.mark.parametrize(("rows", "match"), [
    (((1, 0, 0, 1),), "at least 2"),
    (((1, 0, 0), (0, 0, 0, 0)), "4"),
    (((1, 0, 0, 1), (1, 0, 0, 1)), "same valve states"),
])
def test_invalid_mode_sets(rows, match: str) -> None:
    with pytest.raises(ModeError, match=match):
        ModeSet("bad", rows, push_pos=1, push_neg=2, hold=2)


def test_role_out_of_range() -> None:
    with pytest.raises(ModeError, match="hold"):
        ModeSet("bad", ((1, 0, 0, 1), (0, 1, 1, 0)), hold=3)


def _run(controller, steps_mm=(60.0,), period=0.6):
    ref = multistep(0.25, steps_mm, period)
    with InProcessPlant() as plant:
        return run_closed_loop(plant, controller, ref, mass=2.14)


def test_dvmpc2_with_seven_modes() -> None:
    cfg = dataclasses.replace(DVMPC2_DEFAULT, n_moves=3)
    r = _run(make_dvmpc2(cfg, mode_set=SEVEN_MODES))
    assert set(np.unique(r.mode)) <= set(range(1, 8))
    for k in range(r.t.size):  # every command is a row of the seven-mode table
        assert SEVEN_MODES.mode_of(r.valves[k]) == r.mode[k]
    assert abs(r.y[-1] - 0.31) < 3e-3  # it reaches the 60 mm step


def test_dvmpc2_with_a_two_mode_set_cannot_hold() -> None:
    # without an all-closed mode the controller must keep pushing one way or the other
    two = ModeSet("two", ((1, 0, 0, 1), (0, 1, 1, 0)), push_pos=1, push_neg=2, hold=1)
    r = _run(make_dvmpc2(mode_set=two))
    assert set(np.unique(r.mode)) <= {1, 2}
    assert np.all(r.valves.sum(axis=1) == 2)


def test_smc3_with_seven_modes_uses_its_roles() -> None:
    r = _run(Smc3(mode_set=SEVEN_MODES))
    assert set(np.unique(r.mode)) <= {SEVEN_MODES.push_pos, SEVEN_MODES.push_neg,
                                      SEVEN_MODES.hold}
    assert abs(r.y[-1] - 0.31) < 3e-3
