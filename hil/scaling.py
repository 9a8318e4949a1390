"""Raw signals <-> SI: encoder counts <-> position, sensor volts <-> pressure.

The one place where the rig's raw signals meet SI units (m, Pa absolute). The
bridge converts what the card reads (:meth:`Scaling.to_measurement`); the virtual
rig produces what a card would read from its plant's state (:meth:`Scaling.counts_of`,
:meth:`Scaling.volts_of`), so both directions are one pair of formulas:

* encoder: ``y = initial_position_m + counts * metres_per_count`` with
  ``metres_per_count = direction * resolution_m``, and back
  ``counts = round((y - initial_position_m) / metres_per_count)``;
* pressure sensors: each sensor's linear scale (:class:`hil.config.PressureSensorConfig`:
  ``to_pa``, ``to_volts``; gauge sensors read absolute = gauge + atmosphere).

Pure: no I/O, no clock, no state beyond the configuration.
"""

from __future__ import annotations

import math

from controller.plant import Measurement

from .config import PressureSensorConfig, RigConfig
from .daq import RawSample

SENSOR_NAMES = ("pa", "pb", "supply")  # the order of RawSample.volts


class Scaling:
    """The rig's raw-to-SI conversion (encoder and the three pressure sensors).

    Parameters
    ----------
    config : RigConfig
        Its ``encoder`` and ``sensors`` tables.
    """

    def __init__(self, config: RigConfig) -> None:
        enc = config.encoder
        self.y0 = enc.initial_position_m
        self.resolution_m = enc.resolution_m
        self.metres_per_count = enc.metres_per_count
        self.sensors: tuple[PressureSensorConfig, PressureSensorConfig,
                            PressureSensorConfig] = config.sensors.all()

    def position(self, counts: int) -> float:
        """Piston position (m) of an encoder reading."""
        return self.y0 + counts * self.metres_per_count

    def to_measurement(self, raw: RawSample, t: float) -> Measurement:
        """SI measurement of a raw sample taken at ``t`` (s): position (m) and
        pressures (Pa absolute)."""
        s = self.sensors
        v = raw.volts
        return Measurement(t, self.y0 + raw.counts * self.metres_per_count,
                           s[0].to_pa(v[0]), s[1].to_pa(v[1]), s[2].to_pa(v[2]))

    def counts_of(self, y: float) -> int:
        """The encoder reading (counts, rounded half up) of a position ``y`` (m)."""
        return int(math.floor((y - self.y0) / self.metres_per_count + 0.5))

    def volts_of(self, pa: float, pb: float, p_supply: float) -> tuple[float, float, float]:
        """The ideal sensor outputs (V) of the three pressures (Pa absolute)."""
        s = self.sensors
        return (s[0].to_volts(pa), s[1].to_volts(pb), s[2].to_volts(p_supply))
