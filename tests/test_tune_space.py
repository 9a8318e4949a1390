"""Search spaces, bounds, parameter files (no simulation)."""

from __future__ import annotations

import pytest

from controller.tuning import paramfile
from controller.tuning.space import (
    SPACES,
    TuningInputError,
    get_space,
    parse_assignment,
    parse_bound,
)


@pytest.mark.parametrize("name", sorted(SPACES))
def test_paper_point_inside_bounds_and_round_trips(name: str) -> None:
    sp = SPACES[name]
    paper = sp.paper_point()
    sp.check(paper)
    back = sp.decode(sp.encode(paper))
    for p in sp.params:
        if p.integer:
            assert type(back[p.name]) is int and back[p.name] == paper[p.name]
        else:
            assert back[p.name] == pytest.approx(paper[p.name], rel=1e-12)
    lb, ub = sp.bounds()
    assert all(a < b for a, b in zip(lb, ub, strict=True))


def test_integer_parameters_are_nomad_integers() -> None:
    assert get_space("dvmpc2").input_type() == "(I I R R R R)"
    assert get_space("dvmpc1").input_type() == "(I)"
    assert get_space("smc3").input_type() == "(R R R)"
    assert get_space("dvmpc2").decode([3.0, 17.0, 0.1, 1.0, 2.0, -5.0])["n_delta"] == 17


def test_log_parameters_are_searched_in_log10() -> None:
    sp = get_space("dvmpc2")
    lb, ub = sp.bounds()
    i = sp.names.index("d_s2")
    assert (lb[i], ub[i]) == pytest.approx((-7.0, -2.0))
    assert sp.decode([4, 32, 0.0, 0.0, 2.0, -5.0])["v_threshold_mm2"] == pytest.approx(100.0)


def test_bounds_in_the_wrong_order_are_refused() -> None:
    with pytest.raises(TuningInputError, match="wrong order"):
        parse_bound("omega=200:100")
    with pytest.raises(TuningInputError, match="not below"):
        get_space("smc3").with_bounds({"omega": (200.0, 100.0)})


def test_unknown_parameter_names_are_refused() -> None:
    with pytest.raises(TuningInputError, match="unknown parameter.*omegaa.*expected"):
        get_space("smc3").with_bounds({"omegaa": (1.0, 2.0)})
    with pytest.raises(TuningInputError, match="unknown controller"):
        get_space("pid")
    with pytest.raises(TuningInputError, match="outside the tuner's search bounds"):
        get_space("smc3").check({"omega": 2000.0, "xi": 1.0, "epsilon_mm": 0.5})


def test_parse_helpers() -> None:
    assert parse_bound("xi=0.5:2") == ("xi", (0.5, 2.0))
    assert parse_assignment("mass=3.36") == ("mass", 3.36)
    with pytest.raises(TuningInputError, match="NAME=LO:HI"):
        parse_bound("xi=0.5")
    with pytest.raises(TuningInputError, match="number"):
        parse_assignment("mass=heavy")


def test_toml_writer_round_trips(tmp_path) -> None:
    data = {"dvmpc2": {"n_moves": 4, "d_s2": 1.94e-05, "constrained": True, "search": "sdfs"},
            "trajectory": {"kind": "multistep", "steps_mm": [200.0, -200.0]}}
    p = paramfile.write(tmp_path / "x.toml", data, comment="line 1\nline 2")
    assert paramfile.read(p) == data
    assert p.read_text().startswith("# line 1\n# line 2\n")


def test_presets_load_with_the_run_command_reader() -> None:
    from controller.config import load_config

    names = paramfile.list_presets()
    assert "paper" in names and "sim-sps15" in names
    cfg = load_config(paramfile.resolve("paper"))
    assert (cfg.smc3.omega, cfg.dvmpc1.n_delta, cfg.dvmpc2.n_moves) == (86.9, 61, 4)
    for name in names:
        load_config(paramfile.resolve(name))  # every preset is a valid --params file


def test_load_controller_params_names_bad_keys(tmp_path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text("[smc3]\nomega = 90.0\nzeta = 1.0\n")
    with pytest.raises(TuningInputError, match="unknown key.*zeta"):
        paramfile.load_controller_params(p, "smc3")
    with pytest.raises(TuningInputError, match="no \\[dvmpc2\\] table"):
        paramfile.load_controller_params(p, "dvmpc2")
