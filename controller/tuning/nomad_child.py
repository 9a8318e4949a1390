"""The NOMAD process: runs PyNomad's MADS and asks its parent for every evaluation.

The parent (:mod:`controller.tuning.tuner`) owns the evaluations, the worker pool
and the history file; this child owns only NOMAD. Messages are JSON over a
:class:`multiprocessing.connection.Connection` (``send_bytes``/``recv_bytes``):

child -> parent
    ``{"type": "block", "points": [[x1, ...], ...]}`` (NOMAD coordinates),
    ``{"type": "done", "result": {...}}`` (NOMAD's result dict) or
    ``{"type": "error", "message": "..."}``.
parent -> child
    ``{"type": "values", "outputs": ["ITAE C", null, ...]}`` (``null`` = failed
    evaluation) or ``{"type": "stop"}`` (budget spent: the child exits at once).

A native crash of NOMAD therefore kills only this process; everything it had
asked for is already in the parent's history. The other way round, this process dies
with its parent, ``kill -9`` included (:func:`controller.lifeline.die_with_parent`,
``spec["parent_pid"]``), rather than wait for a reply that never comes.
"""

from __future__ import annotations

import json
import os
import sys
from multiprocessing.connection import Connection
from typing import Any

from ..lifeline import die_with_parent, ignore_stop_signals


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (bool, int, float, str)) or obj is None:
        return obj
    return str(obj)


def child_main(conn: Connection, spec_json: str) -> None:
    """Entry point of the spawned NOMAD process.

    ``spec_json`` holds ``x0``, ``lb``, ``ub`` (NOMAD coordinates), ``params`` (NOMAD
    parameter lines), ``attempt`` (0 for the first NOMAD process of a tune, +1 per
    restart) and ``parent_pid``.
    """
    spec = json.loads(spec_json)
    if spec.get("parent_pid") is not None:
        die_with_parent(int(spec["parent_pid"]))
    # a Ctrl-C is the tuner's to handle (NOMAD would catch it and stop on its own)
    ignore_stop_signals()
    # NOMAD's native messages ("All variables are granular...") go to stderr, keeping
    # the tuner's stdout for its results
    sys.stdout.flush()
    os.dup2(2, 1)
    def send(msg: dict[str, Any]) -> None:
        try:
            conn.send_bytes(json.dumps(msg).encode())
        except OSError:  # the tuner closed the pipe (it was stopped): nobody to tell
            os._exit(0)

    def blackbox(block: Any) -> list[int]:
        xs = [block.get_x(k) for k in range(block.size())]
        points = [[x.get_coord(i) for i in range(x.size())] for x in xs]
        send({"type": "block", "points": points})
        try:
            reply = json.loads(conn.recv_bytes())
        except (EOFError, OSError):  # the same, while it evaluated the block
            os._exit(0)
        if reply["type"] == "stop":
            conn.close()
            os._exit(0)
        ok = []
        for x, out in zip(xs, reply["outputs"], strict=True):
            if out is None:
                ok.append(0)
            else:
                x.setBBO(out.encode("utf-8"))
                ok.append(1)
        return ok

    try:
        import PyNomad
    except ImportError as exc:
        send({"type": "error", "message": f"cannot import PyNomad (pip install "
              f"PyNomadBBO==4.6.0): {exc}"})
        return
    result = PyNomad.optimize(blackbox, spec["x0"], spec["lb"], spec["ub"], spec["params"])
    send({"type": "done", "result": _jsonable(result)})
    conn.close()
