"""The controller interface shared by SMC3, DVMPC1 and DVMPC2."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from plant_fmu.checks import Range, check_value

from . import kernels
from .clock import check_ts
from .kernels import samples_since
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

    @property
    def mode(self) -> int: ...

    @property
    def solved(self) -> bool: ...

    def reset(self) -> None: ...

    def step(self, measurement: Measurement, reference: Reference) -> ValveCommand: ...

    def stats(self) -> dict[str, float]:
        """Counters of the run so far (solves, infeasible solves, nodes, ...)."""
        ...


def check_positive(owner: str, name: str, value: float, unit: str) -> float:
    """``float(value)``, or ValueError naming ``owner.name``: a finite number > 0
    (the one input rule, :func:`plant_fmu.checks.check_value`)."""
    return check_value("", f"{owner}.{name}", value, float, unit,  # type: ignore[return-value]
                       Range(0.0, lo_open=True))


def check_int(owner: str, name: str, value: int, lo: int = 1) -> int:
    """``value``, or ValueError naming ``owner.name`` unless it is an integer >= ``lo``."""
    return check_value("", f"{owner}.{name}", value, int,  # type: ignore[return-value]
                       rng=Range(float(lo)))


class BackwardDifference:
    """The sample clock and velocity of every law: per measurement ``(k, gap, v)`` with
    ``k = round(t / Ts)``, ``gap`` from :func:`samples_since` and the backward
    difference ``v = (y - y_prev) / (gap Ts)`` (:func:`controller.kernels.backward_difference`).
    """

    def __init__(self, ts: float) -> None:
        self.ts = check_ts("BackwardDifference", ts)
        self.reset()

    def reset(self) -> None:
        """Forget the previous measurement."""
        self._f = np.zeros(1)
        self._i = np.array([0, -1], dtype=np.int64)

    def __call__(self, y: float, t: float) -> tuple[int, int, float]:
        """``(k, gap, v)`` for position ``y`` (m) measured at ``t`` (s)."""
        k, gap, v = kernels.backward_difference(self._f, self._i, y, t, self.ts)
        return int(k), int(gap), float(v)


__all__ = ["BackwardDifference", "Controller", "check_int", "check_positive",
           "samples_since"]
