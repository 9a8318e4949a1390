"""One controller factory for run, compare, tune, sweep and the HIL CLI."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from controller.config import ConfigError, ExperimentConfig, load_config
from controller.factory import make_controller
from controller.tuning.objective import evaluate
from controller.tuning.paramfile import load_model
from controller.tuning.space import TuningInputError

ROOT = Path(__file__).resolve().parents[1]


def test_there_is_one_make_controller_and_every_command_uses_it() -> None:
    defs = []
    for f in [*ROOT.joinpath("controller").rglob("*.py"), *ROOT.joinpath("hil").rglob("*.py")]:
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.FunctionDef) and node.name == "make_controller":
                defs.append(f.relative_to(ROOT).as_posix())
    assert defs == ["controller/factory.py"]
    for user in ("controller/compare.py", "controller/tuning/objective.py", "hil/cli.py"):
        assert "from controller.factory import make_controller" in (ROOT / user).read_text() \
            or "from .factory import" in (ROOT / user).read_text(), user


def test_the_model_table_reaches_the_tuning_and_sweep_path(tmp_path) -> None:
    """The [model] mass that run/compare use is the one a sweep task uses (it was
    dropped on the tuning path: its factory ignored the [model] table)."""
    f = tmp_path / "p.toml"
    f.write_text("[model]\nmass = 3.0\n")
    model = load_model(f)
    assert model == {"mass": 3.0}
    cfg = load_config(f)
    assert make_controller("dvmpc2", cfg).model.mass == 3.0
    task = {"controller": "dvmpc1", "trajectory": "short", "params": {}}
    plain = evaluate(task)
    heavy = evaluate({**task, "model": model})
    assert plain["ok"] and heavy["ok"]
    assert heavy["itae_s_mm"] != plain["itae_s_mm"]  # the model mass changed the control
    # and it is the run/compare controller: same config, same numbers
    from controller.compare import run_one
    from controller.config import TrajectorySpec

    short = TrajectorySpec(steps_mm=(200.0, -200.0), step_period=0.5)
    r = run_one("dvmpc1", ExperimentConfig(model=cfg.model, trajectory=short),
                backend="inprocess")
    assert r.metrics.itae_s_mm == heavy["itae_s_mm"]


def test_a_conflicting_model_mass_is_refused_on_every_path(tmp_path) -> None:
    f = tmp_path / "p.toml"
    f.write_text("[model]\nmass = 2.5\n[dvmpc2]\nnominal_mass = 3.0\n")
    with pytest.raises(ConfigError, match="nominal_mass = 3.0 kg conflicts"):
        make_controller("dvmpc2", load_config(f))
    with pytest.raises(TuningInputError, match="nominal_mass = 3.0 kg conflicts"):
        load_model(f)


def test_params_over_the_table_and_bad_names() -> None:
    c = make_controller("smc3", params={"omega": 50.0})
    assert c.config.omega == 50.0 and c.config.xi == ExperimentConfig().smc3.xi
    with pytest.raises(ConfigError, match=r"unknown parameter\(s\) \['gain'\] for smc3"):
        make_controller("smc3", params={"gain": 1.0})
    with pytest.raises(ConfigError, match="controller = 'pid'"):
        make_controller("pid")
    with pytest.raises(ConfigError, match="n_moves"):
        make_controller("dvmpc2", params={"n_moves": 0})


def test_a_sweep_carries_the_model_to_every_run(tmp_path) -> None:
    from controller.tuning.evaluators import InlineEvaluator
    from controller.tuning.sweep import sweep

    rows = sweep(["dvmpc1"], [{"mass": 2.14}], model={"mass": 3.0}, trajectory="short",
                 evaluator=InlineEvaluator(), out_dir=tmp_path, plots=False)
    want = evaluate({"controller": "dvmpc1", "trajectory": "short", "params": {},
                     "plant": {"mass": 2.14}, "model": {"mass": 3.0}})
    plain = evaluate({"controller": "dvmpc1", "trajectory": "short", "params": {},
                      "plant": {"mass": 2.14}})
    assert rows[0]["ok"] and rows[0]["itae_s_mm"] == want["itae_s_mm"] != plain["itae_s_mm"]
