"""The controller interface shared by SMC3, DVMPC1 and DVMPC2."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from .modes import ModeSet, ValveCommand
from .plant import Measurement
from .references import Reference


@runtime_checkable
class Controller(Protocol):
    """``reset()`` then one ``step(measurement, reference) -> command`` per sample.

    Attributes
    ----------
    name : str
        ``"smc3"``, ``"dvmpc1"``, ``"dvmpc2"``.
    mode_set : ModeSet
        The modes the controller chooses from.
    mode : int
        1-based mode of the last command.
    solved : bool
        True if the last ``step`` ran an optimisation (False during a hold).
    """

    name: str
    mode_set: ModeSet
    mode: int
    solved: bool

    def reset(self) -> None: ...

    def step(self, measurement: Measurement, reference: Reference) -> ValveCommand: ...

    def stats(self) -> dict[str, float]:
        """Counters of the run so far (solves, infeasible solves, nodes, ...)."""
        ...


def check_positive(owner: str, name: str, value: float, unit: str) -> float:
    """Return ``float(value)`` or raise ValueError naming the field."""
    import math

    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
            math.isfinite(value) and value > 0):
        raise ValueError(f"{owner}.{name} = {value!r}: expected a finite number > 0 ({unit})")
    return float(value)


def samples_since(k: int, k_prev: int) -> int:
    """Samples between the previous measurement (index ``k_prev``, -1 for none) and
    this one (index ``k``): 1 normally, more after samples a rig skipped, and 1 for the
    first call or an index that did not advance."""
    return k - k_prev if k_prev >= 0 and k > k_prev else 1


def check_int(owner: str, name: str, value: int, lo: int = 1) -> int:
    """Return ``value`` or raise ValueError unless it is an integer >= ``lo``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise ValueError(f"{owner}.{name} = {value!r}: expected an integer >= {lo}")
    return value
