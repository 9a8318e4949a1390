"""Build the plant FMU (FMI 2.0 co-simulation) with pythonfmu.

The FMU carries a copy of the runtime package (``core``, ``params``, ``model``,
``interface``) under a name that includes a digest of its sources, and the slave
script under a name with the same digest: two different builds loaded into one
process then never run each other's code (pythonfmu imports the slave by module
name). ``resources/requirements.txt`` lists the runtime requirements for
``pythonfmu deploy``.
"""

from __future__ import annotations

import hashlib
import shutil
import sys
import tempfile
from pathlib import Path

import numba
import numpy

HERE = Path(__file__).resolve().parent
RUNTIME_MODULES = ("__init__.py", "core.py", "params.py", "model.py", "interface.py")
DEFAULT_FMU = Path("dist") / "PneumaticCylinder.fmu"


class BuildError(RuntimeError):
    """The FMU could not be built."""


def source_digest() -> str:
    """Hex digest of the runtime sources and the slave script (12 characters)."""
    h = hashlib.sha256()
    for name in (*RUNTIME_MODULES, "fmu_slave.py"):
        h.update(name.encode())
        h.update((HERE / name).read_bytes())
    return h.hexdigest()[:12]


def build_fmu(dest: str | Path = DEFAULT_FMU) -> Path:
    """Build ``PneumaticCylinder.fmu`` at ``dest`` (a ``.fmu`` path or a folder).

    Returns the path of the FMU written.
    """
    from pythonfmu.builder import FmuBuilder

    dest = Path(dest)
    if dest.suffix != ".fmu":
        dest = dest / "PneumaticCylinder.fmu"
    dest.parent.mkdir(parents=True, exist_ok=True)
    digest = source_digest()
    package = f"pneumatic_cylinder_rt_{digest}"
    with tempfile.TemporaryDirectory(prefix="pneumatic_fmu_") as tmp:
        tmpdir = Path(tmp)
        pkg = tmpdir / package
        pkg.mkdir()
        for name in RUNTIME_MODULES:
            shutil.copy2(HERE / name, pkg / name)
        script = tmpdir / f"pneumatic_cylinder_{digest}.py"
        text = (HERE / "fmu_slave.py").read_text()
        marker = 'RUNTIME_PACKAGE = "plant_fmu"  # replaced by the build'
        if marker not in text:
            raise BuildError("fmu_slave.py lost its RUNTIME_PACKAGE marker")
        script.write_text(text.replace(marker, f'RUNTIME_PACKAGE = "{package}"'))
        req = tmpdir / "requirements.txt"
        req.write_text(f"numpy>={numpy.__version__.split('.')[0]}.0\nnumba>={numba.__version__}\n")
        sys.path.insert(0, str(tmpdir))
        try:
            out = FmuBuilder.build_FMU(
                script, dest=dest, project_files=[pkg, req],
                canGetAndSetFMUstate=True, canSerializeFMUstate=True,
            )
        except Exception as exc:  # pythonfmu raises bare Exceptions and asserts
            raise BuildError(f"pythonfmu could not build the FMU: {exc}") from exc
        finally:
            sys.path.remove(str(tmpdir))
            for mod in [m for m in sys.modules if m.startswith("pneumatic_cylinder_")]:
                del sys.modules[mod]
    return Path(out)
