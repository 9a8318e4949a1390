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
import importlib.metadata
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import warnings
import zipfile
from pathlib import Path

import numba
import numpy

HERE = Path(__file__).resolve().parent
RUNTIME_MODULES = ("__init__.py", "core.py", "params.py", "model.py", "interface.py")
DEFAULT_FMU = Path("dist") / "PneumaticCylinder.fmu"


class BuildError(RuntimeError):
    """The FMU could not be built."""


class ShimWarning(UserWarning):
    """The status shim could not be compiled; the FMU uses pythonfmu's binary as is."""


def compile_shim(out: Path) -> bool:
    """Compile the FMI status shim to ``out``; False (with a warning) if impossible."""
    import fmpy

    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if sys.platform != "linux" or cc is None:
        warnings.warn("no C compiler (or not Linux): the FMU keeps pythonfmu's binary, "
                      "refused calls return fmi2OK/fmi2Discard instead of fmi2Error",
                      ShimWarning, stacklevel=3)
        return False
    headers = Path(fmpy.__file__).parent / "c-code"
    libpython = sysconfig.get_config_var("INSTSONAME") or "libpython3.so"
    cmd = [cc, "-shared", "-fPIC", "-O2", "-Wall", f"-I{headers}",
           f'-DLIBPYTHON="{libpython}"', "-o", str(out),
           str(HERE / "native" / "fmi2_status_shim.c"), "-ldl"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        warnings.warn(f"could not compile the FMI status shim ({r.stderr.strip()[:300]}); "
                      "the FMU keeps pythonfmu's binary", ShimWarning, stacklevel=3)
        return False
    return True


def _installed_pythonfmu() -> Path:
    """The installed pythonfmu package folder, the one that has the native binaries.

    When an FMU built with pythonfmu has run in this process, ``import pythonfmu`` may
    have found the FMU's embedded copy (in its extracted resources), which carries no
    binaries; building from that copy would produce an FMU without them.
    """
    try:
        here = Path(str(importlib.metadata.distribution("pythonfmu").locate_file("pythonfmu")))
    except importlib.metadata.PackageNotFoundError:
        raise BuildError("pythonfmu is not installed (pip install pythonfmu==0.7.0)") from None
    if not (here / "resources" / "binaries" / "linux64").is_dir() and sys.platform == "linux":
        raise BuildError(f"pythonfmu at {here} has no linux64 binary to put in the FMU")
    return here


def _install_shim(fmu: Path, model_identifier: str, workdir: Path) -> None:
    """Put the shim in front of pythonfmu's linux64 binary inside ``fmu``."""
    inner_name = f"binaries/linux64/{model_identifier}.so"
    with zipfile.ZipFile(fmu) as z:
        if sys.platform == "linux" and inner_name not in z.namelist():
            raise BuildError(f"pythonfmu wrote {fmu} without {inner_name}")
    shim = workdir / "shim.so"
    if not compile_shim(shim):
        return
    rebuilt = workdir / "rebuilt.fmu"
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(rebuilt, "w",
                                                      zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == inner_name:
                dst.writestr("binaries/linux64/pythonfmu-export.so", data)
            else:
                dst.writestr(item, data)
        dst.write(shim, inner_name)
    shutil.move(rebuilt, fmu)


def source_digest() -> str:
    """Hex digest (12 characters) of everything that goes into the FMU: the runtime
    sources, the slave script, this build script and the status shim's source."""
    h = hashlib.sha256()
    for name in (*RUNTIME_MODULES, "fmu_slave.py", "build.py", "native/fmi2_status_shim.c"):
        h.update(name.encode())
        h.update((HERE / name).read_bytes())
    return h.hexdigest()[:12]


def build_fmu(dest: str | Path = DEFAULT_FMU, params: object | None = None) -> Path:
    """Build ``PneumaticCylinder.fmu`` at ``dest`` (a ``.fmu`` path or a folder).

    ``params`` (a :class:`plant_fmu.params.PlantParams`) become the FMU's parameter
    defaults (its start values); the runtime package's name then also carries a
    digest of them, so FMUs with different defaults never share a module.
    Returns the path of the FMU written.
    """
    import pythonfmu.builder as pythonfmu_builder

    dest = Path(dest)
    if dest.suffix != ".fmu":
        dest = dest / "PneumaticCylinder.fmu"
    dest.parent.mkdir(parents=True, exist_ok=True)
    digest = source_digest()
    baked = ""
    if params is not None:
        flat = params.flat()  # type: ignore[attr-defined]
        baked = "DEFAULTS = {\n" + "".join(f"    {k!r}: {float(v)!r},\n"
                                            for k, v in flat.items()) + "}\n"
        digest = hashlib.sha256((digest + baked).encode()).hexdigest()[:12]
    package = f"pneumatic_cylinder_rt_{digest}"
    with tempfile.TemporaryDirectory(prefix="pneumatic_fmu_") as tmp:
        tmpdir = Path(tmp)
        pkg = tmpdir / package
        pkg.mkdir()
        for name in RUNTIME_MODULES:
            shutil.copy2(HERE / name, pkg / name)
        if baked:
            (pkg / "baked.py").write_text('"""Parameter defaults baked in by build --params."""'
                                          "\n\n" + baked)
        script = tmpdir / f"pneumatic_cylinder_{digest}.py"
        text = (HERE / "fmu_slave.py").read_text()
        marker = 'RUNTIME_PACKAGE = "plant_fmu"  # replaced by the build'
        if marker not in text:
            raise BuildError("fmu_slave.py lost its RUNTIME_PACKAGE marker")
        script.write_text(text.replace(marker, f'RUNTIME_PACKAGE = "{package}"'))
        req = tmpdir / "requirements.txt"
        req.write_text(f"numpy>={numpy.__version__.split('.')[0]}.0\nnumba>={numba.__version__}\n")
        sys.path.insert(0, str(tmpdir))
        saved_here = pythonfmu_builder.HERE
        pythonfmu_builder.HERE = _installed_pythonfmu()
        try:
            out = pythonfmu_builder.FmuBuilder.build_FMU(
                script, dest=dest, project_files=[pkg, req],
                canGetAndSetFMUstate=True, canSerializeFMUstate=True,
            )
        except Exception as exc:  # pythonfmu raises bare Exceptions and asserts
            raise BuildError(f"pythonfmu could not build the FMU: {exc}") from exc
        finally:
            pythonfmu_builder.HERE = saved_here
            sys.path.remove(str(tmpdir))
            for mod in [m for m in sys.modules if m.startswith("pneumatic_cylinder_")]:
                del sys.modules[mod]
        _install_shim(Path(out), "PneumaticCylinder", tmpdir)
    return Path(out)
