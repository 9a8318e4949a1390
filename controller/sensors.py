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
from dataclasses import dataclass, field, replace

import numpy as np

from plant_fmu.checks import bounds, check_fields

from . import kernels
from .clock import TS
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
        Seed of the noise generator (numpy's ``default_rng``).
    """

    quantise: bool = True
    resolution_m: float = field(default=ENCODER_RESOLUTION_M,
                                metadata=bounds(0.0, unit="m", strict_lo=True))
    pressure_noise_pa: float = field(default=0.0, metadata=bounds(0.0, unit="Pa"))
    filter_pressures: bool = False
    cutoff_hz: float = field(default=FILTER_CUTOFF_HZ,
                             metadata=bounds(0.0, unit="Hz", strict_lo=True))
    seed: int = field(default=0, metadata=bounds(0, why="a numpy seed is >= 0"))

    def __post_init__(self) -> None:
        check_fields(self, "SensorConfig")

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

    @property
    def noisy(self) -> bool:
        """True if noise is added to the pressures."""
        return self.pressure_noise_pa > 0.0

    def kernel_params(self, ts: float) -> np.ndarray:
        """The parameter vector of :func:`controller.kernels.sensors_measure` at ``ts``."""
        sp = np.zeros(kernels.N_SENSOR_PARAMS)
        sp[kernels.S_QUANTISE] = 1.0 if self.quantise else 0.0
        sp[kernels.S_RESOLUTION] = self.resolution_m
        sp[kernels.S_NOISE] = 1.0 if self.noisy else 0.0
        sp[kernels.S_FILTER] = 1.0 if self.filter_pressures else 0.0
        sp[kernels.S_ALPHA] = first_order_gain(self.cutoff_hz, ts)
        return sp

    def noise_block(self, n: int, seed: int | None = None) -> np.ndarray:
        """The noise of ``n`` samples, shape (n, 3) (Pa; zeros without noise): the draws
        :class:`SensorLayer` makes one sample at a time, in one call on the same stream
        (numpy's Generator fills an array in order, so row k is the k-th draw of 3)."""
        if not self.noisy:
            return np.zeros((n, 3))
        rng = np.random.default_rng(self.seed if seed is None else seed)
        return rng.normal(0.0, self.pressure_noise_pa, (n, 3))


class SensorLayer:
    """Turns the plant's measurement into what the controller sees (a wrapper of
    :func:`controller.kernels.sensors_measure`).

    Parameters
    ----------
    config : SensorConfig
        Options.
    ts : float
        Sampling period (s), for the filter discretisation.
    """

    def __init__(self, config: SensorConfig | None = None, ts: float = TS) -> None:
        self.config = config if config is not None else SensorConfig()
        self.ts = float(ts)
        self.alpha = first_order_gain(self.config.cutoff_hz, self.ts)
        self.params = self.config.kernel_params(self.ts)  # kernels.S_*
        self._out = np.empty(4)
        self._zero = np.zeros(3)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Restart the noise stream (``seed`` or the configured one) and the filter."""
        # the generator only where it is drawn from (creating one costs ~0.1 ms)
        self._rng = (np.random.default_rng(self.config.seed if seed is None else seed)
                     if self.config.noisy else None)
        self.state = kernels.new_sensor_state()  # the filter's

    def quantise(self, y: float) -> float:
        """Encoder reading of position ``y`` (m)."""
        return float(kernels.quantise(y, self.config.resolution_m))

    def measure(self, m: Measurement) -> Measurement:
        """The sensed measurement for the true one ``m``."""
        c = self.config
        noise = (self._rng.normal(0.0, c.pressure_noise_pa, 3) if self._rng is not None
                 else self._zero)
        out = self._out
        kernels.sensors_measure(self.params, self.state, m.y, m.pa, m.pb, m.p_supply, noise, out)
        return Measurement(m.t, float(out[0]), float(out[1]), float(out[2]), float(out[3]))
