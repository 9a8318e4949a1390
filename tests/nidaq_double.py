"""A test double of the nidaqmx API, checking every call the NI backend makes.

NI-DAQmx (the C driver) cannot be installed on the project's machines, so
:class:`hil.nidaq.NidaqDaq` is tested against this double. It is strict:

* every method call is bound to the signature of the **installed nidaqmx 1.7.0**
  method of the same name (``inspect.signature(...).bind``), so a misspelt or
  invented keyword fails as it would on the real package;
* enumerated arguments must be members of nidaqmx's own enums (``nidaqmx.constants``
  is the real module), and the errors raised are nidaqmx's own classes;
* it keeps the driver's state rules that matter here: channels and timing only
  before ``start``, a counter task needs an external sample clock, hardware-timed
  single point reads only on a started task with HWTSP timing, one sample per
  read, the watchdog's expiration states before its start;
* it simulates the card: a sample clock (each AI read is the next clock; a
  ``late`` gap can be injected), an encoder position and three input voltages
  supplied by a ``world`` callback that sees the digital line levels, the DO lines
  and the watchdog, which forces the expiration states when not reset for its
  timeout (counted in sample clocks).

Every call is appended to :attr:`FakeCard.calls` as ``(object, method, bound
arguments)`` so tests can assert on channels, units, timing and the watchdog.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

import nidaqmx.constants as C  # noqa: N812
import nidaqmx.errors as E  # noqa: N812
import nidaqmx.stream_readers as SR  # noqa: N812
import nidaqmx.stream_writers as SW  # noqa: N812
import nidaqmx.system.watchdog as W  # noqa: N812
import nidaqmx.task as T  # noqa: N812
import nidaqmx.task.collections as TC  # noqa: N812
import nidaqmx.types as TY  # noqa: N812
import numpy as np

from hil.nidaq import NidaqApi

World = Callable[[int, tuple[bool, bool, bool, bool]], tuple[float, tuple[float, float, float]]]


def _bind(real: Any, *args: Any, **kwargs: Any) -> dict[str, Any]:
    """Bind a call to the real function's signature (raises TypeError like Python)."""
    sig = inspect.signature(real)
    bound = sig.bind(None, *args, **kwargs)
    bound.apply_defaults()
    out = dict(bound.arguments)
    out.pop(next(iter(sig.parameters)))  # self
    return out


def _enum(value: Any, cls: type, name: str) -> None:
    if not isinstance(value, cls):
        raise TypeError(f"{name} = {value!r}: expected a nidaqmx.constants.{cls.__name__}")


class FakeCard:
    """The simulated device and the record of calls.

    Parameters
    ----------
    device : str
        Device name (``Dev1``).
    world : callable, optional
        ``world(sample_index, do_levels) -> (position_m, (v0, v1, v2))``; default: a
        piston at rest at 0.2 m, chambers at atmosphere, supply at 0.6 MPa (P51 volts).
    watchdog_supported : bool
        False: creating the watchdog task raises a DaqError (as on devices without it).
    """

    def __init__(self, device: str = "Dev1", world: World | None = None,
                 watchdog_supported: bool = True) -> None:
        self.device = device
        self.world = world if world is not None else self._rest
        self.watchdog_supported = watchdog_supported
        self.calls: list[tuple[str, str, dict[str, Any]]] = []
        self.tasks: dict[str, FakeTask] = {}
        self.sample = -1
        self.lines: dict[str, bool] = {}
        self.line_writes: list[tuple[int, dict[str, bool]]] = []
        self.watchdog: FakeWatchdogTask | None = None
        self.pending_late = 0
        self.last_clock_late = False
        self.expired = False
        self._position = 0.0
        self._volts: tuple[float, ...] = (0.0, 0.0, 0.0)

    @staticmethod
    def _rest(k: int, levels: tuple[bool, bool, bool, bool]) -> tuple[float, tuple[float, ...]]:
        return 0.2, (0.5, 0.5, 0.5 + 5.0e5 / (100 * 6894.757293168361) * 4.0)

    def record(self, obj: str, method: str, args: dict[str, Any]) -> None:
        self.calls.append((obj, method, args))

    def find(self, method: str) -> list[tuple[str, dict[str, Any]]]:
        """Every recorded call of ``method`` as ``(object, arguments)``."""
        return [(o, a) for o, m, a in self.calls if m == method]

    def do_levels(self, lines: list[str]) -> tuple[bool, bool, bool, bool]:
        lv = [self.lines.get(ln, False) for ln in lines]
        return (lv[0], lv[1], lv[2], lv[3])

    def clock(self) -> int:
        """One sample clock edge: the watchdog counts, the world is sampled.

        Returns the number of edges missed before this one (0 when on time)."""
        self.sample += 1 + self.pending_late
        late = self.pending_late
        self.pending_late = 0
        self.last_clock_late = late > 0
        wd = self.watchdog
        if wd is not None and wd.running:
            wd.since_reset += 1 + late
            ai = self.tasks.get("hil_ai")
            rate = (ai.timing_cfg or {}).get("rate", 1000.0) if ai is not None else 1000.0
            if wd.timeout > 0 and wd.since_reset / rate > wd.timeout:
                self.expired = True
                for ch, level in wd.expiration.items():
                    self.lines[ch] = level == C.Level.HIGH
        do_task = next((t for t in self.tasks.values() if t.do_lines), None)
        levels = self.do_levels(do_task.do_lines) if do_task else (False,) * 4
        pos, volts = self.world(self.sample, levels)
        self._position = pos
        self._volts = tuple(volts)
        return late

    def api(self) -> NidaqApi:
        """A :class:`hil.nidaq.NidaqApi` bound to this card."""
        card = self

        def task(new_task_name: str = "", *args: Any, **kwargs: Any) -> FakeTask:
            _bind(T.Task.__init__, new_task_name, *args, **kwargs)
            return FakeTask(card, new_task_name)

        def watchdog(device_name: str, task_name: str = "", timeout: float = 10,
                     grpc_options: Any = None) -> FakeWatchdogTask:
            args = _bind(W.WatchdogTask.__init__, device_name, task_name, timeout, grpc_options)
            card.record("WatchdogTask", "__init__", args)
            if not card.watchdog_supported:
                raise E.DaqError("Specified property is not supported by the device or is "
                                 "not applicable to the task.", -200452)
            if device_name != card.device:
                raise E.DaqError(f"Device identifier is invalid: {device_name}", -200220)
            wd = FakeWatchdogTask(card, task_name, timeout)
            card.watchdog = wd
            return wd

        class _Readers:
            AnalogMultiChannelReader = staticmethod(lambda s: FakeAnalogReader(card, s))
            CounterReader = staticmethod(lambda s: FakeCounterReader(card, s))

        class _Writers:
            DigitalSingleChannelWriter = staticmethod(lambda s: FakeDigitalWriter(card, s))

        return NidaqApi(task, watchdog, TY.DOExpirationState, C, _Readers, _Writers, E)


class _Collection:
    """Base of the fake channel collections."""

    def __init__(self, task: FakeTask, kind: str) -> None:
        self.task = task
        self.kind = kind


class FakeAIChannels(_Collection):
    """``task.ai_channels``: voltage channels only."""

    def add_ai_voltage_chan(self, *args: Any, **kwargs: Any) -> None:
        a = _bind(TC.AIChannelCollection.add_ai_voltage_chan, *args, **kwargs)
        _enum(a["terminal_config"], C.TerminalConfiguration, "terminal_config")
        _enum(a["units"], C.VoltageUnits, "units")
        if not a["min_val"] < a["max_val"]:
            raise E.DaqError(f"min_val {a['min_val']} >= max_val {a['max_val']}", -200082)
        self.task.add_channel("ai", a["physical_channel"], a)


class FakeCIChannels(_Collection):
    """``task.ci_channels``: one linear encoder channel per task."""

    def add_ci_lin_encoder_chan(self, *args: Any, **kwargs: Any) -> None:
        a = _bind(TC.CIChannelCollection.add_ci_lin_encoder_chan, *args, **kwargs)
        _enum(a["decoding_type"], C.EncoderType, "decoding_type")
        _enum(a["units"], C.LengthUnits, "units")
        if a["dist_per_pulse"] <= 0:
            raise E.DaqError(f"dist_per_pulse = {a['dist_per_pulse']}", -200077)
        if any(k == "ci" for k, _ in self.task.channels):
            raise E.DaqError("Only one counter input channel per task.", -200147)
        self.task.add_channel("ci", a["counter"], a)


class FakeDOChannels(_Collection):
    """``task.do_channels``: one channel of lines."""

    def add_do_chan(self, *args: Any, **kwargs: Any) -> None:
        a = _bind(TC.DOChannelCollection.add_do_chan, *args, **kwargs)
        _enum(a["line_grouping"], C.LineGrouping, "line_grouping")
        self.task.add_channel("do", a["lines"], a)
        self.task.do_lines = [s.strip() for s in a["lines"].split(",")]


class FakeTiming:
    """``task.timing``: sample clock configuration."""

    def __init__(self, task: FakeTask) -> None:
        self.task = task

    def cfg_samp_clk_timing(self, *args: Any, **kwargs: Any) -> None:
        a = _bind(T.Timing.cfg_samp_clk_timing, *args, **kwargs)
        _enum(a["active_edge"], C.Edge, "active_edge")
        _enum(a["sample_mode"], C.AcquisitionType, "sample_mode")
        self.task.check_not_running("cfg_samp_clk_timing")
        self.task.card.record(self.task.name, "cfg_samp_clk_timing", a)
        self.task.timing_cfg = a


class FakeStream:
    """``task.in_stream`` / ``task.out_stream`` (the sample count only)."""

    def __init__(self, task: FakeTask) -> None:
        self.task = task

    @property
    def total_samp_per_chan_acquired(self) -> int:
        self.task.card.record(self.task.name, "total_samp_per_chan_acquired", {})
        return self.task.card.sample + 1


class FakeTask:
    """One task: channels, timing, start/stop/close, with the driver's state rules."""

    def __init__(self, card: FakeCard, name: str) -> None:
        if name in card.tasks:
            raise E.DaqError(f"Task name {name!r} is already in use", -200088)
        self.card = card
        self.name = name
        self.channels: list[tuple[str, str]] = []
        self.do_lines: list[str] = []
        self.timing_cfg: dict[str, Any] | None = None
        self.running = False
        self.closed = False
        card.tasks[name] = self
        card.record(name, "__init__", {"new_task_name": name})
        self.ai_channels = FakeAIChannels(self, "ai")
        self.ci_channels = FakeCIChannels(self, "ci")
        self.do_channels = FakeDOChannels(self, "do")
        self.timing = FakeTiming(self)
        self.in_stream = FakeStream(self)
        self.out_stream = FakeStream(self)

    def add_channel(self, kind: str, phys: str, args: dict[str, Any]) -> None:
        self.check_not_running(f"add {kind} channel")
        kinds = {k for k, _ in self.channels}
        if kinds and kind not in kinds:
            raise E.DaqError(f"Cannot mix {kind} with {kinds} channels in one task", -200559)
        self.channels.append((kind, phys))
        self.card.record(self.name, f"add_{kind}", args)

    def check_not_running(self, what: str) -> None:
        if self.closed:
            raise E.DaqError(f"{what}: task {self.name!r} was cleared", -200088)
        if self.running:
            raise E.DaqError(f"{what}: not allowed while task {self.name!r} runs", -200994)

    def start(self) -> None:
        _bind(T.Task.start)
        if self.closed:
            raise E.DaqError(f"start: task {self.name!r} was cleared", -200088)
        if not self.channels:
            raise E.DaqError(f"task {self.name!r} has no channels", -200478)
        kinds = {k for k, _ in self.channels}
        if "ci" in kinds:
            src = (self.timing_cfg or {}).get("source", "")
            if not src:
                raise E.DaqError("A counter input task with sample clock timing needs an "
                                 "external sample clock source", -200303)
        self.running = True
        self.card.record(self.name, "start", {})

    def stop(self) -> None:
        _bind(T.Task.stop)
        self.running = False
        self.card.record(self.name, "stop", {})

    def close(self) -> None:
        _bind(T.Task.close)
        self.running = False
        self.closed = True
        self.card.record(self.name, "close", {})
        self.card.tasks.pop(self.name, None)


def _running_hwtsp(task: FakeTask, what: str) -> None:
    if not task.running:
        raise E.DaqReadError(f"{what}: task {task.name!r} is not running", -200833, 0)
    cfg = task.timing_cfg
    if cfg is None or cfg["sample_mode"] is not C.AcquisitionType.HW_TIMED_SINGLE_POINT:
        raise E.DaqReadError(f"{what}: the backend expects hardware-timed single point "
                             f"timing on {task.name!r}", -200473, 0)


def _late_read() -> Exception:
    """The driver's error for a hardware-timed read that missed its sample clock."""
    return E.DaqReadError("DAQmx Read did not complete before the arrival of the next "
                          "sample clock", -209800, 1)


class _StreamUser:
    """A reader or writer on a task's stream; ``REAL`` is the nidaqmx class it mirrors
    (its constructor's signature binds the arguments)."""

    REAL: Any

    def __init__(self, card: FakeCard, stream: FakeStream) -> None:
        _bind(self.REAL.__init__, stream)
        self.card = card
        self.task = stream.task


class FakeAnalogReader(_StreamUser):
    """``AnalogMultiChannelReader``: each read is the next sample clock (master)."""

    REAL = SR.AnalogMultiChannelReader

    def read_one_sample(self, data: np.ndarray, timeout: float = 10) -> None:
        _bind(SR.AnalogMultiChannelReader.read_one_sample, data, timeout)
        _running_hwtsp(self.task, "read_one_sample")
        n = sum(1 for k, _ in self.task.channels if k == "ai")
        if not isinstance(data, np.ndarray) or data.dtype != np.float64 or data.shape != (n,):
            raise E.DaqReadError(f"read_one_sample: data must be a float64 array of shape "
                                 f"({n},)", -200229, 0)
        late = self.card.clock()  # the AI task is the master clock
        data[:] = self.card._volts
        self.card.record(self.task.name, "read_one_sample", {"timeout": timeout})
        if late:
            raise _late_read()


class FakeCounterReader(_StreamUser):
    """``CounterReader``: the encoder position latched on the current clock."""

    REAL = SR.CounterReader

    def read_one_sample_double(self, timeout: float = 10) -> float:
        _bind(SR.CounterReader.read_one_sample_double, timeout)
        _running_hwtsp(self.task, "read_one_sample_double")
        cfg = self.task.timing_cfg
        if cfg is None or "SampleClock" not in cfg["source"]:
            raise E.DaqReadError("counter task must be clocked by the AI sample clock",
                                 -200303, 0)
        self.card.record(self.task.name, "read_one_sample_double", {"timeout": timeout})
        if self.card.last_clock_late:  # the counter shares the AI clock: late too
            raise _late_read()
        return self.card._position


class FakeDigitalWriter(_StreamUser):
    """``DigitalSingleChannelWriter``: sets the card's lines (refused after expiry)."""

    REAL = SW.DigitalSingleChannelWriter

    def write_one_sample_multi_line(self, data: np.ndarray, timeout: float = 10) -> None:
        _bind(SW.DigitalSingleChannelWriter.write_one_sample_multi_line, data, timeout)
        if self.task.closed:
            raise E.DaqWriteError("write: task was cleared", -200088, 0)
        lines = self.task.do_lines
        if not isinstance(data, np.ndarray) or data.dtype != np.bool_ or data.shape != (
                len(lines),):
            raise E.DaqWriteError(f"write_one_sample_multi_line: data must be a bool array of "
                                  f"shape ({len(lines)},)", -200524, 0)
        if self.card.expired:
            raise E.DaqWriteError("Write failed because the watchdog timer expired", -200678,
                                  0)
        for ln, v in zip(lines, data, strict=True):
            self.card.lines[ln] = bool(v)
        self.card.line_writes.append((self.card.sample, dict(self.card.lines)))
        self.card.record(self.task.name, "write_one_sample_multi_line",
                         {"data": tuple(bool(v) for v in data), "timeout": timeout})


class FakeWatchdogTask:
    """``nidaqmx.system.WatchdogTask``: expires after ``timeout`` s of sample clocks."""

    def __init__(self, card: FakeCard, name: str, timeout: float) -> None:
        self.card = card
        self.name = name
        self.timeout = timeout
        self.expiration: dict[str, C.Level] = {}
        self.running = False
        self.since_reset = 0
        self.resets = 0

    def cfg_watchdog_do_expir_states(self, expiration_states: list[Any]) -> list[Any]:
        a = _bind(W.WatchdogTask.cfg_watchdog_do_expir_states, expiration_states)
        if self.running:
            raise E.DaqError("cannot configure a running watchdog", -200994)
        for e in expiration_states:
            if not isinstance(e, TY.DOExpirationState):
                raise TypeError(f"{e!r}: expected nidaqmx.types.DOExpirationState")
            _enum(e.expiration_state, C.Level, "expiration_state")
            self.expiration[e.physical_channel] = e.expiration_state
        self.card.record("hil_wd", "cfg_watchdog_do_expir_states", a)
        return []

    def start(self) -> None:
        _bind(W.WatchdogTask.start)
        if not self.expiration:
            raise E.DaqError("watchdog started without expiration states", -200452)
        self.running = True
        self.since_reset = 0
        self.card.record("hil_wd", "start", {})

    def reset_timer(self) -> None:
        _bind(W.WatchdogTask.reset_timer)
        self.since_reset = 0
        self.resets += 1

    def stop(self) -> None:
        _bind(W.WatchdogTask.stop)
        self.running = False
        self.card.record("hil_wd", "stop", {})

    def close(self) -> None:
        _bind(W.WatchdogTask.close)
        self.running = False
        self.card.record("hil_wd", "close", {})
