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


#: Cases of the strict host's contract run that must be refused with fmi2Error and at
#: least one error message through the host's logger; ``ok_`` cases are the FMI 2.0
#: no-ops (fmi2OK, nothing logged); the instantiate cases without a logger and the
#: calls made before any instance exists can only write to stderr.
NO_LOGGER = {"instantiate_null_functions", "instantiate_null_logger",
             "nolive_dostep_null_instance", "nolive_getreal_foreign_instance"}


def _contract_run(fmu_path: Path, tmp_path: Path) -> tuple[subprocess.CompletedProcess[str],
                                                           dict[str, tuple[int, int]]]:
    exe = compile_host("c_host_strict.c", tmp_path / "strict")
    md = read_model_description(str(fmu_path))
    unzip = Path(extract(str(fmu_path)))
    try:
        r = subprocess.run([str(exe), str(unzip / "binaries" / "linux64" /
                                          "PneumaticCylinder.so"),
                            (unzip / "resources").as_uri(), md.guid, "contract"],
                           capture_output=True, text=True, env=host_env(), timeout=600)
    finally:
        shutil.rmtree(unzip, ignore_errors=True)
    cases: dict[str, tuple[int, int]] = {}
    for line in r.stdout.splitlines():
        if line.startswith("CASE "):
            name, status, logged = line.split()[1:]
            cases[name] = (int(status.split("=")[1]), int(logged.split("=")[1]))
    return r, cases


@pytest.mark.skipif(sys.platform != "linux", reason="the shim is for Linux")
def test_the_c_contract_is_refused_never_crashed(fmu_path, tmp_path):
    """Every pointer argument NULL in turn, NULL/foreign/freed instances and states, a
    state of another instance or freed twice, size mismatches, foreign or edited
    bytes, a wrong GUID and model exchange: no crash, each an fmi2Error with a
    message through the logger (fmi2Instantiate: NULL, status 3 in the host's line)."""
    r, cases = _contract_run(fmu_path, tmp_path)
    started = [ln for ln in r.stderr.splitlines() if ln.startswith("START ")]
    assert r.returncode == 0, (r.returncode, started[-1:], r.stderr[-3000:])
    assert "ROUNDTRIP ok" in r.stdout and "END" in r.stdout, r.stdout[-2000:]
    assert len(cases) > 150, len(cases)
    wrong = {}
    for name, (status, logged) in cases.items():
        if name.startswith("ok_"):
            expected = (0, 0)
        elif name in NO_LOGGER:
            expected = (3, 0)
        else:
            expected = (3, 1)
        got = (status, min(logged, 1))
        if got != expected:
            wrong[name] = (status, logged)
    assert not wrong, (wrong, r.stderr[-3000:])
    # the messages name what was refused
    for text in ("fmi2FreeFMUstate refused: the FMU state", "was freed (fmi2FreeFMUstate)",
                 "belongs to another instance", "is not an instance of this FMU",
                 "the instance (fmi2Component) is NULL", "is not this FMU's: expected",
                 "co-simulation only", "the instance name is NULL",
                 "checksum does not match", "but the state serializes to",
                 "the callback functions are NULL", "have no logger",
                 "PneumaticCylinder FMU: fmi2DoStep refused: the instance (fmi2Component) "
                 "is NULL"):
        assert text in r.stderr, text
