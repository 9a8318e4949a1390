"""The plant FMU under misuse: concurrent builds, state bytes, exit aborts, the
shim's instantiate, physical ranges, runaway states and work bounds, FmuPlant errors."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description

from controller.plant import FmuPlant, PlantError
from plant_fmu import model as model_mod
from plant_fmu.cli import main as plant_main
from plant_fmu.fmu_slave import frame_state, unframe_state
from plant_fmu.model import PlantModel, PlantStepError, simulate
from plant_fmu.params import RANGES, InitialState, ParameterError, PlantParams, range_table

HERE = Path(__file__).parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT / "benchmarks"))
from test_fmu import Logged, _error  # noqa: E402
from test_fmu_c_host import compile_host, host_env  # noqa: E402

# an in-range but numerically unstable plant: huge fill coefficient, tiny dead volume
UNSTABLE = {"c_fill": 4.0e-3, "dead_volume_a": 1.0e-9}


# -- 1. concurrent builds ----------------------------------------------------------
def test_concurrent_builds_each_install_a_whole_fmu(tmp_path):
    out = tmp_path / "cb" / "P.fmu"
    code = "import sys; from plant_fmu.build import build_fmu; build_fmu(sys.argv[1])"
    procs = [subprocess.Popen([sys.executable, "-c", code, str(out)], cwd=ROOT,
                              stderr=subprocess.PIPE, text=True) for _ in range(3)]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-2000:]
    with zipfile.ZipFile(out) as z:
        names = z.namelist()
        assert len(names) == len(set(names))
        shim = z.getinfo("binaries/linux64/PneumaticCylinder.so")
        inner = z.getinfo("binaries/linux64/pythonfmu-export.so")
        assert shim.CRC != inner.CRC and inner.file_size > 10 * shim.file_size
    assert [p.name for p in out.parent.iterdir()] == ["P.fmu"]  # no temporary left
    with FmuPlant(out) as plant:
        plant.reset()
        y = [plant.step((True, False, False, True)).y for _ in range(200)]
    assert y[-1] > y[0]


@pytest.mark.parametrize("make, expect", [
    (lambda d: (d / "afile").write_text("x") and d / "afile", "is a file"),
    (lambda d: (d / "x.fmu").mkdir() or d / "x.fmu", "is a folder"),
    (lambda d: (d / "f").write_text("x") and d / "f" / "P.fmu", "is a file"),
])
def test_build_out_that_cannot_be_written_is_refused_before_building(tmp_path, capsys,
                                                                    make, expect):
    target = make(tmp_path)
    assert plant_main(["build", "--out", str(target)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--out" in err and expect in err, err


def test_demo_writes_its_outputs_atomically(fmu_path, tmp_path):
    from plant_fmu.demo import run_demo

    figures = run_demo(fmu_path, tmp_path / "demo")
    names = sorted(p.name for p in (tmp_path / "demo").iterdir())
    assert names == [".pneumatic-run.lock", "open_loop.csv", "open_loop.json",
                     "open_loop.png"]
    assert json.loads((tmp_path / "demo" / "open_loop.json").read_text()) == pytest.approx(
        {k: v for k, v in figures.items()})


# -- 2. state bytes and states ------------------------------------------------------
def _state_blob(f):
    f.s.setupExperiment(startTime=0.0)
    f.s.enterInitializationMode()
    f.s.exitInitializationMode()
    for k in range(20):
        f.s.setBoolean([f.vr[f"v{i}"] for i in range(1, 5)], [True, False, False, True])
        f.s.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
    st = f.s.getFMUstate()
    blob = bytes(f.s.serializeFMUstate(st))
    f.s.freeFMUstate(st)
    return blob


def _edit(blob, fn):
    state = json.loads(unframe_state(blob))
    fn(state)
    return frame_state(json.dumps(state).encode())


def _set_x(i, value):
    def fn(state):
        state["plant"]["x"][i] = value
    return fn


BAD_BYTES = {
    "random": lambda blob: np.random.default_rng(3).bytes(len(blob)),
    "empty": lambda blob: b"",
    "truncated": lambda blob: blob[: len(blob) // 2],
    "nan_pressure": lambda blob: frame_state(unframe_state(blob).replace(
        b'"x": [', b'"x": [NaN, ', 1)),
    "negative_pressure": lambda blob: _edit(blob, _set_x(2, -1.0e5)),
    "huge_pressure": lambda blob: _edit(blob, _set_x(3, 1.0e12)),
    "string_number": lambda blob: _edit(blob, _set_x(0, "0.3")),
    "valve_command_2": lambda blob: _edit(blob, lambda s: s["plant"]["hist_v"][0].__setitem__(
        -1, 2)),
    "mass_out_of_range": lambda blob: _edit(blob, lambda s: s["params"].__setitem__(
        "mass", 1e300)),
    "not_a_state": lambda blob: b'{"a": 1}',
    "time_beyond_resolution": lambda blob: _edit(blob, lambda s: s["plant"].__setitem__(
        "time", 1e30)),
    "command_after_the_time": lambda blob: _edit(blob, lambda s: (
        s["plant"]["hist_t"][1].append(s["plant"]["time"] + 1.0),
        s["plant"]["hist_v"][1].append(1 - s["plant"]["hist_v"][1][-1]))),
}


@pytest.mark.parametrize("kind", sorted(BAD_BYTES))
def test_deserializing_bad_bytes_is_an_error_with_a_message(fmu_path, kind):
    f = Logged(fmu_path, "deser")
    try:
        blob = _state_blob(f)
        bad = BAD_BYTES[kind](blob)
        assert bad != blob
        _error(f.s.deSerializeFMUstate, bad)
        assert any("fmi2DeSerializeFMUstate refused" in m for m in f.errors()), f.messages
        # the instance is untouched and usable: a valid state still restores
        f.s.doStep(currentCommunicationPoint=0.02, communicationStepSize=1e-3)
        good = f.s.deSerializeFMUstate(blob)
        f.s.setFMUstate(good)
        f.s.freeFMUstate(good)
        f.s.doStep(currentCommunicationPoint=0.02, communicationStepSize=1e-3)
    finally:
        f.close()


def test_in_process_state_load_is_validated():
    m = PlantModel()
    good = m.state_dict()
    for change in (lambda s: s["x"].__setitem__(2, -1.0), lambda s: s["x"].__setitem__(1, 1e4),
                   lambda s: s["x"].__setitem__(0, float("nan")),
                   lambda s: s["hist_t"][0].append(-2e300), lambda s: s.pop("aux"),
                   lambda s: s.__setitem__("time", -1e30),
                   lambda s: (s["hist_t"][2].append(s["time"] + 0.5), s["hist_v"][2].append(1))):
        bad = json.loads(json.dumps(good))
        change(bad)
        with pytest.raises(ParameterError):
            m.load_state_dict(bad)
    assert m.state_dict() == good


def test_wrong_typed_references_are_errors_not_fatal(fmu_path):
    f = Logged(fmu_path, "types")
    try:
        f.s.setupExperiment(startTime=0.0)
        f.s.enterInitializationMode()
        _error(f.s.setReal, [f.vr["v1"]], [1.0])       # a Boolean by setReal
        _error(f.s.getReal, [f.vr["v1"]])
        _error(f.s.setReal, [99999], [1.0])            # no such reference
        _error(f.s.setInteger, [f.vr["mass"]], [2])     # the FMU has no Integers
        assert any("value reference" in m for m in f.errors()), f.messages
        f.still_works()
    finally:
        f.close()


# -- 3. exit aborts -----------------------------------------------------------------
def test_processes_that_ran_the_fmu_exit_cleanly(fmu_path):
    # the benchmark's runs, once per case (Table 1, refused and unstable parameters)
    from exit_aborts import CASES

    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "exit_aborts.py"),
                        "-n", str(len(CASES)), "--fmu", str(fmu_path)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, (r.stdout[-1000:], r.stderr[-2000:])
    assert f"0 aborts in {len(CASES)} runs" in r.stdout, r.stdout


# -- 4. the shim's instantiate --------------------------------------------------------
@pytest.mark.skipif(sys.platform != "linux", reason="the shim is for Linux")
@pytest.mark.parametrize("case", ["bad_resources", "bad_python_home", "import_fails"])
def test_instantiate_failure_is_a_clean_null_with_a_message(fmu_path, tmp_path, case):
    exe = compile_host("c_host_strict.c", tmp_path / "strict")
    md = read_model_description(str(fmu_path))
    unzip = Path(extract(str(fmu_path)))
    try:
        env = host_env()
        resources = (unzip / "resources").as_uri()
        if case == "bad_resources":
            resources = tmp_path.as_uri()
        elif case == "bad_python_home":
            env["PYTHONHOME"] = str(tmp_path / "no-python-here")
        else:  # the slave's import fails: pythonfmu logs it with category NULL
            res = tmp_path / "resources"
            shutil.copytree(unzip / "resources", res)
            (res / "slavemodule.txt").write_text("broken_slave\n")
            (res / "broken_slave.py").write_text("raise ImportError('no numpy here')\n")
            resources = res.as_uri()
        r = subprocess.run([str(exe), str(unzip / "binaries" / "linux64" /
                                          "PneumaticCylinder.so"), resources, md.guid],
                           capture_output=True, text=True, env=env, timeout=300)
    finally:
        shutil.rmtree(unzip, ignore_errors=True)
    assert r.returncode == 4, (r.returncode, r.stderr[-2000:])
    assert "fmi2Instantiate failed" in r.stderr, r.stderr
    if case == "import_fails":
        assert "no numpy here" in r.stderr, r.stderr


# -- 5. physical ranges, types, runaway states ----------------------------------------
@pytest.mark.parametrize("name, value", [("c_fill", 1e10), ("tau_open", 1e6),
                                         ("mass", 1e300), ("pa0", 1e12), ("substep", 1e-12),
                                         ("p_supply", 3e7), ("ydot0", 1e3)])
def test_nonsense_parameters_are_refused_by_the_fmu(fmu_path, name, value):
    f = Logged(fmu_path)
    try:
        f.refuse_parameter(name, value)
        assert any(name in m and "expected" in m for m in f.errors()), f.messages
    finally:
        f.close()


@pytest.mark.parametrize("values", [{"p_supply": "6e5"}, {"mass": True}, {"c_fill": "1e-6"},
                                    {"mass": 1e300}, {"substep": 1e-12}])
def test_strings_bools_and_out_of_range_values_are_refused_in_process(values):
    name = next(iter(values))
    with pytest.raises(ParameterError, match=name):
        PlantParams.from_flat(values)


@pytest.mark.parametrize("kw", [{"pa0": 1e12}, {"pb0": "2e5"}, {"ydot0": False}])
def test_initial_state_ranges_and_types(kw):
    with pytest.raises(ParameterError, match=next(iter(kw))):
        InitialState(**kw)


def test_initial_pressure_bound_is_derived_from_supply():
    InitialState(pa0=1.1e7).check(PlantParams())  # below 20 x 6 bar
    with pytest.raises(ParameterError, match="pa0.*20 p_supply"):
        InitialState(pa0=1.3e7).check(PlantParams())


def test_every_range_holds_its_default_and_is_documented():
    doc = (ROOT / "docs" / "plant.md").read_text()
    assert range_table() in doc
    for name, (rng, _) in RANGES.items():
        default = PlantParams().flat().get(name, getattr(InitialState(), name, None))
        assert rng.contains(default), name


def test_a_state_that_leaves_physics_is_refused_in_process():
    params = PlantParams().with_values(**UNSTABLE)
    commands = np.tile([1.0, 0.0, 0.0, 1.0], (300, 1))
    with pytest.raises(PlantStepError, match="left physics: pa = .* Pa"):
        simulate(params, InitialState(y0=0.0), commands)
    m = PlantModel(params, InitialState(y0=0.0))
    with pytest.raises(PlantStepError, match="left physics"):
        for k in range(300):
            m.step(k * 1e-3, 1e-3, (1, 0, 0, 1))
    assert np.isfinite(m.x).all() and m.pa > 0.0  # x is the last physical state


def test_a_state_that_leaves_physics_is_an_fmu_error_and_the_cause_is_kept(fmu_path):
    params = PlantParams().with_values(**UNSTABLE)
    with FmuPlant(fmu_path, params, InitialState(y0=0.0)) as plant:
        plant.reset()
        with pytest.raises(PlantError, match="left physics") as first:
            for _ in range(300):
                plant.step((True, False, False, True))
        with pytest.raises(PlantError) as later:
            plant.step((True, False, False, True))
    assert "left physics: pa" in str(first.value)
    assert "left physics: pa" in str(later.value), str(later.value)


def test_a_table1_run_passes_the_physics_checks():
    # the checks only refuse; that Table 2 stays digit for digit is checked by
    # running `pneumatic-servo compare` before and after (see the commit message)
    from plant_fmu.demo import demo_commands

    _, valves = demo_commands()
    out = simulate(PlantParams(), InitialState(y0=0.2), valves.astype(float))
    assert np.all(out[:, 2] > 0.0) and np.all(out[:, 2] <= PlantParams().supply.p_supply)


# -- 6. work bounds -----------------------------------------------------------------
def test_a_huge_step_is_refused_before_any_work(fmu_path):
    m = PlantModel()
    with pytest.raises(PlantStepError, match="sub-steps"):
        m.step(0.0, 1.0e6, (1, 0, 0, 1))
    f = Logged(fmu_path)
    try:
        f.s.setupExperiment(startTime=0.0)
        f.s.enterInitializationMode()
        f.s.exitInitializationMode()
        _error(f.s.doStep, currentCommunicationPoint=0.0, communicationStepSize=1.0e6)
        assert any("sub-steps" in m for m in f.errors()), f.messages
    finally:
        f.close()


def test_simulate_refuses_a_result_too_large_before_allocating(monkeypatch):
    monkeypatch.setattr(model_mod, "MAX_SIMULATE_ROWS", 100)
    with pytest.raises(ParameterError, match="MB"):
        simulate(PlantParams(), InitialState(), np.zeros((200, 4)))


# -- 7. FmuPlant -------------------------------------------------------------------
def test_fmu_plant_refuses_a_text_file_with_its_path(tmp_path):
    p = tmp_path / "notes.fmu"
    p.write_text("not a zip\n")
    with pytest.raises(PlantError, match=r"notes\.fmu.*is not an FMU.*ZIP"):
        FmuPlant(p)
    z = tmp_path / "empty.fmu"
    with zipfile.ZipFile(z, "w") as zf:
        zf.writestr("readme.txt", "x")
    with pytest.raises(PlantError, match=r"empty\.fmu.*cannot be read as an FMU"):
        FmuPlant(z)


def test_fmu_slave_messages_keep_the_root_cause(fmu_path):
    f = Logged(fmu_path)
    try:
        f.s.setupExperiment(startTime=0.0)
        f.s.enterInitializationMode()
        f.s.setReal([f.vr["mass"]], [-1.0])
        _error(f.s.exitInitializationMode)
        _error(f.s.setReal, [f.vr["f_ext"]], [1.0])
        _error(f.s.doStep, currentCommunicationPoint=0.0, communicationStepSize=1e-3)
        later = f.errors()[1:]
        assert later and all("mass" in m and "-1.0" in m for m in later), f.messages
    finally:
        f.close()


# -- 8. communication points, start and stop time -------------------------------------
H = 1e-3
OPEN_14 = (True, False, False, True)
OUTPUTS = ("y", "ydot", "pa", "pb")


def _started(f, start=None, stop=None):
    if start is None:
        f.s.setupExperiment(stopTime=stop)  # fmpy's default startTime is 0
    else:
        f.s.setupExperiment(startTime=start, stopTime=stop)
    f.s.enterInitializationMode()
    f.s.exitInitializationMode()


def _step(f, t, h=H, valves=OPEN_14):
    f.s.setBoolean([f.vr[f"v{i}"] for i in range(1, 5)], list(valves))
    f.s.doStep(currentCommunicationPoint=t, communicationStepSize=h)


def _outputs(f):
    return f.s.getReal([f.vr[n] for n in OUTPUTS])


@pytest.mark.parametrize("case, point", [("repeated", 9 * H), ("backwards", 4 * H),
                                         ("ahead", 12 * H), ("nan", float("nan"))])
def test_a_step_not_at_the_fmu_time_is_refused_and_changes_nothing(fmu_path, case, point):
    f = Logged(fmu_path, case)
    try:
        _started(f, 0.0)
        t = 0.0
        for _ in range(10):
            _step(f, t)
            t += H
        before = _outputs(f)
        saved = f.s.getFMUstate()
        _error(_step, f, point)
        (message,) = f.errors()
        assert f"currentCommunicationPoint = {point!r} s" in message, message
        assert f"FMU's time {t!r} s" in message and "tolerance" in message, message
        assert _outputs(f) == before
        # the state before the refused step restores, and stepping goes on from it
        f.s.setFMUstate(saved)
        f.s.freeFMUstate(saved)
        _step(f, t)
        assert _outputs(f)[2] > before[2]
    finally:
        f.close()


def test_the_first_step_must_start_at_the_start_time(fmu_path):
    f = Logged(fmu_path, "first")
    try:
        _started(f, 0.0)
        _error(_step, f, H)  # jumps over [0, H)
        assert "is not the FMU's time 0.0 s" in f.errors()[0], f.messages
    finally:
        f.close()


def test_time_accumulated_in_floating_point_is_accepted(fmu_path):
    # 10 000 steps of t += 1 ms drift from k * 1 ms by many ulps: still consistent
    f, g = Logged(fmu_path, "accumulated"), Logged(fmu_path, "counted")
    try:
        _started(f)
        _started(g)
        t, drifted = 0.0, 0
        for k in range(10_000):
            valves = OPEN_14 if (k // 500) % 2 == 0 else (False, True, True, False)
            _step(f, t, valves=valves)
            _step(g, k * H, valves=valves)
            drifted += t != k * H
            t += H
        assert drifted > 1000 and t != 10.0
        assert _outputs(f) == pytest.approx(_outputs(g), rel=1e-9, abs=1e-12)
        assert not f.errors() and not g.errors(), f.messages + g.messages
    finally:
        f.close()
        g.close()


def test_a_start_time_of_2_5_s_is_the_fmu_time(fmu_path):
    f = Logged(fmu_path, "start")
    try:
        _started(f, 2.5)
        t = 2.5
        for _ in range(100):
            _step(f, t)
            t += H
        assert _outputs(f)[2] > 2.0e5 and not f.errors(), f.messages
    finally:
        f.close()
    f = Logged(fmu_path, "start0")
    try:
        _started(f, 2.5)
        _error(_step, f, 0.0)  # a step from 0 is not the experiment's start
        assert "is not the FMU's time 2.5 s" in f.errors()[0], f.messages
    finally:
        f.close()


@pytest.mark.parametrize("start", [float("nan"), float("inf"), -float("inf"), 1e30])
def test_a_start_time_that_is_not_a_time_is_refused(fmu_path, start):
    f = Logged(fmu_path, "nanstart")
    try:
        _error(f.s.setupExperiment, startTime=start)
        assert any(f"startTime = {start!r}" in m and "refused" in m for m in f.errors()), \
            f.messages
        _error(f.s.enterInitializationMode)  # the FMU stays in error until reset
        f.still_works()
    finally:
        f.close()


@pytest.mark.parametrize("start, stop", [(0.0, -1e-3), (2.0, 1.0), (0.0, float("nan"))])
def test_a_stop_time_before_the_start_time_is_refused(fmu_path, start, stop):
    f = Logged(fmu_path, "stopstart")
    try:
        _error(f.s.setupExperiment, startTime=start, stopTime=stop)
        assert any(f"stopTime = {stop!r}" in m and "stopTime >= startTime" in m
                   for m in f.errors()), f.messages
        f.still_works()
    finally:
        f.close()


def test_a_step_past_a_defined_stop_time_is_refused(fmu_path):
    # FMI 2.0, fmi2SetupExperiment: past a defined stopTime the FMU returns fmi2Error
    f = Logged(fmu_path, "stop")
    try:
        _started(f, 0.0, stop=0.01)
        t = 0.0
        for _ in range(10):  # accumulated t ends an ulp or so past 0.01: accepted
            _step(f, t)
            t += H
        before = _outputs(f)
        _error(_step, f, t)
        assert any("past the stopTime 0.01 s" in m for m in f.errors()), f.messages
        assert _outputs(f) == before
    finally:
        f.close()
    f = Logged(fmu_path, "nostop")
    try:
        _started(f, 0.0)  # no stopTime: stepping on is fine
        for k in range(12):
            _step(f, k * H)
        assert not f.errors(), f.messages
    finally:
        f.close()


@pytest.mark.parametrize("start", [None, 0.0, 1.5])
def test_fmpy_simulate_fmu_runs_from_any_start_time(fmu_path, start):
    from fmpy import simulate_fmu

    kw = {} if start is None else {"start_time": start}
    res = simulate_fmu(str(fmu_path), stop_time=(start or 0.0) + 0.2, output_interval=H, **kw)
    assert res["time"][0] == (start or 0.0)
    assert res["time"][-1] == pytest.approx((start or 0.0) + 0.2, abs=1e-12)
    assert len(res) == 201
