"""Memory kept by the plant FMU per instantiate/free cycle, and the cost of the
runtime-cache check.

    python benchmarks/fmu_instance_cycles.py --cycles 500 [--fmu PATH]

Runs, in one child process (fmpy as the host), ``--warmup`` cycles and then
``--cycles`` cycles of fmi2Instantiate, fmi2SetupExperiment, initialization, one
fmi2DoStep and fmi2FreeInstance, and prints one JSON line:

- ``rss_growth_bytes``, ``per_cycle_bytes``: the child's resident set after the
  cycles minus before them (after a garbage collection each time);
- ``slave_classes``: the slave classes alive at the end (pythonfmu 0.7.0 used to keep
  one per instance);
- ``sys_path_growth``: entries added to ``sys.path`` by the cycles;
- ``globals_refs_before`` / ``globals_refs_after``: references to the slave module's
  globals (pythonfmu releases one per instance that it never took; they must not
  drain);
- ``cache_check_s``: one check of the cached runtime copy against the FMU's own (what
  the first instance of a process pays), the median of 20.

Without ``--fmu`` the FMU is built from the current sources into a temporary folder.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import gc, json, os, statistics, sys, time
from pathlib import Path
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

fmu, warmup, cycles = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
md = read_model_description(fmu)
unzip = extract(fmu)


def rss():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def cycle():
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="cycle")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    s.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)
    s.terminate()
    s.freeInstance()


def slave_module():
    return next(m for n, m in sys.modules.items()
                if n.startswith("pneumatic_cylinder_") and "_rt_" not in n)


for _ in range(warmup):
    cycle()
gc.collect()
module = slave_module()
refs0, path0, rss0 = sys.getrefcount(module.__dict__), len(sys.path), rss()
for _ in range(cycles):
    cycle()
gc.collect()
rss1 = rss()
classes = sum(1 for o in gc.get_objects()
              if isinstance(o, type) and o.__name__ == "PneumaticCylinder")
out = {"cycles": cycles, "rss_growth_bytes": rss1 - rss0,
       "per_cycle_bytes": (rss1 - rss0) / max(cycles, 1), "slave_classes": classes,
       "sys_path_growth": len(sys.path) - path0, "globals_refs_before": refs0,
       "globals_refs_after": sys.getrefcount(module.__dict__)}
differs = getattr(module, "_cache_differs", None)
package = next(n for n in sys.modules if n.startswith("pneumatic_cylinder_rt_")
               and "." not in n)
cached = Path(sys.modules[package].__file__).parent
own = Path(unzip) / "resources" / package
if differs is not None and own.is_dir():
    times = []
    for _ in range(20):
        t = time.perf_counter()
        why = differs(own, cached)
        times.append(time.perf_counter() - t)
    out["cache_check_s"] = statistics.median(times)
    out["cache_differs"] = why
print(json.dumps(out))
sys.stdout.flush()
os._exit(0)
"""


def run(fmu: Path, cycles: int, warmup: int) -> dict[str, object]:
    """Run the cycles in a child process; its JSON result."""
    r = subprocess.run([sys.executable, "-c", CHILD, str(fmu), str(warmup), str(cycles)],
                       capture_output=True, text=True, timeout=3600)
    if r.returncode != 0:
        raise RuntimeError(f"the child exited {r.returncode}: {r.stderr[-2000:]}")
    result: dict[str, object] = json.loads(r.stdout.strip().splitlines()[-1])
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fmu", type=Path, help="the FMU (default: built from the sources)")
    ap.add_argument("--cycles", type=int, default=500)
    ap.add_argument("--warmup", type=int, default=20)
    args = ap.parse_args(argv)
    if args.cycles < 1 or args.warmup < 1:
        ap.error("--cycles and --warmup must be at least 1")
    with tempfile.TemporaryDirectory() as tmp:
        fmu = args.fmu
        if fmu is None:
            from plant_fmu.build import build_fmu

            fmu = build_fmu(Path(tmp) / "PneumaticCylinder.fmu")
        print(json.dumps(run(fmu, args.cycles, args.warmup)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
