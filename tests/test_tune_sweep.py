"""Robustness sweeps: designs, the results table, the plots and the CLI."""

from __future__ import annotations

import csv

import pytest

from controller.tuning.cli import main
from controller.tuning.evaluators import InlineEvaluator
from controller.tuning.objective import make_plant_params
from controller.tuning.space import TuningInputError
from controller.tuning.sweep import grid_points, parse_levels, parse_range, random_points, sweep


def test_designs() -> None:
    pts = grid_points({"mass": [0.95, 3.36], "friction_scale": [0.5, 1.0, 1.5]})
    assert len(pts) == 6 and pts[0] == {"mass": 0.95, "friction_scale": 0.5}
    r = random_points({"mass": (0.5, 5.0), "noise_seed": (0, 3)}, 50, seed=1)
    assert len(r) == 50 and all(0.5 <= p["mass"] <= 5.0 for p in r)
    assert {p["noise_seed"] for p in r} <= {0, 1, 2, 3} and all(
        type(p["noise_seed"]) is int for p in r)
    assert random_points({"mass": (0.5, 5.0)}, 5, seed=1) == random_points(
        {"mass": (0.5, 5.0)}, 5, seed=1)
    assert parse_levels("mass=1:3:3") == ("mass", [1.0, 2.0, 3.0])
    with pytest.raises(TuningInputError, match="wrong order"):
        parse_levels("mass=3:1:3")
    with pytest.raises(TuningInputError, match="wrong order"):
        parse_range("p_supply=7e5:5e5")
    with pytest.raises(TuningInputError, match="unknown plant condition"):
        grid_points({"weight": [1.0]})


def test_plant_conditions_map_to_si_parameters() -> None:
    p = make_plant_params({"mass": 3.36, "friction_scale": 2.0, "valve_delay_scale": 0.5,
                           "p_supply": 5.0e5})
    assert p.mass == 3.36 and p.supply.p_supply == 5.0e5
    assert p.friction.f_coulomb_pos == pytest.approx(162.0)
    assert p.friction.c_viscous_neg == pytest.approx(46.0)
    assert p.friction.v_stribeck_pos == pytest.approx(0.37)  # a velocity, not scaled
    assert p.valves.tau_open == pytest.approx(0.002) and p.valves.tau_close == pytest.approx(
        0.0005)


def test_sweep_table_and_plots(tmp_path) -> None:
    pts = grid_points({"mass": [0.95, 3.36], "friction_scale": [1.0, 1.5]})
    rows = sweep(["smc3", "dvmpc2"], pts, trajectory="short", evaluator=InlineEvaluator(),
                 out_dir=tmp_path)
    assert len(rows) == 8 and all(r["ok"] for r in rows)
    with (tmp_path / "results.csv").open() as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == 8
    assert {"controller", "mass", "friction_scale", "itae_s_mm", "sps_per_s", "rmse_mm",
            "os_mm", "sse_mm"} <= set(table[0])
    assert [t["controller"] for t in table] == ["smc3"] * 4 + ["dvmpc2"] * 4
    # the plant changes the result: mass and friction are not ignored
    assert len({round(float(t["itae_s_mm"]), 9) for t in table[:4]}) == 4
    for m in ("itae_s_mm", "rmse_mm", "os_mm", "sse_mm", "sps_per_s"):
        assert (tmp_path / f"{m}.png").stat().st_size > 1000
    assert not (tmp_path / "results.partial.csv").exists()


def test_noise_seeds_change_the_run(tmp_path) -> None:
    # DVMPC2 predicts from the sensed pressures, so the noise seed matters (SMC3 only
    # reads the encoder)
    rows = sweep(["dvmpc2"], [{"noise_seed": 0}, {"noise_seed": 1}, {"noise_seed": 0}],
                 trajectory="short", evaluator=InlineEvaluator(), out_dir=tmp_path,
                 plots=False)
    assert rows[0]["itae_s_mm"] != rows[1]["itae_s_mm"]
    assert rows[0]["itae_s_mm"] == rows[2]["itae_s_mm"]  # seeded


def test_sweep_cli(tmp_path, capsys) -> None:
    code = main(["sweep", "--controller", "smc3", "--grid", "mass=0.95,3.36", "--trajectory",
                 "short", "--workers", "0", "--out", str(tmp_path), "--no-plots",
                 "--params", "paper"])
    out = capsys.readouterr().out
    assert code == 0 and "2 runs, 0 failed" in out and "mass" in out
    assert main(["sweep", "--controller", "smc3,pid", "--out", str(tmp_path)]) == 2
    assert "unknown ['pid']" in capsys.readouterr().err
    assert main(["sweep", "--random", "3", "--out", str(tmp_path)]) == 2
    assert "--range" in capsys.readouterr().err


def test_a_params_file_overrides_dvmpc1_defaults_like_run_does(tmp_path) -> None:
    from controller.factory import make_controller

    c = make_controller("dvmpc1", params={"n_delta": 30, "n_moves": 2})
    assert (c.config.n_moves, c.config.n_delta, c.config.search) == (2, 30, "exhaustive")
    assert make_controller("dvmpc1", params={}).config.n_delta == 61


def test_a_bad_parameter_value_is_a_failed_run_not_a_crash() -> None:
    from controller.tuning.objective import evaluate

    res = evaluate({"controller": "dvmpc2", "params": {"n_moves": 2.5}, "trajectory": "short"})
    assert not res["ok"] and "n_moves" in res["error"]
