"""Run processes that use the plant FMU many times and count abnormal exits.

    python benchmarks/exit_aborts.py -n 100 --fmu dist/PneumaticCylinder.fmu
    python benchmarks/exit_aborts.py -n 100 -- pneumatic-plant demo --out out/demo

With ``--fmu`` (or nothing after ``--``) each run is a small fmpy script that
instantiates the FMU, sets one case of parameters, steps it, (de)serializes a state
and frees it; the runs cycle through the cases below, Table 1 and extreme or
invalid ones (the FMU refuses those; the process must still exit 0). Otherwise the
command after ``--`` is run as is.

Prints the number of runs, of non-zero exits, of deaths by signal and of runs whose
stderr mentions a glibc heap abort ("corrupted", "double free"), per case and in all.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: (label, parameter settings) for the built-in script; invalid ones are refused.
CASES: tuple[tuple[str, dict[str, float]], ...] = (
    ("table1", {}),
    ("c_fill=1e10", {"c_fill": 1e10}),
    ("tau_open=1e6", {"tau_open": 1e6}),
    ("mass=1e300", {"mass": 1e300}),
    ("pa0=1e12", {"pa0": 1e12}),
    ("unstable in range", {"c_fill": 4e-3, "dead_volume_a": 1e-9, "y0": 0.0}),
)

SCRIPT = r"""
import json, shutil, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
fmu = sys.argv[1]
values = json.loads(sys.argv[2])
md = read_model_description(fmu)
vr = {v.name: v.valueReference for v in md.modelVariables}
d = extract(fmu)
s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
              instanceName="exit")
s.instantiate()
s.setupExperiment(startTime=0.0)
s.enterInitializationMode()
if values:
    s.setReal([vr[k] for k in values], list(values.values()))
try:
    s.exitInitializationMode()
    for k in range(200):
        s.setBoolean([vr[f"v{i}"] for i in range(1, 5)], [k < 100, k >= 100, k >= 100, k < 100])
        s.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
except Exception as exc:
    print("refused:", exc)
try:
    s.deSerializeFMUstate(b"\x00garbage")
except Exception as exc:
    print("refused:", exc)
s.terminate()
s.freeInstance()
shutil.rmtree(d, ignore_errors=True)
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=100, help="number of runs (default 100)")
    ap.add_argument("--fmu", type=Path, default=None,
                    help="FMU for the built-in script (default: build one into a temporary "
                    "folder)")
    ap.add_argument("command", nargs=argparse.REMAINDER, help="command after --")
    args = ap.parse_args()
    if args.n < 1:
        ap.error(f"-n {args.n}: expected at least 1 run")
    cmd = [c for c in args.command if c != "--"]
    tmp = scratch = None
    runs: list[tuple[str, list[str]]] = []
    if cmd:
        runs = [(" ".join(cmd), cmd)] * args.n
    else:
        import json

        fmu = args.fmu
        if fmu is None:
            from plant_fmu.build import build_fmu

            tmp = tempfile.TemporaryDirectory()
            fmu = build_fmu(Path(tmp.name) / "PneumaticCylinder.fmu")
        scratch = tempfile.TemporaryDirectory()
        script = Path(scratch.name) / "exit_case.py"
        script.write_text(SCRIPT)
        for i in range(args.n):
            label, values = CASES[i % len(CASES)]
            runs.append((label, [sys.executable, str(script), str(fmu), json.dumps(values)]))
    counts: dict[str, list[int]] = {}
    t0 = time.perf_counter()
    for i, (label, argv) in enumerate(runs):
        r = subprocess.run(argv, capture_output=True, text=True)
        c = counts.setdefault(label, [0, 0, 0, 0])
        c[0] += 1
        c[1] += r.returncode != 0
        c[2] += r.returncode < 0
        c[3] += "corrupted" in r.stderr or "double free" in r.stderr
        if r.returncode != 0:
            print(f"run {i} ({label}): exit {r.returncode}: {r.stderr.strip()[-200:]}",
                  file=sys.stderr)
    wall = time.perf_counter() - t0
    for label, (n, nonzero, signals, heap) in counts.items():
        print(f"  {label:<20s} runs={n} nonzero_exits={nonzero} killed_by_signal={signals} "
              f"heap_abort_messages={heap}")
    total = [sum(c[k] for c in counts.values()) for k in range(4)]
    print(f"runs={total[0]} nonzero_exits={total[1]} killed_by_signal={total[2]} "
          f"heap_abort_messages={total[3]} wall_s={wall:.1f}")
    print(f"{total[1]} aborts in {total[0]} runs")
    for d in (tmp, scratch):
        if d is not None:
            d.cleanup()
    return 0 if total[1] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
