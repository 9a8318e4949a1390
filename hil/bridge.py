"""The bridge: a rig (NI card or virtual) presented as a :class:`controller.plant.Plant`.

:class:`RigPlant` only wires the parts, each of which does one job:

* :mod:`hil.scaling`: raw counts and volts <-> SI (:class:`hil.scaling.Scaling`);
* :mod:`hil.safety`: the pure safety logic (:class:`hil.safety.SafetyMonitor`: sensor
  faults, encoder jumps, soft stroke limits, arming; :class:`hil.safety.OverrunPolicy`);
* :mod:`hil.clock`: the sample clock, software-paced (absolute deadlines on a time
  source) or self-paced (the DAQ's read waits for the card's clock), and the
  injectable time source (real, or :class:`hil.clock.ManualTime` in tests);
* :mod:`hil.timing`: lateness, compute time and missed-deadline statistics;
* :mod:`hil.log`: the streamed ``timeseries.csv`` (:class:`hil.log.LogRow`);
* :mod:`hil.watchdog` and :mod:`hil.signals`: the software watchdog thread, SIGINT,
  SIGTERM, SIGHUP and a closed standard output;
* :mod:`hil.rt`: the Linux real-time tuning of the process,

so :func:`controller.experiment.run_closed_loop` runs on the rig unchanged.

One sample, inside :meth:`RigPlant.step`:

1. the controller's command for sample k arrives (its compute time is measured);
2. unless armed and not tripped, it is replaced by the safe state; the lines are
   written, the card's watchdog and the software watchdog are kicked;
3. the row of sample k is logged;
4. the sample clock of k+1 (hardware: blocking HWTSP read; virtual: the plant
   advances one period, then sleep-and-spin to the absolute deadline);
5. the raw sample is read and converted; the safety checks run on it; a fault
   writes the safe state at once (within the same sample) and raises
   :class:`SafetyTrip`.

Safety (docs/hil.md): the safe state (``valves.safe_state``; default all valves
de-energized = closed) is entered on any exception leaving a ``with RigPlant``
block or reaching :meth:`RigPlant.close`, on SIGINT, SIGTERM, SIGHUP and a closed
standard output, an overrun beyond the
limits, a sensor fault (encoder jump faster than ``max_speed_m_per_s``, a sensor
reading outside its fault band: disconnected or beyond range), a soft stroke limit,
and when the software watchdog sees no cycle for ``watchdog_timeout_s``. Valves
open only after :meth:`RigPlant.arm`.
"""

from __future__ import annotations

import atexit
import math
import threading
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType

import numpy as np

from controller.modes import PAPER_THREE_MODES, ModeSet
from controller.plant import Measurement, PlantClosedError, PlantError, check_command
from controller.references import Reference
from plant_fmu.params import InitialState

from .clock import SampleClock, Tick, TimeSource, clock_for
from .config import RigConfig
from .daq import Daq, RawSample, RigError, check_daq
from .log import NO_COMMAND, LogRow, SampleLog
from .rt import TuningReport, apply_tuning, restore_tuning
from .safety import OverrunPolicy, SafetyMonitor
from .scaling import Scaling
from .signals import SignalTrap
from .timing import TimingStats
from .watchdog import SoftwareWatchdog


class SafetyTrip(PlantError):  # noqa: N818 - a state, not a bug: 'trip' reads right
    """The safety logic put the valves in the safe state (``reason`` says why;
    ``signum``: the stop signal received during the run, if any, see
    :mod:`hil.signals`)."""

    def __init__(self, reason: str, sample: int, signum: int | None = None) -> None:
        super().__init__(f"safe state at sample {sample}: {reason}")
        self.reason = reason
        self.sample = sample
        self.signum = signum


class ArmingError(PlantError):
    """:meth:`RigPlant.arm` refused (the message lists the failed checks)."""


class RigPlant:
    """A rig behind the Plant protocol: wires the scaling, the sample clock, the safety
    logic, the timing statistics, the log, the watchdog and the signal handlers.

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
        Handle SIGINT, SIGTERM, SIGHUP and a closed standard output (safe state, then
        :class:`SafetyTrip`) while running.
    realtime : bool, optional
        Override ``config.loop.realtime``.
    capacity : int
        Samples of timing statistics preallocated (grows if exceeded).
    arm_after_reset : bool
        Arm at the end of every :meth:`reset` (after its checks), for experiment code
        that resets the plant itself (:func:`controller.experiment.run_closed_loop`).
        Setting it is the explicit arming step; by default nothing arms.
    time_source : TimeSource, optional
        The loop's clock (:data:`hil.clock.REAL_TIME` by default;
        :class:`hil.clock.ManualTime` for deterministic tests: give the virtual rig
        the same one).
    sample_clock : SampleClock, optional
        How the loop waits for the next sample (by default
        :func:`hil.clock.clock_for` the DAQ, on ``time_source``).
    """

    def __init__(self, daq: Daq, config: RigConfig | None = None,
                 reference: Reference | None = None, mode_set: ModeSet = PAPER_THREE_MODES,
                 log_path: str | Path | None = None, install_signals: bool = True,
                 realtime: bool | None = None, capacity: int = 65536,
                 arm_after_reset: bool = False, *, time_source: TimeSource | None = None,
                 sample_clock: SampleClock | None = None) -> None:
        check_daq(daq)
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
        # the parts
        self.clock = (sample_clock if sample_clock is not None else
                      clock_for(daq, self.ts, self.config.loop.spin_s, time_source))
        self.time = self.clock.time
        self._now_ns = self.time.now_ns  # bound once: called twice per sample
        self.scaling = Scaling(self.config)
        fc = daq.pressure_filter_hz
        self._filter_hz = math.nan if fc is None else float(fc)  # the log's (NaN: unknown)
        self.monitor = SafetyMonitor(self.config, self.ts)
        self.overrun_policy = OverrunPolicy(self.config, int(round(self.ts * 1e9)))
        self.stats = TimingStats(capacity)
        self.watchdog = SoftwareWatchdog(self.config.safety.watchdog_timeout_s, self.trip,
                                         self._watching, self.time)
        self.signals = SignalTrap(self._on_signal)
        self.log: SampleLog | None = None
        self.tuning: TuningReport | None = None
        # the run's state
        self.armed = False
        self.trip_reason: str | None = None
        self.trip_sample: int | None = None
        self.warnings: list[str] = []
        self.k = 0
        self.applied: tuple[bool, bool, bool, bool] = self.safe_command
        self._meas: Measurement | None = None
        self._raw: RawSample | None = None
        self._tick: Tick | None = None  # how the current sample was taken (None: reset)
        self._t_sample_ns = 0
        self._k_log0 = 0  # log index of this run's sample 0 (a log spans every reset)
        self._last_log_k = -1
        self._running = False
        self._closed = False
        self._lock = threading.RLock()  # re-entered by a signal handler
        atexit.register(self._atexit)

    # -- figures kept for callers -----------------------------------------------
    @property
    def missed(self) -> int:
        """Deadlines missed in this run."""
        return self.stats.missed

    @property
    def overruns(self) -> int:
        """Cycles of this run that missed at least one deadline."""
        return self.stats.overruns

    # -- context manager --------------------------------------------------------
    def __enter__(self) -> RigPlant:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc is not None and self.trip_reason is None:
            # an OSError as one line (no raw "[Errno 28]" prefix)
            text = (f"{exc.strerror} ({exc.filename})" if isinstance(exc, OSError)
                    and exc.strerror and exc.filename else
                    exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc))
            self.trip(f"exception: {type(exc).__name__}: {text}")
        self.close()

    # -- conversion and checks (the parts, with the rig's state) ------------------
    def to_measurement(self, raw: RawSample, k: int) -> Measurement:
        """SI measurement of a raw sample: position (m) and pressures (Pa absolute)."""
        return self.scaling.to_measurement(raw, k * self.ts)

    # -- arming and the safe state ----------------------------------------------
    def arm(self) -> None:
        """Allow the valves to open; refuses unless the last sample passes every check.

        Raises
        ------
        ArmingError
            Not running (call :meth:`reset` first), tripped, a sensor out of range,
            the piston outside the soft stroke limits or the supply too low.
        """
        if not self._running or self._meas is None or self._raw is None:
            raise ArmingError("RigPlant.arm: call reset() first (the rig is not running)")
        problems: list[str] = []
        if self.signals.pending is not None:
            problems.append(f"stop requested ({self.signals.pending})")
        if self.trip_reason is not None:
            problems.append(f"tripped ({self.trip_reason}); call reset() to clear")
        problems += self.monitor.arming_problems(self._raw, self._meas)
        if problems:
            raise ArmingError("RigPlant.arm refused: " + "; ".join(problems))
        self.armed = True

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

    def _watching(self) -> bool:
        return self._running and self.armed and self.trip_reason is None

    def _on_signal(self, reason: str, again: bool) -> None:
        self.trip(reason)
        if again:
            raise SafetyTrip(f"{reason} (again)", self.k, self.signals.signum)

    # -- run lifecycle --------------------------------------------------------------
    def _start(self) -> None:
        if self.realtime:
            lc = self.config.loop
            self.tuning = apply_tuning(lc.priority, lc.mlock, lc.disable_gc, lc.cpu,
                                       lc.idle_poll)
            self.warnings.extend(self.tuning.notes)
        self.daq.start()
        self.warnings.extend(self.daq.notes)
        if self.log_path is not None and self.log is None:
            self.log = SampleLog(self.log_path, self.config.log.flush_interval_s)
        if self.install_signals:
            self.signals.install()
        self._running = True
        self.watchdog.start()

    def reset(self, initial: InitialState | None = None) -> Measurement:
        """Start (or restart) the run at t = 0, disarmed, and return the first sample.

        The virtual rig moves its plant to ``initial``; a real rig cannot, so its
        position is only compared with ``initial.y0`` (a warning beyond
        ``safety.reset_tolerance_m``). A second ``reset`` keeps the log open: the
        previous run's last sample is logged first, and the log's ``k`` goes on
        counting (the new run's sample 0 is the row after it), while ``t``, the
        measurement's time, restarts at 0.
        """
        if self._closed:
            raise PlantClosedError("RigPlant is closed")
        self.armed = False
        if self._running:
            self._write(self.safe_command)
            self._log_row(None, 0)  # the previous run's last sample
            self._k_log0 = self._last_log_k + 1
        self.trip_reason = None
        self.trip_sample = None
        self.overrun_policy.reset()
        if not self._running:
            self._start()
        self._write(self.safe_command)
        moved = self.daq.reset_plant(initial)
        self.k = 0
        # timing figures are per run (a pending SIGINT/SIGTERM is not cleared: a stop
        # request outlives a reset)
        self.stats.reset()
        raw, t = self.clock.first(self.daq)
        self._t_sample_ns = t
        self.watchdog.kick(t)
        self._tick = None
        meas = self.to_measurement(raw, 0)
        self._raw, self._meas = raw, meas
        if (initial is not None and not moved
                and abs(meas.y - initial.y0) > self.config.safety.reset_tolerance_m):
            self.warnings.append(f"reset: the piston is at y = {meas.y:.4f} m, not at "
                                 f"initial.y0 = {initial.y0:.4f} m (a real rig cannot be "
                                 "moved by reset)")
        fault = self.monitor.check(raw, meas, None, self.armed)
        if fault:
            self.trip(fault)
            self._log_row(None, 0)
            raise SafetyTrip(fault, 0, self.signals.signum)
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
        t_enter = self._now_ns()
        if self._closed:
            raise PlantClosedError("RigPlant is closed")
        if not self._running or self._meas is None:
            raise PlantError("RigPlant: call reset() before step()")
        cmd = check_command(command, "RigPlant")
        compute = t_enter - self._t_sample_ns
        if self.trip_reason is not None:
            raise SafetyTrip(self.trip_reason, self.trip_sample or self.k,
                             self.signals.signum)
        self.watchdog.kick(t_enter)
        self._write(cmd)  # the safe state unless armed and untripped
        self.daq.kick()
        self._log_row(cmd, compute)
        tick = self._tick
        if tick is None:  # sample 0: no deadline
            self.stats.record(compute, 0.0, False)
        else:
            self.stats.record(compute, tick.lateness_ns, tick.overrun)
        # -- wait for the next sample clock
        prev = self._raw
        raw, tick = self.clock.next(self.daq, self.k)
        k = tick.k
        self._t_sample_ns = tick.t_ns
        self.watchdog.kick(tick.t_ns)
        self.k = k
        self._tick = tick
        meas = self.to_measurement(raw, k)
        self._raw, self._meas = raw, meas
        # -- safety
        reason = self.trip_reason
        if reason is None and self.signals.pending is not None:
            reason = self.signals.pending
        if reason is None:
            reason = self.monitor.check(raw, meas, prev, self.armed, 1 + tick.skipped)
        if reason is None:
            if tick.overrun:
                self.stats.count_overrun(tick.skipped)
            reason = self.overrun_policy.check(k, tick.overrun, tick.skipped, tick.lateness_ns)
        if reason is not None:
            self.trip(reason)
            self._log_row(None, 0)
            raise SafetyTrip(self.trip_reason or reason, k, self.signals.signum)
        return meas

    def _log_row(self, cmd: tuple[bool, bool, bool, bool] | None, compute_ns: int) -> None:
        if self.log is None or self._meas is None or self._raw is None:
            return
        k_log = self._k_log0 + self.k
        if k_log <= self._last_log_k:
            return  # this sample's row is already in the log (a trip, then close)
        self._last_log_k = k_log
        m, raw = self._meas, self._raw
        ts = self.daq.true_state
        if ts is not None:
            y_true, ydot_true = ts[0], ts[1]
        else:
            y_true, ydot_true = m.y, math.nan
        y_ref = self.reference.at(m.t) if self.reference is not None else math.nan
        tick = self._tick
        lat: float  # ns, NaN where the clock gives none
        if tick is None:  # sample 0 of a run
            lat, overrun, skipped = 0, False, 0
        else:
            lat = int(tick.lateness_ns) if tick.lateness_ns == tick.lateness_ns else math.nan
            overrun, skipped = tick.overrun, tick.skipped
        a = self.applied
        c = NO_COMMAND if cmd is None else cmd  # bools: 0/1 in the log
        v = raw.volts
        self.log.append(LogRow(
            t=m.t, y_ref=y_ref, y=m.y, y_true=y_true, ydot_true=ydot_true, pa=m.pa, pb=m.pb,
            mode=self.mode_set.mode_of(a), v1=a[0], v2=a[1], v3=a[2], v4=a[3],
            sensor_filter_hz=self._filter_hz, k=k_log, t_mono_ns=self._t_sample_ns,
            p_supply=m.p_supply, counts=raw.counts,
            volts_pa=v[0], volts_pb=v[1], volts_supply=v[2],
            cmd1=c[0], cmd2=c[1], cmd3=c[2], cmd4=c[3], armed=self.armed,
            fault=self.trip_reason or "",
            lateness_us=lat / 1e3, compute_us=compute_ns / 1e3, overrun=overrun,
            skipped=skipped))

    # -- figures and shutdown ------------------------------------------------------
    def timing(self) -> dict[str, object]:
        """Lateness and compute-time percentiles (us), missed deadlines and overruns."""
        out = self.stats.summary()
        out["hardware_clock"] = bool(self.daq.hardware_clock)
        if self.tuning is not None:
            out["tuning"] = self.tuning.as_dict()
        return out

    def lateness_ns(self) -> np.ndarray:
        """Per-cycle lateness (ns) of the samples taken so far (NaN where unknown)."""
        return self.stats.lateness_ns()

    def overrun_flags(self) -> np.ndarray:
        """Per cycle (as :meth:`lateness_ns`): 1 where a deadline was missed."""
        return self.stats.overrun_flags()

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
        self.watchdog.stop()
        self.signals.restore()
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
