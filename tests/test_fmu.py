"""The plant FMU driven through fmpy: validation, identity with the core, state, errors."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

from plant_fmu.demo import demo_commands
from plant_fmu.interface import INPUTS, OUTPUTS, PARAMETERS
from plant_fmu.model import simulate
from plant_fmu.params import InitialState, PlantParams

OUT = ("y", "ydot", "pa", "pb")


class Slave:
    """A small test driver around fmpy's FMU2Slave that keeps the log."""

    def __init__(self, fmu, name="s", **params):
        self.md = read_model_description(str(fmu))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.dir = extract(str(fmu))
        self.log: list[str] = []

        def logger(component, instance, status, category, message):
            self.log.append(message.decode())

        self.s = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                           modelIdentifier=self.md.coSimulation.modelIdentifier,
                           instanceName=name, fmiCallLogger=None)
        self.s.instantiate(loggingOn=True, callbacks=None)
        self._logger = logger
        self.init(**params)

    def init(self, **params):
        self.s.setupExperiment(startTime=0.0)
        self.s.enterInitializationMode()
        if params:
            self.s.setReal([self.vr[k] for k in params], list(params.values()))
        self.s.exitInitializationMode()

    def step(self, k, valves, h=1e-3, f_ext=None):
        self.s.setBoolean([self.vr[f"v{i}"] for i in range(1, 5)], [bool(b) for b in valves])
        if f_ext is not None:
            self.s.setReal([self.vr["f_ext"]], [f_ext])
        self.s.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
        return self.s.getReal([self.vr[n] for n in OUT])

    def run(self, valves, h=1e-3, k0=0):
        return np.array([self.step(k0 + k, v, h) for k, v in enumerate(valves)])

    def close(self):
        self.s.freeInstance()
        shutil.rmtree(self.dir, ignore_errors=True)


@pytest.fixture
def slave(fmu_path):
    s = Slave(fmu_path, y0=0.2)
    yield s
    s.close()


def test_validate_fmu_reports_no_problems(fmu_path):
    assert validate_fmu(str(fmu_path)) == []


def test_variable_names_are_the_contract(fmu_path):
    md = read_model_description(str(fmu_path))
    by = {v.name: v for v in md.modelVariables}
    for name in ("v1", "v2", "v3", "v4"):
        assert by[name].type == "Boolean" and by[name].causality == "input"
        assert by[name].variability == "discrete"
    assert by["f_ext"].causality == "input" and by["f_ext"].unit == "N"
    for name, unit in (("y", "m"), ("ydot", "m/s"), ("pa", "Pa"), ("pb", "Pa")):
        assert by[name].causality == "output" and by[name].unit == unit
    for name in ("mass", "p_supply", "p_atm", "y0", "pa0", "pb0"):
        assert by[name].causality == "parameter"
    assert {v.name for v in md.modelVariables} == {
        v.name for v in (*INPUTS, *OUTPUTS, *PARAMETERS)}
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate


def test_fmu_and_in_process_core_are_bit_identical(slave):
    _, valves = demo_commands(duration=2.0)
    fmu = slave.run(valves)
    ref = simulate(PlantParams(), InitialState(y0=0.2), valves.astype(float))
    assert np.array_equal(fmu, ref[1:, :4])


@pytest.mark.parametrize("h", [5e-4, 2e-3, 3.7e-4])
def test_any_step_size(fmu_path, h):
    n = int(0.6 / h)
    _, valves = demo_commands(duration=n * h, ts=h)
    s = Slave(fmu_path, y0=0.2)
    try:
        fmu = s.run(valves, h=h)
    finally:
        s.close()
    ref = simulate(PlantParams(), InitialState(y0=0.2), valves.astype(float), step=h)
    assert np.array_equal(fmu, ref[1:, :4])
    assert np.ptp(fmu[:, 0]) > 0.05


def test_state_roundtrip_and_serialization_reproduce_the_continuation(slave):
    _, valves = demo_commands(duration=2.0)
    slave.run(valves[:1199])
    # change the command right before the snapshot: the pending delay is state too
    slave.step(1199, (0, 1, 1, 0))
    state = slave.s.getFMUstate()
    blob = slave.s.serializeFMUstate(state)
    first = slave.run(valves[1200:], k0=1200)
    slave.s.setFMUstate(state)
    again = slave.run(valves[1200:], k0=1200)
    restored = slave.s.deSerializeFMUstate(blob)
    slave.s.setFMUstate(restored)
    third = slave.run(valves[1200:], k0=1200)
    slave.s.freeFMUstate(state)
    slave.s.freeFMUstate(restored)
    assert np.array_equal(first, again) and np.array_equal(first, third)


def test_two_instances_are_independent(fmu_path):
    _, valves = demo_commands(duration=1.0)
    a = Slave(fmu_path, "a", y0=0.2, mass=2.14)
    b = Slave(fmu_path, "b", y0=0.3, mass=0.95)
    try:
        ya, yb = [], []
        for k, v in enumerate(valves):
            ya.append(a.step(k, v))
            yb.append(b.step(k, v))
    finally:
        a.close()
        b.close()
    ra = simulate(PlantParams(mass=2.14), InitialState(y0=0.2), valves.astype(float))
    rb = simulate(PlantParams(mass=0.95), InitialState(y0=0.3), valves.astype(float))
    assert np.array_equal(np.array(ya), ra[1:, :4])
    assert np.array_equal(np.array(yb), rb[1:, :4])


def test_reset_starts_over(slave):
    _, valves = demo_commands(duration=0.5)
    first = slave.run(valves)
    slave.s.reset()
    slave.init(y0=0.2)
    assert np.array_equal(slave.run(valves), first)


def _error(fn, *args, **kwargs):
    """``fn`` returns fmi2Error (fmpy raises FMICallException for it)."""
    with pytest.raises(Exception) as err:
        fn(*args, **kwargs)
    assert "status 3 (error)" in str(err.value), str(err.value)


def _refused(slave_obj):
    """The next doStep is refused with fmi2Error."""
    _error(slave_obj.doStep, currentCommunicationPoint=0.0, communicationStepSize=1e-3)


class Logged:
    """An FMU2Slave whose log messages (status, text) are kept."""

    def __init__(self, fmu_path, name="bad"):
        from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

        self.md = read_model_description(str(fmu_path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.dir = extract(str(fmu_path))
        self.messages: list[tuple[int, str]] = []

        def log(env, instance, status, category, message):
            self.messages.append((status, message.decode()))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(log)
        cb.allocateMemory = cb.allocateMemory
        self._cb = cb
        self.s = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                           modelIdentifier=self.md.coSimulation.modelIdentifier,
                           instanceName=name)
        self.s.instantiate(loggingOn=True, callbacks=cb)

    def errors(self):
        return [m for st, m in self.messages if st >= 3]

    def still_works(self):
        """After an error: reset, initialize and step once (the instance survived)."""
        self.s.reset()
        self.s.setupExperiment(startTime=0.0)
        self.s.enterInitializationMode()
        self.s.exitInitializationMode()
        self.s.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)

    def refuse_parameter(self, name, value):
        """Set parameter ``name`` to ``value`` in initialization: exiting it is an error."""
        self.s.setupExperiment(startTime=0.0)
        self.s.enterInitializationMode()
        self.s.setReal([self.vr[name]], [value])
        _error(self.s.exitInitializationMode)

    def close(self):
        self.s.freeInstance()
        shutil.rmtree(self.dir, ignore_errors=True)


@pytest.mark.parametrize("name, value", [("mass", 0.0), ("mass", -2.0), ("stroke", 0.0),
                                         ("c_dis", -6.1e-9), ("y0", 0.75)])
def test_bad_parameters_are_refused_with_a_message(fmu_path, name, value):
    f = Logged(fmu_path)
    try:
        f.refuse_parameter(name, value)
        _refused(f.s)
        assert any(name in m and repr(value) in m for m in f.errors()), f.messages
        # the instance survives: it can still be read, reset and used
        assert len(f.s.getReal([f.vr["y"]])) == 1
        f.still_works()
    finally:
        f.close()


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_input_is_refused_and_the_old_value_kept(fmu_path, value):
    f = Logged(fmu_path)
    try:
        f.s.setupExperiment(startTime=0.0)
        f.s.enterInitializationMode()
        f.s.exitInitializationMode()
        f.s.setReal([f.vr["f_ext"]], [10.0])
        f.s.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)
        _error(f.s.setReal, [f.vr["f_ext"]], [value])
        assert f.s.getReal([f.vr["f_ext"]]) == [10.0]
        _refused(f.s)
        assert any("f_ext" in m and repr(value) in m for m in f.errors()), f.messages
    finally:
        f.close()


def test_calls_in_the_wrong_state_are_refused(fmu_path):
    f = Logged(fmu_path, "early")
    try:
        _refused(f.s)
        assert any("doStep" in m for m in f.errors()), f.messages
        f.s.reset()
        _error(f.s.exitInitializationMode)  # before enterInitializationMode
    finally:
        f.close()


BUILD_AFTER_RUN = r"""
import shutil, sys, zipfile
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
fmu = sys.argv[1]
md = read_model_description(fmu)
d = extract(fmu)
s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
              instanceName="first")
s.instantiate()   # pythonfmu is now imported from the FMU's embedded copy
import pythonfmu
print("pythonfmu from", pythonfmu.__file__)
from plant_fmu.build import build_fmu
out = build_fmu(sys.argv[2])
print(sorted(n for n in zipfile.ZipFile(out).namelist() if n.startswith("binaries/")))
s.freeInstance()
shutil.rmtree(d, ignore_errors=True)
"""


def test_a_build_after_an_fmu_ran_in_the_process_still_has_the_binaries(fmu_path, tmp_path):
    import subprocess
    import sys

    script = tmp_path / "build_after_run.py"
    script.write_text(BUILD_AFTER_RUN)
    r = subprocess.run([sys.executable, str(script), str(fmu_path), str(tmp_path / "b.fmu")],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "binaries/linux64/pythonfmu-export.so" in r.stdout, r.stdout
    assert "binaries/linux64/PneumaticCylinder.so" in r.stdout
