"""Plant protocol: the conformance suite on every backend, and backend agreement."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controller.conformance import ConformanceError, check_plant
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
        """Ignores the valve commands: must fail 'mode 1 fills A'."""

        def step(self, command):  # noqa: ANN001, ANN201
            super().step(command)
            return Measurement(self._n * self.ts, self.initial.y0, self.initial.pa0,
                               self.initial.pb0, self.params.supply.p_supply)

    with pytest.raises(ConformanceError, match="mode 1"):
        check_plant(Frozen)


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
