"""The DAQ layer: one interface for the NI card and the virtual rig.

A :class:`Daq` deals in raw signals only: encoder counts, sensor volts and the four
digital output lines. The bridge (:mod:`hil.bridge`) converts them to SI and owns
the timing and the safety logic, so both implementations share all of it.

Pacing: a DAQ with ``hardware_clock = True`` (the NI card) blocks in :meth:`Daq.read`
until the card's next sample clock; otherwise (the virtual rig) the bridge sleeps to
its absolute deadlines and calls :meth:`Daq.advance` to let the virtual world move on.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable


class RigError(RuntimeError):
    """The rig (card, driver or virtual rig) failed; the message names the channel."""


@dataclass(frozen=True, slots=True)
class RawSample:
    """What the card reads at one sample clock.

    Attributes
    ----------
    counts : int
        Encoder count since the counter started (one count = ``resolution_m``).
    volts : tuple of float
        Pressure sensor outputs (V): chamber A, chamber B, supply.
    late : bool
        The driver reported that this read missed its sample clock.
    index : int
        Sample clock count since the acquisition started (0 = first sample), if the
        DAQ knows it; -1 otherwise (the bridge then estimates it from the time).
    """

    counts: int
    volts: tuple[float, float, float]
    late: bool = False
    index: int = -1


@runtime_checkable
class Daq(Protocol):
    """Raw I/O of the rig."""

    hardware_clock: bool
    ts: float

    def start(self) -> None:
        """Configure and start acquisition; the outputs are at the safe levels."""
        ...

    def read(self) -> RawSample:
        """The sample at the current sample clock (blocks for it if hardware-clocked)."""
        ...

    def advance(self, n_samples: int) -> None:
        """Let ``n_samples`` sample periods pass (virtual rig; no-op on hardware)."""
        ...

    def write(self, levels: tuple[bool, bool, bool, bool]) -> None:
        """Set the four digital output lines (True = high) now."""
        ...

    def kick(self) -> None:
        """Reset the card's output watchdog."""
        ...

    def stop(self) -> None:
        """Stop acquisition, outputs to the safe levels (idempotent)."""
        ...

    def close(self) -> None:
        """Release the device (idempotent)."""
        ...
