"""The FMU runs where only fmpy and its declared runtime requirements are installed."""

from __future__ import annotations

import subprocess
import sys
import zipfile

import pytest

SCRIPT = r"""
import sys
import numpy as np
from fmpy import simulate_fmu
try:
    import plant_fmu  # noqa: F401
    sys.exit("the project is importable here: the test would prove nothing")
except ImportError:
    pass
# mode 1 (V1 and V4 energized) held for the whole run, as input start values
res = simulate_fmu(sys.argv[1], stop_time=0.5, output_interval=1e-3,
                   start_values={"y0": 0.2, "v1": True, "v4": True},
                   output=["y", "pa", "pb"])
assert np.all(np.isfinite(res["y"]))
print(f"y_end={res['y'][-1]:.6f} pa_end={res['pa'][-1]:.1f}")
"""


@pytest.mark.slow
def test_fmu_runs_in_a_venv_with_only_fmpy_and_its_requirements(fmu_path, tmp_path):
    with zipfile.ZipFile(fmu_path) as z:
        reqs = z.read("resources/requirements.txt").decode().split()
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    pip = subprocess.run([str(py), "-m", "pip", "install", "--quiet", "fmpy==0.3.32", *reqs],
                         capture_output=True, text=True)
    if pip.returncode != 0:
        pytest.skip(f"cannot install fmpy and the FMU's requirements here: {pip.stderr[-300:]}")
    script = tmp_path / "run.py"
    script.write_text(SCRIPT)
    r = subprocess.run([str(py), str(script), str(fmu_path)], capture_output=True, text=True,
                       cwd=tmp_path, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    y_end = float(r.stdout.split("y_end=")[1].split()[0])
    assert 0.2 < y_end <= 0.6  # mode 1 drives the piston towards +y
