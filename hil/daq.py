"""The DAQ layer: one interface for the NI card and the virtual rig.

A :class:`Daq` deals in raw signals only: encoder counts, sensor volts and the four
digital output lines. The bridge (:mod:`hil.bridge`) converts them to SI and owns
the timing and the safety logic, so both implementations share all of it.

Pacing: a DAQ with ``self_paced = True`` returns the next sample clock's sample from
:meth:`Daq.read` by itself (the NI card blocks on its hardware clock; a free-running
virtual rig steps at once); otherwise (the virtual rig in real time) the bridge sleeps
to its absolute deadlines and calls :meth:`Daq.advance` to let the virtual world move
on (:mod:`hil.clock`). ``hardware_clock`` says only whether a card's clock is behind
the samples.

Optional capabilities are part of the protocol, with defaults in :class:`DaqBase`:
``notes`` (messages for the run's warnings), :meth:`Daq.reset_plant` (a virtual rig
can put its plant at an initial state; a real one cannot and says so by returning
False), :attr:`Daq.true_state` (the model's state where there is one, else None).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:
    from plant_fmu.params import InitialState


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
    """Raw I/O of the rig.

    Attributes
    ----------
    ts : float
        Sample period (s).
    self_paced : bool
        :meth:`read` itself waits for (or produces) the next sample clock; the
        bridge then does not pace.
    hardware_clock : bool
        The samples come from a card's hardware clock.
    notes : list of str
        Messages for the run's warnings (a missing watchdog, errors while stopping).
    pressure_filter_hz : float or None
        Cut-off (Hz) of the first-order filter in front of the pressure inputs (0: none;
        None: unknown), recorded in the log for ``pneumatic-plant fit``.
    """

    ts: float
    self_paced: bool
    hardware_clock: bool
    notes: list[str]
    pressure_filter_hz: float | None

    def start(self) -> None:
        """Configure and start acquisition; the outputs are at the safe levels."""
        ...

    def read(self) -> RawSample:
        """The sample at the current sample clock (blocks for it if self-paced)."""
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

    def reset_plant(self, initial: InitialState | None) -> bool:
        """Put the plant at ``initial``; False if this rig cannot (a real one)."""
        ...

    @property
    def true_state(self) -> tuple[float, float, float, float] | None:
        """The model's ``(y, ydot, pa, pb)`` (m, m/s, Pa, Pa) now; None on a real rig."""
        ...

    def stop(self) -> None:
        """Stop acquisition, outputs to the safe levels (idempotent)."""
        ...

    def close(self) -> None:
        """Release the device (idempotent)."""
        ...


DAQ_MEMBERS = ("ts", "self_paced", "hardware_clock", "notes", "pressure_filter_hz", "start",
               "read", "advance", "write", "kick", "reset_plant", "true_state", "stop",
               "close")


def check_daq(daq: object) -> None:
    """Raise :class:`TypeError` naming every member of :class:`Daq` that ``daq`` lacks
    (derive from :class:`DaqBase` for the optional ones)."""
    missing = [m for m in DAQ_MEMBERS if not hasattr(daq, m)]
    if missing:
        raise TypeError(f"{type(daq).__name__} is not a hil.daq.Daq: missing "
                        f"{', '.join(missing)} (derive from hil.daq.DaqBase for the defaults)")


class DaqBase:
    """Defaults of the optional parts of :class:`Daq` (a real card's answers)."""

    self_paced = False
    hardware_clock = False
    #: a real card's analogue filters are not known to the software: None (unknown)
    pressure_filter_hz: float | None = None

    def __init__(self) -> None:
        self.notes: list[str] = []

    def advance(self, n_samples: int) -> None:
        """No-op: a real rig's world moves on by itself."""

    def kick(self) -> None:
        """No-op: no output watchdog."""

    def reset_plant(self, initial: InitialState | None) -> bool:
        """A real rig cannot move its plant: False."""
        return False

    @property
    def true_state(self) -> tuple[float, float, float, float] | None:
        """No model behind a real rig: None."""
        return None
