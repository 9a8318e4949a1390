"""Physics invariants, valve timing and sub-step convergence of the compiled core."""

import numpy as np
import pytest

from plant_fmu import core
from plant_fmu.demo import demo_commands
from plant_fmu.model import PlantModel, simulate
from plant_fmu.params import InitialState, PlantParams

P = PlantParams()
PRM = P.vector()
MODE1 = (1.0, 0.0, 0.0, 1.0)


def run(commands, initial=None, params=P, step=1e-3, f_ext=None):
    initial = InitialState() if initial is None else initial
    return simulate(params, initial, np.asarray(commands, float), step, f_ext)


def test_flow_laws_as_written_inside_their_ranges():
    ps, p0, cf, cd, cc, r = 6e5, 1e5, 1.7e-6, 6.1e-9, 2.65e-8, 0.53
    assert core.lambda_fill(2e5, ps, cf, cc, r) == cc * ps  # choked, (16)
    assert core.lambda_fill(4e5, ps, cf, cc, r) == pytest.approx(cf * np.sqrt(2e5))
    assert core.lambda_dis(4e5, p0, cd, cc, r) == cc * 4e5  # choked, (17)
    assert core.lambda_dis(1.5e5, p0, cd, cc, r) == pytest.approx(cd * 0.5e5)
    # no flow at equal pressures, and reversed flow outside the written ranges
    assert core.lambda_fill(ps, ps, cf, cc, r) == 0.0
    assert core.lambda_dis(p0, p0, cd, cc, r) == 0.0
    assert core.lambda_fill(6.5e5, ps, cf, cc, r) < 0.0
    assert core.lambda_dis(0.8e5, p0, cd, cc, r) < 0.0


def test_closed_chambers_are_adiabatic_while_the_piston_moves():
    init = InitialState(y0=0.3, pa0=4.0e5, pb0=1.2e5)  # 137 N > static friction: moves
    out = run(np.zeros((400, 4)), init)
    y, pa, pb = out[:, 0], out[:, 2], out[:, 3]
    assert np.ptp(y) > 0.05
    c = P.cylinder
    va = c.dead_volume_a + c.area_a * y
    vb = c.dead_volume_b + c.area_b * (c.stroke - y)
    g = P.gas.gamma
    for inv in (pa * va**g, pb * vb**g):
        assert np.max(np.abs(inv / inv[0] - 1.0)) < 1e-7


def test_no_flow_at_equal_pressures_keeps_everything_still():
    init = InitialState(y0=0.25, pa0=1e5, pb0=1e5)
    out = run(np.tile((0.0, 1.0, 0.0, 1.0), (200, 1)), init)  # both exhausts open at P0
    assert np.all(out[:, 0] == 0.25) and np.all(out[:, 2:4] == 1e5)


@pytest.mark.parametrize("v", [-2.0, -0.3, -1e-6, 1e-6, 0.05, 1.5])
def test_friction_opposes_motion(v):
    f = core.friction_force(v, 0.0, PRM)
    assert np.sign(f) == np.sign(v)


def test_stiction_holds_inside_the_band_and_breaks_outside():
    area = P.cylinder.area_a
    inside = InitialState(y0=0.3, pa0=1e5 + 50.0 / area, pb0=1e5)  # 50 N < F_s,p = 54 N
    out = run(np.zeros((1000, 4)), inside)
    assert np.all(out[:, 0] == 0.3) and np.all(out[:, 1] == 0.0)
    neg = InitialState(y0=0.3, pa0=1e5, pb0=1e5 + 47.0 / area)  # -47 N > -F_s,n = -48 N
    assert np.all(run(np.zeros((500, 4)), neg)[:, 0] == 0.3)
    outside = InitialState(y0=0.3, pa0=1e5 + 58.0 / area, pb0=1e5)
    assert run(np.zeros((200, 4)), outside)[-1, 0] > 0.3


def test_external_force_enters_newton_18():
    f = np.full(300, 200.0)
    out = run(np.zeros((300, 4)), f_ext=f)
    assert out[-1, 0] > 0.3
    out = run(np.zeros((300, 4)), f_ext=-f)
    assert out[-1, 0] < 0.3


@pytest.mark.parametrize("tau_open, tau_close", [(0.004, 0.001), (0.00437, 0.00113)])
def test_valve_flows_tau_open_after_command_and_stops_tau_close_after_release(
        tau_open, tau_close):
    h = 1e-4
    params = P.with_values(tau_open=tau_open, tau_close=tau_close)
    n = 400
    cmd = np.zeros((n, 4))
    on, off = 50, 250  # command at 5.0 ms, release at 25.0 ms
    cmd[on:off, 0] = 1.0
    out = run(cmd, params=params, step=h)
    t = np.arange(n + 1) * h
    flowing = out[:, 4 + core.AUX_OPEN_1] != 0.0
    first = t[np.argmax(flowing)]
    last = t[len(flowing) - 1 - np.argmax(flowing[::-1])]
    # the flag at a step end tells the state over the step's last piece, so each
    # edge shows up at the first step end after it
    assert on * h + tau_open < first + 1e-12 <= on * h + tau_open + h + 1e-12
    assert off * h + tau_close - h < last + 1e-12 <= off * h + tau_close + 1e-12
    # and the pressure starts rising only after tau_open
    pa = out[:, 2]
    assert np.all(pa[t <= on * h + tau_open - h] == 1e5)


def test_pulse_shorter_than_delay_difference_never_opens():
    cmd = np.zeros((50, 4))
    cmd[10:12, 0] = 1.0  # 2 ms < tau_open - tau_close = 3 ms
    out = run(cmd)
    assert np.all(out[:, 4 + core.AUX_OPEN_1] == 0.0) and np.all(out[:, 2] == 1e5)


def test_delays_off_the_step_grid_are_exact_not_rounded():
    _, valves = demo_commands(duration=1.0)
    a = run(valves, params=P.with_values(tau_open=0.0043))
    b = run(valves, params=P.with_values(tau_open=0.0043 + 1e-9))
    c = run(valves, params=P.with_values(tau_open=0.0044))
    d_tiny = np.max(np.abs(a[:, 0] - b[:, 0]))
    d_big = np.max(np.abs(a[:, 0] - c[:, 0]))
    assert d_tiny < 1e-6 and d_big > 100 * d_tiny


def test_substep_convergence_on_4s_open_loop():
    _, valves = demo_commands()
    init = InitialState(y0=0.2)
    a = run(valves, init)
    b = run(valves, init, params=P.with_values(substep=P.substep / 2))
    assert np.max(np.abs(a[:, 0] - b[:, 0])) < 1e-4  # 0.1 mm
    assert np.max(np.abs(a[:, 2:4] - b[:, 2:4])) < 100.0  # Pa


def test_in_process_loop_and_compiled_fast_path_are_bit_identical():
    _, valves = demo_commands(duration=1.5)
    fast = run(valves, InitialState(y0=0.2))
    m = PlantModel(P, InitialState(y0=0.2))
    rows = [m.x.copy()]
    for k, v in enumerate(valves):
        m.step(k * 1e-3, 1e-3, v)
        rows.append(m.x.copy())
    assert np.array_equal(np.array(rows), fast[:, :4])


def test_end_stops_hold_the_piston_inside_the_stroke():
    out = run(np.tile(MODE1, (1500, 1)), InitialState(y0=0.5))
    assert out[:, 0].max() == P.cylinder.stroke and out[-1, 1] == 0.0
    assert np.all(out[:, 0] <= P.cylinder.stroke)


def test_16_valve_combinations_all_run():
    for code in range(16):
        bits = [(code >> i) & 1 for i in range(4)]
        out = run(np.tile(bits, (300, 1)), InitialState(y0=0.3, pa0=2e5, pb0=2e5))
        assert np.all(np.isfinite(out))


def test_a_full_command_history_refuses_the_whole_command():
    from plant_fmu.model import PlantStepError

    m = PlantModel(P, InitialState())
    h = 1e-6  # toggling every microsecond overflows HISTORY_LEN within tau_open
    with pytest.raises(PlantStepError, match="valve command changes"):
        for k in range(2 * core.HISTORY_LEN):
            m.step(k * h, h, (k % 2, 0, 0, 0))
    n_before = m.hist_n.copy()
    x_before = m.x.copy()
    with pytest.raises(PlantStepError):
        m.step(2 * core.HISTORY_LEN * h, h, (1 - m.hist_v[0, m.hist_n[0] - 1], 1, 1, 1))
    assert np.array_equal(m.hist_n, n_before) and np.array_equal(m.x, x_before)


def test_the_fmu_build_copies_every_module_the_runtime_imports():
    # the FMU carries RUNTIME_MODULES only: a physics module the runtime imports but
    # the build leaves out would fail at fmi2Instantiate, far from its cause
    import ast
    from pathlib import Path

    from plant_fmu import build, jit

    GENERATED_MODULES = {"baked"}  # build --params: the parameter defaults

    here = Path(build.__file__).parent
    shipped = set(build.RUNTIME_MODULES)
    assert set(jit.PHYSICS_MODULES) <= shipped
    for name in shipped:
        tree = ast.parse((here / name).read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                targets = [node.module] if node.module else [a.name for a in node.names]
                for t in targets:
                    if t in GENERATED_MODULES:  # written into the FMU by the build itself
                        continue
                    assert f"{t}.py" in shipped, f"{name} imports .{t}, not in RUNTIME_MODULES"


def test_a_changed_physics_module_recompiles_its_callers(tmp_path):
    # numba stamps a cached function with its own file only; the integrator calls the
    # flow laws of another file. Change (16)'s choked branch in a copy of the package:
    # the integrator's cached right-hand side must see it.
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    from plant_fmu import build

    pkg = tmp_path / "physics_copy"
    pkg.mkdir()
    for name in build.RUNTIME_MODULES:
        shutil.copy2(Path(build.__file__).parent / name, pkg / name)
    script = ("import sys, numpy as np; sys.path.insert(0, sys.argv[1]);"
              "from physics_copy import integrator;"
              "from physics_copy.params import PlantParams;"
              "dx = np.empty(4);"
              "integrator.state_derivative(np.array([0.3, 0.0, 1.2e5, 1.1e5]),"
              " np.array([1.0, 0.0, 0.0, 0.0]), 0.0, PlantParams().vector(), dx);"
              "print(repr(float(dx[2])))")

    def rate() -> float:
        r = subprocess.run([sys.executable, "-c", script, str(tmp_path)], capture_output=True,
                           text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        return float(r.stdout)

    before = rate()
    assert rate() == before  # from the cache
    flow = pkg / "flow.py"
    text = flow.read_text()
    assert "        return c_choked * p_reservoir\n" in text
    flow.write_text(text.replace("        return c_choked * p_reservoir\n",
                                 "        return 2.0 * c_choked * p_reservoir\n"))
    assert rate() == pytest.approx(2.0 * before, rel=1e-12)


def test_a_constant_external_force_is_checked_once_not_every_step(monkeypatch):
    from plant_fmu import model as model_mod
    from plant_fmu.model import PlantModel
    from plant_fmu.params import ParameterError

    calls = []
    real = model_mod.check_f_ext
    monkeypatch.setattr(model_mod, "check_f_ext", lambda f, p: calls.append(f) or real(f, p))
    m = PlantModel()
    for k in range(200):
        m.step(k * 1e-3, 1e-3, (1, 0, 0, 1), 25.0)
    assert calls == [25.0]
    m.step(0.2, 1e-3, (1, 0, 0, 1), -25.0)  # a new value is checked
    assert calls == [25.0, -25.0]
    for bad in (float("nan"), 1e12, True, "25.0"):
        with pytest.raises(ParameterError):
            m.step(0.201, 1e-3, (1, 0, 0, 1), bad)


def test_both_flow_laws_switch_branch_exactly_at_their_boundaries():
    # one branch rule for (16) and (17): the branch of each valve changes at the two
    # pressures regime_boundary names, against the supply (fill) or the atmosphere
    # (exhaust), and the choked flow is c_choked times the upstream pressure
    from plant_fmu.flow import plain_regime, regime_boundary, valve_inflow

    prm = PlantParams().vector()
    cc = prm[core.P_C_CHOKED]
    for valve in range(4):
        lo, hi = regime_boundary(valve, -1, prm), regime_boundary(valve, 1, prm)
        reservoir = prm[core.P_SUPPLY] if valve % 2 == 0 else prm[core.P_ATM]
        assert lo == prm[core.P_CRITICAL_RATIO] * reservoir
        for p, want in ((np.nextafter(lo, 0.0), core.REGIME_LOW), (lo, core.REGIME_MID),
                        (hi, core.REGIME_MID), (np.nextafter(hi, np.inf), core.REGIME_HIGH)):
            assert plain_regime(valve, p, prm) == want, (valve, p)
        q_low = valve_inflow(valve, 0.5 * lo, core.REGIME_LOW, prm)
        q_high = valve_inflow(valve, 2.0 * hi, core.REGIME_HIGH, prm)
        # into the chamber (an exhaust valve's inflow is minus its flow (17)): choked
        # inflow from the reservoir below the low boundary, outflow above the high one
        assert q_low == cc * reservoir and q_high == -cc * 2.0 * hi, valve
