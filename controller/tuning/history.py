"""The evaluation history of a tuning run: JSON lines, one flushed line per evaluation.

Line 1 is a header describing the problem (controller, search space, SPS bound,
trajectory, plant); every further line is one finished evaluation::

    {"kind": "eval", "n": 17, "coords": [...], "params": {...}, "ok": true,
     "itae_s_mm": 9.87, "sps_per_s": 12.5, "feasible": true, "attempt": 0, ...}

Each line is written with one ``write`` call on an ``O_APPEND`` descriptor and
``fsync``-ed as the evaluation completes, so a crash of the optimizer (or a SIGKILL
of the whole tuner) loses at most the line being written: the earlier lines are
whole, and on resume a torn last line is dropped (and cut off before appending). On
resume the lines answer NOMAD's repeated points (:meth:`History.lookup`) without
simulating again. Two runs never append to one history at once: the tuner holds the
file (:func:`controller.outputs.claim_file`).

The lines are strict JSON: a number that is not finite (the ITAE and SPS of a failed
evaluation) is written as ``null``, and the record's ``error`` says why; reading turns
``null`` back into NaN for the numeric keys (:data:`NUMERIC_KEYS`). Files written
before with bare ``NaN`` tokens still read.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from plant_fmu.fileio import dumps_json, strict_json

from ..outputs import writing
from .space import TuningInputError

#: Header keys that must agree for a history to be resumed.
PROBLEM_KEYS = ("controller", "space", "fixed", "sps_max_per_s", "trajectory", "plant")

#: Record keys that hold a number; ``null`` there reads back as NaN.
NUMERIC_KEYS = ("itae_s_mm", "sps_per_s", "rmse_mm", "os_mm", "sse_mm", "eval_s")


def coord_key(coords: Sequence[float]) -> str:
    """Cache key of a NOMAD point (12 significant digits per coordinate)."""
    return ",".join(f"{float(c):.12g}" for c in coords)


class History:
    """Append-only JSON-lines history with an in-memory cache by NOMAD point.

    Parameters
    ----------
    path : path
        The ``.jsonl`` file.
    header : mapping
        The problem description (written as line 1 of a new file).
    resume : bool
        Continue an existing file (its header must describe the same problem);
        otherwise an existing non-empty file is an error.
    """

    def __init__(self, path: str | Path, header: Mapping[str, Any], resume: bool = False) -> None:
        self.path = Path(path)
        self.header = dict(header)
        self.records: list[dict[str, Any]] = []
        self._cache: dict[str, dict[str, Any]] = {}
        exists = self.path.is_file() and _has_header(self.path)
        if exists and not resume:
            raise TuningInputError(f"history file {str(self.path)!r} exists: pass --resume to "
                                   "continue it or choose another --history/--out")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if exists:
            old_header, records = read_history(self.path)
            diff = [k for k in PROBLEM_KEYS
                    if json.dumps(strict_json(old_header.get(k)), sort_keys=True)
                    != json.dumps(strict_json(self.header.get(k)), sort_keys=True)]
            if diff:
                raise TuningInputError(f"history file {str(self.path)!r} describes another "
                                       f"problem (differs in {diff}); cannot resume it")
            for r in records:
                self._add(r)
            raw = self.path.read_bytes()
            if not raw.endswith(b"\n"):  # drop a line torn by a crash before appending
                with self.path.open("r+b") as fh:
                    fh.truncate(raw.rfind(b"\n") + 1)
            self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CLOEXEC)
        else:  # new, empty, or only a header torn by a kill
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND
                               | os.O_CLOEXEC, 0o644)
            self._write({"kind": "header", **self.header})

    def _add(self, rec: dict[str, Any]) -> None:
        for k in NUMERIC_KEYS:
            if k in rec and rec[k] is None:
                rec[k] = float("nan")
        self.records.append(rec)
        # a point whose worker died (OOM kill, broken pool) was not evaluated: keep the
        # record for the audit trail but let the point be tried again
        if not rec.get("worker_died"):
            self._cache[coord_key(rec["coords"])] = rec

    def _write(self, rec: Mapping[str, Any]) -> None:
        data = dumps_json(rec, indent=None).encode()  # one line, ends with "\n"
        view = memoryview(data)
        with writing(self.path):  # disk full etc.: one error naming the history file
            while view:  # a regular file takes it in one write; loop for the rule's sake
                view = view[os.write(self._fd, view):]
            os.fsync(self._fd)

    def append(self, rec: dict[str, Any]) -> dict[str, Any]:
        """Record one finished evaluation (adds ``kind`` and ``n``) and write it out."""
        rec = {"kind": "eval", "n": len(self.records), **rec}
        self._write(rec)
        self._add(dict(rec))
        return rec

    def lookup(self, coords: Sequence[float]) -> dict[str, Any] | None:
        """The record of an already evaluated point, or None."""
        return self._cache.get(coord_key(coords))

    def __len__(self) -> int:
        return len(self.records)

    def best_feasible(self) -> dict[str, Any] | None:
        """The feasible record with the lowest ITAE (first one on ties)."""
        feas = [r for r in self.records if r.get("ok") and r.get("feasible")]
        return min(feas, key=lambda r: r["itae_s_mm"]) if feas else None

    def least_infeasible(self) -> dict[str, Any] | None:
        """The successful record with the lowest SPS (the closest to feasibility)."""
        ok = [r for r in self.records if r.get("ok") and math.isfinite(r["sps_per_s"])]
        return min(ok, key=lambda r: (r["sps_per_s"], r["itae_s_mm"])) if ok else None

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def _has_header(path: Path) -> bool:
    """Whether ``path`` holds a complete first line (a kill while the header was being
    written leaves only a torn one, which is as good as no file)."""
    with path.open("rb") as fh:
        return fh.readline().endswith(b"\n")


def read_history(path: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """``(header, eval records)`` of a history file.

    A torn last line (no final newline: the run was killed while writing it) is
    ignored, and so is a last line that is not JSON; any other bad line is an error
    naming the file and the line.
    """
    p = Path(path)
    header: dict[str, Any] = {}
    records: list[dict[str, Any]] = []
    raw = p.read_bytes()
    if not raw.endswith(b"\n"):
        raw = raw[: raw.rfind(b"\n") + 1]
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise TuningInputError(f"history file {str(p)!r}: not a JSON-lines text file "
                               "(not UTF-8)") from None
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            if i == len(lines) - 1:  # written while the process died
                break
            raise TuningInputError(f"history file {str(p)!r}, line {i + 1}: not JSON") from None
        if not isinstance(rec, dict):
            raise TuningInputError(f"history file {str(p)!r}, line {i + 1}: expected a JSON "
                                   f"object, got {type(rec).__name__}")
        if rec.get("kind") == "header":
            header = rec
        elif rec.get("kind") == "eval":
            records.append(rec)
    return header, records
