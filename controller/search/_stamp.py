"""The files whose digests stamp the search's compiled code (:mod:`plant_fmu.jit`).

The search's modules inline and call each other's compiled functions, so each is
stamped with every module of this package (and the sample clock it reads): a change
to any of them recompiles all of them, and nothing else does.
"""

from __future__ import annotations

import glob
import os

_HERE = os.path.dirname(os.path.abspath(__file__))


def search_files(this_file: str) -> tuple[str, ...]:
    """Every module of this package but ``this_file``, and :mod:`controller.clock`."""
    from controller import clock

    mine = os.path.abspath(this_file)
    files = [f for f in sorted(glob.glob(os.path.join(_HERE, "*.py"))) if f != mine]
    return (*files, os.path.abspath(clock.__file__))
