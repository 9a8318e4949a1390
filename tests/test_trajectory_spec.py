"""One trajectory grammar: a spec parses, writes itself back, and every command reads it."""

from __future__ import annotations

from pathlib import Path

import pytest

from controller.config import ConfigError, TrajectorySpec, load_config, trajectory_from_spec
from controller.tuning.objective import evaluate, make_reference, trajectory_spec
from controller.tuning.space import TuningInputError
from controller.tuning.tuner import trajectory_table

SPECS = [
    TrajectorySpec(),
    TrajectorySpec(steps_mm=(100.0, -50.5)),
    TrajectorySpec(steps_mm=(200.0, -200.0), step_period=0.5),  # 'short'
    TrajectorySpec(y_start=0.1),
    TrajectorySpec(y_start=0.15, steps_mm=(1e-3, 2.5), step_period=0.25),
    TrajectorySpec(step_period=0.7),
    TrajectorySpec(kind="sine"),
    TrajectorySpec(kind="sine", amplitude=0.05, frequency_hz=1.0),
    TrajectorySpec(kind="sine", frequency_hz=2.0),
    TrajectorySpec(kind="sine", amplitude=0.2),
    TrajectorySpec(kind="sine", offset=0.25, duration=2.0, amplitude=0.1 / 3),
]


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.to_spec())
def test_a_spec_writes_itself_back(spec: TrajectorySpec) -> None:
    text = spec.to_spec()
    assert str(spec) == text
    assert TrajectorySpec.parse(text) == spec
    assert trajectory_from_spec(text, TrajectorySpec()) == spec


def test_a_csv_spec_writes_itself_back(tmp_path: Path) -> None:
    f = tmp_path / "ref.csv"
    f.write_text("t,y_ref\n0,0.3\n1,0.35\n")
    spec = TrajectorySpec(kind="csv", file=str(f))
    assert TrajectorySpec.parse(spec.to_spec()) == spec
    assert TrajectorySpec.parse(str(f)) == spec


@pytest.mark.parametrize("spec", [*SPECS[1:]], ids=lambda s: s.to_spec())
def test_the_table_the_tuner_writes_loads_back_to_the_same_spec(
        tmp_path: Path, spec: TrajectorySpec) -> None:
    from controller.tuning.paramfile import dumps

    p = tmp_path / "t.toml"
    p.write_text(dumps({"trajectory": trajectory_table(spec.to_spec())}))
    assert load_config(p).trajectory == spec


def test_short_is_a_multistep_in_the_one_grammar() -> None:
    short = TrajectorySpec.parse("short")
    assert short == TrajectorySpec(steps_mm=(200.0, -200.0), step_period=0.5)
    assert trajectory_spec("short") == short  # tune and sweep read the same grammar
    with pytest.raises(ConfigError, match="--trajectory 'short:1'"):
        TrajectorySpec.parse("short:1")


def test_named_fields_and_their_ranges() -> None:
    s = TrajectorySpec.parse("sine:0.1:offset=0.25:duration=2")
    assert (s.amplitude, s.offset, s.duration) == (0.1, 0.25, 2.0)
    m = TrajectorySpec.parse("multistep:100:step_period=0.5:y_start=0.1")
    assert (m.steps_mm, m.step_period, m.y_start) == ((100.0,), 0.5, 0.1)
    for bad, words in (("sine:duration=0", "duration"), ("sine:colour=1", "unknown field"),
                       ("sine:0.1:amplitude=0.2", "given twice"),
                       ("multistep:offset=0.2", "unknown field 'offset'"),
                       ("multistep:1:step_period=-1", "step_period")):
        with pytest.raises(ConfigError, match=words):
            TrajectorySpec.parse(bad)


def test_the_reference_is_built_on_the_plant_stroke_not_0_6_m() -> None:
    """A 1 m cylinder runs a step to 0.8 m (the tuning path built every reference on a
    hard-coded 0.6 m stroke and refused it)."""
    ref = make_reference("multistep:600", 1.0)
    assert ref.pos.max() == pytest.approx(0.8)
    with pytest.raises(TuningInputError, match="--trajectory 'multistep:600'.*stroke"):
        make_reference("multistep:600", 0.6)
    res = evaluate({"controller": "smc3", "trajectory": "multistep:600:step_period=0.3",
                    "plant": {"stroke": 1.0}})
    assert res["ok"], res["error"]
