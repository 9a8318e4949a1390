"""The NI DAQ backend (nidaqmx 1.7.0) for the testbed's PCIe-6365.

Tasks (names ``hil_ai``, ``hil_ci``, ``hil_do``, ``hil_wd``):

* ``hil_ai``: the three pressure inputs as voltage channels (``add_ai_voltage_chan``,
  volts; the scaling to Pa is ours, so raw volts are logged), sample clock at
  ``rate_hz`` from the card's onboard timebase in **hardware-timed single-point**
  mode (``AcquisitionType.HW_TIMED_SINGLE_POINT``). It is the master clock.
* ``hil_ci``: the encoder as a linear encoder channel (``add_ci_lin_encoder_chan``,
  X4, metres, ``dist_per_pulse`` and ``initial_pos`` from the config), clocked by
  ``/<dev>/ai/SampleClock`` in HWTSP mode, so position and pressures are sampled on
  the same edge.
* ``hil_do``: the four valve lines as one channel (``add_do_chan``,
  ``CHAN_FOR_ALL_LINES``), on-demand by default (a write reaches the valves
  immediately; ``valves.do_timing = "hw_timed"`` latches it on the next AI sample
  clock instead).
* ``hil_wd``: the card's watchdog (``nidaqmx.system.WatchdogTask``), expiration
  states = the safe levels of the four lines, reset every cycle.

The sample index comes from ``in_stream.total_samp_per_chan_acquired`` (exact count
of missed clocks), with a time-based estimate as fallback.

Pacing: nidaqmx 1.7.0's ``Task`` has **no** ``wait_for_next_sample_clock`` (the C
function ``DAQmxWaitForNextSampleClock`` is not wrapped; checked in the installed
package). In HWTSP mode a read blocks until the sample of the next clock edge
arrives, so the blocking AI read paces the loop. A read that completes after the
following edge is reported by the driver as error -209800
(``READ_NOT_COMPLETE_BEFORE_SAMP_CLK``); we count it as a late sample instead of
aborting (the bridge's overrun policy then decides).

None of this has run against a real card (NI-DAQmx cannot be installed here): the
calls are checked against a test double that binds every call to the installed
nidaqmx's own signatures (tests/test_hil_nidaq.py).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

from .config import RigConfig
from .daq import DaqBase, RawSample, RigError

LATE_CODES = (-209800, -209801, -209802, -209803)


@dataclass
class NidaqApi:
    """The parts of nidaqmx this backend uses (a test double can stand in)."""

    Task: Any
    WatchdogTask: Any
    DOExpirationState: Any
    constants: ModuleType | Any
    stream_readers: ModuleType | Any
    stream_writers: ModuleType | Any
    errors: ModuleType | Any


def real_api() -> NidaqApi:
    """The installed nidaqmx package (raises :class:`RigError` if it is missing)."""
    try:
        import nidaqmx
        import nidaqmx.constants
        import nidaqmx.errors
        import nidaqmx.stream_readers
        import nidaqmx.stream_writers
        import nidaqmx.system
        import nidaqmx.types
    except ImportError as exc:
        raise RigError(f"the nidaq rig needs the nidaqmx package (pip install "
                       f"'pneumatic-servo[hil]'): {exc}") from None
    return NidaqApi(nidaqmx.Task, nidaqmx.system.WatchdogTask, nidaqmx.types.DOExpirationState,
                    nidaqmx.constants, nidaqmx.stream_readers, nidaqmx.stream_writers,
                    nidaqmx.errors)


class NidaqDaq(DaqBase):
    """:class:`hil.daq.Daq` on an NI X Series card through nidaqmx.

    Parameters
    ----------
    config : RigConfig
        Channel map, scaling, timing and watchdog settings.
    api : NidaqApi, optional
        nidaqmx (default) or a test double.
    """

    hardware_clock = True
    self_paced = True  # the blocking HWTSP read waits for the card's sample clock

    def __init__(self, config: RigConfig | None = None, api: NidaqApi | None = None) -> None:
        super().__init__()
        self.config = config if config is not None else RigConfig()
        self.api = api if api is not None else real_api()
        self.ts = self.config.device.ts
        self.tasks: dict[str, Any] = {}
        self.watchdog: Any = None
        self.watchdog_active = False
        self.late_reads = 0
        self._last_y = self.config.encoder.initial_position_m  # m, the counter at start
        self._ai_buf = np.zeros(3)
        self._do_buf = np.zeros(4, dtype=bool)
        self._do_lock = threading.Lock()  # the bridge's watchdog thread writes too
        v = self.config.valves
        self._safe_levels = v.line_levels(v.safe_command)
        self.started = False
        self.closed = False

    # -- setup ------------------------------------------------------------------
    def _task(self, name: str) -> Any:
        errors = self.api.errors
        try:
            task = self.api.Task(name)
        except errors.DaqNotFoundError as exc:
            raise RigError(f"nidaq rig: NI-DAQmx driver not found ({exc}); use --rig virtual "
                           "on a machine without the card") from None
        except errors.Error as exc:
            raise RigError(f"nidaq rig: creating task {name!r} failed: {exc}") from None
        self.tasks[name] = task
        return task

    def _configure(self) -> None:
        c = self.api.constants
        cfg = self.config
        dev = cfg.device
        rate = dev.rate_hz
        hwtsp = c.AcquisitionType.HW_TIMED_SINGLE_POINT
        clock = f"/{dev.name}/ai/SampleClock"

        do = self._task("hil_do")
        do.do_channels.add_do_chan(",".join(cfg.valves.lines), name_to_assign_to_lines="valves",
                                   line_grouping=c.LineGrouping.CHAN_FOR_ALL_LINES)
        if cfg.valves.do_timing == "hw_timed":
            do.timing.cfg_samp_clk_timing(rate, source=clock, active_edge=c.Edge.RISING,
                                          sample_mode=hwtsp)
        self._do_writer = self.api.stream_writers.DigitalSingleChannelWriter(do.out_stream)

        ci = self._task("hil_ci")
        enc = cfg.encoder
        ci.ci_channels.add_ci_lin_encoder_chan(
            enc.counter, name_to_assign_to_channel="y",
            decoding_type=getattr(c.EncoderType, f"X_{enc.decoding[1]}"),
            zidx_enable=False, units=c.LengthUnits.METERS,
            dist_per_pulse=enc.dist_per_pulse_m, initial_pos=enc.initial_position_m)
        ci.timing.cfg_samp_clk_timing(rate, source=clock, active_edge=c.Edge.RISING,
                                      sample_mode=hwtsp)
        self._ci_reader = self.api.stream_readers.CounterReader(ci.in_stream)

        ai = self._task("hil_ai")
        term = c.TerminalConfiguration[dev.ai_terminal]
        for name, s in zip(("pa", "pb", "p_supply"), cfg.sensors.all(), strict=True):
            ai.ai_channels.add_ai_voltage_chan(s.channel, name_to_assign_to_channel=name,
                                               terminal_config=term, min_val=dev.ai_min_v,
                                               max_val=dev.ai_max_v,
                                               units=c.VoltageUnits.VOLTS)
        ai.timing.cfg_samp_clk_timing(rate, source="", active_edge=c.Edge.RISING,
                                      sample_mode=hwtsp)
        self._ai_stream = ai.in_stream
        self._ai_reader = self.api.stream_readers.AnalogMultiChannelReader(self._ai_stream)

    def _configure_watchdog(self) -> None:
        s = self.config.safety
        if not s.device_watchdog:
            self.notes.append("card watchdog disabled in the config")
            return
        c = self.api.constants
        level = {True: c.Level.HIGH, False: c.Level.LOW}
        errors = self.api.errors
        try:
            wd = self.api.WatchdogTask(self.config.device.name, task_name="hil_wd",
                                       timeout=s.watchdog_timeout_s)
            self.watchdog = wd
            wd.cfg_watchdog_do_expir_states([
                self.api.DOExpirationState(physical_channel=line,
                                           expiration_state=level[lv])
                for line, lv in zip(self.config.valves.lines, self._safe_levels, strict=True)])
        except errors.Error as exc:
            msg = f"card DO watchdog not available: {exc}"
            if s.device_watchdog_required:
                raise RigError(f"nidaq rig: {msg} (safety.device_watchdog_required = true)") \
                    from None
            self.notes.append(msg + "; relying on the software watchdog")
            if self.watchdog is not None:
                try:
                    self.watchdog.close()
                except errors.Error:
                    pass
                self.watchdog = None

    def start(self) -> None:
        """Create and start the tasks; the outputs are written to the safe levels first."""
        if self.closed:
            raise RigError("nidaq rig is closed")
        errors = self.api.errors
        try:
            self._configure()
            self._configure_watchdog()
            do = self.tasks["hil_do"]
            if self.config.valves.do_timing == "on_demand":
                do.start()
                self.write(self._safe_levels)
            if self.watchdog is not None:
                self.watchdog.start()
                self.watchdog_active = True
            self.tasks["hil_ci"].start()
            if self.config.valves.do_timing == "hw_timed":
                self.write(self._safe_levels)  # preloads the first sample
                do.start()
            self.tasks["hil_ai"].start()  # the master clock starts last
        except errors.Error as exc:
            self.close()
            raise RigError(f"nidaq rig: configuring the card failed: {exc}") from None
        except RigError:
            self.close()
            raise
        self.started = True

    # -- loop ---------------------------------------------------------------------
    def read(self) -> RawSample:
        """Block until the next sample clock; read the pressures and the encoder."""
        errors = self.api.errors
        timeout = self.config.device.read_timeout_s
        late = False
        try:
            self._ai_reader.read_one_sample(self._ai_buf, timeout=timeout)
        except errors.DaqError as exc:
            if exc.error_code not in LATE_CODES:
                chans = ", ".join(s.channel for s in self.config.sensors.all())
                raise RigError(f"nidaq rig: reading the pressures ({chans}) failed: {exc}") \
                    from None
            late = True
        try:
            y = self._ci_reader.read_one_sample_double(timeout=timeout)
        except errors.DaqError as exc:
            if exc.error_code not in LATE_CODES:
                raise RigError(f"nidaq rig: reading the encoder "
                               f"({self.config.encoder.counter}) failed: {exc}") from None
            # late like the analog read: keep the last position and let the bridge's
            # overrun logic decide (a NaN here would end the run as a rig error)
            late = True
            y = self._last_y
        if late:
            self.late_reads += 1  # one late cycle, whichever reads reported it
        try:
            # sample clocks since start: exact skip count (HWTSP support unverified)
            index = int(self._ai_stream.total_samp_per_chan_acquired) - 1
        except (errors.Error, TypeError, ValueError):
            index = -1
        enc = self.config.encoder
        if not math.isfinite(y):
            raise RigError(f"nidaq rig: encoder ({enc.counter}) returned {y!r}")
        self._last_y = y
        # the counter's own scale is unsigned (dist_per_pulse > 0): its count direction
        # is the hardware's; ``direction`` maps it to +y in the conversion
        counts = int(math.floor((y - enc.initial_position_m) / enc.resolution_m + 0.5))
        b = self._ai_buf
        return RawSample(counts, (float(b[0]), float(b[1]), float(b[2])), late, index)

    def write(self, levels: tuple[bool, bool, bool, bool]) -> None:
        """Write the four line levels (on-demand: effective immediately)."""
        if self.closed or "hil_do" not in self.tasks:
            return
        try:
            with self._do_lock:
                b = self._do_buf
                b[0], b[1], b[2], b[3] = levels[0], levels[1], levels[2], levels[3]
                self._do_writer.write_one_sample_multi_line(
                    b, timeout=self.config.device.read_timeout_s)
        except self.api.errors.Error as exc:
            raise RigError(f"nidaq rig: writing the valve lines "
                           f"({','.join(self.config.valves.lines)}) failed: {exc}") from None

    def kick(self) -> None:
        """Reset the card's watchdog timer."""
        if self.watchdog_active:
            self.watchdog.reset_timer()

    def _noting(self, what: str, call: Callable[[], object]) -> None:
        """``call()``; a driver error becomes a note ``what: error`` (shutdown goes on)."""
        try:
            call()
        except self.api.errors.Error as exc:
            self.notes.append(f"{what}: {exc}")

    def stop(self) -> None:
        """Safe levels on the lines, then stop every task (errors are collected, not raised)."""
        try:
            self.write(self._safe_levels)
        except RigError as exc:
            self.notes.append(f"stop: {exc}")
        for name in ("hil_ai", "hil_ci"):
            t = self.tasks.get(name)
            if t is not None:
                self._noting(f"stop {name}", t.stop)
        if self.watchdog_active:
            self._noting("stop hil_wd", self.watchdog.stop)
            self.watchdog_active = False
        self.started = False

    def close(self) -> None:
        """Stop and clear every task (idempotent)."""
        if self.closed:
            return
        if self.tasks:
            self.stop()
        for name, t in list(self.tasks.items()):
            self._noting(f"close {name}", t.close)
        self.tasks.clear()
        if self.watchdog is not None:
            self._noting("close hil_wd", self.watchdog.close)
            self.watchdog = None
        self.closed = True
