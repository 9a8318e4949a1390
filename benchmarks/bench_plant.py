"""Plant cost: one 1 ms step through fmpy and in-process, a 4 s run, instantiate, reset.

    python benchmarks/bench_plant.py [--steps 20000] [--runs 50]

Prints median, p99 and max of each figure (microseconds or milliseconds). Builds
the FMU into a temporary folder first; the first step after loading is excluded
(numba loads its cache then).
"""

from __future__ import annotations

import argparse
import gc
import hashlib
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from plant_fmu.build import build_fmu
from plant_fmu.demo import demo_commands
from plant_fmu.model import PlantModel, simulate
from plant_fmu.params import InitialState, PlantParams


def stats(name: str, samples: list[float] | np.ndarray, unit: str, scale: float) -> None:
    a = np.asarray(samples) * scale
    print(f"{name:<44s} median {np.median(a):9.2f} {unit}   p99 {np.percentile(a, 99):9.2f} "
          f"{unit}   max {a.max():9.2f} {unit}   (n={len(a)})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--runs", type=int, default=50)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    fmu = build_fmu(tmp / "PneumaticCylinder.fmu")
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzip = extract(str(fmu))
    _, valves = demo_commands(duration=args.steps * 1e-3)
    vin = [vr[f"v{i}"] for i in range(1, 5)]
    vout = [vr[k] for k in ("y", "ydot", "pa", "pb")]
    vals = [[bool(b) for b in row] for row in valves]

    inst, resets = [], []
    gc.disable()
    for i in range(12):
        t0 = time.perf_counter()
        s = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=f"i{i}")
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        inst.append(time.perf_counter() - t0)
        s.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)
        if i < 11:
            s.freeInstance()
    for _ in range(20):
        t0 = time.perf_counter()
        s.reset()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        resets.append(time.perf_counter() - t0)
    steps = []
    for k in range(1, args.steps):
        t0 = time.perf_counter()
        s.setBoolean(vin, vals[k])
        # after the reset the FMU's time is 0 again: step k starts at (k - 1) ms
        s.doStep(currentCommunicationPoint=(k - 1) * 1e-3, communicationStepSize=1e-3)
        s.getReal(vout)
        steps.append(time.perf_counter() - t0)
    s.terminate()
    s.freeInstance()

    m = PlantModel(PlantParams(), InitialState(y0=0.2))
    m.step(0.0, 1e-3, valves[0])
    inproc = []
    for k in range(1, args.steps):
        t0 = time.perf_counter()
        m.step(k * 1e-3, 1e-3, valves[k])
        inproc.append(time.perf_counter() - t0)

    _, v4 = demo_commands(duration=4.0)
    v4 = v4.astype(float)
    out4 = simulate(PlantParams(), InitialState(y0=0.2), v4)
    runs = []
    for _ in range(args.runs):
        t0 = time.perf_counter()
        simulate(PlantParams(), InitialState(y0=0.2), v4)
        runs.append(time.perf_counter() - t0)
    gc.enable()

    print(f"plant benchmark ({args.steps} steps, Table 1 parameters, demo valve sequence)")
    stats("fmpy: setBoolean + doStep(1 ms) + getReal", steps, "us", 1e6)
    stats("in-process: PlantModel.step(1 ms)", inproc, "us", 1e6)
    stats("in-process: 4 s open-loop run (simulate)", runs, "ms", 1e3)
    stats("fmpy: instantiate + initialize", inst[1:], "ms", 1e3)
    stats("fmpy: reset + initialize", resets, "ms", 1e3)
    # machine-independent: the bits of the 4 s run (the same before and after a refactor)
    print(f"4 s open-loop run: {out4.shape[0]} rows, sha256 of the output "
          f"{hashlib.sha256(out4.tobytes()).hexdigest()[:16]}")
    shutil.rmtree(unzip, ignore_errors=True)
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
