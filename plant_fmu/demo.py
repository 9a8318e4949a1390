"""Open-loop demo: drive the FMU through fmpy with a fixed valve sequence.

Shows the plant's behaviour without any controller: fill A / exhaust B (mode 1),
hold (mode 3), the reverse (mode 2), and so on, with the paper's Table 1 values.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np

from .build import build_fmu
from .fileio import atomic_path, claim_output_dir, write_json

#: (start time s, mode) of the demo sequence; modes as in eq. (1).
DEMO_SEQUENCE = ((0.0, 1), (0.15, 3), (0.6, 2), (0.75, 3), (1.2, 1), (1.25, 3), (1.7, 2),
                 (1.73, 3), (2.2, 1), (2.21, 3), (2.6, 2), (2.8, 1), (3.0, 3))
MODE_VALVES = {1: (True, False, False, True), 2: (False, True, True, False),
               3: (False, False, False, False)}


def demo_commands(duration: float = 4.0, ts: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Mode and valve arrays (n,) and (n, 4) of the demo sequence sampled at ``ts``."""
    n = int(round(duration / ts))
    t = np.arange(n) * ts
    mode = np.full(n, 3, dtype=int)
    for start, m in DEMO_SEQUENCE:
        mode[t >= start - 1e-12] = m
    valves = np.array([MODE_VALVES[m] for m in mode], dtype=bool)
    return mode, valves


def run_fmu_open_loop(fmu: Path, valves: np.ndarray, ts: float = 1e-3, y0: float = 0.2,
                      params: dict[str, float] | None = None) -> np.ndarray:
    """Drive the FMU with fmpy's FMU2Slave; returns rows [t, y, ydot, pa, pb]."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzip = extract(str(fmu))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="demo")
    try:
        slave.instantiate()
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        values = {"y0": y0, **(params or {})}
        slave.setReal([vr[k] for k in values], list(values.values()))
        slave.exitInitializationMode()
        vin = [vr[f"v{i}"] for i in range(1, 5)]
        vout = [vr[k] for k in ("y", "ydot", "pa", "pb")]
        n = len(valves)
        out = np.empty((n + 1, 5))
        out[0] = [0.0, *slave.getReal(vout)]
        for k in range(n):
            slave.setBoolean(vin, [bool(b) for b in valves[k]])
            slave.doStep(currentCommunicationPoint=k * ts, communicationStepSize=ts)
            out[k + 1] = [(k + 1) * ts, *slave.getReal(vout)]
        slave.terminate()
    finally:
        slave.freeInstance()
        shutil.rmtree(unzip, ignore_errors=True)
    return out


def run_demo(fmu: Path, out_dir: Path) -> dict[str, float]:
    """Build the FMU if missing, run the demo, print figures, write CSV/JSON/PNG.

    ``out_dir`` is claimed before the run (another run using it is refused) and each
    file is written under a temporary name and renamed into place.
    """
    with claim_output_dir(out_dir, "--out"):
        return _run_demo(fmu, out_dir)


def _run_demo(fmu: Path, out_dir: Path) -> dict[str, float]:
    if not fmu.is_file():
        print(f"building {fmu} ...")
        build_fmu(fmu)
    mode, valves = demo_commands()
    t0 = time.perf_counter()
    rows = run_fmu_open_loop(fmu, valves)
    wall = time.perf_counter() - t0
    header = "t,mode,y,ydot,pa,pb"
    table = np.column_stack([rows[1:, 0], mode, rows[1:, 1:]])
    with atomic_path(out_dir / "open_loop.csv") as tmp:
        np.savetxt(tmp, table, delimiter=",", header=header, comments="",
                   fmt=["%.3f", "%d", "%.9e", "%.9e", "%.6e", "%.6e"])
    figures = {
        "duration_s": float(rows[-1, 0]),
        "wall_time_s": wall,
        "y_min_m": float(rows[:, 1].min()),
        "y_max_m": float(rows[:, 1].max()),
        "ydot_max_m_per_s": float(np.abs(rows[:, 2]).max()),
        "pa_max_Pa": float(rows[:, 3].max()),
        "pb_max_Pa": float(rows[:, 4].max()),
        "y_final_m": float(rows[-1, 1]),
    }
    write_json(out_dir / "open_loop.json", figures)
    with atomic_path(out_dir / "open_loop.png", ".png") as tmp:
        _plot(rows, mode, tmp)
    print(f"open-loop run through fmpy: {len(valves)} steps of 1 ms in {wall:.2f} s")
    for k, v in figures.items():
        print(f"  {k:>18s} = {v:.6g}")
    print(f"wrote {out_dir / 'open_loop.csv'}, {out_dir / 'open_loop.json'}, "
          f"{out_dir / 'open_loop.png'}")
    return figures


def _plot(rows: np.ndarray, mode: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = rows[:, 0]
    fig, ax = plt.subplots(4, 1, sharex=True, figsize=(8, 8))
    ax[0].step(t[1:], mode, where="post")
    ax[0].set_ylabel("mode")
    ax[0].set_yticks([1, 2, 3])
    ax[1].plot(t, rows[:, 1] * 1e3)
    ax[1].set_ylabel("y [mm]")
    ax[2].plot(t, rows[:, 2])
    ax[2].set_ylabel("ydot [m/s]")
    ax[3].plot(t, rows[:, 3] / 1e5, label="pa")
    ax[3].plot(t, rows[:, 4] / 1e5, label="pb")
    ax[3].set_ylabel("p [bar abs]")
    ax[3].set_xlabel("t [s]")
    ax[3].legend()
    fig.suptitle("PneumaticCylinder.fmu, open loop (Table 1 parameters)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
