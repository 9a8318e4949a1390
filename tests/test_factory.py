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


# --- dvmpc7: one controller list, every command ------------------------------------

def test_the_controller_list_is_written_once() -> None:
    """``("smc3", "dvmpc1", "dvmpc2")`` was written in factory.py and hil/cli.py and
    derived from the tuning spaces: a new controller reached some commands only."""
    literal = []
    for f in [*ROOT.joinpath("controller").rglob("*.py"), *ROOT.joinpath("hil").rglob("*.py"),
              *ROOT.joinpath("benchmarks").glob("*.py")]:
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Tuple) and len(node.elts) >= 3 and all(
                    isinstance(e, ast.Constant) and e.value in ("smc3", "dvmpc1", "dvmpc2",
                                                                "dvmpc7")
                    for e in node.elts):
                literal.append(f.relative_to(ROOT).as_posix())
    assert literal == ["controller/config.py"]
    import dataclasses

    from controller import compare, config, factory
    from controller.tuning import space
    from hil import cli as hil_cli

    assert config.CONTROLLERS == ("smc3", "dvmpc1", "dvmpc2", "dvmpc7")
    for mod in (compare, factory, space, hil_cli):
        assert mod.CONTROLLERS is config.CONTROLLERS, mod.__name__
    assert tuple(space.SPACES) == config.CONTROLLERS
    fields = [f.name for f in dataclasses.fields(config.ExperimentConfig)]
    assert all(c in fields for c in config.CONTROLLERS)


def test_dvmpc7_is_dvmpc2_over_the_seven_modes(tmp_path) -> None:
    from controller.modes import PAPER_THREE_MODES, SEVEN_MODES

    c7, c2 = make_controller("dvmpc7"), make_controller("dvmpc2")
    assert c7.name == "dvmpc7" and c7.mode_set is SEVEN_MODES
    assert c2.mode_set is PAPER_THREE_MODES
    # the same formulation, both warm-started by default (an exact search either way)
    assert c7.config.warm_start and c2.config.warm_start
    assert dataclasses_replace_modes(c7.config) == c2.config
    # a [dvmpc7] table takes [dvmpc2]'s keys and reaches only dvmpc7
    p = tmp_path / "p.toml"
    p.write_text("[dvmpc7]\nn_moves = 3\nn_delta = 20\nlambda2 = 1.0\n")
    cfg = load_config(p)
    c7 = make_controller("dvmpc7", cfg)
    assert (c7.config.n_moves, c7.config.n_delta, c7.config.lambda2) == (3, 20, 1.0)
    assert make_controller("dvmpc2", cfg).config.n_moves == 4
    # modes in [dvmpc2] and [dvmpc1] too: the same key, another mode set
    p.write_text('[dvmpc2]\nmodes = "seven"\n[dvmpc1]\nmodes = "seven"\n'
                 '[dvmpc7]\nmodes = "paper-3"\n')
    cfg = load_config(p)
    assert make_controller("dvmpc2", cfg).mode_set is SEVEN_MODES
    assert make_controller("dvmpc1", cfg).mode_set is SEVEN_MODES
    assert make_controller("dvmpc7", cfg).mode_set is PAPER_THREE_MODES


def dataclasses_replace_modes(conf):
    import dataclasses

    return dataclasses.replace(conf, modes="paper-3")


def test_dvmpc7_reaches_the_tuning_path_with_its_modes() -> None:
    task = {"controller": "dvmpc7", "trajectory": "short", "params": {"n_moves": 2}}
    r7 = evaluate(task)
    r2 = evaluate({**task, "controller": "dvmpc2"})
    r2_seven = evaluate({**task, "controller": "dvmpc2",
                         "params": {"n_moves": 2, "modes": "seven"}})
    assert r7["ok"] and r2["ok"] and r2_seven["ok"]
    assert r7["itae_s_mm"] != r2["itae_s_mm"]  # another mode set, another control
    assert r7["itae_s_mm"] == r2_seven["itae_s_mm"]  # and exactly DVMPC2's over it


@pytest.mark.parametrize(("table", "words"), [
    ('modes = "sevn"', ["[dvmpc7]", "modes = 'sevn'", "unknown mode set"]),
    ("modes = [[1, 0, 0]]", ["[dvmpc7]", "modes = [[1, 0, 0]]", "at least 2 modes"]),
    ("modes = [[1, 0, 0], [0, 0, 0, 0]]", ["[dvmpc7]", "row 1 = [1, 0, 0] has 3 entries"]),
    ("modes = [[1, 0, 0, 1], [1, 0, 0, 1]]", ["[dvmpc7]", "rows 1 and 2 are both"]),
    ("modes = [[true, false, false, true], [0, 0, 0, 0]]", ["[dvmpc7]", "is a bool"]),
    ("modes = [[1.0, 0, 0, 1], [0, 0, 0, 0]]", ["[dvmpc7]", "is a float"]),
    ("modes = []", ["[dvmpc7]", "modes = []", "empty array"]),
    ("modes = 7", ["[dvmpc7]", "modes = 7", "got an integer"]),
    ("n_moves = 6\nn_delta = 64", ["[dvmpc7]", "7 modes", "Euler steps"]),
])
def test_bad_dvmpc7_tables_are_refused_at_load(tmp_path, table: str, words: list[str]) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(f"[dvmpc7]\n{table}\n")
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    msg = str(exc.value)
    for w in [str(p), *words]:
        assert w in msg, msg


def test_bad_modes_are_refused_by_the_tuning_path(tmp_path) -> None:
    from controller.tuning.paramfile import load_controller_params

    p = tmp_path / "bad.toml"
    p.write_text("[dvmpc7]\nmodes = [[1, 0, 0, 2], [0, 0, 0, 0]]\n")
    with pytest.raises(TuningInputError, match=r"\[dvmpc7\].*modes = \[\[1, 0, 0, 2\]"):
        load_controller_params(p, "dvmpc7")
