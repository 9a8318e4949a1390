"""Operating modes as data: the valve states of each mode.

A :class:`ModeSet` is a table ``valves[i] = (v1, v2, v3, v4)`` (1 = energized) with
one row per mode, plus the three *roles* that the sliding-mode law (21) needs:
which mode pushes the piston in +y, which pushes it in -y and which holds. The
DVMPC controllers search over every row, so any set of rows works without new
controller code.

Valve roles (Figure 1): V1 fills chamber A, V2 exhausts A, V3 fills B, V4 exhausts B.

The rule of a valid mode set (:func:`check_rows`, applied by :class:`ModeSet` and by
the ``modes`` key of every DVMPC table, so by every entry point):

* no mode opens both valves of one chamber (``[1, 1, 0, 0]`` would fill chamber A
  from the supply while exhausting it: air blown straight through, the chamber
  pressure set by the two valves' flow ratio, a state neither the paper's modes (1)
  nor the seven modes of [8] have);
* so each chamber is filled, exhausted or closed, and each mode has a *drive*
  (:func:`drive_of`): +y if it fills A or exhausts B and does neither of the others
  (``[1, 0, 0, 1]``, ``[1, 0, 0, 0]``, ``[0, 0, 0, 1]``), -y the mirror image, and
  neutral otherwise (all closed, both chambers exhausted, both filled);
* the set has at least one mode of each drive: one that drives +y, one that drives
  -y and one that holds or vents. Without a +y (or -y) mode the piston cannot reach a
  reference on that side; without a neutral mode it can never rest (every mode
  pushes, so the controller chatters and the air never stops flowing). The paper's
  three modes and the seven modes pass; SMC3's roles (``push_pos``, ``push_neg``,
  ``hold``) must be modes of those drives.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from plant_fmu.checks import InputError


class ValveCommand(NamedTuple):
    """The four valve commands (True = energized), the input of every Plant."""

    v1: bool
    v2: bool
    v3: bool
    v4: bool


class ModeError(InputError):
    """A mode set or mode index is invalid."""


#: The drives of a mode (:func:`drive_of`).
DRIVE_POS, DRIVE_NEG, NEUTRAL = 1, -1, 0
_DRIVE_TEXT = {DRIVE_POS: "drives the piston in +y (fills A and/or exhausts B, e.g. "
               "[1, 0, 0, 1])",
               DRIVE_NEG: "drives it in -y (exhausts A and/or fills B, e.g. [0, 1, 1, 0])",
               NEUTRAL: "holds or vents (all closed [0, 0, 0, 0], or both chambers "
               "exhausted or filled alike)"}


def drive_of(row: Sequence[int]) -> int:
    """The drive of a valid row (:data:`DRIVE_POS`, :data:`DRIVE_NEG`, :data:`NEUTRAL`):
    +y if it fills A or exhausts B and neither exhausts A nor fills B, -y the mirror,
    neutral otherwise. A row opening both valves of a chamber has none (ModeError)."""
    v1, v2, v3, v4 = (int(bool(v)) for v in row)
    if (v1 and v2) or (v3 and v4):
        raise ModeError(f"{list(row)!r} opens both valves of one chamber")
    pos, neg = v1 or v4, v2 or v3
    if pos and not neg:
        return DRIVE_POS
    if neg and not pos:
        return DRIVE_NEG
    return NEUTRAL


def check_rows(rows: Sequence[Sequence[int]], what: str = "row") -> tuple[int, ...]:
    """The physical rule of a mode set (module docstring); returns each row's drive.

    ``rows`` are already 4 valve states of 0/1 each. ModeError names the row (``what``
    and its 1-based number) or the drive that no row has, and what is expected.
    """
    drives = []
    for i, row in enumerate(rows):
        for chamber, fill, exhaust in (("A", 1, 2), ("B", 3, 4)):
            if row[fill - 1] and row[exhaust - 1]:
                raise ModeError(
                    f"{what} {i + 1} = {list(row)!r} opens both valves of chamber {chamber} "
                    f"(V{fill} fills it while V{exhaust} exhausts it: supply air blown "
                    "straight to exhaust); expected at most one valve open per chamber")
        drives.append(drive_of(row))
    for drive in (DRIVE_POS, DRIVE_NEG, NEUTRAL):
        if drive not in drives:
            raise ModeError(
                f"no mode that {_DRIVE_TEXT[drive]}; expected a mode set with at least one "
                f"mode that {_DRIVE_TEXT[DRIVE_POS]}, one that {_DRIVE_TEXT[DRIVE_NEG]} and "
                f"one that {_DRIVE_TEXT[NEUTRAL]}")
    return tuple(drives)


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
        try:
            drives = check_rows(rows_t, "mode")
        except ModeError as exc:
            raise ModeError(f"ModeSet {self.name!r}: {exc}") from None
        for role, drive in (("push_pos", DRIVE_POS), ("push_neg", DRIVE_NEG),
                            ("hold", NEUTRAL)):
            m = getattr(self, role)
            if not 1 <= m <= len(rows_t):
                raise ModeError(
                    f"ModeSet {self.name!r}: {role} = {m!r}, expected a mode number in "
                    f"1..{len(rows_t)}")
            if drives[m - 1] != drive:
                raise ModeError(
                    f"ModeSet {self.name!r}: {role} = {m} is mode {list(rows_t[m - 1])!r}; "
                    f"expected a mode that {_DRIVE_TEXT[drive]}")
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
                  "of distinct rows of 4 valve states [v1, v2, v3, v4], each the integer 0 "
                  "or 1, no row opening both valves of a chamber, with a row driving +y, one "
                  "driving -y and one holding or venting, e.g. [[1, 0, 0, 1], [0, 1, 1, 0], "
                  "[0, 0, 0, 0]]")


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
        raise ModeError(f"got {_kind(value)}, a DVMPC needs at least 2 modes to choose from "
                        "(and a valid set 3: one driving +y, one -y, one holding or "
                        f"venting); expected {MODES_EXPECTED}")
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
    check_rows(rows)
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
    states: the paper's rows where present (push +y = V1+V4, push -y = V2+V3, hold =
    all closed), else the first row of that drive (:func:`drive_of`).
    """
    parsed = parse_modes(spec)
    if isinstance(parsed, str):
        return MODE_SETS[parsed]
    for name, ms in MODE_SETS.items():  # a named set's rows in its order: that set
        if ms.valves == parsed:
            return MODE_SETS[name]

    drives = check_rows(parsed)

    def role(preferred: tuple[int, int, int, int], drive: int) -> int:
        if preferred in parsed:
            return parsed.index(preferred) + 1
        return drives.index(drive) + 1  # check_rows: there is one

    return ModeSet("custom", parsed, push_pos=role((1, 0, 0, 1), DRIVE_POS),
                   push_neg=role((0, 1, 1, 0), DRIVE_NEG), hold=role((0, 0, 0, 0), NEUTRAL),
                   labels=tuple(row_label(r) for r in parsed))


def modes_value(spec: str | Sequence[Sequence[int]]) -> str | list[list[int]]:
    """A ``modes`` value as TOML/JSON writes it (a name, or rows as lists)."""
    parsed = parse_modes(spec)
    return parsed if isinstance(parsed, str) else [list(r) for r in parsed]
