"""The evaluation history of a tuning run: JSON lines, one flushed line per evaluation.

Line 1 is a header describing the problem (controller, search space, SPS bound,
trajectory, plant); every further line is one finished evaluation::

    {"kind": "eval", "n": 17, "coords": [...], "params": {...}, "ok": true,
     "itae_s_mm": 9.87, "sps_per_s": 12.5, "feasible": true, "attempt": 0, ...}

Each line is written and ``fsync``-ed as the evaluation completes, so a crash of the
optimizer (or of the whole tuner) loses no finished evaluation. On resume the lines
answer NOMAD's repeated points (:meth:`History.lookup`) without simulating again.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .space import TuningInputError

#: Header keys that must agree for a history to be resumed.
PROBLEM_KEYS = ("controller", "space", "fixed", "sps_max_per_s", "trajectory", "plant")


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
        exists = self.path.is_file() and self.path.stat().st_size > 0
        if exists and not resume:
            raise TuningInputError(f"history file {str(self.path)!r} exists: pass --resume to "
                                   "continue it or choose another --history/--out")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if exists:
            old_header, records = read_history(self.path)
            diff = [k for k in PROBLEM_KEYS
                    if json.dumps(old_header.get(k), sort_keys=True)
                    != json.dumps(self.header.get(k), sort_keys=True)]
            if diff:
                raise TuningInputError(f"history file {str(self.path)!r} describes another "
                                       f"problem (differs in {diff}); cannot resume it")
            for r in records:
                self._add(r)
            raw = self.path.read_bytes()
            if not raw.endswith(b"\n"):  # drop a line torn by a crash before appending
                with self.path.open("r+b") as fh:
                    fh.truncate(raw.rfind(b"\n") + 1)
            self._fh = self.path.open("a")
        else:
            self._fh = self.path.open("w")
            self._write({"kind": "header", **self.header})

    def _add(self, rec: dict[str, Any]) -> None:
        self.records.append(rec)
        # a point whose worker died (OOM kill, broken pool) was not evaluated: keep the
        # record for the audit trail but let the point be tried again
        if not rec.get("worker_died"):
            self._cache[coord_key(rec["coords"])] = rec

    def _write(self, rec: Mapping[str, Any]) -> None:
        self._fh.write(json.dumps(rec, allow_nan=True) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def append(self, rec: dict[str, Any]) -> dict[str, Any]:
        """Record one finished evaluation (adds ``kind`` and ``n``) and write it out."""
        rec = {"kind": "eval", "n": len(self.records), **rec}
        self._write(rec)
        self._add(rec)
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
        if not self._fh.closed:
            self._fh.close()


def read_history(path: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """``(header, eval records)`` of a history file; a torn last line is ignored."""
    p = Path(path)
    header: dict[str, Any] = {}
    records: list[dict[str, Any]] = []
    with p.open() as fh:
        lines = fh.read().splitlines()
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            if i == len(lines) - 1:  # written while the process died
                break
            raise TuningInputError(f"history file {str(p)!r}, line {i + 1}: not JSON") from None
        if rec.get("kind") == "header":
            header = rec
        elif rec.get("kind") == "eval":
            records.append(rec)
    return header, records
