"""The same controller through the FMU backend and through the virtual rig (noise off).

The virtual rig here carries the plant FMU behind the raw signals (encoder counts,
sensor volts through the 95 Hz filter, digital lines) and runs paced in real time
(4 s of wall time), so this checks the whole bridge: raw-to-SI conversion, the
pacing, the arming and the logging. The RMSE must agree within 5 %, and the chamber
pressures within 1 % (RMS, of the gauge pressure): the RMSE alone would pass a
few-percent error in the pressure scaling.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from controller.config import ExperimentConfig
from controller.experiment import run_closed_loop
from controller.factory import make_controller
from controller.metrics import compute_metrics
from controller.plant import FmuPlant
from controller.references import multistep
from controller.sensors import SensorConfig, SensorLayer
from hil.bridge import RigPlant
from hil.config import RigConfig
from hil.log import on_sample_grid, read_log
from hil.virtual import VirtualDaq
from plant_fmu.logschema import COLUMNS as LOG_COLUMNS
from plant_fmu.params import InitialState, PlantParams

P_ATM = PlantParams().supply.p_atm  # Pa, Table 1's P_0 (the gauge sensors' offset too)
PRESSURE_TOL = 0.01  # RMS pressure difference / RMS gauge pressure


def _pressure_error(p_hil: np.ndarray, p_sim: np.ndarray) -> float:
    """RMS difference of two pressure traces (Pa) relative to the RMS gauge pressure."""
    return float(np.sqrt(np.mean((p_hil - p_sim) ** 2))
                 / np.sqrt(np.mean((p_sim - P_ATM) ** 2)))


@pytest.mark.slow
@pytest.mark.realtime
def test_fmu_backend_and_virtual_rig_agree(fmu_path: Path, tmp_path: Path) -> None:
    ref = multistep()  # Section 4: 0.2 -> 0.4 -> 0.2 -> 0.3 -> 0.31 m, 4 s
    initial = InitialState(y0=ref.y_start)
    exp = ExperimentConfig()
    # the FMU backend with the rig's sensor chain: 0.01 mm encoder, 95 Hz filter, no noise
    sensed = SensorConfig(quantise=True, filter_pressures=True, pressure_noise_pa=0.0)
    with FmuPlant(fmu_path) as plant:
        sim = run_closed_loop(plant, make_controller("smc3", exp), ref,
                              SensorLayer(sensed), initial)

    cfg = RigConfig()
    cfg = cfg.replace(
        virtual=dataclasses.replace(cfg.virtual, noise=False, plant="fmu"),
        # SCHED_FIFO when permitted (root), as a rig run would; no mlockall in pytest
        loop=dataclasses.replace(cfg.loop, mlock=False),
        # this test is about the signals, not the machine's timing: a scheduling
        # stall on a loaded CI machine must not end the run
        safety=dataclasses.replace(cfg.safety, max_lateness_s=2.0,
                                   max_consecutive_overruns=10_000, watchdog_timeout_s=2.0))
    daq = VirtualDaq(cfg, plant=FmuPlant(fmu_path))
    rig = RigPlant(daq, cfg, reference=ref, log_path=tmp_path / "timeseries.csv",
                   install_signals=False, arm_after_reset=True)
    with rig:
        hil = run_closed_loop(rig, make_controller("smc3", exp), ref,
                              SensorLayer(SensorConfig(quantise=False)), initial)
    timing = rig.timing()
    # metrics from the log on the sample grid (robust to skipped samples)
    log = read_log(tmp_path / "timeseries.csv")
    g = on_sample_grid(log, n=ref.n)
    assert g["t"].size == ref.n
    m_hil = compute_metrics(g["k"] * 1e-3, g["y_ref"], g["y"],
                            np.stack([g[f"v{i}"] for i in (1, 2, 3, 4)], axis=1), 1e-3,
                            ref.step_times)

    r_sim, r_hil = sim.metrics.rmse_mm, m_hil.rmse_mm
    print(f"\nRMSE FMU backend {r_sim:.3f} mm, virtual rig {r_hil:.3f} mm "
          f"({100 * (r_hil - r_sim) / r_sim:+.2f} %); rig loop: {timing['missed_deadlines']} "
          f"missed of {timing['cycles']}, lateness p99 {timing['lateness_us']['p99']:.1f} us")
    assert r_sim > 10.0  # a real run with four steps, not a trivial one
    assert abs(r_hil - r_sim) / r_sim < 0.05, (r_sim, r_hil, timing)
    # the tracking itself, not just one number: final position and switching
    assert abs(hil.y[-1] - sim.y[-1]) < 1e-3
    assert abs(m_hil.sps_per_s - sim.metrics.sps_per_s) / sim.metrics.sps_per_s < 0.1
    # the rig log has pneumatic-servo's columns first and one row per sample
    assert list(log)[: len(LOG_COLUMNS)] == list(LOG_COLUMNS)
    assert log["t"].size >= ref.n
    assert np.all(np.diff(log["k"]) == 1 + log["skipped"][1:])
    # the pressures, not only the position: a few-percent scaling error in the
    # volts <-> Pa conversion barely moves the RMSE (it is a position error) but
    # shows here (measured: 0.03 % for pa, 0.07 % for pb with 20 missed deadlines)
    for name, p_sim in (("pa", sim.pa), ("pb", sim.pb)):
        p_hil = g[name][:ref.n]
        assert _pressure_error(p_hil, p_sim) < PRESSURE_TOL, name
        # the power of this check: the same data with a 2 % gauge-scale error fails it
        assert _pressure_error(P_ATM + 1.02 * (p_hil - P_ATM), p_sim) > PRESSURE_TOL
