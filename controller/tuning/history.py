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

Reading back
------------
A history is read back as input, by the one validator of a tuning point
(:func:`validate_record`: :meth:`SearchSpace.check_coords` and
:meth:`SearchSpace.check`, as a ``--x0`` start is checked), and the file is never
rewritten, only appended to:

* the whole file is refused (TuningInputError naming the file and line, exit 2, the
  file left as it is) when it is not this problem's history: line 1 is not the
  tuner's header (``--history`` naming some other file, resumed or not: it is never
  overwritten), the header describes another problem, a second header (two histories
  joined), a line that is not a JSON object, or a record with another controller's
  number of coordinates. Guessing which part is this problem's would mix problems;
* a single record of this problem that cannot be used (a missing or ill-typed key,
  coordinates outside the bounds or not integral where NOMAD needs integers, ``params``
  that are not the space's reading of ``coords``, a successful evaluation without a
  finite ITAE and SPS) is skipped with a warning naming the line: the other records are
  kept, the line stays in the file, and its point is simulated again if NOMAD asks for
  it. Such a record would otherwise crash NOMAD (a start point outside the bounds) or
  forge the result;
* ``feasible`` is never read: it is recomputed from the record's SPS and the
  problem's SPS_max, and ``params`` from ``coords``.

The lines are strict JSON: a number that is not finite (the ITAE and SPS of a failed
evaluation) is written as ``null``, and the record's ``error`` says why; reading turns
``null`` back into NaN for the numeric keys (:data:`NUMERIC_KEYS`). Files written
before with bare ``NaN`` tokens still read.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from plant_fmu.fileio import dumps_json, stderr_line, strict_json

from ..outputs import writing
from .space import SPACES, SearchSpace, TuningInputError, number_text

#: How the tuner's header line starts (:func:`dumps_json` of ``{"kind": "header",
#: "controller": ...}``): a file that starts otherwise was not written by the tuner.
HEADER_START = b'{"kind": "header", "controller": '
#: How every record line starts.
RECORD_START = b'{"kind": "eval", '
#: Warnings about skipped records printed at most (then a count).
MAX_WARNINGS = 10


class RecordError(ValueError):
    """A record of this problem that cannot be used (skipped with a warning)."""


class ForeignRecordError(TuningInputError):
    """A record that belongs to another problem (the file is refused)."""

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
        otherwise an existing history is an error, and so is any other non-empty file.
    space : SearchSpace, optional
        The problem's search space: records read back are checked against it
        (:func:`validate_record`); without it only their types are.
    warn : callable, optional
        Receives one line per skipped record (stderr by default; None: kept in
        :attr:`warnings` only).
    """

    def __init__(self, path: str | Path, header: Mapping[str, Any], resume: bool = False,
                 space: SearchSpace | None = None,
                 warn: Callable[[str], None] | None = stderr_line) -> None:
        self.path = Path(path)
        self.header = dict(header)
        self.space = space
        self.records: list[dict[str, Any]] = []
        self.warnings: list[str] = []
        self._sink = warn
        self._cache: dict[str, dict[str, Any]] = {}
        self._fd = -1
        state = file_state(self.path, "--history")
        if state == "history" and not resume and _header_only(self.path):
            state = "new"  # a run stopped before its first evaluation: nothing to keep
        if state == "history" and not resume:
            raise TuningInputError(f"history file {str(self.path)!r} exists: pass --resume to "
                                   "continue it or choose another --history/--out")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if state == "history":
            self._resume()
            self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CLOEXEC)
        else:  # new, empty, or only a header torn by a kill (the tuner's, nothing else)
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND
                               | os.O_CLOEXEC, 0o644)
            self._write({"kind": "header", **self.header})

    def _resume(self) -> None:
        p = self.path
        raw = p.read_bytes()
        old_header, lines, tail = parse_history(p, raw)
        old_c, new_c = old_header.get("controller"), self.header.get("controller")
        if old_c != new_c:
            raise TuningInputError(
                f"history file {str(p)!r}, line 1: a {number_text(old_c)} history, not "
                f"{number_text(new_c)}'s; cannot resume it (choose another --history)")
        diff = [k for k in PROBLEM_KEYS
                if json.dumps(strict_json(old_header.get(k)), sort_keys=True)
                != json.dumps(strict_json(self.header.get(k)), sort_keys=True)]
        if diff:
            raise TuningInputError(f"history file {str(p)!r}, line 1: its header describes "
                                   f"another problem (differs in {diff}); cannot resume it")
        sps_max = self.header.get("sps_max_per_s")
        good = []
        for n, rec in lines:
            try:
                good.append(validate_record(rec, self.space, sps_max))
            except ForeignRecordError as exc:
                raise TuningInputError(f"history file {str(p)!r}, line {n}: {exc}") from None
            except RecordError as exc:
                self._warn(f"history file {str(p)!r}, line {n}: {exc}; record skipped (the "
                           "line stays in the file; its point is simulated again if NOMAD "
                           "asks for it)")
        if tail == "torn":
            torn_line = raw.count(b"\n") + 1
            self._warn(f"history file {str(p)!r}, line {torn_line}: a line torn "
                       "by a kill while it was written; cut off")
        if len(self.warnings) > MAX_WARNINGS and self._sink is not None:
            self._sink(f"... and {len(self.warnings) - MAX_WARNINGS} more warning(s) about "
                       f"{str(p)!r}")
        for r in good:
            self._add(r)
        if tail == "torn":  # drop a line torn by a crash (the tuner's own) before appending
            with p.open("r+b") as fh:
                fh.truncate(raw.rfind(b"\n") + 1)
        elif tail == "whole":  # a whole last line without its newline: end it, keep it
            with p.open("ab") as fh:
                fh.write(b"\n")

    def _warn(self, line: str) -> None:
        self.warnings.append(line)
        if self._sink is not None and len(self.warnings) <= MAX_WARNINGS:
            self._sink(line)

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


def file_state(path: Path, option: str = "--history") -> str:
    """What ``path`` holds: ``"new"`` (nothing, an empty file, or only the start of the
    tuner's header: a kill while it was written) or ``"history"`` (a whole header line
    of the tuner's). Anything else is a TuningInputError naming ``option`` and the file,
    which is left as it is: the tuner never overwrites what it did not write."""
    if not path.exists():
        return "new"
    if not path.is_file():
        raise TuningInputError(f"{option} {str(path)!r} is not a regular file")
    with path.open("rb") as fh:
        first = fh.readline(1 << 20)
    if not first:
        return "new"
    if not first.endswith(b"\n"):  # the only line: the tuner's header torn by a kill?
        if first.startswith(HEADER_START) or HEADER_START.startswith(first):
            with path.open("rb") as fh:
                if fh.read(len(first) + 1) == first:  # nothing after it
                    return "new"
        raise _foreign(path, option)
    try:
        head = json.loads(first)
    except (ValueError, RecursionError):
        raise _foreign(path, option) from None
    if isinstance(head, dict) and head.get("kind") == "header" and "controller" in head:
        return "history"
    raise _foreign(path, option)


def _header_only(path: Path) -> bool:
    """Whether the history at ``path`` holds its header line and nothing else."""
    with path.open("rb") as fh:
        fh.readline()
        return not fh.read(1)


def _foreign(path: Path, option: str) -> TuningInputError:
    return TuningInputError(f"{option} {str(path)!r}, line 1: not a tuning history (it does "
                            "not start with the tuner's header), so it is neither resumed nor "
                            "overwritten; choose another file")


def parse_history(path: str | Path, raw: bytes
                  ) -> tuple[dict[str, Any], list[tuple[int, dict[str, Any]]], str]:
    """``(header, [(line number, record)], tail)`` of a history's bytes, unvalidated.

    ``tail`` says how the file ends: ``"newline"``; ``"torn"`` (a last line without
    its newline that is the start of a record: a kill while it was written; not in the
    list); ``"whole"`` (a last JSON object without its newline: in the list). The file
    is refused (TuningInputError naming the line) for a line that is not UTF-8, not a
    JSON object, a second header, or a last line that is neither.
    """
    p = str(path)
    chunks = raw.split(b"\n")
    last = chunks.pop()  # b"" when the file ends with a newline
    tail = "newline"
    if last:
        try:
            whole = isinstance(json.loads(last), dict)
        except (ValueError, RecursionError):
            whole = False
        if whole:
            chunks.append(last)
            tail = "whole"
        elif last.startswith(RECORD_START) or RECORD_START.startswith(last):
            tail = "torn"
        else:
            raise TuningInputError(f"history file {p!r}, line {len(chunks) + 1}: neither a "
                                   "whole record nor one torn by a kill; remove it")
    header: dict[str, Any] = {}
    records: list[tuple[int, dict[str, Any]]] = []
    for i, chunk in enumerate(chunks, start=1):
        if not chunk.strip():
            continue
        try:
            rec = json.loads(chunk.decode("utf-8"))
        except UnicodeDecodeError:
            raise TuningInputError(f"history file {p!r}, line {i}: not UTF-8 text (a "
                                   "history is JSON lines)") from None
        except (ValueError, RecursionError):
            raise TuningInputError(f"history file {p!r}, line {i}: not JSON (every line of "
                                   "a history is a JSON object)") from None
        if not isinstance(rec, dict):
            raise TuningInputError(f"history file {p!r}, line {i}: expected a JSON "
                                   f"object, got {type(rec).__name__}")
        if rec.get("kind") == "header":
            if i != 1:
                raise TuningInputError(f"history file {p!r}, line {i}: a second header "
                                       "(two histories joined?); cannot resume it")
            header = rec
        elif i == 1:
            raise _foreign(Path(p), "history file")
        else:
            records.append((i, rec))
    return header, records, tail


def read_history(path: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """``(header, eval records)`` of a history file, as written (not validated).

    A torn last line (no final newline: the run was killed while writing it) is
    ignored; any other bad line is an error naming the file and the line.
    """
    header, records, _ = parse_history(path, Path(path).read_bytes())
    return header, [r for _, r in records]


def _number(rec: Mapping[str, Any], key: str) -> float:
    """``rec[key]`` as a float (NaN for null or absent), RecordError for anything else."""
    v = rec.get(key)
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise RecordError(f"{key} = {number_text(v)}: expected a number or null")
    try:
        return float(v)
    except OverflowError:
        raise RecordError(f"{key} = {number_text(v)}: expected a finite number") from None


def _same(a: object, b: float) -> bool:
    if isinstance(a, bool) or not isinstance(a, (int, float)):
        return False
    try:
        return a == b or abs(float(a) - b) <= 1e-9 * max(abs(float(a)), abs(b))
    except OverflowError:
        return False


def validate_record(rec: Mapping[str, Any], space: SearchSpace | None,
                    sps_max: object) -> dict[str, Any]:
    """A history record checked as input and normalised (a new dict).

    ``coords`` by :meth:`SearchSpace.check_coords` (what NOMAD may be given as a start)
    and their physical values by :meth:`SearchSpace.check` (the check of a ``--x0``
    start); ``params`` is the space's reading of ``coords`` (a record that says
    otherwise is refused); ``feasible`` is recomputed from ``sps_per_s`` and
    ``sps_max``, never read. RecordError says what is wrong with a record of this
    problem; ForeignRecordError that it has another controller's number of coordinates.
    """
    if rec.get("kind") != "eval":
        raise RecordError(f"kind = {number_text(rec.get('kind'))}: expected 'eval'")
    if "coords" not in rec:
        raise RecordError("no 'coords'")
    coords = rec["coords"]
    out = dict(rec)
    if space is not None:
        if (isinstance(coords, list) and len(coords) != space.dimension
                and all(isinstance(c, (int, float)) and not isinstance(c, bool)
                        for c in coords)):
            others = [c for c, sp in SPACES.items() if sp.dimension == len(coords)]
            like = (f"; it looks like a record of another controller's history "
                    f"({', '.join(others)} {'has' if len(others) == 1 else 'have'} "
                    f"{len(coords)})" if others else "")
            raise ForeignRecordError(f"{len(coords)} coordinates where {space.controller} "
                                     f"has {space.dimension}{like}")
        try:
            xs = space.check_coords(coords, "coords")
            params = space.decode(xs)
            space.check(params)
        except TuningInputError as exc:
            raise RecordError(str(exc)) from None
        given = rec.get("params", params)
        if (not isinstance(given, dict) or set(given) != set(params)
                or not all(_same(given[k], float(v)) for k, v in params.items())):
            raise RecordError(f"params = {number_text(given)} is not what coords = "
                              f"{number_text(coords)} give ({params}); one of them was edited")
        out["coords"], out["params"] = xs, params
    elif not (isinstance(coords, list)
              and all(isinstance(c, (int, float)) and not isinstance(c, bool)
                      and math.isfinite(float(c)) for c in coords)):
        raise RecordError(f"coords = {number_text(coords)}: expected a list of finite numbers")
    ok = rec.get("ok")
    if not isinstance(ok, bool):
        raise RecordError(f"ok = {number_text(ok)}: expected true or false")
    for k in NUMERIC_KEYS:
        out[k] = _number(rec, k)
    if ok:
        for k in ("itae_s_mm", "sps_per_s"):
            if not (math.isfinite(out[k]) and out[k] >= 0.0):
                raise RecordError(f"ok = true with {k} = {number_text(rec.get(k))}: expected "
                                  "a finite number >= 0")
    died = rec.get("worker_died", False)
    if not isinstance(died, bool):
        raise RecordError(f"worker_died = {number_text(died)}: expected true or false")
    limit = (float(sps_max) if isinstance(sps_max, (int, float))
             and not isinstance(sps_max, bool) else math.nan)
    out["feasible"] = bool(ok and out["sps_per_s"] <= limit)
    return out
