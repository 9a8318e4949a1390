"""What tune and sweep may replace: only files they wrote themselves.

Every file ``tune`` and ``sweep`` write in place of an existing one is recognised
first by how the command writes it; anything else at that path (a hand-written
parameters file given as ``--out``, a JSON file where the result's sidecar goes, a
table of one's own in the sweep folder) is refused before anything runs, naming the
option and the file, and left byte for byte as it was. An empty file holds nothing to
lose and may be replaced. The history's own rule is in :mod:`.history`
(:func:`~.history.file_state`); an output that is also an input, or two outputs on
one path, are refused the same way (:func:`check_distinct`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path

from .space import TuningInputError

#: How much of a file is read to recognise it.
_HEAD = 4096


def _tune_result(head: bytes, path: Path) -> bool:
    return head.startswith(b"# pneumatic-servo tune ")


def _tune_sidecar(head: bytes, path: Path) -> bool:
    if not head.lstrip().startswith(b"{"):
        return False
    try:
        with path.open("rb") as fh:
            doc = json.load(fh)
    except (OSError, ValueError, RecursionError):
        return False
    return isinstance(doc, dict) and {"controller", "tuned", "history_path"} <= set(doc)


def _sweep_table(head: bytes, path: Path) -> bool:
    return head.startswith(b"run,controller,")


def _figure(head: bytes, path: Path) -> bool:
    return head.startswith(b"\x89PNG\r\n\x1a\n") and b"Matplotlib" in head


#: The kinds of file, how each is recognised, and what it is called in a refusal.
KINDS: Mapping[str, tuple[Callable[[bytes, Path], bool], str]] = {
    "tune-result": (_tune_result, "a result of pneumatic-servo tune"),
    "tune-sidecar": (_tune_sidecar, "the JSON sidecar of a pneumatic-servo tune result"),
    "sweep-table": (_sweep_table, "a results table of pneumatic-servo sweep"),
    "sweep-figure": (_figure, "a figure of pneumatic-servo sweep"),
}


def check_replaceable(path: str | Path, kind: str, option: str) -> None:
    """TuningInputError unless ``path`` is absent, empty, or a file of ``kind`` (one of
    :data:`KINDS`) that the command wrote itself."""
    p = Path(path)
    if not p.exists() or p.is_dir():  # a folder is the claim's refusal, with its message
        return
    recognise, what = KINDS[kind]
    try:
        with p.open("rb") as fh:
            head = fh.read(_HEAD)
    except OSError as exc:
        raise TuningInputError(f"{option} {str(p)!r}: cannot read it to check what it is "
                               f"({exc.strerror or exc})") from None
    if head and not recognise(head, p):
        raise TuningInputError(f"{option} {str(p)!r} exists and is not {what}, so it is not "
                               "overwritten; choose another path or move the file away")


def check_distinct(paths: Mapping[str, str | Path | None]) -> None:
    """TuningInputError if two of ``paths`` (``what -> path``: outputs, and the inputs
    they must not replace) are one file."""
    seen: dict[str, str] = {}
    for what, path in paths.items():
        if path is None:
            continue
        key = os.path.realpath(path)
        if key in seen:
            raise TuningInputError(f"{what} {str(path)!r} is the same file as {seen[key]}; "
                                   "it would be overwritten: choose another path")
        seen[key] = f"{what} {str(path)!r}"
