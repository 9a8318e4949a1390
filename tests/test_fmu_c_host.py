"""A C host (no Python in the process) loads and runs the FMU: the shim loads libpython."""

from __future__ import annotations

import os
import shutil
import site
import subprocess
import sys
from pathlib import Path

import fmpy
import pytest
from fmpy import extract, read_model_description

from plant_fmu.model import simulate
from plant_fmu.params import InitialState, PlantParams

HERE = Path(__file__).parent


def compile_host(source: str, exe: Path) -> Path:
    """Compile the C host ``tests/data/SOURCE`` to ``exe`` (skips without a compiler)."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler")
    subprocess.run([cc, "-O1", f"-I{Path(fmpy.__file__).parent / 'c-code'}", "-o", str(exe),
                    str(HERE / "data" / source), "-ldl"], check=True)
    return exe


def host_env() -> dict[str, str]:
    """The environment of a C host process: no LD_PRELOAD, this Python's home and
    site-packages for the libpython the shim loads."""
    env = {k: v for k, v in os.environ.items() if k != "LD_PRELOAD"}
    env["PYTHONHOME"] = sys.base_prefix
    env["PYTHONPATH"] = os.pathsep.join(site.getsitepackages())
    return env


@pytest.mark.skipif(sys.platform != "linux", reason="the recipe and the shim are for Linux")
def test_c_host_runs_the_fmu_without_ld_preload(fmu_path, tmp_path):
    exe = compile_host("c_host.c", tmp_path / "c_host")
    md = read_model_description(str(fmu_path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    assert [vr[f"v{i}"] for i in range(1, 5)] == [vr["v1"] + k for k in range(4)]
    unzip = Path(extract(str(fmu_path)))
    try:
        binary = unzip / "binaries" / "linux64" / "PneumaticCylinder.so"
        env = host_env()
        r = subprocess.run([str(exe), str(binary), (unzip / "resources").as_uri(), md.guid,
                            str(vr["v1"]), str(vr["y"]), "x"], capture_output=True,
                           text=True, env=env, timeout=300)
    finally:
        shutil.rmtree(unzip, ignore_errors=True)
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
    y = float(r.stdout.strip().split("=")[1])
    commands = [[1.0, 0.0, 0.0, 1.0]] * 200
    ref = simulate(PlantParams(), InitialState(), commands)
    assert y == ref[-1, 0]
