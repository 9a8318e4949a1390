"""DvmpcConfig is checked by its fields' declarations (one rule with every table)."""

from __future__ import annotations

import ast
import inspect
import textwrap

import pytest

from controller.dvmpc import DVMPC7_DEFAULT, DvmpcConfig


def test_post_init_has_no_hand_written_field_checks() -> None:
    src = textwrap.dedent(inspect.getsource(DvmpcConfig.__post_init__))
    tree = ast.parse(src)
    assert not [n for n in ast.walk(tree) if isinstance(n, ast.Raise | ast.If)]
    calls = {n.func.id for n in ast.walk(tree)
             if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)}
    assert calls == {"check_fields", "check_work"}


@pytest.mark.parametrize(("field", "value", "expected"), [
    ("n_moves", 0, "an integer in [1, 64] (moves)"),
    ("n_moves", True, "got a bool"),
    ("n_moves", 2.5, "got a float"),
    ("n_delta", 0, ">= 1 (samples)"),
    ("n_delta", "32", "got a string"),
    ("lambda1", -0.1, ">= 0 (mm/s)"),
    ("lambda2", float("nan"), "not finite"),
    ("lambda2", False, "got a bool"),
    ("v_threshold_mm2", 0.0, "> 0 (mm^2)"),
    ("d_s2", float("inf"), "not finite"),
    ("nominal_mass", -2.14, "> 0 (kg)"),
    ("constrained", 1, "true or false"),
    ("preview", "yes", "true or false"),
    ("warm_start", None, "true or false"),
    ("search", "bfs", "expected one of ('sdfs', 'exhaustive')"),
    ("lyapunov_reference", "later", "expected one of ('time', 'terminal')"),
    ("hold_samples", 0, ">= 1 (samples)"),
    ("hold_samples", 1.5, "an integer"),
    ("modes", "eight", "unknown mode set"),
    ("bound", "fast", "expected one of ('auto', 'tube', 'speed')"),
    ("bound", 1, "got an integer"),
    ("deadline_us", 0.0, "in (0, 1e+06] (us)"),
    ("deadline_us", float("nan"), "not finite"),
    ("deadline_us", "600", "got a string"),
])
def test_every_bad_field_names_the_field_the_value_and_the_rule(field: str, value: object,
                                                                expected: str) -> None:
    with pytest.raises(ValueError) as exc:
        DvmpcConfig(**{field: value})
    msg = str(exc.value)
    for w in (f"DvmpcConfig.{field} = {value!r}", expected):
        assert w in msg, msg


def test_values_are_converted_as_a_file_would_be() -> None:
    c = DvmpcConfig(n_moves=3.0, lambda1=1, modes=[[1, 0, 0, 1], [0, 0, 0, 0]])
    assert c.n_moves == 3 and isinstance(c.n_moves, int)
    assert c.lambda1 == 1.0 and isinstance(c.lambda1, float)
    assert c.modes == ((1, 0, 0, 1), (0, 0, 0, 0))  # hashable, frozen like the rest
    assert hash(c) == hash(DvmpcConfig(n_moves=3, lambda1=1.0,
                                       modes=((1, 0, 0, 1), (0, 0, 0, 0))))
    assert DvmpcConfig(hold_samples=None).hold_samples is None


def test_the_work_bound_counts_the_configs_own_modes() -> None:
    DvmpcConfig(n_moves=5, n_delta=64)  # 3 modes: 363 nodes x 64 steps
    with pytest.raises(ValueError, match="7 modes.*Euler steps"):
        DvmpcConfig(n_moves=5, n_delta=64, modes="seven")
    assert DVMPC7_DEFAULT.mode_set().n_modes == 7
