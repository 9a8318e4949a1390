"""The safety logic as pure functions of the samples: what trips the rig, and why.

:class:`SafetyMonitor` judges one sample (sensor fault bands, encoder jumps, the
soft stroke limits while armed) and the arming preconditions; :class:`OverrunPolicy`
judges the loop's timing (consecutive missed deadlines, lateness). Neither does I/O
or reads a clock: they get the raw sample, its SI conversion, the previous sample
and the timing figures, and return the reason of a trip (a message naming the
signal, the value and the limit) or None. :class:`hil.bridge.RigPlant` acts on the
answer (the safe state, :class:`hil.bridge.SafetyTrip`).
"""

from __future__ import annotations

import math

from controller.plant import Measurement

from .config import RigConfig, number
from .daq import RawSample
from .scaling import SENSOR_NAMES


class SafetyMonitor:
    """Sample checks of a rig configuration (``safety``, ``sensors``, ``encoder``).

    Parameters
    ----------
    config : RigConfig
        The limits and the sensors' fault bands.
    ts : float
        Sample period (s): the encoder may move ``max_speed_m_per_s * ts`` plus one
        count per period.
    """

    def __init__(self, config: RigConfig, ts: float) -> None:
        self.limits = config.safety
        self.sensors = config.sensors.all()
        self.counter = config.encoder.counter
        self.resolution_m = config.encoder.resolution_m
        self.max_jump_counts = self.limits.max_speed_m_per_s * ts / self.resolution_m + 1.0

    def check(self, raw: RawSample, meas: Measurement, prev: RawSample | None,
              armed: bool, gap: int = 1) -> str | None:
        """The first safety fault of a sample, or None.

        Parameters
        ----------
        raw, meas : RawSample, Measurement
            The sample and its SI conversion.
        prev : RawSample, optional
            The previous sample (encoder jump check).
        armed : bool
            The valves may open: the soft stroke limits apply.
        gap : int
            Sample periods since ``prev``.
        """
        for i, sc in enumerate(self.sensors):
            v = raw.volts[i]
            if math.isnan(v) or not sc.in_range(v):
                why = ("disconnected input or short" if v < sc.fault_low_v
                       else "pressure beyond the sensor's range or input at the rail")
                return (f"sensor fault: {SENSOR_NAMES[i]} ({sc.channel}) reads "
                        f"{number(v, '.3f')} V, "
                        f"outside [{sc.fault_low_v}, {sc.fault_high_v}] V ({why})")
        if prev is not None:
            jump = abs(raw.counts - prev.counts)
            if jump > self.max_jump_counts * max(gap, 1):
                return (f"sensor fault: encoder ({self.counter}) jumped "
                        f"{jump} counts = {number(jump * self.resolution_m * 1e3, '.2f')} mm "
                        f"in {gap} "
                        f"sample(s), faster than max_speed_m_per_s = "
                        f"{self.limits.max_speed_m_per_s} m/s")
        if armed:
            s = self.limits
            if meas.y < s.stroke_min_m or meas.y > s.stroke_max_m:
                return (f"soft stroke limit: y = {number(meas.y, '.5f')} m outside "
                        f"[{s.stroke_min_m}, "
                        f"{s.stroke_max_m}] m")
        return None

    def arming_problems(self, raw: RawSample, meas: Measurement) -> list[str]:
        """Why the valves may not open on this sample (empty: they may)."""
        problems: list[str] = []
        fault = self.check(raw, meas, None, False)
        if fault:
            problems.append(fault)
        s = self.limits
        if not s.stroke_min_m <= meas.y <= s.stroke_max_m:
            problems.append(f"y = {number(meas.y, '.5f')} m outside the soft stroke limits "
                            f"[{s.stroke_min_m}, {s.stroke_max_m}] m")
        if meas.p_supply < s.min_supply_pa:
            problems.append(f"supply pressure {number(meas.p_supply, '.0f')} Pa < min_supply_pa = "
                            f"{s.min_supply_pa:.0f} Pa")
        return problems


class OverrunPolicy:
    """When missed deadlines end the run (``max_consecutive_overruns``,
    ``max_lateness_s``). Its only state is the count of consecutive overruns.

    Parameters
    ----------
    config : RigConfig
        Its ``safety`` table.
    period_ns : int
        Sample period (ns): skipped clocks bound the lateness from below when the
        clock cannot measure it.
    """

    def __init__(self, config: RigConfig, period_ns: int) -> None:
        self.limits = config.safety
        self.period_ns = period_ns
        self.max_late_ns = int(self.limits.max_lateness_s * 1e9)
        self.consecutive = 0

    def reset(self) -> None:
        """A new run: no overrun so far."""
        self.consecutive = 0

    def check(self, k: int, overrun: bool, skipped: int, lateness_ns: float) -> str | None:
        """The trip reason of sample ``k``'s timing, or None (counts the overrun)."""
        self.consecutive = self.consecutive + 1 if overrun else 0
        lim = self.limits
        if self.consecutive > lim.max_consecutive_overruns:
            return (f"overrun: {self.consecutive} consecutive missed deadlines > "
                    f"max_consecutive_overruns = {lim.max_consecutive_overruns}")
        # lateness unknown (NaN, a self-paced clock): skipped clocks bound it from below
        late = lateness_ns if lateness_ns == lateness_ns else float(skipped * self.period_ns)
        if late > self.max_late_ns:
            return (f"overrun: sample {k} taken {number(late / 1e6, '.3f')} ms after its "
                    f"deadline > max_lateness_s = {lim.max_lateness_s} s")
        return None
