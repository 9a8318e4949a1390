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
    assert calls == {"check_fields", "check_work", "check_stopping"}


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
    ("bound", "fast", "expected one of ('auto', 'tube', 'speed', 'hybrid')"),
    ("bound", 1, "got an integer"),
    ("deadline_us", 0.0, "in [10, 1e+06] (us)"),
    ("deadline_us", 1e-300, "no solve gets past its first dive"),
    ("deadline_us", 9.99, "in [10, 1e+06] (us)"),
    ("n_delta", 1e20, "got a float"),
    ("n_moves", 2.0**60, "got a float"),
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
    c = DvmpcConfig(n_moves=3.0, lambda1=1, modes=[[1, 0, 0, 1], [0, 0, 0, 0], [0, 1, 1, 0]])
    assert c.n_moves == 3 and isinstance(c.n_moves, int)
    assert c.lambda1 == 1.0 and isinstance(c.lambda1, float)
    assert c.modes == ((1, 0, 0, 1), (0, 0, 0, 0), (0, 1, 1, 0))  # hashable, frozen
    assert hash(c) == hash(DvmpcConfig(n_moves=3, lambda1=1.0,
                                       modes=((1, 0, 0, 1), (0, 0, 0, 0), (0, 1, 1, 0))))
    assert DvmpcConfig(hold_samples=None).hold_samples is None


def test_the_work_bound_counts_the_configs_own_modes() -> None:
    DvmpcConfig(n_moves=5, n_delta=64)  # 3 modes: 363 nodes x 64 steps
    with pytest.raises(ValueError, match="7 modes.*Euler steps"):
        DvmpcConfig(n_moves=5, n_delta=64, modes="seven")
    assert DVMPC7_DEFAULT.mode_set().n_modes == 7


@pytest.mark.parametrize("kw", [{"deadline_us": 500.0}, {"deadline_us": 1.0e6},
                                {"budget_steps": 2000}, {"budget_steps": 999_999}])
def test_the_exhaustive_search_takes_no_budget_or_deadline(kw: dict[str, object],
                                                           tmp_path) -> None:
    key = next(iter(kw))
    with pytest.raises(ValueError, match=f"{key} = .*'exhaustive': the exhaustive search "
                                         "cannot stop early"):
        DvmpcConfig(search="exhaustive", **kw)
    DvmpcConfig(search="sdfs", **kw)  # the SDFS honours both
    from controller.config import ConfigError, load_config

    f = tmp_path / "p.toml"
    f.write_text(f'[dvmpc1]\n{key} = {kw[key]!r}\n')  # DVMPC1 is exhaustive by default
    with pytest.raises(ConfigError, match=rf"\[dvmpc1\]: {key} = "):
        load_config(f)


@pytest.mark.parametrize(("modes", "words"), [
    ([[1, 1, 0, 0], [0, 1, 1, 0], [0, 0, 0, 0], [1, 0, 0, 1]],
     ["row 1 = [1, 1, 0, 0]", "both valves of chamber A"]),
    ([[1, 0, 0, 1], [0, 1, 1, 1], [0, 0, 0, 0]], ["row 2 = [0, 1, 1, 1]", "chamber B"]),
    ([[1, 1, 1, 1], [0, 0, 0, 0], [1, 0, 0, 1], [0, 1, 1, 0]], ["row 1", "chamber A"]),
    ([[0, 1, 1, 0], [0, 0, 0, 0], [0, 1, 0, 0]], ["no mode that drives the piston in +y"]),
    ([[1, 0, 0, 1], [0, 0, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1]], ["no mode that drives it in -y"]),
    ([[1, 0, 0, 1], [0, 1, 1, 0]], ["no mode that holds or vents"]),
    ([[1, 0, 0, 0], [0, 1, 0, 0]], ["no mode that holds or vents"]),
])
def test_a_mode_set_must_make_physical_sense(modes, words, tmp_path) -> None:
    """Issue 22, family 3: one rule for a mode set, in code and from every file."""
    from controller.config import ConfigError, load_config

    with pytest.raises(ValueError) as exc:
        DvmpcConfig(modes=modes)
    for w in ["DvmpcConfig.modes", *words]:
        assert w in str(exc.value), str(exc.value)
    for table in ("dvmpc1", "dvmpc2", "dvmpc7"):
        p = tmp_path / f"{table}.toml"
        p.write_text(f"[{table}]\nmodes = {modes}\n")
        with pytest.raises(ConfigError) as cexc:
            load_config(p)
        for w in [f"[{table}]", "modes", *words]:
            assert w in str(cexc.value), str(cexc.value)


def test_the_shipped_mode_sets_and_the_documented_custom_set_pass() -> None:
    from controller.modes import MODE_SETS, mode_set_of

    for name in MODE_SETS:
        DvmpcConfig(modes=name)
    ms = mode_set_of([[1, 0, 0, 1], [0, 1, 1, 0], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 0]])
    assert (ms.push_pos, ms.push_neg, ms.hold) == (1, 2, 5)
    # venting both chambers, or filling both, is a neutral mode too
    assert mode_set_of([[1, 0, 0, 1], [0, 1, 1, 0], [0, 1, 0, 1]]).hold == 3
    assert mode_set_of([[1, 0, 0, 1], [0, 1, 1, 0], [1, 0, 1, 0]]).hold == 3
