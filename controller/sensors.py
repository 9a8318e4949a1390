"""Sensor layer between the plant and the controller (Section 5.1's testbed).

* Linear incremental encoder, resolution 0.01 mm: the position is rounded to the
  nearest count, ``y_q = q * round(y / q)`` with ``q = 1e-5 m``.
* Pressure sensors (P51-100): optional additive Gaussian noise, then the testbed's
  95 Hz low-pass filter. The filter's order is not given; we model a first-order
  RC filter discretised exactly at ``Ts`` (zero-order hold on its input):
  ``z[k] = z[k-1] + alpha (p[k] - z[k-1])``, ``alpha = 1 - exp(-2 pi f_c Ts)``,
  started at the first sample.
* Everything is seeded (:class:`numpy.random.Generator`) and off/on by configuration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .plant import Measurement

ENCODER_RESOLUTION_M = 1.0e-5  # m, 0.01 mm (Section 5.1)
FILTER_CUTOFF_HZ = 95.0  # Hz (Section 5.1)


def first_order_gain(cutoff_hz: float, ts: float) -> float:
    """Gain ``a`` of the discrete first-order low-pass ``x += a (u - x)`` at ``ts`` (s)
    with cutoff ``cutoff_hz`` (Hz): ``1 - exp(-2 pi f Ts)`` (exact for a step input)."""
    return 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * ts)


@dataclass(frozen=True)
class SensorConfig:
    """Sensor options.

    Parameters
    ----------
    quantise : bool
        Round the position to the encoder resolution.
    resolution_m : float
        Encoder resolution (m).
    pressure_noise_pa : float
        Standard deviation of the additive pressure noise (Pa); 0 = none. Applied to
        pa, pb and the supply pressure.
    filter_pressures : bool
        Apply the low-pass filter to the three pressures.
    cutoff_hz : float
        Low-pass cutoff frequency (Hz).
    seed : int
        Seed of the noise generator.
    """

    quantise: bool = True
    resolution_m: float = ENCODER_RESOLUTION_M
    pressure_noise_pa: float = 0.0
    filter_pressures: bool = False
    cutoff_hz: float = FILTER_CUTOFF_HZ
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("resolution_m", "cutoff_hz"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"SensorConfig.{name} = {v!r}: expected a finite number > 0")
        v = self.pressure_noise_pa
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ValueError(f"SensorConfig.pressure_noise_pa = {v!r}: expected a finite "
                             "number >= 0 (Pa)")
        for name in ("quantise", "filter_pressures"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"SensorConfig.{name} = {getattr(self, name)!r}: expected "
                                 "true or false")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise ValueError(f"SensorConfig.seed = {self.seed!r}: expected an integer")

    @classmethod
    def ideal(cls) -> SensorConfig:
        """Exact sensors: no quantisation, noise or filter."""
        return cls(quantise=False)

    @classmethod
    def testbed(cls, seed: int = 0, noise_pa: float = 1000.0) -> SensorConfig:
        """Encoder quantisation, pressure noise (default 1 kPa std) and the 95 Hz filter."""
        return cls(quantise=True, pressure_noise_pa=noise_pa, filter_pressures=True, seed=seed)

    def with_seed(self, seed: int) -> SensorConfig:
        return replace(self, seed=seed)


class SensorLayer:
    """Turns the plant's measurement into what the controller sees.

    Parameters
    ----------
    config : SensorConfig
        Options.
    ts : float
        Sampling period (s), for the filter discretisation.
    """

    def __init__(self, config: SensorConfig | None = None, ts: float = 1.0e-3) -> None:
        self.config = config if config is not None else SensorConfig()
        self.ts = float(ts)
        self.alpha = first_order_gain(self.config.cutoff_hz, self.ts)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Restart the noise stream (``seed`` or the configured one) and the filter."""
        self._rng = np.random.default_rng(self.config.seed if seed is None else seed)
        self._z: list[float] | None = None

    def quantise(self, y: float) -> float:
        """Encoder reading of position ``y`` (m)."""
        q = self.config.resolution_m
        return q * round(y / q)

    def measure(self, m: Measurement) -> Measurement:
        """The sensed measurement for the true one ``m``."""
        c = self.config
        y = self.quantise(m.y) if c.quantise else m.y
        p = [m.pa, m.pb, m.p_supply]
        if c.pressure_noise_pa > 0.0:
            n = self._rng.normal(0.0, c.pressure_noise_pa, 3)
            p = [p[0] + n[0], p[1] + n[1], p[2] + n[2]]
        if c.filter_pressures:
            if self._z is None:
                self._z = p
            else:
                a = self.alpha
                z = self._z
                self._z = [z[0] + a * (p[0] - z[0]), z[1] + a * (p[1] - z[1]),
                           z[2] + a * (p[2] - z[2])]
            p = self._z
        return Measurement(m.t, y, p[0], p[1], p[2])
