"""Plant protocol: the conformance suite on every backend, and backend agreement."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controller.conformance import (
    ConformanceError,
    check_mode_1,
    check_physics,
    check_plant,
    check_protocol,
    check_valve_delay,
)
from controller.plant import FmuPlant, InProcessPlant, Measurement, PlantError
from plant_fmu.params import InitialState, PlantParams


@pytest.fixture(params=["inprocess", "fmu"])
def factory(request: pytest.FixtureRequest):
    if request.param == "inprocess":
        return InProcessPlant
    path = request.getfixturevalue("fmu_path")
    return lambda: FmuPlant(path)


def test_conformance(factory) -> None:
    check_plant(factory)


def test_conformance_detects_a_broken_backend() -> None:
    class Frozen(InProcessPlant):
        """Ignores the valve commands: no flow after tau_open, no fill in mode 1."""

        def step(self, command):
            super().step(command)
            return Measurement(self._n * self.ts, self.initial.y0, self.initial.pa0,
                               self.initial.pb0, self.params.supply.p_supply)

    with pytest.raises(ConformanceError, match="valve delay.*later than tau_open"):
        check_plant(Frozen)
    with Frozen() as plant, pytest.raises(ConformanceError, match="mode 1 fills A"):
        check_mode_1(plant, PlantParams())


@pytest.mark.parametrize("values", [
    {"tau_open": 0.006},                                  # slower valves than Table 1
    {"tau_open": 0.002, "tau_close": 0.0005},             # faster ones
    {"c_choked": 2.65e-9, "c_fill": 1.7e-7, "c_dis": 6.1e-10},  # valves 10x smaller
    {"mass": 20.0, "p_supply": 3.0e5},                    # another rig
], ids=["tau_open-6ms", "tau_open-2ms", "small-valves", "heavy-low-supply"])
def test_another_parameter_set_passes_with_its_own_figures(values, fmu_path: Path) -> None:
    """The protocol checks hold for any plant, the physics checks are computed from the
    plant's own parameters (not Table 1's 3 ms delay and +1e4 Pa)."""
    params = PlantParams().with_values(**values)
    for factory in (lambda: InProcessPlant(params), lambda: FmuPlant(fmu_path, params)):
        check_protocol(factory)
        check_physics(factory, params)
        check_plant(factory, params=params)


def test_physics_checks_use_the_parameters_they_are_given() -> None:
    slow = PlantParams().with_values(tau_open=0.006)
    fast = PlantParams().with_values(tau_open=0.002)
    early = pytest.raises(ConformanceError, match="valve delay.*before tau_open = 4 ms")
    with InProcessPlant(fast) as plant, early:  # a 2 ms valve is not a 4 ms one
        check_valve_delay(plant, PlantParams())
    early = pytest.raises(ConformanceError, match="valve delay.*before tau_open = 6 ms")
    with InProcessPlant(PlantParams()) as plant, early:  # a 4 ms valve is not a 6 ms one
        check_valve_delay(plant, slow)
    late = pytest.raises(ConformanceError, match="valve delay.*later than")
    with InProcessPlant(slow) as plant, late:  # nor a 2 ms one: it opens too late
        check_valve_delay(plant, fast)
    small = PlantParams().with_values(c_choked=2.65e-10, c_fill=1.7e-8, c_dis=6.1e-11)
    with pytest.raises(ConformanceError, match="mode 1 fills A.*its parameters give"):
        check_physics(lambda: InProcessPlant(small), PlantParams())


class _NoisyRig(InProcessPlant):
    """A stand-in for a real rig: its pressure readings carry sensor noise."""

    def __init__(self) -> None:
        super().__init__()
        self._rng = np.random.default_rng()

    def _measure(self) -> Measurement:
        m = super()._measure()
        return Measurement(m.t, m.y, m.pa + float(self._rng.normal(0, 500.0)),
                           m.pb + float(self._rng.normal(0, 500.0)), m.p_supply)


def test_a_noisy_rig_passes_the_protocol_checks_but_not_exact_physics() -> None:
    check_protocol(_NoisyRig, deterministic=False)
    with pytest.raises(ConformanceError, match="determinism"):
        check_protocol(_NoisyRig)
    with pytest.raises(ConformanceError, match="rest"):
        check_physics(_NoisyRig, PlantParams())


def test_backends_identical_on_random_commands(fmu_path: Path) -> None:
    rng = np.random.default_rng(7)
    # random valve patterns held for random durations (1-40 ms), 1.5 s in all
    cmds = []
    while len(cmds) < 1500:
        c = tuple(bool(v) for v in rng.integers(0, 2, 4))
        cmds += [c] * int(rng.integers(1, 41))
    cmds = cmds[:1500]
    params = PlantParams(mass=3.36)
    init = InitialState(y0=0.25, pa0=2.0e5, pb0=1.5e5)
    with InProcessPlant(params, init) as a, FmuPlant(fmu_path, params, init) as b:
        ta = [a.reset()] + [a.step(c) for c in cmds]
        tb = [b.reset()] + [b.step(c) for c in cmds]
    ya = np.array([m.y for m in ta])
    assert np.ptp(ya) > 0.01  # the piston really moved
    assert ta == tb  # same core, same numbers: bit-identical


def test_fmu_missing_file(tmp_path: Path) -> None:
    with pytest.raises(PlantError, match="no such file"):
        FmuPlant(tmp_path / "nope.fmu")


def test_step_before_reset_on_fmu(fmu_path: Path) -> None:
    with FmuPlant(fmu_path) as p, pytest.raises(PlantError, match="reset"):
        p.step((False,) * 4)


def test_the_fmu_cache_lives_in_the_build(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                          fmu_path: Path) -> None:
    """plant_fmu.build owns the build cache; controller.plant only turns its errors into
    PlantError."""
    import controller.plant as cplant
    from plant_fmu import build

    monkeypatch.setenv(build.FMU_ENV, str(fmu_path))
    assert build.default_fmu_path() == fmu_path == cplant.default_fmu_path()
    monkeypatch.setenv(build.FMU_ENV, str(tmp_path / "none.fmu"))
    with pytest.raises(build.BuildError, match="PNEUMATIC_SERVO_FMU.*no such FMU file"):
        build.default_fmu_path()
    with pytest.raises(PlantError, match="PNEUMATIC_SERVO_FMU.*no such FMU file"):
        FmuPlant()
    monkeypatch.delenv(build.FMU_ENV)
    cached = build.default_fmu_path()  # built once per source digest, then reused
    assert build.source_digest() in str(cached) and cached.is_file()
    assert build.default_fmu_path() == cached
