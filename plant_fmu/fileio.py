"""Safe writing of artifacts (atomic files, exclusive output folders, strict JSON),
and the one way a file that cannot be read is reported.

Every artifact the toolkit writes (FMUs, results, parameter files, logs' sidecars)
goes through here, so that

* a reader never sees a half-written file and two concurrent writers never produce
  a mixed one: the content is written to a unique temporary name in the same folder
  and renamed into place (``os.replace`` is atomic on POSIX within one file system);
* two runs never write into one output folder at once: :func:`claim_output_dir`
  holds an ``flock`` on a lock file in the folder for the run's lifetime (the kernel
  drops it when the process dies, SIGKILL included, so no stale lock is left);
* no output file holds ``NaN`` or ``Infinity``, which strict JSON parsers reject:
  :func:`strict_json` turns non-finite floats into ``null``;
* a file that cannot be read (missing, a folder, unreadable, not UTF-8) gives the
  same one-line error whatever reads it (:func:`reading`), and a CSV cell is a number
  by one rule (:func:`csv_number`).

This module is pure standard library: the plant package stays cheap to import.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import math
import os
import sys
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

LOCK_NAME = ".pneumatic-run.lock"


class OutputError(OSError):
    """An output path cannot be used (not a folder, not writable, or in use)."""


@contextlib.contextmanager
def reading(path: str | Path, what: str, error: type[Exception], expected: str,
            missing_hint: str = "") -> Iterator[None]:
    """Turn a failure to read ``path`` inside the block into ``error(message)``.

    The message names ``what`` (e.g. ``"log"``), the path and the cause: no such
    file (then ``missing_hint``), a folder, the system's reason, or bytes that are not
    UTF-8 (where, and that ``expected``, e.g. ``"a CSV file"``, was expected). Errors
    of the format itself (TOML, CSV) are the caller's: they pass through.
    """
    where = f"{what} {str(path)!r}"
    try:
        yield
    except FileNotFoundError:
        raise error(f"{where}: no such file{missing_hint}") from None
    except IsADirectoryError:
        raise error(f"{where}: is a directory, expected {expected}") from None
    except OSError as exc:
        raise error(f"{where}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise error(f"{where}: not a UTF-8 text file ({exc.reason} at byte {exc.start}); "
                    f"expected {expected}") from None


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str = "") -> Iterator[Path]:
    """Yield a fresh temporary path beside ``path``; rename it onto ``path`` on success.

    On an exception the temporary file is removed and ``path`` is left as it was.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=dest.parent, prefix=f".{dest.name}.", suffix=".tmp"
                                    + suffix)
    tmp = Path(tmp_name)
    try:  # at once: a signal raised (SIGINT, a SIGTERM handler) must not leave tmp behind
        os.close(fd)
        yield tmp
        os.chmod(tmp, 0o644)
        fd = os.open(tmp, os.O_RDONLY)  # durable before it is visible, whoever wrote it
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, dest)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError) and exc.filename is None and not isinstance(exc, OutputError):
            exc.filename = str(dest)  # a full disk's write() names no file: name it
        raise


def error_text(exc: BaseException) -> str:
    """One line for an error, as every command of the toolkit prints it: an OSError's
    reason and path without the ``[Errno N]`` prefix (an :class:`OutputError`'s own
    sentence as it is), anything else its first line."""
    if isinstance(exc, OSError) and exc.strerror:
        if isinstance(exc, OutputError) or exc.filename is None:
            return str(exc.strerror)
        return f"{exc.strerror}: {str(exc.filename)!r}"
    text = str(exc)
    return text.splitlines()[0] if text else type(exc).__name__


def path_arg(text: str) -> Path:
    """argparse type of every path option (``--out``, ``--params``, ...): a path. An empty
    or blank one is refused (``Path("")`` is ``.``: it would silently be the current
    folder), and so is one with a NUL character (no system call accepts it)."""
    import argparse

    if not text.strip():
        raise argparse.ArgumentTypeError(f"{text!r}: expected a path ('.' for the current "
                                         "folder)")
    if "\0" in text:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a path without a NUL character")
    return Path(text)


def csv_number(cell: str) -> float:
    """A number of a CSV cell as the toolkit reads it: Python's ``float`` of the cell
    without its surrounding spaces, but never a Python literal with ``_`` digit
    separators (``float("0.1_0")`` is 0.1: a mangled cell, not a number). ValueError
    otherwise; non-finite values are the caller's to refuse."""
    text = cell.strip()
    if "_" in text:
        raise ValueError(f"{cell!r} is not a number")
    return float(text)


def duplicate_names(header: list[str], names: tuple[str, ...] | list[str]) -> list[str]:
    """The entries of ``names`` that ``header`` holds more than once (a CSV reader
    would silently take one of them)."""
    return [n for n in names if header.count(n) > 1]


def stderr_line(line: str) -> None:
    """One line of progress on stderr, flushed at once: the toolkit's one progress
    printer (the numba notice, the tuner's and the fit's progress)."""
    print(line, file=sys.stderr, flush=True)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary name, fsync, rename: atomic_path)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)
    return Path(path)


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def strict_json(obj: Any) -> Any:
    """A copy of ``obj`` with every non-finite float replaced by ``None``.

    numpy scalars and arrays are turned into Python numbers and lists first.
    """
    if isinstance(obj, Mapping):
        return {str(k): strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    if hasattr(obj, "tolist") and not isinstance(obj, (str, bytes)):  # numpy
        return strict_json(obj.tolist())
    if isinstance(obj, bool) or obj is None or isinstance(obj, (int, str)):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def dumps_json(obj: Any, indent: int | None = 2) -> str:
    """Strict JSON text of ``obj`` (non-finite floats become ``null``)."""
    return json.dumps(strict_json(obj), indent=indent, allow_nan=False) + "\n"


def write_json(path: str | Path, obj: Any, indent: int | None = 2) -> Path:
    """Write ``obj`` as strict JSON to ``path`` atomically."""
    return atomic_write_text(path, dumps_json(obj, indent))


class OutputDir:
    """An output folder held exclusively by this process until :meth:`release`."""

    def __init__(self, path: Path, fd: int):
        self.path = path
        self._fd: int | None = fd

    def release(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._fd)  # closing drops the flock
            self._fd = None

    def __enter__(self) -> OutputDir:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __del__(self) -> None:
        self.release()


def check_output_dir(path: str | Path, option: str = "--out") -> Path:
    """Check that ``path`` is, or can be made, a writable folder; create it.

    Raises :class:`OutputError` naming ``option`` and the path otherwise, so that a
    run can refuse before it starts rather than fail after its work is done.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputError(errno.ENOTDIR, f"{option} {str(p)!r} is a file; expected a folder")
    return make_writable_folder(p, option, p)


def make_writable_folder(folder: Path, option: str, subject: Path) -> Path:
    """Create ``folder`` (and its parents) and check that it is writable.

    :class:`OutputError` otherwise, naming ``option`` and ``subject`` (the folder
    itself, or the file that goes into it).
    """
    named = "the folder" if folder == subject else f"the folder {str(folder)!r}"
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(exc.errno or errno.EACCES,
                          f"{option} {str(subject)!r}: cannot create {named} "
                          f"({exc.strerror or exc})") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(errno.EACCES, f"{option} {str(subject)!r}: {named} is not writable")
    return folder


def claim_output_dir(path: str | Path, option: str = "--out") -> OutputDir:
    """Create ``path`` if needed and hold it for this run.

    Another live process holding the same folder makes this raise
    :class:`OutputError` (naming ``option``) instead of letting two runs overwrite
    each other's files. The claim ends with :meth:`OutputDir.release` or with the
    process.
    """
    p = check_output_dir(path, option)
    return hold_lock(p, p / LOCK_NAME, option, "is in use by another run",
                     "choose another folder or wait for it to finish")


def hold_lock(shown: Path, lock: Path, option: str, busy: str, advice: str) -> OutputDir:
    """Take an exclusive, non-blocking ``flock`` on the file ``lock`` for ``shown``.

    The one mechanism behind every claim: a live holder makes it raise
    :class:`OutputError` (``"{option} {shown} {busy} (process N); {advice}"``); the
    kernel drops the lock when the holder's process dies, SIGKILL included.
    """
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        raise OutputError(exc.errno or errno.EACCES,
                          f"{option} {str(shown)!r}: cannot create its lock file "
                          f"{str(lock)!r} ({exc.strerror or exc})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        holder = ""
        with contextlib.suppress(OSError, ValueError):
            holder = os.read(fd, 64).decode().strip()
        os.close(fd)
        who = f" (process {holder})" if holder else ""
        raise OutputError(errno.EBUSY, f"{option} {str(shown)!r} {busy}{who}; {advice}"
                          ) from None
    with contextlib.suppress(OSError):
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return OutputDir(shown, fd)
