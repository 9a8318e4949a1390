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


def test_a_mode_set_that_cannot_hold_or_cannot_reach_one_side_is_refused() -> None:
    # without a neutral mode the piston can never rest (it was accepted and chattered
    # between the two pushes); without a -y mode it cannot come back
    with pytest.raises(ModeError, match="no mode that holds or vents"):
        ModeSet("two", ((1, 0, 0, 1), (0, 1, 1, 0)), push_pos=1, push_neg=2, hold=1)
    with pytest.raises(ModeError, match=r"no mode that drives it in -y"):
        ModeSet("up", ((1, 0, 0, 1), (1, 0, 0, 0), (0, 0, 0, 0)), push_pos=1, push_neg=2,
                hold=3)
    with pytest.raises(ModeError, match=r"push_neg = 2 is mode \[0, 0, 0, 0\]"):
        ModeSet("roles", ((1, 0, 0, 1), (0, 0, 0, 0), (0, 1, 1, 0)), push_pos=1, push_neg=2,
                hold=3)


def test_smc3_with_seven_modes_uses_its_roles() -> None:
    r = _run(Smc3(mode_set=SEVEN_MODES))
    assert set(np.unique(r.mode)) <= {SEVEN_MODES.push_pos, SEVEN_MODES.push_neg,
                                      SEVEN_MODES.hold}
    assert abs(r.y[-1] - 0.31) < 3e-3


# --- mode sets from a parameters file: the ``modes`` key ---------------------------

def test_mode_of_is_the_row_lookup_for_every_command_and_input_kind() -> None:
    import itertools

    for ms in (PAPER_THREE_MODES, SEVEN_MODES):
        for combo in itertools.product((0, 1), repeat=4):
            want = ms.valves.index(combo) + 1 if combo in ms.valves else 0
            assert ms.mode_of(combo) == want
            assert ms.mode_of(tuple(bool(v) for v in combo)) == want
            assert ms.mode_of(list(combo)) == want
            assert ms.mode_of(np.array(combo, dtype=float)) == want
            assert ms.mode_of(np.array(combo, dtype=bool)) == want
        for m in range(1, ms.n_modes + 1):
            assert ms.mode_of(ms.command(m)) == m
    assert PAPER_THREE_MODES.mode_of((2, 0, 0, 5)) == 1  # truthy entries count as 1


def test_a_mode_row_must_be_four_zeros_or_ones_in_code_too() -> None:
    # it was silently read as int(bool(v)): (2, 0, 0, 1) became (1, 0, 0, 1)
    with pytest.raises(ModeError, match=r"mode 1 = \(2, 0, 0, 1\).*0 or 1"):
        ModeSet("bad", ((2, 0, 0, 1), (0, 0, 0, 0)), hold=2)
    with pytest.raises(ModeError, match="mode 2 and mode 3|mode 1 and mode 3"):
        ModeSet("bad", ((1, 0, 0, 1), (0, 0, 0, 0), (1, 0, 0, 1)), hold=2)


@pytest.mark.parametrize(("value", "words"), [
    ("sevn", ["unknown mode set 'sevn'", "'paper-3'", "'seven'"]),
    ("", ["unknown mode set ''"]),
    ("Seven", ["unknown mode set 'Seven'"]),
    (3, ["got an integer", "mode-set name"]),
    (True, ["got a bool"]),
    (1.5, ["got a float"]),
    ({"a": 1}, ["got a table"]),
    ([], ["got an empty array", "at least 2 modes"]),
    ([[1, 0, 0, 1]], ["at least 2 modes"]),
    ([1, 0, 0, 1], ["row 1 = 1 is an integer", "not an array of 4"]),
    (["paper-3", "seven"], ["row 1 = 'paper-3' is a string"]),
    ([[1, 0, 0], [0, 0, 0, 0]], ["row 1 = [1, 0, 0] has 3 entries", "expected 4"]),
    ([[1, 0, 0, 1], [0, 0, 0, 0, 0]], ["row 2", "has 5 entries"]),
    ([[1, 0, 0, 1], []], ["row 2 = [] has 0 entries"]),
    ([[2, 0, 0, 1], [0, 0, 0, 0]], ["entry 1 = 2 is the integer 2", "0 or 1"]),
    ([[1, 0, 0, -1], [0, 0, 0, 0]], ["entry 4 = -1"]),
    ([[True, False, False, True], [0, 0, 0, 0]], ["entry 1 = True is a bool"]),
    ([[1.0, 0, 0, 1], [0, 0, 0, 0]], ["entry 1 = 1.0 is a float"]),
    ([[1, 0, 0, "1"], [0, 0, 0, 0]], ["entry 4 = '1' is a string"]),
    ([[1, 0, 0, [1]], [0, 0, 0, 0]], ["entry 4 = [1] is an array"]),
    ([[1, 0, 0, 1], [0, 0, 0, 0], [1, 0, 0, 1]], ["rows 1 and 3 are both [1, 0, 0, 1]",
                                                  "distinct"]),
])
def test_bad_modes_values_are_refused_naming_the_field_and_value(value, words) -> None:
    from controller.dvmpc import DvmpcConfig

    with pytest.raises(ValueError) as exc:
        DvmpcConfig(modes=value)
    msg = str(exc.value)
    for w in ["DvmpcConfig.modes", repr(value), *words]:
        assert w in msg, msg


def test_modes_rows_build_a_mode_set_with_names_and_roles() -> None:
    from controller.modes import mode_set_of, parse_modes

    assert mode_set_of("seven") is SEVEN_MODES
    assert mode_set_of([list(r) for r in PAPER_THREE_MODES.valves]) is PAPER_THREE_MODES
    ms = mode_set_of([[0, 0, 0, 0], [1, 0, 0, 0], [0, 1, 1, 0], [1, 0, 0, 1], [0, 1, 0, 1]])
    assert ms.name == "custom" and ms.n_modes == 5
    assert (ms.hold, ms.push_neg, ms.push_pos) == (1, 3, 4)
    assert ms.labels == ("all closed", "fill A", "exhaust A, fill B", "fill A, exhaust B",
                         "exhaust A, exhaust B")
    assert ms.switch_matrix()[1, 2] == 3  # (1,0,0,0) -> (0,1,1,0): three valves change
    # no paper rows: the first row of each drive
    odd = mode_set_of([[0, 1, 0, 0], [0, 1, 0, 1], [0, 0, 0, 1], [1, 0, 0, 0], [0, 0, 1, 0]])
    assert (odd.push_pos, odd.push_neg, odd.hold) == (3, 1, 2)
    rows = ((1, 0, 0, 1), (0, 0, 0, 0), (0, 0, 1, 0))
    assert parse_modes(rows) == rows


def test_a_rows_mode_set_drives_the_dvmpc_search(tmp_path) -> None:
    """Rows from a file are the controller's whole search: no new code for a new set."""
    from controller.config import load_config
    from controller.factory import make_controller

    p = tmp_path / "m.toml"
    p.write_text("[dvmpc2]\nn_moves = 3\nmodes = [[1, 0, 0, 1], [0, 1, 1, 0], [1, 0, 0, 0],"
                 " [0, 0, 1, 0], [0, 0, 0, 0]]\n")
    ctl = make_controller("dvmpc2", load_config(p))
    assert ctl.mode_set.n_modes == 5 and ctl.mode_set.name == "custom"
    r = _run(ctl)
    assert set(np.unique(r.mode)) <= set(range(1, 6))
    for k in range(r.t.size):
        assert ctl.mode_set.mode_of(r.valves[k]) == r.mode[k]
    assert abs(r.y[-1] - 0.31) < 3e-3
