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

    _index: dict[tuple[int, ...], int] = field(default_factory=dict, init=False, repr=False,
                                               compare=False)

    def __post_init__(self) -> None:
        rows = []
        for i, row in enumerate(self.valves):
            if not isinstance(row, (tuple, list)) or len(row) != 4:
                n = len(row) if isinstance(row, (tuple, list)) else "no"
                raise ModeError(
                    f"ModeSet {self.name!r}: mode {i + 1} = {row!r} has {n} valve states, "
                    "expected 4 (v1, v2, v3, v4), each 0 or 1")
            if any(isinstance(v, bool) is False and v not in (0, 1) for v in row):
                raise ModeError(f"ModeSet {self.name!r}: mode {i + 1} = {row!r}: expected "
                                "valve states 0 or 1 (1 = energized)")
            rows.append(tuple(int(v) for v in row))
        rows_t = tuple(rows)
        if len(rows_t) < 2:
            raise ModeError(f"ModeSet {self.name!r}: expected at least 2 modes, got {len(rows_t)}")
        if len(set(rows_t)) != len(rows_t):
            first = {r: rows_t.index(r) + 1 for r in reversed(rows_t)}
            dup = next(i + 1 for i, r in enumerate(rows_t) if first[r] != i + 1)
            raise ModeError(f"ModeSet {self.name!r}: two modes have the same valve states "
                            f"(mode {first[rows_t[dup - 1]]} and mode {dup} = "
                            f"{list(rows_t[dup - 1])})")
        for role in ("push_pos", "push_neg", "hold"):
            m = getattr(self, role)
            if not 1 <= m <= len(rows_t):
                raise ModeError(
                    f"ModeSet {self.name!r}: {role} = {m!r}, expected a mode number in "
                    f"1..{len(rows_t)}")
        if self.labels and len(self.labels) != len(rows_t):
            raise ModeError(f"ModeSet {self.name!r}: {len(self.labels)} labels for "
                            f"{len(rows_t)} modes")
        object.__setattr__(self, "valves", rows_t)
        # mode_of runs every sample: one dict lookup (True == 1 and hash alike, so a
        # ValveCommand of bools finds its 0/1 row directly)
        object.__setattr__(self, "_index", {r: i + 1 for i, r in enumerate(rows_t)})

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
        key = command if isinstance(command, tuple) else tuple(command)
        m = self._index.get(key)
        if m is None:  # e.g. a truthy 2 or a numpy bool: compare as 0/1 (rare)
            m = self._index.get(tuple(int(bool(v)) for v in command), 0)
        return m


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

#: What a ``modes`` key accepts, for messages and docs.
MODES_EXPECTED = (f"a mode-set name ({', '.join(repr(n) for n in MODE_SETS)}) or an array "
                  "of at least 2 distinct rows of 4 valve states [v1, v2, v3, v4], each the "
                  "integer 0 or 1, e.g. [[1, 0, 0, 1], [0, 1, 1, 0], [0, 0, 0, 0]]")


def _kind(value: object) -> str:
    if isinstance(value, bool):
        return "a bool"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a float"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, (list, tuple)):
        return f"an array of {len(value)}" if value else "an empty array"
    if isinstance(value, dict):
        return "a table"
    return f"a {type(value).__name__}"


def parse_modes(value: object) -> str | tuple[tuple[int, int, int, int], ...]:
    """The ``modes`` value of a DVMPC table, checked: a name of :data:`MODE_SETS` (returned
    as it is) or rows of valve states (returned as a tuple of 4-tuples of 0/1 ints).

    Strict, as a parameters file is read: a row entry must be the integer 0 or 1 (not
    ``true``, not ``1.0``); at least 2 rows, all different. Raises :class:`ModeError`
    saying what is wrong and what is expected (the caller names the key and the value).
    """
    if isinstance(value, str):
        if value not in MODE_SETS:
            raise ModeError(f"unknown mode set {value!r}; expected {MODES_EXPECTED}")
        return value
    if not isinstance(value, (list, tuple)):
        raise ModeError(f"got {_kind(value)}; expected {MODES_EXPECTED}")
    if len(value) < 2:
        raise ModeError(f"got {_kind(value)}, a DVMPC needs at least 2 modes to choose from; "
                        f"expected {MODES_EXPECTED}")
    rows: list[tuple[int, int, int, int]] = []
    for i, row in enumerate(value):
        if not isinstance(row, (list, tuple)):
            raise ModeError(f"row {i + 1} = {row!r} is {_kind(row)}, not an array of 4 valve "
                            f"states; expected {MODES_EXPECTED}")
        if len(row) != 4:
            raise ModeError(f"row {i + 1} = {list(row)!r} has {len(row)} entries; expected 4 "
                            "valve states [v1, v2, v3, v4], each 0 or 1")
        for j, v in enumerate(row):
            if isinstance(v, bool) or not isinstance(v, int) or v not in (0, 1):
                what = (_kind(v) if isinstance(v, bool) or not isinstance(v, int)
                        else f"the integer {v}")
                raise ModeError(f"row {i + 1} = {list(row)!r}: entry {j + 1} = {v!r} is "
                                f"{what}; expected the integer 0 or 1 (1 = valve energized)")
        t = (int(row[0]), int(row[1]), int(row[2]), int(row[3]))
        if t in rows:
            raise ModeError(f"rows {rows.index(t) + 1} and {i + 1} are both {list(t)}; "
                            "expected distinct rows (each mode once)")
        rows.append(t)
    return tuple(rows)


def row_label(row: Sequence[int]) -> str:
    """A mode's name from its valve states: ``"fill A, exhaust B"``, ``"all closed"``."""
    parts = []
    for chamber, (fill, exhaust) in (("A", row[:2]), ("B", row[2:])):
        if fill and exhaust:
            parts.append(f"fill and exhaust {chamber}")
        elif fill:
            parts.append(f"fill {chamber}")
        elif exhaust:
            parts.append(f"exhaust {chamber}")
    return ", ".join(parts) or "all closed"


def mode_set_of(spec: str | Sequence[Sequence[int]]) -> ModeSet:
    """The :class:`ModeSet` of a ``modes`` value (:func:`parse_modes`).

    Rows get their names from :func:`row_label` and SMC3's roles from their valve
    states where the paper's rows are present (push +y = V1+V4, push -y = V2+V3,
    hold = all closed), else the first row, the last row and the first row.
    """
    parsed = parse_modes(spec)
    if isinstance(parsed, str):
        return MODE_SETS[parsed]
    for name, ms in MODE_SETS.items():  # a named set's rows in its order: that set
        if ms.valves == parsed:
            return MODE_SETS[name]

    def find(row: tuple[int, int, int, int], default: int) -> int:
        return parsed.index(row) + 1 if row in parsed else default

    n = len(parsed)
    return ModeSet("custom", parsed, push_pos=find((1, 0, 0, 1), 1),
                   push_neg=find((0, 1, 1, 0), n), hold=find((0, 0, 0, 0), 1),
                   labels=tuple(row_label(r) for r in parsed))


def modes_value(spec: str | Sequence[Sequence[int]]) -> str | list[list[int]]:
    """A ``modes`` value as TOML/JSON writes it (a name, or rows as lists)."""
    parsed = parse_modes(spec)
    return parsed if isinstance(parsed, str) else [list(r) for r in parsed]
