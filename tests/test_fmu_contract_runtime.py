"""The FMU's runtime in a host process (issue 22): instantiate/free cycles keep no slave
class (pythonfmu 0.7.0 kept one per instance, about 70 kB), and the unpacked runtime
cache is used only when it is byte for byte the FMU's own copy."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from fmpy import extract

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from fmu_instance_cycles import run  # noqa: E402


@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc/self/statm")
def test_instantiate_free_cycles_keep_no_slave_class(fmu_path):
    """400 cycles: one slave class alive at the end (not one per instance), sys.path
    as it was, the slave module's globals still referenced (pythonfmu over-releases
    them once per instance: they must not drain, or the process crashes within a few
    hundred cycles), and the resident set grows by a few kB per cycle at most."""
    out = run(fmu_path, cycles=400, warmup=5)
    assert out["slave_classes"] == 1, out
    assert out["sys_path_growth"] == 0, out
    assert out["globals_refs_after"] >= out["globals_refs_before"], out
    assert out["per_cycle_bytes"] < 20_000, out  # was 60-80 kB


CHILD = r"""
import json, os, sys
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
fmu, unzip = sys.argv[1], sys.argv[2]
md = read_model_description(fmu)
messages = []
def log(env, instance, status, category, message):
    messages.append([status, message.decode()])
cb = fmi2CallbackFunctions()
cb.logger = fmi2CallbackLoggerTYPE(log)
s = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
              modelIdentifier=md.coSimulation.modelIdentifier, instanceName="cache")
s.instantiate(loggingOn=True, callbacks=cb)
s.setupExperiment(startTime=0.0)
mod = next(m for n, m in sys.modules.items() if n.startswith("pneumatic_cylinder_rt_")
           and "." not in n)
print(json.dumps({"messages": messages, "package": os.path.dirname(mod.__file__)}))
sys.stdout.flush()
s.freeInstance()
os._exit(0)
"""


def _instantiate(fmu: Path, unzip: Path, cache: Path) -> dict:
    env = {**os.environ, "PNEUMATIC_FMU_CACHE": str(cache)}
    r = subprocess.run([sys.executable, "-c", CHILD, str(fmu), str(unzip)],
                       capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.name != "__pycache__"}


@pytest.mark.parametrize("tamper", ["edited", "added", "removed"])
def test_a_changed_runtime_cache_is_replaced_by_the_fmus_copy(fmu_path, tmp_path, tamper):
    """An edited, added or removed file in PNEUMATIC_FMU_CACHE/<package>/ (which would
    change the physics of every FMU with that digest) is noticed at the first
    instance: the cache is replaced by the FMU's own copy, that copy is what runs,
    and a warning names the file."""
    cache = tmp_path / "cache"
    unzip = Path(extract(str(fmu_path)))
    try:
        first = _instantiate(fmu_path, unzip, cache)
        cached = Path(first["package"])
        assert cached.parent == cache
        own = unzip / "resources" / cached.name
        assert _files(cached) == _files(own)
        if tamper == "edited":
            with open(cached / "core.py", "a") as f:
                f.write("\nX_Y = 1  # the output y would read the speed\n")
            name = "core.py"
        elif tamper == "added":
            (cached / "sitecustom.py").write_text("raise SystemExit(3)\n")
            name = "sitecustom.py"
        else:
            (cached / "checks.py").unlink()
            name = "checks.py"
        second = _instantiate(fmu_path, unzip, cache)
        assert Path(second["package"]) == cached
        assert _files(cached) == _files(own)
        warnings = [m for st, m in second["messages"] if st == 1]
        assert any("differed from the FMU's" in m and name in m for m in warnings), second
        # the third process finds the cache right and says nothing about it
        third = _instantiate(fmu_path, unzip, cache)
        assert not any("cached runtime copy" in m for _, m in third["messages"]), third
    finally:
        shutil.rmtree(unzip, ignore_errors=True)


def test_a_python_host_reads_why_instantiate_is_refused(fmu_path):
    """fmpy prints the logger's format string as is: the refusal's reason is in it, not
    behind a '%s' (a wrong GUID, in a child process: a refused instantiate ends in an
    exception there)."""
    script = CHILD.replace('guid=md.guid', 'guid=md.guid + "0"').replace(
        's.instantiate(loggingOn=True, callbacks=cb)',
        'try:\n    s.instantiate(loggingOn=True, callbacks=cb)\n'
        'except Exception:\n    print(json.dumps({"messages": messages}))\n'
        '    sys.stdout.flush()\n    os._exit(0)')
    assert script != CHILD
    unzip = Path(extract(str(fmu_path)))
    try:
        r = subprocess.run([sys.executable, "-c", script, str(fmu_path), str(unzip)],
                           capture_output=True, text=True, timeout=600)
    finally:
        shutil.rmtree(unzip, ignore_errors=True)
    assert r.returncode == 0, r.stderr[-2000:]
    messages = json.loads(r.stdout.strip().splitlines()[-1])["messages"]
    assert any(st == 3 and "fmi2Instantiate failed: GUID '" in m and "is not this FMU's" in m
               and "%s" not in m for st, m in messages), messages
