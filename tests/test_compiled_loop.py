"""The compiled in-process loop (controller.loop) against the FMU path, bit for bit.

The FMU path is the plant FMU through fmpy with the Python loop
(:func:`controller.experiment.run_python_loop`), the controllers and sensors stepped
one sample at a time through their Python classes; the compiled path is
:func:`controller.experiment.run_closed_loop` on the in-process plant, which runs
:func:`controller.loop.run_compiled`. Every array and metric must be identical.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controller import kernels
from controller.dvmpc import DVMPC1_DEFAULT, DVMPC2_DEFAULT, Dvmpc, make_dvmpc1, make_dvmpc2
from controller.experiment import run_closed_loop, run_python_loop
from controller.loop import compiled_run_possible, run_compiled
from controller.modes import SEVEN_MODES
from controller.plant import FmuPlant, InProcessPlant
from controller.references import multistep
from controller.sensors import SensorConfig, SensorLayer
from controller.smc import Smc3, Smc3Config
from plant_fmu.params import InitialState, PlantParams

ARRAYS = ("t", "y_ref", "y", "y_true", "ydot_true", "pa", "pb", "mode", "valves")
#: stats that do not depend on the machine (the solve times do)
COUNTS = ("solves", "infeasible", "nodes_mean", "euler_steps_mean", "budget_cut_solves",
          "budget_gap_max")

CASES = {
    "smc3": (lambda: Smc3(), 2.14, SensorConfig()),
    "smc3-hold2-testbed-0.95kg": (lambda: Smc3(Smc3Config(hold_samples=2)), 0.95,
                                  SensorConfig.testbed(seed=7)),
    "smc3-seven-modes": (lambda: Smc3(mode_set=SEVEN_MODES), 2.14, SensorConfig.ideal()),
    "dvmpc1-testbed-3.36kg": (lambda: make_dvmpc1(), 3.36, SensorConfig.testbed(seed=2)),
    "dvmpc2": (lambda: make_dvmpc2(), 2.14, SensorConfig()),
    "dvmpc2-testbed-0.95kg": (lambda: make_dvmpc2(), 0.95, SensorConfig.testbed(seed=4)),
    "dvmpc2-warm-terminal-seven": (
        lambda: make_dvmpc2(dataclasses.replace(DVMPC2_DEFAULT, n_moves=2, n_delta=8,
                                                warm_start=True, hold_samples=8,
                                                lyapunov_reference="terminal"),
                            mode_set=SEVEN_MODES), 2.14, SensorConfig.testbed(seed=5)),
    # the step budget binds (seven modes, the paper's horizon): cut solves alike too
    "dvmpc7-budget-cut": (
        lambda: make_dvmpc2(dataclasses.replace(DVMPC2_DEFAULT, modes="seven",
                                                budget_steps=4500)), 2.14, SensorConfig()),
    "dvmpc1-no-preview-sdfs": (
        lambda: make_dvmpc1(dataclasses.replace(DVMPC1_DEFAULT, preview=False,
                                                search="sdfs")), 2.14, SensorConfig()),
}


def _assert_same(a, b) -> None:
    for name in ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert np.array_equal(x, y, equal_nan=True), f"{name} differs"
    ma, mb = dataclasses.asdict(a.metrics), dataclasses.asdict(b.metrics)
    assert ma.keys() == mb.keys()
    for k in ma:
        assert np.array_equal(np.asarray(ma[k], dtype=float), np.asarray(mb[k], dtype=float),
                              equal_nan=True), f"metric {k} differs"
    for k in COUNTS:
        assert a.stats.get(k) == b.stats.get(k), k
    assert a.solve_times_us.size == b.solve_times_us.size
    assert (a.noise_seed, a.mode_labels, a.controller, a.mass) == \
        (b.noise_seed, b.mode_labels, b.controller, b.mass)


@pytest.mark.parametrize("case", sorted(CASES))
def test_compiled_loop_equals_fmu_path(case, fmu_path):
    make, mass, sensors = CASES[case]
    params = PlantParams().with_values(mass=mass)
    ref = multistep()
    initial = InitialState(y0=ref.y_start)
    with FmuPlant(fmu_path, params, initial) as plant:
        ctl = make()
        fmu = run_python_loop(plant, ctl, ref, SensorLayer(sensors), initial, mass)
        fmu_end = plant.true_state
    with InProcessPlant(params, initial) as plant:
        ctl2 = make()
        layer = SensorLayer(sensors)
        assert compiled_run_possible(plant, ctl2, layer)
        fast = run_closed_loop(plant, ctl2, ref, layer, initial, mass)
        # the plant is left where the run ended, as the Python loop leaves it
        assert plant.true_state == fmu_end
    _assert_same(fmu, fast)
    assert ctl.mode == ctl2.mode and ctl.stats()["solves"] == ctl2.stats()["solves"]
    if isinstance(ctl2, Dvmpc):
        assert fast.solve_times_us.size == fast.stats["solves"] > 0
        assert np.all(fast.solve_times_us > 0)  # timed inside the compiled loop
        assert ctl2.record.nodes == ctl.record.nodes
        assert ctl2.record.infeasible_times == ctl.record.infeasible_times
        if case.endswith("budget-cut"):
            assert fast.stats["budget_cut_solves"] > 0


def test_a_second_compiled_run_repeats_the_first():
    """Everything is reset by the run: the noise stream, the filters, the controller."""
    ref = multistep()
    ctl = make_dvmpc2()
    layer = SensorLayer(SensorConfig.testbed(seed=3))
    with InProcessPlant() as plant:
        a = run_compiled(plant, ctl, ref, layer)
        b = run_compiled(plant, ctl, ref, layer)
    _assert_same(a, b)
    assert a.stats["solves"] == b.stats["solves"] == 1000


def test_a_subclass_takes_the_python_loop():
    """A subclass may override a method (a recording solve): not reproduced by the
    compiled loop, so run_closed_loop steps it in Python."""

    class Recording(Dvmpc):
        calls = 0

        def solve(self, x0, yd, vd, prev_mode):
            Recording.calls += 1
            return super().solve(x0, yd, vd, prev_mode)

    base = make_dvmpc1()
    ctl = Recording(base.config, base.mode_set, base.model, base.ts, name="dvmpc1")
    Recording.calls = 0  # not the warm-up solve of the constructor
    with InProcessPlant() as plant:
        assert not compiled_run_possible(plant, ctl, SensorLayer())
        res = run_closed_loop(plant, ctl, multistep())
    assert Recording.calls == res.stats["solves"] == 1000


@pytest.mark.parametrize("n", [1, 7, 4000])
def test_noise_block_is_the_per_sample_stream(n):
    cfg = SensorConfig.testbed(seed=11, noise_pa=250.0)
    rng = np.random.default_rng(11)
    per_sample = np.array([rng.normal(0.0, 250.0, 3) for _ in range(n)])
    assert np.array_equal(cfg.noise_block(n), per_sample)
    assert not np.any(SensorConfig().noise_block(n))


@pytest.mark.parametrize("gap", [2, 3, 4, 9])
def test_skipped_samples_repeat_the_last_command(gap):
    """shift_past after ``gap - 1`` skipped samples is the last command pushed
    ``gap - 1`` times (what the valves did over them)."""
    rng = np.random.default_rng(gap)
    past = rng.integers(0, 2, (4, 4)).astype(float)
    shifted = past.copy()
    kernels.shift_past(shifted, gap)
    pushed = past.copy()
    last = past[-1].copy()
    for _ in range(gap - 1):
        kernels.push_past(pushed, last)
    assert np.array_equal(shifted, pushed)


def test_solve_clock_is_perf_counter_ns():
    """kernels.now_ns (clock_gettime from compiled code) reads perf_counter_ns's clock."""
    import time

    kernels.now_ns()
    for _ in range(100):
        a = time.perf_counter_ns()
        b = kernels.now_ns()
        c = time.perf_counter_ns()
        assert a <= b <= c


def test_cache_stamp_depends_on_files_not_on_imports(tmp_path):
    """A compiled function's cache stamp covers the physics, its file and what it calls,
    and nothing a process happened to import too (else two processes importing
    different modules recompile each other's caches, ~20 s per tuning worker)."""
    from controller.search import sdfs
    from plant_fmu import jit

    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("x = 1\n")
    b.write_text("y = 2\n")
    loop_stamp = jit.source_stamp(kernels.__file__)
    search_stamp = jit.source_stamp(sdfs.__file__)
    try:
        jit.stamp_with_physics(str(a))
        jit.stamp_with_physics(str(b), str(a))
        assert jit.source_stamp(kernels.__file__) == loop_stamp
        assert jit.source_stamp(sdfs.__file__) == search_stamp
        before = jit.source_stamp(str(b))
        a.write_text("x = 10\n")  # a dependency changed: b's code is stale
        assert jit.source_stamp(str(b)) != before
    finally:
        for f in (a, b):
            jit._EXTRA.pop(str(f), None)


@pytest.mark.parametrize("name, value", [("P_MASS", float("nan")), ("P_SUPPLY", 1e30)])
def test_a_failing_plant_step_is_reported_as_by_the_python_loop(name, value):
    """The same PlantError text (time, cause, state) and the plant left in the state
    before the failed step, on a plant whose parameter vector was corrupted."""
    from controller.plant import PlantError
    from plant_fmu import layout

    said, state = [], []
    for run in (run_python_loop, run_compiled):
        plant = InProcessPlant()
        plant.model.prm[getattr(layout, name)] = value
        with pytest.raises(PlantError) as err:
            run(plant, Smc3(), multistep())
        said.append(str(err.value))
        state.append(plant.true_state)
    assert said[0] == said[1] and "failed" in said[0]
    assert state[0] == state[1]
