"""Where the commands write: checked before the run, held while it runs, written whole.

Every artifact of ``pneumatic-servo run``, ``compare``, ``tune``, ``sweep`` and
``pneumatic-hil run`` goes through here (on top of :mod:`plant_fmu.fileio`):

* :func:`claim_dir` for an output folder (``--out DIR``): it must be, or be
  creatable as, a writable folder, and it is held exclusively (``flock``) for the
  run, so a second run into it is refused with a clear message instead of silently
  replacing the first one's files. Call it before any simulation.
* :func:`claim_file` for an output file (``tune --out FILE``, ``--history``): its
  folder is checked the same way, the path must not be a folder, and a lock file
  ``.NAME.lock`` beside it is held, so two runs never write one file while runs that
  write other files of the same folder (``out/tune/smc3.toml``,
  ``out/tune/dvmpc2.toml``) go on side by side.
* :func:`atomic_open`, :func:`write_json`, :func:`write_text`: the content goes to a
  temporary name in the same folder and is renamed into place, so a reader (or a run
  killed halfway) sees the old file or the new one, never a mix. JSON is strict: no
  ``NaN``/``Infinity`` (``null`` instead; the writers say why in a neighbouring
  field).
* Any ``OSError`` while writing (unwritable folder, disk full) becomes an
  :class:`~plant_fmu.fileio.OutputError` whose :func:`message` is one line naming
  the path.

CSV files write a value that is not a finite number (not measured, a failed run) as
an empty field (:data:`NA`), never ``nan``: ``numpy.genfromtxt``, pandas and
:func:`hil.log.read_log` read it back as NaN.
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from plant_fmu import fileio
from plant_fmu.fileio import OutputDir, OutputError

__all__ = ["NA", "OutputDir", "OutputError", "atomic_open", "claim_dir", "claim_file",
           "csv_field", "message", "write_json", "write_text", "writing"]

#: CSV token of a missing / non-finite value.
NA = ""


def csv_field(v: Any) -> Any:
    """``v`` for a CSV cell: a non-finite float becomes :data:`NA`."""
    if isinstance(v, float) or (hasattr(v, "dtype") and getattr(v, "ndim", 1) == 0
                                and v.dtype.kind == "f"):
        return repr(float(v)) if math.isfinite(float(v)) else NA
    return v


def message(exc: OSError) -> str:
    """One line for an output error: what, and the path."""
    if isinstance(exc, OutputError) and exc.strerror:
        return str(exc.strerror)
    what = exc.strerror or str(exc)
    if exc.filename is not None:
        return f"cannot write {str(exc.filename)!r}: {what}"
    return what


@contextlib.contextmanager
def writing(path: str | Path) -> Iterator[None]:
    """Turn an ``OSError`` raised inside into an :class:`OutputError` naming ``path``."""
    try:
        yield
    except OutputError:
        raise
    except OSError as exc:
        raise OutputError(exc.errno or errno.EIO,
                          f"cannot write {str(path)!r}: {exc.strerror or exc}") from None


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "w", **kwargs: Any) -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; on success fsync it and rename it onto
    ``path``. On an exception ``path`` is left as it was."""
    with writing(path), fileio.atomic_path(path) as tmp, open(tmp, mode, **kwargs) as fh:
        yield fh
        fh.flush()
        os.fsync(fh.fileno())


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    with writing(path):
        return fileio.atomic_write_text(path, text)


def write_json(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as strict JSON (non-finite floats -> ``null``) atomically."""
    with writing(path):
        return fileio.write_json(path, obj)


def claim_dir(path: str | Path, option: str = "--out", files: tuple[str, ...] = ()) -> OutputDir:
    """Check and hold the output folder ``path`` (:func:`plant_fmu.fileio.claim_output_dir`).

    ``files`` are the names the command will write there: one that exists as a folder
    is refused now rather than after the run.
    """
    claim = fileio.claim_output_dir(path, option)
    for name in files:
        if (claim.path / name).is_dir():
            claim.release()
            raise OutputError(errno.EISDIR, f"{option} {str(claim.path)!r}: "
                              f"{str(claim.path / name)!r} is a folder, so the run could not "
                              "write its file there")
    return claim


def _check_parent(p: Path, option: str) -> Path:
    parent = p.parent if str(p.parent) else Path(".")
    for up in (parent, *parent.parents):  # the first existing ancestor must be a folder
        if up.exists():
            if not up.is_dir():
                raise OutputError(errno.ENOTDIR, f"{option} {str(p)!r}: {str(up)!r} is a "
                                  "file, not a folder")
            break
    return fileio.make_writable_folder(parent, option, p)


def claim_file(path: str | Path, option: str = "--out") -> OutputDir:
    """Check that ``path`` can be written as a file and hold it for this run.

    Raises :class:`OutputError` (naming ``option`` and the path) if ``path`` is a
    folder, its folder cannot be created or written, or another live process holds
    it. The claim ends with :meth:`~plant_fmu.fileio.OutputDir.release` or with the
    process (the kernel drops the ``flock``, SIGKILL included).
    """
    p = Path(path)
    if p.is_dir():
        raise OutputError(errno.EISDIR, f"{option} {str(p)!r} is a folder; expected a file "
                          "name")
    parent = _check_parent(p, option)
    return fileio.hold_lock(p, parent / f".{p.name}.lock", option,
                            "is being written by another run",
                            "choose another file or wait for it to finish")
