"""Open-loop demo: drive the FMU through fmpy with a fixed valve sequence.

Shows the plant's behaviour without any controller: fill A / exhaust B (mode 1),
hold (mode 3), the reverse (mode 2), and so on, with the paper's Table 1 values.

Inputs are checked before anything is written: ``--fmu`` must be an FMI 2.0
co-simulation FMU with this plant's variables and a binary for this platform
(:func:`check_fmu`), or a missing path ending in ``.fmu``, which is then built
(:func:`fmu_to_build`); anything else is one :class:`FmuError` line naming the
option, the file and what is wrong. ``--out`` is claimed for the run and the earlier
run's ``open_loop.*`` (and temporaries a killed run left) are removed before the
simulation, so the folder never holds a mix of two runs. SIGINT, SIGTERM and SIGHUP while
the FMU is loaded are held until it is freed (:func:`_signals_held`).
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import signal
import tempfile
import threading
import time
import zipfile
import zlib
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from .build import build_fmu
from .checks import InputError
from .fileio import (
    OutputDir,
    OutputError,
    atomic_path,
    claim_output_dir,
    make_writable_folder,
    write_json,
)
from .interface import BY_NAME
from .stops import STOP_SIGNALS

#: (start time s, mode) of the demo sequence; modes as in eq. (1).
DEMO_SEQUENCE = ((0.0, 1), (0.15, 3), (0.6, 2), (0.75, 3), (1.2, 1), (1.25, 3), (1.7, 2),
                 (1.73, 3), (2.2, 1), (2.21, 3), (2.6, 2), (2.8, 1), (3.0, 3))
MODE_VALVES = {1: (True, False, False, True), 2: (False, True, True, False),
               3: (False, False, False, False)}
#: The files a demo run writes into ``--out``.
DEMO_FILES = ("open_loop.csv", "open_loop.json", "open_loop.png")
#: The FMU variables the demo sets or reads (their type and causality: interface.py).
DEMO_VARIABLES = ("y0", "v1", "v2", "v3", "v4", "y", "ydot", "pa", "pb")
EXPECTED = "expected an FMI 2.0 co-simulation FMU as `pneumatic-plant build` writes"


class FmuError(InputError):
    """The FMU cannot be used: one line naming the option, the file and what is wrong."""


def demo_commands(duration: float = 4.0, ts: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Mode and valve arrays (n,) and (n, 4) of the demo sequence sampled at ``ts``."""
    n = int(round(duration / ts))
    t = np.arange(n) * ts
    mode = np.full(n, 3, dtype=int)
    for start, m in DEMO_SEQUENCE:
        mode[t >= start - 1e-12] = m
    valves = np.array([MODE_VALVES[m] for m in mode], dtype=bool)
    return mode, valves


def fmu_to_build(fmu: Path, option: str = "--fmu") -> bool:
    """Check ``fmu`` before any work; True if it is missing and is to be built.

    An existing regular file is used as it is (:func:`check_fmu` reads it). A missing
    path is built only if it ends in ``.fmu`` and its folder can be created and
    written (the documented "built if missing"). A folder, a device or a missing path of
    another name raises :class:`FmuError` naming ``option`` (an empty path is the
    caller's to refuse: ``Path("")`` is the current folder).
    """
    where = f"{option} {str(fmu)!r}"
    if fmu.is_dir():
        raise FmuError(f"{where} is a folder; {EXPECTED}")
    if fmu.exists():
        if not fmu.is_file():
            raise FmuError(f"{where} is not a regular file; {EXPECTED}")
        return False
    if fmu.suffix != ".fmu":
        raise FmuError(f"{where}: no such file; {EXPECTED} (a missing path is built only "
                       "if it ends in .fmu)")
    for up in fmu.parents:  # the first existing ancestor must be a folder
        if up.exists():
            if not up.is_dir():
                raise FmuError(f"{where}: {str(up)!r} is a file, not a folder, so the FMU "
                               "cannot be built there")
            break
    make_writable_folder(fmu.parent, option, fmu)
    return True


def check_fmu(fmu: Path, option: str = "--fmu",
              names: Iterable[str] = DEMO_VARIABLES) -> Any:
    """The model description of ``fmu``, checked to be usable here.

    Raises :class:`FmuError` (naming ``option``, the file and what is wrong) unless
    ``fmu`` is a ZIP archive with a well-formed, valid FMI 2.0 ``modelDescription.xml``,
    a co-simulation interface, a binary for this platform and the variables ``names``
    with the type and causality of :data:`plant_fmu.interface.BY_NAME`.
    """
    import fmpy
    from fmpy.model_description import ValidationError, read_model_description

    where = f"{option} {str(fmu)!r}"
    try:
        with zipfile.ZipFile(fmu) as zf:
            members = set(zf.namelist())
            try:
                bad = zf.testzip()  # reads every entry: a few ms for this FMU
            except (zipfile.BadZipFile, zlib.error, EOFError) as exc:
                bad = str(exc)
    except zipfile.BadZipFile:
        what = ("an empty file" if fmu.stat().st_size == 0
                else "not a ZIP archive, or a truncated one")
        raise FmuError(f"{where}: not an FMU ({what}); {EXPECTED}") from None
    except OSError as exc:
        raise FmuError(f"{where}: cannot read it ({exc.strerror or exc})") from None
    if bad is not None:
        raise FmuError(f"{where}: not an FMU (a damaged ZIP archive: entry {bad!r} is "
                       f"corrupt); {EXPECTED}")
    if "modelDescription.xml" not in members:
        raise FmuError(f"{where}: not an FMU (the archive has no modelDescription.xml); "
                       f"{EXPECTED}")
    try:
        md = read_model_description(str(fmu))
    except SyntaxError as exc:  # lxml's XMLSyntaxError
        raise FmuError(f"{where}: not an FMU (its modelDescription.xml is not well-formed "
                       f"XML: {exc}); {EXPECTED}") from None
    except ValidationError as exc:
        first = exc.problems[0] if getattr(exc, "problems", None) else exc
        raise FmuError(f"{where}: its modelDescription.xml is not a valid FMI 2.0 model "
                       f"description ({str(first).strip()}); {EXPECTED}") from None
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError) as exc:
        raise FmuError(f"{where}: not an FMU (a damaged ZIP archive: {exc}); {EXPECTED}"
                       ) from None
    except Exception as exc:  # noqa: BLE001 - fmpy raises plain Exception (FMI version, types)
        raise FmuError(f"{where}: not a usable FMU ({exc}); {EXPECTED}") from None
    if md.fmiVersion != "2.0":
        raise FmuError(f"{where} is an FMI {md.fmiVersion} FMU; {EXPECTED}")
    if md.coSimulation is None:
        raise FmuError(f"{where} has no co-simulation interface; {EXPECTED}")
    lib = f"binaries/{fmpy.platform}/{md.coSimulation.modelIdentifier}" \
          f"{fmpy.sharedLibraryExtension}"
    if lib not in members:
        has = sorted({m.split("/")[1] for m in members
                      if m.startswith("binaries/") and m.count("/") >= 2})
        raise FmuError(f"{where} has no binary for this platform ({fmpy.platform}: {lib} is "
                       f"missing; binaries for: {', '.join(has) or 'none'})")
    found = {v.name: v for v in md.modelVariables}
    names = tuple(names)
    for name in names:
        want = BY_NAME.get(name)
        v = found.get(name)
        if v is None:
            raise FmuError(f"{where} has no variable {name!r}; expected the "
                           f"PneumaticCylinder plant's variables ({', '.join(names)})")
        if want is not None and (v.type, v.causality) != (want.type, want.causality):
            raise FmuError(f"{where}: variable {name!r} is a {v.type} {v.causality}; "
                           f"expected a {want.type} {want.causality}")
    return md


@contextlib.contextmanager
def _signals_held() -> Iterator[list[int]]:
    """Hold SIGINT, SIGTERM and SIGHUP inside the block; deliver them when it ends.

    The FMU's slave is Python running in this interpreter: a KeyboardInterrupt raised
    inside one of its calls becomes fmi2Fatal ("Failed to instantiate model", "fmi2DoStep
    failed"), and pythonfmu frees the slave while fmpy keeps its pointer (the slave
    catches ``Exception`` only, see :mod:`plant_fmu.fmu_slave`). So a signal is only recorded
    here (the yielded list; the step loop stops at it) and raised again, with the
    handler that was there before, once the FMU is freed. Signals that are ignored are
    left alone; outside the main thread nothing is changed.
    """
    pending: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield pending
        return

    def hold(signum: int, frame: Any) -> None:
        pending.append(signum)

    old: dict[int, Any] = {}
    for sig in (signal.SIGINT, *STOP_SIGNALS):
        if signal.getsignal(sig) is not signal.SIG_IGN:
            old[sig] = signal.signal(sig, hold)
    try:
        yield pending
    finally:
        for held, handler in old.items():
            signal.signal(held, handler if handler is not None else signal.SIG_DFL)
        if pending:
            signal.raise_signal(pending[0])


def run_fmu_open_loop(fmu: Path, valves: np.ndarray, ts: float = 1e-3, y0: float = 0.2,
                      params: dict[str, float] | None = None,
                      option: str = "--fmu") -> np.ndarray:
    """Drive the FMU with fmpy's FMU2Slave; returns rows [t, y, ydot, pa, pb].

    An FMU that cannot be read, loaded or run raises :class:`FmuError` naming
    ``option`` and the file (:func:`check_fmu`).
    """
    from fmpy import extract
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import FMU2Slave

    fmu = Path(fmu)
    where = f"{option} {str(fmu)!r}"
    values = {"y0": y0, **(params or {})}
    md = check_fmu(fmu, option, (*DEMO_VARIABLES, *values))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    n = len(valves)
    out = np.empty((n + 1, 5))
    done = 0
    with _signals_held() as pending:
        unzip = tempfile.mkdtemp(prefix="pneumatic_demo_")
        try:
            try:
                extract(str(fmu), unzipdir=unzip)
            except (zipfile.BadZipFile, zlib.error, EOFError) as exc:
                raise FmuError(f"{where}: not an FMU (a damaged ZIP archive: {exc}); "
                               f"{EXPECTED}") from None
            cwd = os.getcwd()
            try:
                slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                                  modelIdentifier=md.coSimulation.modelIdentifier,
                                  instanceName="demo")
            except Exception as exc:  # noqa: BLE001 - fmpy raises plain Exception here
                raise FmuError(f"{where}: cannot load its binary ({exc})") from None
            finally:
                os.chdir(cwd)  # fmpy leaves the binary's folder current when loading fails
            try:
                slave.instantiate()
            except Exception as exc:  # noqa: BLE001 - fmpy raises plain Exception here
                slave.freeLibrary()
                raise FmuError(f"{where}: the FMU refused to instantiate ({exc})") from None
            try:
                slave.setupExperiment(startTime=0.0)
                slave.enterInitializationMode()
                slave.setReal([vr[k] for k in values], list(values.values()))
                slave.exitInitializationMode()
                vin = [vr[f"v{i}"] for i in range(1, 5)]
                vout = [vr[k] for k in ("y", "ydot", "pa", "pb")]
                out[0] = [0.0, *slave.getReal(vout)]
                for k in range(n):
                    if pending:
                        break
                    slave.setBoolean(vin, [bool(b) for b in valves[k]])
                    slave.doStep(currentCommunicationPoint=k * ts, communicationStepSize=ts)
                    out[k + 1] = [(k + 1) * ts, *slave.getReal(vout)]
                    done = k + 1
                if not pending:
                    slave.terminate()
            except FMICallException as exc:
                raise FmuError(f"{where}: {exc} (after {done} steps, t = {done * ts:.6f} s)"
                               ) from None
            finally:
                slave.freeInstance()
        finally:
            shutil.rmtree(unzip, ignore_errors=True)
    if done < n:  # a held signal whose handler neither raised nor ended the process
        raise RuntimeError(f"the open-loop run was stopped by a signal at t = {done * ts:.6f} s")
    return out


def run_demo(fmu: str | Path, out_dir: str | Path) -> dict[str, float]:
    """Build the FMU if missing, run the demo, print figures, write CSV/JSON/PNG.

    ``fmu`` is checked first (:func:`fmu_to_build`, :func:`check_fmu`), then
    ``out_dir`` is claimed (another run using it is refused), the earlier run's files
    in it are removed, and each file is written under a temporary name and renamed
    into place: a run that fails or is killed leaves only its own, possibly
    incomplete, files.
    """
    if not str(fmu):  # Path("") would be the current folder
        raise FmuError(f"--fmu '': empty path; {EXPECTED}")
    if not str(out_dir):
        raise OutputError(errno.ENOENT, "--out '': empty path; expected a folder")
    fmu, out_dir = Path(fmu), Path(out_dir)
    build = fmu_to_build(fmu)
    if not build:
        check_fmu(fmu)  # refused before --out is touched
    with _claim(out_dir):
        try:
            return _run_demo(fmu, out_dir, build)
        except BaseException:
            # atomic_path removes its temporary on an exception inside its block, but a
            # signal can land between its mkstemp and that block: sweep them here
            with contextlib.suppress(OSError):  # the first error is the one to report
                _remove(out_dir, temporaries_only=True)
            raise


def _claim(out_dir: Path) -> OutputDir:
    """Hold ``out_dir`` for the run; refuse it if one of :data:`DEMO_FILES` is a folder."""
    claim = claim_output_dir(out_dir, "--out")
    for name in DEMO_FILES:
        if (out_dir / name).is_dir():
            claim.release()
            raise OutputError(errno.EISDIR, f"--out {str(out_dir)!r}: {str(out_dir / name)!r} "
                              "is a folder, so the demo could not write its file there")
    return claim


def _remove(out_dir: Path, temporaries_only: bool = False) -> None:
    """Remove :data:`DEMO_FILES` (an earlier run's) and their temporaries
    (``.NAME.*.tmp*``, :func:`~plant_fmu.fileio.atomic_path`) from the held folder."""
    for name in DEMO_FILES:
        own = () if temporaries_only else (out_dir / name,)
        for path in (*own, *out_dir.glob(f".{name}.*.tmp*")):
            try:
                path.unlink()
            except FileNotFoundError:
                pass
            except OSError as exc:
                raise OutputError(exc.errno or errno.EACCES,
                                  f"--out {str(out_dir)!r}: cannot remove {str(path)!r} "
                                  f"({exc.strerror or exc})") from None


def _run_demo(fmu: Path, out_dir: Path, build: bool) -> dict[str, float]:
    if build:
        print(f"building {fmu} ...")
        build_fmu(fmu)
    _remove(out_dir)  # the earlier run's files: the folder never mixes two runs
    mode, valves = demo_commands()
    t0 = time.perf_counter()
    rows = run_fmu_open_loop(fmu, valves)
    wall = time.perf_counter() - t0
    header = "t,mode,y,ydot,pa,pb"
    table = np.column_stack([rows[1:, 0], mode, rows[1:, 1:]])
    with atomic_path(out_dir / "open_loop.csv") as tmp:
        np.savetxt(tmp, table, delimiter=",", header=header, comments="",
                   fmt=["%.3f", "%d", "%.9e", "%.9e", "%.6e", "%.6e"])
    figures = {
        "duration_s": float(rows[-1, 0]),
        "wall_time_s": wall,
        "y_min_m": float(rows[:, 1].min()),
        "y_max_m": float(rows[:, 1].max()),
        "ydot_max_m_per_s": float(np.abs(rows[:, 2]).max()),
        "pa_max_Pa": float(rows[:, 3].max()),
        "pb_max_Pa": float(rows[:, 4].max()),
        "y_final_m": float(rows[-1, 1]),
    }
    write_json(out_dir / "open_loop.json", figures)
    with atomic_path(out_dir / "open_loop.png", ".png") as tmp:
        _plot(rows, mode, tmp)
    print(f"open-loop run through fmpy: {len(valves)} steps of 1 ms in {wall:.2f} s")
    for k, v in figures.items():
        print(f"  {k:>18s} = {v:.6g}")
    print(f"wrote {out_dir / 'open_loop.csv'}, {out_dir / 'open_loop.json'}, "
          f"{out_dir / 'open_loop.png'}")
    return figures


def _plot(rows: np.ndarray, mode: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = rows[:, 0]
    fig, ax = plt.subplots(4, 1, sharex=True, figsize=(8, 8))
    ax[0].step(t[1:], mode, where="post")
    ax[0].set_ylabel("mode")
    ax[0].set_yticks([1, 2, 3])
    ax[1].plot(t, rows[:, 1] * 1e3)
    ax[1].set_ylabel("y [mm]")
    ax[2].plot(t, rows[:, 2])
    ax[2].set_ylabel("ydot [m/s]")
    ax[3].plot(t, rows[:, 3] / 1e5, label="pa")
    ax[3].plot(t, rows[:, 4] / 1e5, label="pb")
    ax[3].set_ylabel("p [bar abs]")
    ax[3].set_xlabel("t [s]")
    ax[3].legend()
    fig.suptitle("PneumaticCylinder.fmu, open loop (Table 1 parameters)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
