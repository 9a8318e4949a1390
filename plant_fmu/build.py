"""Build the plant FMU (FMI 2.0 co-simulation) with pythonfmu.

The FMU carries a copy of the runtime package (``RUNTIME_MODULES``: the physics,
``params``, ``model``, ``interface``) under a name that includes a digest of its
sources, and the slave script under a name with the same digest: two different
builds loaded into one process then never run each other's code (pythonfmu imports
the slave by module name). ``resources/requirements.txt`` lists the runtime requirements for
``pythonfmu deploy``.
"""

from __future__ import annotations

import fcntl
import hashlib
import importlib.metadata
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import threading
import warnings
import zipfile
from pathlib import Path
from xml.etree import ElementTree

import numba
import numpy

from .fileio import OutputError, atomic_path, check_output_dir

HERE = Path(__file__).resolve().parent
RUNTIME_MODULES = ("__init__.py", "jit.py", "layout.py", "flow.py", "friction.py", "dynamics.py",
                   "valves.py", "integrator.py", "core.py", "checks.py", "params.py", "model.py",
                   "interface.py")
DEFAULT_FMU = Path("dist") / "PneumaticCylinder.fmu"
#: Environment variable naming an FMU to use instead of the cached build.
FMU_ENV = "PNEUMATIC_SERVO_FMU"
_CACHE_LOCK = threading.Lock()
#: What a guid compiled into the shim may look like (pythonfmu writes a UUID).
GUID_PATTERN = re.compile(r"\{?[0-9A-Fa-f-]{1,64}\}?")


class BuildError(RuntimeError):
    """The FMU could not be built."""


class ShimWarning(UserWarning):
    """The status shim could not be compiled; the FMU uses pythonfmu's binary as is."""


def compile_shim(out: Path, guid: str) -> bool:
    """Compile the FMI status shim to ``out``; False (with a warning) if impossible.

    ``guid`` (the guid of the FMU's modelDescription.xml) is compiled in: the shim's
    fmi2Instantiate refuses any other.
    """
    import fmpy

    if not GUID_PATTERN.fullmatch(guid):
        raise BuildError(f"modelDescription.xml has guid {guid!r}: expected a UUID")
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if sys.platform != "linux" or cc is None:
        warnings.warn("no C compiler (or not Linux): the FMU keeps pythonfmu's binary, "
                      "refused calls return fmi2OK/fmi2Discard instead of fmi2Error",
                      ShimWarning, stacklevel=3)
        return False
    headers = Path(fmpy.__file__).parent / "c-code"
    libpython = sysconfig.get_config_var("INSTSONAME") or "libpython3.so"
    # -Os -s: the forwarding code gains nothing from -O2 and the binary stays small.
    # -z nodelete: the shim stays loaded once loaded (see the shim's header, point 7).
    cmd = [cc, "-shared", "-fPIC", "-Os", "-s", "-Wall", "-Wl,-z,nodelete", f"-I{headers}",
           f'-DLIBPYTHON="{libpython}"', f'-DFMU_GUID="{guid}"', "-o", str(out),
           str(HERE / "native" / "fmi2_status_shim.c"), "-ldl", "-pthread"]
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
    """Put the shim in front of pythonfmu's linux64 binary inside ``fmu``.

    ``fmu`` is this build's private copy (in ``workdir``): no other process can
    see or change it between reading pythonfmu's binary and writing the result.
    The FMU must hold pythonfmu's binary, and no shim yet: a shim found in it
    would mean another writer's file, and the build stops rather than wrap the
    shim in itself.
    """
    inner_name = f"binaries/linux64/{model_identifier}.so"
    moved_name = "binaries/linux64/pythonfmu-export.so"
    with zipfile.ZipFile(fmu) as z:
        names = z.namelist()
        if sys.platform == "linux" and inner_name not in names:
            raise BuildError(f"pythonfmu wrote {fmu} without {inner_name}")
        if moved_name in names or len(names) != len(set(names)):
            raise BuildError(f"{fmu} already holds {moved_name} or duplicate entries: "
                             "not a fresh pythonfmu build")
        try:
            guid = ElementTree.fromstring(z.read("modelDescription.xml")).get("guid") or ""
        except (KeyError, ElementTree.ParseError) as exc:
            raise BuildError(f"{fmu}: no readable modelDescription.xml ({exc})") from None
    shim = workdir / "shim.so"
    if not compile_shim(shim, guid):
        return
    rebuilt = workdir / "rebuilt.fmu"
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(rebuilt, "w",
                                                      zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == inner_name:
                dst.writestr(moved_name, data)
            else:
                dst.writestr(item, data)
        dst.write(shim, inner_name)
    os.replace(rebuilt, fmu)


def check_fmu_zip(fmu: Path, model_identifier: str = "PneumaticCylinder") -> None:
    """Raise :class:`BuildError` unless ``fmu`` is a well-formed build of this FMU.

    Checked before an FMU is renamed into place: every entry once, a
    modelDescription.xml, and on Linux the binary (and, with the shim, the
    wrapped pythonfmu binary, which must differ from the shim).
    """
    try:
        with zipfile.ZipFile(fmu) as z:
            names = z.namelist()
            bad = z.testzip()
            inner = f"binaries/linux64/{model_identifier}.so"
            moved = "binaries/linux64/pythonfmu-export.so"
            same = (moved in names and inner in names
                    and z.getinfo(moved).CRC == z.getinfo(inner).CRC)
    except (OSError, zipfile.BadZipFile) as exc:
        raise BuildError(f"{fmu}: not a readable FMU archive ({exc})") from None
    if bad is not None:
        raise BuildError(f"{fmu}: entry {bad!r} is corrupt")
    if len(names) != len(set(names)):
        raise BuildError(f"{fmu}: duplicate entries")
    if "modelDescription.xml" not in names:
        raise BuildError(f"{fmu}: no modelDescription.xml")
    if sys.platform == "linux" and inner not in names:
        raise BuildError(f"{fmu}: no {inner}")
    if same:
        raise BuildError(f"{fmu}: {moved} is a copy of the shim")


def resolve_destination(dest: str | Path, option: str = "--out") -> Path:
    """The ``.fmu`` path a build at ``dest`` writes, checked before any work.

    ``dest`` is a path ending in ``.fmu`` or a folder (the FMU is then
    ``PneumaticCylinder.fmu`` in it). Raises :class:`BuildError` naming
    ``option`` for a ``.fmu`` path that is a folder, a folder path that is a
    file, or a place that cannot be created or written.
    """
    dest = Path(dest)
    if dest.suffix != ".fmu":
        if dest.exists() and not dest.is_dir():
            raise BuildError(f"{option} {str(dest)!r} is a file, not a folder; expected a "
                             "folder or a path ending in .fmu")
        dest = dest / "PneumaticCylinder.fmu"
    if dest.is_dir():
        raise BuildError(f"{option} {str(dest)!r} is a folder; expected a path ending in "
                         ".fmu (or the folder to put PneumaticCylinder.fmu in)")
    if dest.exists() and not dest.is_file():
        raise BuildError(f"{option} {str(dest)!r} exists and is not a regular file")
    try:
        check_output_dir(dest.parent, option)
    except OutputError as exc:
        raise BuildError(exc.strerror or str(exc)) from None
    return dest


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

    The FMU is built in a private temporary folder, checked, copied to a unique
    temporary name beside ``dest`` and renamed onto it (atomic on POSIX): readers
    see the old FMU or the new one, and concurrent builds to one path each
    install a whole FMU (the last rename wins). Returns the path written.
    """
    import pythonfmu.builder as pythonfmu_builder

    dest = resolve_destination(dest)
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
        private = tmpdir / "out" / "PneumaticCylinder.fmu"
        sys.path.insert(0, str(tmpdir))
        saved_here = pythonfmu_builder.HERE
        pythonfmu_builder.HERE = _installed_pythonfmu()
        try:
            out = pythonfmu_builder.FmuBuilder.build_FMU(
                script, dest=private, project_files=[pkg, req],
                canGetAndSetFMUstate=True, canSerializeFMUstate=True,
            )
        except Exception as exc:  # pythonfmu raises bare Exceptions and asserts
            raise BuildError(f"pythonfmu could not build the FMU: {exc}") from exc
        finally:
            pythonfmu_builder.HERE = saved_here
            sys.path.remove(str(tmpdir))
            for mod in [m for m in sys.modules if m.startswith("pneumatic_cylinder_")]:
                del sys.modules[mod]
        if Path(out) != private:
            raise BuildError(f"pythonfmu wrote {out}, expected {private}")
        _install_shim(private, "PneumaticCylinder", tmpdir)
        check_fmu_zip(private)
        try:
            with atomic_path(dest, ".fmu") as part:
                shutil.copyfile(private, part)
        except OSError as exc:
            raise BuildError(f"--out {str(dest)!r}: cannot write the FMU "
                             f"({exc.strerror or exc})") from None
    return dest


def default_fmu_path() -> Path:
    """Path of a ``PneumaticCylinder.fmu`` built from the current plant sources.

    ``$PNEUMATIC_SERVO_FMU`` overrides it. Otherwise the FMU is built once with
    :func:`build_fmu` into a temporary cache folder keyed by :func:`source_digest`
    (so a changed plant is rebuilt); a file lock in that folder makes processes that
    start together (tuning workers) build it once.

    Raises
    ------
    BuildError
        ``$PNEUMATIC_SERVO_FMU`` names no file, or the build failed.
    """
    env = os.environ.get(FMU_ENV)
    if env:
        p = Path(env)
        if not p.is_file():
            raise BuildError(f"{FMU_ENV} = {env!r}: no such FMU file")
        return p
    cache = Path(tempfile.gettempdir()) / f"pneumatic-servo-fmu-{source_digest()}"
    target = cache / "PneumaticCylinder.fmu"
    with _CACHE_LOCK:
        if target.is_file():
            return target
        cache.mkdir(parents=True, exist_ok=True)
        with open(cache / ".lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            if not target.is_file():
                with tempfile.TemporaryDirectory(dir=cache) as tmp:
                    built = Path(build_fmu(Path(tmp)))
                    os.replace(built, target)
    return target
