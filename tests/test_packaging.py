"""The version is written once (``plant_fmu.__version__``) and the licence is shipped.

pyproject.toml reads the version from the package, the installed metadata and the
FMU's modelDescription carry that same string, and the MIT licence the metadata
declares is the LICENSE file at the root.
"""

import importlib.metadata
import sys
from pathlib import Path

from fmpy import read_model_description

import plant_fmu

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_pyproject_reads_the_version_from_the_package():
    project = PYPROJECT["project"]
    assert "version" not in project
    assert "version" in project["dynamic"]
    assert PYPROJECT["tool"]["setuptools"]["dynamic"]["version"] == {
        "attr": "plant_fmu.__version__"}


def test_installed_metadata_and_fmu_carry_the_package_version(fmu_path):
    assert importlib.metadata.version("pneumatic-servo") == plant_fmu.__version__
    assert read_model_description(str(fmu_path)).version == plant_fmu.__version__


def test_the_declared_licence_is_the_shipped_file():
    project = PYPROJECT["project"]
    assert project["license"] == "MIT"
    assert project["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License")
    assert "Copyright (c) 2026 the pneumatic-servo authors" in text
    assert importlib.metadata.metadata("pneumatic-servo")["License-Expression"] == "MIT"


def test_markers_are_strict_and_every_test_has_a_timeout(pytestconfig):
    # a misspelt marker (``@pytest.mark.realtim``) must fail collection, and a hung
    # test must end with a traceback rather than hold CI until its own limit
    assert "--strict-markers" in pytestconfig.getini("addopts")
    assert pytestconfig.getoption("strict_markers")
    assert 0 < float(pytestconfig.getini("timeout")) <= 600
    assert pytestconfig.pluginmanager.hasplugin("timeout")
