"""Operating modes as data: the valve states of each mode.

A :class:`ModeSet` is a table ``valves[i] = (v1, v2, v3, v4)`` (1 = energized) with
one row per mode, plus the three *roles* that the sliding-mode law (21) needs:
which mode pushes the piston in +y, which pushes it in -y and which holds. The
DVMPC controllers search over every row, so any set of rows works without new
controller code.

Valve roles (Figure 1): V1 fills chamber A, V2 exhausts A, V3 fills B, V4 exhausts B.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np


class ValveCommand(NamedTuple):
    """The four valve commands (True = energized), the input of every Plant."""

    v1: bool
    v2: bool
    v3: bool
    v4: bool


class ModeError(ValueError):
    """A mode set or mode index is invalid."""


@dataclass(frozen=True)
class ModeSet:
    """A set of operating modes (rows of valve states).

    Parameters
    ----------
    name:
        Label used in logs and docs.
    valves:
        One ``(v1, v2, v3, v4)`` tuple of 0/1 per mode; mode numbers are 1-based
        in the order given, as in eq. (1).
    push_pos, push_neg, hold:
        1-based mode numbers used by SMC3's law (21) for ``s > eps``, ``s < -eps``
        and ``|s| <= eps``.
    labels:
        Optional description of each mode.
    """

    name: str
    valves: tuple[tuple[int, int, int, int], ...]
    push_pos: int = 1
    push_neg: int = 2
    hold: int = 3
    labels: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        rows = tuple(tuple(int(bool(v)) for v in row) for row in self.valves)
        if len(rows) < 2:
            raise ModeError(f"ModeSet {self.name!r}: expected at least 2 modes, got {len(rows)}")
        for i, row in enumerate(rows):
            if len(row) != 4:
                raise ModeError(
                    f"ModeSet {self.name!r}: mode {i + 1} has {len(row)} valve states, "
                    "expected 4 (v1, v2, v3, v4)"
                )
        if len(set(rows)) != len(rows):
            raise ModeError(f"ModeSet {self.name!r}: two modes have the same valve states")
        for role in ("push_pos", "push_neg", "hold"):
            m = getattr(self, role)
            if not 1 <= m <= len(rows):
                raise ModeError(
                    f"ModeSet {self.name!r}: {role} = {m!r}, expected a mode number in "
                    f"1..{len(rows)}"
                )
        if self.labels and len(self.labels) != len(rows):
            raise ModeError(f"ModeSet {self.name!r}: {len(self.labels)} labels for "
                            f"{len(rows)} modes")
        object.__setattr__(self, "valves", rows)

    @property
    def n_modes(self) -> int:
        """Number of modes."""
        return len(self.valves)

    def table(self) -> np.ndarray:
        """Valve states as a float array of shape (n_modes, 4) (0.0 / 1.0)."""
        return np.asarray(self.valves, dtype=np.float64)

    def switch_matrix(self) -> np.ndarray:
        """Valve switches between modes: ``S[a, b]`` = number of valves that change.

        For the paper's three modes this is exactly eqs. (32) and (40): 0 for no
        change, 4 between modes 1 and 2, 2 otherwise.
        """
        t = self.table()
        return np.abs(t[:, None, :] - t[None, :, :]).sum(axis=2)

    def command(self, mode: int) -> ValveCommand:
        """The valve command of 1-based ``mode``."""
        if not 1 <= mode <= self.n_modes:
            raise ModeError(f"mode = {mode!r}: expected 1..{self.n_modes} for {self.name!r}")
        return ValveCommand(*(bool(v) for v in self.valves[mode - 1]))

    def mode_of(self, command: Sequence[int]) -> int:
        """1-based mode whose valve states (bools or 0/1) equal ``command``, or 0 if none."""
        key = tuple(int(bool(v)) for v in command)
        for i, row in enumerate(self.valves):
            if row == key:
                return i + 1
        return 0


#: Eq. (1): 1 = V1+V4 (fill A, exhaust B), 2 = V2+V3 (exhaust A, fill B), 3 = all off.
PAPER_THREE_MODES = ModeSet(
    "paper-3",
    ((1, 0, 0, 1), (0, 1, 1, 0), (0, 0, 0, 0)),
    push_pos=1, push_neg=2, hold=3,
    labels=("fill A, exhaust B", "exhaust A, fill B", "all closed"),
)

#: Seven functional modes in the spirit of the seven-mode SMC literature ([8]):
#: ordered from the strongest +y force to the strongest -y force. The exact mode
#: table of [8] is not given in the paper; this is our reading (docs/controllers.md).
SEVEN_MODES = ModeSet(
    "seven",
    (
        (1, 0, 0, 1),  # fill A, exhaust B
        (1, 0, 0, 0),  # fill A, B closed
        (0, 0, 0, 1),  # A closed, exhaust B
        (0, 0, 0, 0),  # all closed
        (0, 1, 0, 0),  # exhaust A, B closed
        (0, 0, 1, 0),  # A closed, fill B
        (0, 1, 1, 0),  # exhaust A, fill B
    ),
    push_pos=1, push_neg=7, hold=4,
    labels=("fill A, exhaust B", "fill A", "exhaust B", "all closed", "exhaust A",
            "fill B", "exhaust A, fill B"),
)

MODE_SETS: dict[str, ModeSet] = {"paper-3": PAPER_THREE_MODES, "seven": SEVEN_MODES}
