"""Time and the sample clock: where the loop's notion of "now" and "next sample" lives.

Two layers, each injectable so the bridge runs on a fake clock in tests:

* a :class:`TimeSource` (``now_ns``, ``sleep_until``): :class:`MonotonicTime` is
  ``CLOCK_MONOTONIC`` with sleep-then-spin waiting; :class:`ManualTime` is a fake
  clock that only moves when told (``advance``) or when the loop waits for a
  deadline (it jumps there at once), so a test of the safety logic is deterministic
  and takes no wall time;
* a :class:`SampleClock` (``first``, ``next``): how the loop gets from one sample
  to the next. :class:`SoftwarePacedClock` advances the virtual world one period
  and waits for the absolute deadline ``t0 + k Ts`` on its time source
  (:class:`Pacer`); :class:`SelfPacedClock` leaves the pacing to a DAQ whose
  :meth:`hil.daq.Daq.read` waits for the next sample clock itself (the NI card's
  blocking hardware-timed read, or a free-running virtual rig) and takes ``k``
  from the sample's clock index.

A late loop never replays missed samples as a burst: both clocks return the latest
sample clock and count the clocks skipped.
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple, Protocol

from .daq import Daq, RawSample


class TimeSource(Protocol):
    """A monotonic clock in integer nanoseconds that can wait for a deadline."""

    def now_ns(self) -> int:
        """Now (ns)."""
        ...

    def sleep_until(self, deadline_ns: int, spin_ns: int) -> int:
        """Return at or after ``deadline_ns``; the time of return (ns)."""
        ...


class MonotonicTime:
    """``CLOCK_MONOTONIC`` (``time.perf_counter_ns`` on Linux, the clock of
    ``time.sleep``): sleep until ``spin_ns`` before the deadline, then busy-wait.
    On this project's VM as root that held the p99 lateness under 1 us; a pure
    busy-wait under SCHED_FIFO is throttled by the kernel's RT throttling."""

    now_ns = staticmethod(time.perf_counter_ns)

    @staticmethod
    def sleep_until(deadline_ns: int, spin_ns: int) -> int:
        """Sleep-then-spin to ``deadline_ns``; the time of return (ns)."""
        now = time.perf_counter_ns
        t = now()
        rest = deadline_ns - t - spin_ns
        if rest > 0:
            time.sleep(rest * 1e-9)
            t = now()
        while t < deadline_ns:
            t = now()
        return t


REAL_TIME = MonotonicTime()


class ManualTime:
    """A fake clock for tests: time moves only by :meth:`advance` or by waiting.

    Parameters
    ----------
    start_ns : int
        The initial time (ns).
    wake_late_ns : int
        How long after its deadline every :meth:`sleep_until` returns (ns): a
        constant scheduling latency, to check that it does not accumulate.
    """

    def __init__(self, start_ns: int = 1_000_000_000, wake_late_ns: int = 0) -> None:
        self.t_ns = int(start_ns)
        self.wake_late_ns = int(wake_late_ns)

    def now_ns(self) -> int:
        """The fake now (ns)."""
        return self.t_ns

    def sleep_until(self, deadline_ns: int, spin_ns: int) -> int:
        """Jump to ``deadline_ns + wake_late_ns`` (never backwards)."""
        self.t_ns = max(self.t_ns, deadline_ns + self.wake_late_ns)
        return self.t_ns

    def advance(self, seconds: float) -> None:
        """Let ``seconds`` pass (a slow controller, a stalled loop)."""
        if not seconds >= 0:
            raise ValueError(f"ManualTime.advance: seconds = {seconds!r}, expected >= 0")
        self.t_ns += int(round(seconds * 1e9))


class Pacer:
    """Absolute deadlines ``t0 + k * period`` on a time source.

    Parameters
    ----------
    period_s : float
        Sample period (s).
    spin_s : float
        Busy-wait for the last ``spin_s`` before each deadline (s).
    time_source : TimeSource, optional
        :data:`REAL_TIME` by default.
    """

    def __init__(self, period_s: float, spin_s: float = 2.0e-4,
                 time_source: TimeSource | None = None) -> None:
        self.period_ns = int(round(period_s * 1e9))
        self.spin_ns = int(round(spin_s * 1e9))
        self.time = time_source if time_source is not None else REAL_TIME
        self.t0_ns = 0
        self.k = 0

    def start(self, t0_ns: int | None = None) -> None:
        """Sample 0 is at ``t0_ns`` (now by default)."""
        self.t0_ns = self.time.now_ns() if t0_ns is None else t0_ns
        self.k = 0

    def deadline_ns(self, k: int) -> int:
        """Time of sample ``k`` (ns, on the time source)."""
        return self.t0_ns + k * self.period_ns

    def wait(self) -> tuple[int, int, int, bool]:
        """Wait for the next sample clock after the current one.

        Returns
        -------
        k : int
            Index of the sample taken now. It is ``previous + 1`` unless the caller
            arrived after later deadlines had passed: then the latest passed one
            (the skipped deadlines are never run as a burst).
        lateness_ns : int
            Time from the deadline of ``previous + 1`` to now (ns), so a late
            arrival counts in full.
        skipped : int
            Deadlines skipped (0 when on time).
        overrun : bool
            The caller arrived after the deadline (a missed deadline).
        """
        target = self.k + 1
        deadline = self.t0_ns + target * self.period_ns
        t = self.time.now_ns()
        if t < deadline:
            t = self.time.sleep_until(deadline, self.spin_ns)
            self.k = target
            return target, t - deadline, 0, False
        k_now = (t - self.t0_ns) // self.period_ns
        self.k = int(k_now)
        return self.k, t - deadline, self.k - target, True


class Tick(NamedTuple):
    """One sample clock as the loop met it.

    Attributes
    ----------
    k : int
        Sample index since the run started (``reset``: 0).
    t_ns : int
        When the sample was in hand (ns, on the time source).
    lateness_ns : float
        From the deadline of the sample after the previous one to ``t_ns``; NaN where
        the clock cannot tell (a self-paced DAQ).
    skipped : int
        Sample clocks that passed without a sample.
    overrun : bool
        The loop missed a deadline (late, or clocks skipped).
    """

    k: int
    t_ns: int
    lateness_ns: float
    skipped: int
    overrun: bool


class SampleClock(Protocol):
    """How the loop gets from one sample to the next."""

    time: TimeSource

    def first(self, daq: Daq) -> tuple[RawSample, int]:
        """Start the run: sample 0 and when it was taken (ns)."""
        ...

    def next(self, daq: Daq, k: int) -> tuple[RawSample, Tick]:
        """Wait for the sample clock after sample ``k`` and read it."""
        ...


class SoftwarePacedClock:
    """The bridge paces: the DAQ's world moves one period (:meth:`Daq.advance`), then
    the :class:`Pacer` waits for the absolute deadline; periods the loop overran are
    advanced too (the world never waits for a late loop)."""

    def __init__(self, period_s: float, spin_s: float = 2.0e-4,
                 time_source: TimeSource | None = None) -> None:
        self.pacer = Pacer(period_s, spin_s, time_source)
        self.time = self.pacer.time

    def first(self, daq: Daq) -> tuple[RawSample, int]:
        """Sample 0 at the pacer's t0."""
        self.pacer.start()
        raw = daq.read()
        return raw, self.time.now_ns()

    def next(self, daq: Daq, k: int) -> tuple[RawSample, Tick]:
        """One period on, at its absolute deadline (or the latest passed one)."""
        daq.advance(1)
        k_new, lat_ns, skipped, overrun = self.pacer.wait()
        if skipped:
            daq.advance(skipped)
        raw = daq.read()
        t = self.time.now_ns()
        return raw, Tick(k_new, t, float(lat_ns), skipped, overrun)


class SelfPacedClock:
    """The DAQ paces: :meth:`Daq.read` returns the next sample clock's sample.

    ``k`` comes from the sample's clock index (exact count of skipped clocks); a
    DAQ that does not know it (index -1) gets an estimate from the time since the
    previous sample. Lateness with respect to the clock edge is unknown (NaN;
    nidaqmx 1.7 cannot tell when the edge was).
    """

    def __init__(self, period_s: float, time_source: TimeSource | None = None) -> None:
        self.period_ns = int(round(period_s * 1e9))
        self.time = time_source if time_source is not None else REAL_TIME
        self._index0 = -1
        self._t_prev_ns = 0

    def first(self, daq: Daq) -> tuple[RawSample, int]:
        """Sample 0: its clock index is the run's origin."""
        raw = daq.read()
        self._index0 = raw.index
        self._t_prev_ns = t = self.time.now_ns()
        return raw, t

    def next(self, daq: Daq, k: int) -> tuple[RawSample, Tick]:
        """The DAQ's next sample; skipped clocks from its index (or the time)."""
        raw = daq.read()
        t = self.time.now_ns()
        if raw.index >= 0 and self._index0 >= 0:
            k_new = raw.index - self._index0
        else:  # estimate from the time since the previous sample
            k_new = k + max(int(round((t - self._t_prev_ns) / self.period_ns)), 1)
        k_new = max(k_new, k + 1)
        self._t_prev_ns = t
        skipped = k_new - k - 1
        return raw, Tick(k_new, t, math.nan, skipped, raw.late or skipped > 0)


def clock_for(daq: Daq, period_s: float, spin_s: float,
              time_source: TimeSource | None = None) -> SampleClock:
    """The sample clock a DAQ needs: self-paced if its reads wait for the clock."""
    if daq.self_paced:
        return SelfPacedClock(period_s, time_source)
    return SoftwarePacedClock(period_s, spin_s, time_source)
