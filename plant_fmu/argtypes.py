"""argparse types of every command's number options: one rule per kind of number, so
that ``pneumatic-plant``, ``pneumatic-servo`` and ``pneumatic-hil`` refuse a value with
the same words (paths: :func:`plant_fmu.fileio.path_arg`)."""

from __future__ import annotations

import argparse
import math
from typing import Any


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a finite number > 0")
    return v


def finite_float(text: str) -> float:
    """argparse type: a finite number."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a finite number")
    return v


def int_in(lo: int, hi: int, why: str = "") -> Any:
    """argparse type: an integer in ``[lo, hi]`` (``why`` explains the upper bound)."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if not lo <= v <= hi:
            w = f" ({why})" if why else ""
            raise argparse.ArgumentTypeError(f"{text!r}: expected an integer in {lo}..{hi}{w}")
        return v
    parse.__name__ = "integer"
    return parse


#: Seeds feed numpy's generator (and NOMAD's SEED, an int32).
seed_int = int_in(0, 2**31 - 1)


__all__ = ["finite_float", "int_in", "positive_float", "seed_int"]
