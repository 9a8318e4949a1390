"""The bridge: a rig (NI card or virtual) presented as a :class:`controller.plant.Plant`.

:class:`RigPlant` converts raw signals to SI (:class:`controller.plant.Measurement`),
paces the loop at the sample rate, applies the safety logic and logs every sample,
so :func:`controller.experiment.run_closed_loop` runs on the rig unchanged.

One sample, inside :meth:`RigPlant.step`:

1. the controller's command for sample k arrives (its compute time is measured);
2. unless armed and not tripped, it is replaced by the safe state; the lines are
   written, the card's watchdog and the software watchdog are kicked;
3. the row of sample k is logged;
4. wait for the sample clock of k+1 (hardware: blocking HWTSP read; virtual: the
   plant advances one period, then sleep-and-spin to the absolute deadline);
5. the raw sample is read and converted; the safety checks run on it; a fault
   writes the safe state at once (within the same sample) and raises
   :class:`SafetyTrip`.

Safety (docs/hil.md): the safe state (``valves.safe_state``; default all valves
de-energized = closed) is entered on any exception leaving a ``with RigPlant``
block or reaching :meth:`RigPlant.close`, on SIGINT and SIGTERM, an overrun beyond the
limits, a sensor fault (encoder jump faster than ``max_speed_m_per_s``, a sensor
reading outside its fault band: disconnected or beyond range), a soft stroke limit,
and when the software watchdog sees no cycle for ``watchdog_timeout_s``. Valves
open only after :meth:`RigPlant.arm`.
"""

from __future__ import annotations

import atexit
import math
import signal
import threading
from collections.abc import Sequence
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any

import numpy as np

from controller.modes import PAPER_THREE_MODES, ModeSet
from controller.plant import Measurement, PlantClosedError, PlantError, check_command
from controller.references import Reference
from plant_fmu.params import InitialState

from .config import RigConfig
from .daq import Daq, RawSample, RigError
from .log import SampleLog
from .rt import (
    Pacer,
    TuningReport,
    apply_tuning,
    leave_loop_cpu,
    now_ns,
    percentiles_us,
    restore_tuning,
    set_thread_priority,
)


class SafetyTrip(PlantError):  # noqa: N818 - a state, not a bug: 'trip' reads right
    """The safety logic put the valves in the safe state (``reason`` says why)."""

    def __init__(self, reason: str, sample: int) -> None:
        super().__init__(f"safe state at sample {sample}: {reason}")
        self.reason = reason
        self.sample = sample


class ArmingError(PlantError):
    """:meth:`RigPlant.arm` refused (the message lists the failed checks)."""


class RigPlant:
    """A rig behind the Plant protocol, with pacing, safety and logging.

    Parameters
    ----------
    daq : Daq
        :class:`hil.virtual.VirtualDaq` or :class:`hil.nidaq.NidaqDaq`.
    config : RigConfig
        Scaling, limits, loop and log settings (the DAQ's own config is not reread).
    reference : Reference, optional
        Logged as ``y_ref``.
    mode_set : ModeSet
        Used to log the mode of the applied valve states.
    log_path : path, optional
        ``timeseries.csv`` to stream every sample to.
    install_signals : bool
        Handle SIGINT and SIGTERM (safe state, then :class:`SafetyTrip`) while running.
    realtime : bool, optional
        Override ``config.loop.realtime``.
    capacity : int
        Samples of timing statistics preallocated (grows if exceeded).
    arm_after_reset : bool
        Arm at the end of every :meth:`reset` (after its checks), for experiment code
        that resets the plant itself (:func:`controller.experiment.run_closed_loop`).
        Setting it is the explicit arming step; by default nothing arms.
    """

    def __init__(self, daq: Daq, config: RigConfig | None = None,
                 reference: Reference | None = None, mode_set: ModeSet = PAPER_THREE_MODES,
                 log_path: str | Path | None = None, install_signals: bool = True,
                 realtime: bool | None = None, capacity: int = 65536,
                 arm_after_reset: bool = False) -> None:
        self.daq = daq
        self.config = config if config is not None else RigConfig()
        self.ts = self.config.device.ts
        if abs(daq.ts - self.ts) > 1e-15:
            raise RigError(f"RigPlant: daq.ts = {daq.ts!r} s differs from the config's "
                           f"{self.ts!r} s")
        self.reference = reference
        self.mode_set = mode_set
        self.log_path = Path(log_path) if log_path is not None else None
        self.install_signals = install_signals
        self.arm_after_reset = arm_after_reset
        self.realtime = self.config.loop.realtime if realtime is None else realtime
        v = self.config.valves
        self.safe_command = v.safe_command
        self._safe_levels = v.line_levels(self.safe_command)
        self.armed = False
        self.trip_reason: str | None = None
        self.trip_sample: int | None = None
        self.warnings: list[str] = []
        self.tuning: TuningReport | None = None
        self.log: SampleLog | None = None
        self.k = 0
        self._index0 = -1
        self._logged_k = -1
        self.applied: tuple[bool, bool, bool, bool] = self.safe_command
        self._pacer = Pacer(self.ts, self.config.loop.spin_s)
        self._meas: Measurement | None = None
        self._raw: RawSample | None = None
        self._running = False
        self._closed = False
        self._heartbeat_ns = 0
        self._t_sample_ns = 0
        self._t_prev_ret_ns = 0
        self._consecutive = 0
        self._lock = threading.RLock()  # re-entered by a signal handler
        self._wd_thread: threading.Thread | None = None
        self._wd_stop = threading.Event()
        self._old_handlers: dict[int, Any] = {}
        self._pending_signal: str | None = None
        cap = max(int(capacity), 16)
        self._lat = np.full(cap, np.nan)
        self._comp = np.full(cap, np.nan)
        self._over = np.zeros(cap, dtype=np.int8)
        self.n_timed = 0
        self.missed = 0
        self.overruns = 0
        self._sample_lat_ns = 0
        self._sample_missed = 0
        self._sample_overrun = False
        self._sample_skipped = 0
        enc = self.config.encoder
        self._y0 = enc.initial_position_m
        self._res = enc.resolution_m
        self._m_per_count = enc.metres_per_count
        self._sens = self.config.sensors.all()
        s = self.config.safety
        self._max_jump_counts = s.max_speed_m_per_s * self.ts / self._res + 1.0
        self._max_late_ns = int(s.max_lateness_s * 1e9)
        self._wd_timeout_ns = int(s.watchdog_timeout_s * 1e9)
        atexit.register(self._atexit)

    # -- context manager --------------------------------------------------------
    def __enter__(self) -> RigPlant:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc is not None and self.trip_reason is None:
            self.trip(f"exception: {type(exc).__name__}: {exc}")
        self.close()

    # -- conversion ---------------------------------------------------------------
    def to_measurement(self, raw: RawSample, k: int) -> Measurement:
        """SI measurement of a raw sample: position (m) and pressures (Pa absolute)."""
        s = self._sens
        v = raw.volts
        return Measurement(k * self.ts, self._y0 + raw.counts * self._m_per_count,
                           s[0].to_pa(v[0]),
                           s[1].to_pa(v[1]), s[2].to_pa(v[2]))

    def check_sample(self, raw: RawSample, meas: Measurement, prev: RawSample | None,
                     gap: int = 1) -> str | None:
        """The first safety fault of a sample, or None.

        Parameters
        ----------
        raw, meas : RawSample, Measurement
            The sample and its SI conversion.
        prev : RawSample, optional
            The previous sample (encoder jump check).
        gap : int
            Sample periods since ``prev``.
        """
        names = ("pa", "pb", "supply")
        for i, sc in enumerate(self._sens):
            v = raw.volts[i]
            if math.isnan(v) or not sc.in_range(v):
                why = ("disconnected input or short" if v < sc.fault_low_v
                       else "pressure beyond the sensor's range or input at the rail")
                return (f"sensor fault: {names[i]} ({sc.channel}) reads {v:.3f} V, outside "
                        f"[{sc.fault_low_v}, {sc.fault_high_v}] V ({why})")
        if prev is not None:
            jump = abs(raw.counts - prev.counts)
            if jump > self._max_jump_counts * max(gap, 1):
                return (f"sensor fault: encoder ({self.config.encoder.counter}) jumped "
                        f"{jump} counts = {jump * self._res * 1e3:.2f} mm in {gap} sample(s), "
                        f"faster than max_speed_m_per_s = "
                        f"{self.config.safety.max_speed_m_per_s} m/s")
        if self.armed:
            s = self.config.safety
            if meas.y < s.stroke_min_m or meas.y > s.stroke_max_m:
                return (f"soft stroke limit: y = {meas.y:.5f} m outside [{s.stroke_min_m}, "
                        f"{s.stroke_max_m}] m")
        return None

    # -- arming and the safe state ----------------------------------------------
    def arm(self) -> None:
        """Allow the valves to open; refuses unless the last sample passes every check.

        Raises
        ------
        ArmingError
            Not running (call :meth:`reset` first), tripped, a sensor out of range,
            the piston outside the soft stroke limits or the supply too low.
        """
        problems: list[str] = []
        if not self._running or self._meas is None or self._raw is None:
            raise ArmingError("RigPlant.arm: call reset() first (the rig is not running)")
        if self.trip_reason is not None:
            problems.append(f"tripped ({self.trip_reason}); call reset() to clear")
        fault = self.check_sample(self._raw, self._meas, None)
        if fault:
            problems.append(fault)
        s = self.config.safety
        m = self._meas
        if not s.stroke_min_m <= m.y <= s.stroke_max_m:
            problems.append(f"y = {m.y:.5f} m outside the soft stroke limits "
                            f"[{s.stroke_min_m}, {s.stroke_max_m}] m")
        if m.p_supply < s.min_supply_pa:
            problems.append(f"supply pressure {m.p_supply:.0f} Pa < min_supply_pa = "
                            f"{s.min_supply_pa:.0f} Pa")
        if problems:
            raise ArmingError("RigPlant.arm refused: " + "; ".join(problems))
        self.armed = True

    def disarm(self) -> None:
        """Back to the safe state; valves stay there until :meth:`arm`."""
        self.armed = False
        self._write(self.safe_command)

    def trip(self, reason: str) -> None:
        """Enter the safe state now and latch ``reason`` (thread- and signal-safe)."""
        with self._lock:
            if self.trip_reason is None:
                self.trip_reason = reason
                self.trip_sample = self.k
            self.armed = False
            try:
                self._write(self.safe_command)
            except RigError as exc:  # nothing more can be done from here: record it
                self.warnings.append(f"writing the safe state failed: {exc}")

    def _write(self, valves: tuple[bool, bool, bool, bool]) -> None:
        with self._lock:  # the software watchdog thread writes too
            if self.trip_reason is not None or not self.armed:
                valves = self.safe_command
            self.applied = valves
            safe = valves == self.safe_command
            self.daq.write(self._safe_levels if safe else self.config.valves.line_levels(valves))
            if not safe and self.trip_reason is not None:
                # a signal handler tripped between the decision and the write
                self.applied = self.safe_command
                self.daq.write(self._safe_levels)

    # -- run lifecycle --------------------------------------------------------------
    def _start(self) -> None:
        if self.realtime:
            lc = self.config.loop
            self.tuning = apply_tuning(lc.priority, lc.mlock, lc.disable_gc, lc.cpu,
                                       lc.idle_poll)
            self.warnings.extend(self.tuning.notes)
        self.daq.start()
        notes = getattr(self.daq, "notes", None)
        if notes:
            self.warnings.extend(notes)
        if self.log_path is not None and self.log is None:
            self.log = SampleLog(self.log_path, self.config.log.flush_interval_s)
        if self.install_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old_handlers[sig] = signal.signal(sig, self._on_signal)
        self._wd_stop.clear()
        self._wd_thread = threading.Thread(target=self._watchdog_loop, name="hil-watchdog",
                                           daemon=True)
        self._running = True
        self._heartbeat_ns = now_ns()
        self._wd_thread.start()

    def reset(self, initial: InitialState | None = None) -> Measurement:
        """Start (or restart) the run at t = 0, disarmed, and return the first sample.

        The virtual rig moves its plant to ``initial``; a real rig cannot, so its
        position is only compared with ``initial.y0`` (a warning beyond
        ``safety.reset_tolerance_m``). A second ``reset`` keeps the log open (its
        ``k`` restarts at 0).
        """
        if self._closed:
            raise PlantClosedError("RigPlant is closed")
        self.armed = False
        self.trip_reason = None
        self.trip_sample = None
        self._consecutive = 0
        if not self._running:
            self._start()
        self._write(self.safe_command)
        if hasattr(self.daq, "reset_plant"):
            self.daq.reset_plant(initial)
        self.k = 0
        self._logged_k = -1
        # timing figures are per run (a pending SIGINT/SIGTERM is not cleared: a stop
        # request outlives a reset)
        self.n_timed = 0
        self.missed = 0
        self.overruns = 0
        self._pacer.start()
        raw = self.daq.read()
        self._index0 = raw.index
        t = now_ns()
        self._t_sample_ns = t
        self._t_prev_ret_ns = t
        self._heartbeat_ns = t
        self._sample_lat_ns = 0
        self._sample_missed = 0
        self._sample_overrun = False
        self._sample_skipped = 0
        meas = self.to_measurement(raw, 0)
        self._raw, self._meas = raw, meas
        if (initial is not None and not hasattr(self.daq, "reset_plant")
                and abs(meas.y - initial.y0) > self.config.safety.reset_tolerance_m):
            self.warnings.append(f"reset: the piston is at y = {meas.y:.4f} m, not at "
                                 f"initial.y0 = {initial.y0:.4f} m (a real rig cannot be "
                                 "moved by reset)")
        fault = self.check_sample(raw, meas, None)
        if fault:
            self.trip(fault)
            self._log_row(None, 0)
            raise SafetyTrip(fault, 0)
        if self.arm_after_reset:
            self.arm()
        return meas

    def step(self, command: Sequence[bool]) -> Measurement:
        """Apply ``command`` for one sample period (if armed) and return the next sample.

        Raises
        ------
        SafetyTrip
            The safety logic entered the safe state (fault, overrun, watchdog, signal).
        """
        t_enter = now_ns()
        if self._closed:
            raise PlantClosedError("RigPlant is closed")
        if not self._running or self._meas is None:
            raise PlantError("RigPlant: call reset() before step()")
        cmd = check_command(command, "RigPlant")
        compute = t_enter - self._t_sample_ns
        if self.trip_reason is not None:
            raise SafetyTrip(self.trip_reason, self.trip_sample or self.k)
        self._heartbeat_ns = t_enter
        self._write(cmd)  # the safe state unless armed and untripped
        self.daq.kick()
        self._log_row(cmd, compute)
        self._record_timing(compute)
        # -- wait for the next sample clock
        daq = self.daq
        prev = self._raw
        if daq.hardware_clock:
            raw = daq.read()
            t = now_ns()
            if raw.index >= 0 and self._index0 >= 0:
                k = raw.index - self._index0
            else:  # estimate from the time since the previous sample
                gap_ns = t - self._t_prev_ret_ns
                k = self.k + max(int(round(gap_ns / self._pacer.period_ns)), 1)
            k = max(k, self.k + 1)
            skipped = k - self.k - 1
            overrun = raw.late or skipped > 0
            lat = math.nan  # nidaqmx 1.7 cannot tell when the clock edge was
        else:
            daq.advance(1)
            k, lat_ns, skipped, overrun = self._pacer.wait()
            if skipped:
                daq.advance(skipped)
            raw = daq.read()
            t = now_ns()
            lat = float(lat_ns)
        self._t_prev_ret_ns = t
        self._t_sample_ns = t
        self._heartbeat_ns = t
        self.k = k
        self._sample_lat_ns = lat
        self._sample_missed = skipped + (1 if overrun and not skipped else 0)
        self._sample_overrun = bool(overrun)
        self._sample_skipped = skipped
        meas = self.to_measurement(raw, k)
        self._raw, self._meas = raw, meas
        # -- safety
        reason = self.trip_reason
        if reason is None and self._pending_signal is not None:
            reason = self._pending_signal
        if reason is None:
            reason = self.check_sample(raw, meas, prev, 1 + skipped)
        if reason is None:
            if overrun:
                self.overruns += 1
                self.missed += max(skipped, 1)
                self._consecutive += 1
            else:
                self._consecutive = 0
            lim = self.config.safety
            if self._consecutive > lim.max_consecutive_overruns:
                reason = (f"overrun: {self._consecutive} consecutive missed deadlines > "
                          f"max_consecutive_overruns = {lim.max_consecutive_overruns}")
            else:
                # hardware clock: lateness unknown, but skipped clocks bound it from below
                late = lat if lat == lat else float(skipped * self._pacer.period_ns)
                if late > self._max_late_ns:
                    reason = (f"overrun: sample {k} taken {late / 1e6:.3f} ms after its "
                              f"deadline > max_lateness_s = {lim.max_lateness_s} s")
        if reason is not None:
            self.trip(reason)
            self._log_row(None, 0)
            raise SafetyTrip(self.trip_reason or reason, k)
        return meas

    def _record_timing(self, compute_ns: int) -> None:
        i = self.n_timed
        if i >= self._lat.size:
            self._lat = np.concatenate([self._lat, np.full(self._lat.size, np.nan)])
            self._comp = np.concatenate([self._comp, np.full(self._comp.size, np.nan)])
            self._over = np.concatenate([self._over, np.zeros(self._over.size, np.int8)])
        if i > 0:  # sample 0 has no deadline
            self._lat[i] = self._sample_lat_ns
            self._over[i] = 1 if self._sample_missed else 0
        self._comp[i] = compute_ns
        self.n_timed = i + 1

    def _log_row(self, cmd: tuple[bool, bool, bool, bool] | None, compute_ns: int) -> None:
        if self.log is None or self._meas is None or self._raw is None:
            return
        if self.k == self._logged_k:
            return  # this sample's row is already in the log (a trip, then close)
        self._logged_k = self.k
        m, raw = self._meas, self._raw
        ts = getattr(self.daq, "true_state", None)
        if ts is not None:
            y_true, ydot_true = ts[0], ts[1]
        else:
            y_true, ydot_true = m.y, math.nan
        y_ref = self.reference.at(m.t) if self.reference is not None else math.nan
        lat = self._sample_lat_ns
        self.log.append(self.k, m.t, self._t_sample_ns, y_ref, m.y, y_true, ydot_true, m.pa,
                        m.pb, m.p_supply, self.mode_set.mode_of(self.applied), self.applied,
                        raw.counts, raw.volts, cmd, self.armed,
                        (self.trip_reason or "").replace(",", ";"),
                        int(lat) if lat == lat else -1, compute_ns, self._sample_overrun,
                        self._sample_skipped)

    # -- watchdog and signals ------------------------------------------------------
    def _watchdog_loop(self) -> None:
        set_thread_priority(+1)
        leave_loop_cpu()
        period = max(self.config.safety.watchdog_timeout_s / 4.0, 5e-4)
        while not self._wd_stop.wait(period):
            if not self._running or not self.armed or self.trip_reason is not None:
                continue
            stale = now_ns() - self._heartbeat_ns
            if stale > self._wd_timeout_ns:
                self.trip(f"software watchdog: no loop cycle for {stale / 1e6:.1f} ms > "
                          f"watchdog_timeout_s = {self.config.safety.watchdog_timeout_s} s")

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        """Safe state at once; the run ends at the next sample (a second signal: now).

        Not raising on the first signal lets the current sample finish, so the log
        gets the next sample's row with the valves in the safe state.
        """
        name = signal.Signals(signum).name
        reason = f"{name} received"
        again = self._pending_signal is not None
        self.trip(reason)
        self._pending_signal = reason
        if again:
            raise SafetyTrip(f"{reason} (again)", self.k)

    # -- figures and shutdown ------------------------------------------------------
    def timing(self) -> dict[str, object]:
        """Lateness and compute-time percentiles (us), missed deadlines and overruns."""
        n = self.n_timed
        lat = self._lat[1:n]
        comp = self._comp[:n]
        cycles = max(n - 1, 0)
        out: dict[str, object] = {
            "cycles": cycles,
            "lateness_us": percentiles_us(lat),
            "compute_us": percentiles_us(comp),
            "missed_deadlines": int(self.missed),
            "missed_fraction": (self.missed / cycles) if cycles else 0.0,
            "overrun_cycles": int(self.overruns),
            "hardware_clock": bool(self.daq.hardware_clock),
        }
        if self.tuning is not None:
            out["tuning"] = self.tuning.as_dict()
        return out

    def lateness_ns(self) -> np.ndarray:
        """Per-cycle lateness (ns) of the samples taken so far (NaN where unknown)."""
        return self._lat[1:self.n_timed].copy()

    def overrun_flags(self) -> np.ndarray:
        """Per cycle (as :meth:`lateness_ns`): 1 where a deadline was missed."""
        return self._over[1:self.n_timed].copy()

    def _stop_threads_and_signals(self) -> None:
        self._wd_stop.set()
        if self._wd_thread is not None and self._wd_thread is not threading.current_thread():
            self._wd_thread.join(timeout=1.0)
        self._wd_thread = None
        for sig, old in self._old_handlers.items():
            try:
                signal.signal(sig, old)
            except (ValueError, TypeError):
                pass
        self._old_handlers.clear()

    def close(self) -> None:
        """Safe state, log the last sample, stop the DAQ, restore the process (idempotent)."""
        if self._closed:
            return
        self.armed = False
        try:
            self._write(self.safe_command)
        except RigError as exc:
            self.warnings.append(f"close: writing the safe state failed: {exc}")
        self._running = False
        self._stop_threads_and_signals()
        try:
            if self.log is not None:
                self._log_row(None, 0)
                self.log.close()
        finally:
            try:
                self.daq.close()
            finally:
                if self.tuning is not None:
                    restore_tuning(self.tuning)
                self._closed = True
                atexit.unregister(self._atexit)

    def _atexit(self) -> None:
        if not self._closed:
            try:
                self.trip("process exit without close()")
                self.close()
            except Exception:  # noqa: BLE001 - last resort at interpreter exit
                pass
