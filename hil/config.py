"""Rig configuration: channel map, sensor scaling, limits and loop settings (TOML).

Every value has a default taken from the paper's testbed (Section 5.1), so an empty
file (or no file) describes that rig. ``hil/testbed.toml`` writes every default out;
a test keeps it equal to these dataclasses. Units are SI (m, s, Pa absolute, V)
except where the sensor datasheet's own unit is in the key's name (``range_psi``).

Tables and keys (all optional; unknown tables or keys are errors)::

    [device]    name, rate_hz, ai_terminal, ai_min_v, ai_max_v, read_timeout_s
    [encoder]   counter, decoding, resolution_m, initial_position_m, direction
    [sensors.pa], [sensors.pb], [sensors.supply]
                channel, range_psi, reference, v_at_zero, v_at_full, fault_low_v,
                fault_high_v, noise_v
    [valves]    lines, active_high, do_timing, safe_state
    [safety]    stroke_min_m, stroke_max_m, max_speed_m_per_s, min_supply_pa,
                max_lateness_s, max_consecutive_overruns, watchdog_timeout_s,
                device_watchdog, device_watchdog_required, reset_tolerance_m
    [loop]      realtime, priority, cpu, mlock, disable_gc, spin_s, idle_poll
    [virtual]   plant, noise, filter_hz, seed
    [log]       flush_interval_s

Every number has a declared range. The rules between tables (each channel on the card
and each terminal used once, the fault bands inside the card's input range, timeouts
against the sample period, ...) are :func:`check_across`, run whenever a
:class:`RigConfig` is built; the rules against the plant (the stroke, the supply
pressure) :func:`check_against_plant`, run by both commands.

The decisions behind the defaults (P51-100 scaling, X4 and the distance per
pulse, the safe state, on-demand digital outputs) are in docs/hil.md.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from functools import cached_property, partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

from controller import schema
from controller.config import read_toml
from controller.dvmpc import MIN_DEADLINE_US
from controller.references import MAX_SAMPLES
from plant_fmu.checks import InputError
from plant_fmu.params import SupplyParams

if TYPE_CHECKING:
    from plant_fmu.params import PlantParams

PSI_PA = 6894.757293168361  # Pa per psi (1 lbf/in^2)
#: Pa, the plant's atmospheric pressure P_0 (Table 1): a gauge sensor reads 0 there.
P_ATM_PA = SupplyParams().p_atm


class RigConfigError(InputError):
    """A rig configuration file or value is invalid (names the table, key and value)."""


#: s, the largest ``safety.max_lateness_s`` (and ``--max-lateness``): the longest run at
#: 1 kHz (controller.references.MAX_SAMPLES samples). A sample that late could not trip
#: any such run; a larger value is a typo (1e308 s overflowed the limit in ns).
MAX_LATENESS_S = 600.0
_LATENESS_WHY = "at most the longest run at 1 kHz"
_STROKE_WHY = "a position on the stroke [0, L] (checked against the plant's stroke)"

_b = schema.bounds  # a field's range and
_one_of = schema.one_of  # its choices, both checked by schema.check_fields in __post_init__


@dataclass(frozen=True)
class DeviceConfig:
    """The DAQ card.

    Parameters
    ----------
    name : str
        Device name as configured in NI MAX (``Dev1``).
    rate_hz : float
        Sample clock rate (Hz); 1 kHz in the paper (Ts = 1 ms, Table 1).
    ai_terminal : str
        Analog input terminal configuration: ``RSE``, ``NRSE``, ``DIFF`` or ``DEFAULT``.
    ai_min_v, ai_max_v : float
        Expected input range (V); selects the card's input gain (0..5 V covers the
        sensors' 0.5..4.5 V and the fault bands around it).
    read_timeout_s : float
        Timeout of a blocking read (s); a card that stops clocking raises after it.
    """

    name: str = "Dev1"
    rate_hz: float = field(default=1000.0, metadata=_b(1.0, 1.0e5, unit="Hz"))
    ai_terminal: str = field(default="RSE", metadata=_one_of("RSE", "NRSE", "DIFF", "DEFAULT"))
    ai_min_v: float = field(default=0.0, metadata=_b(-10.0, 10.0, unit="V"))
    ai_max_v: float = field(default=5.0, metadata=_b(-10.0, 10.0, unit="V"))
    read_timeout_s: float = field(default=0.1, metadata=_b(
        0.0, 10.0, unit="s", strict_lo=True,
        why="a blocking read waits this long for the card's clock (at least two sample "
            "periods; checked against rate_hz)"))

    def __post_init__(self) -> None:
        schema.check_fields(self, "device", RigConfigError)
        if not self.name:
            raise RigConfigError(f"device.name = {self.name!r}: expected a device name")
        if self.ai_max_v <= self.ai_min_v:
            raise RigConfigError(f"device.ai_max_v = {self.ai_max_v!r}: expected > ai_min_v = "
                                 f"{self.ai_min_v!r} (V)")

    @property
    def ts(self) -> float:
        """Sampling period (s)."""
        return 1.0 / self.rate_hz


ENCODER_EDGES = {"X1": 1, "X2": 2, "X4": 4}


@dataclass(frozen=True)
class EncoderConfig:
    """Linear incremental encoder on a counter input.

    Parameters
    ----------
    counter : str
        Counter physical channel (``Dev1/ctr0``); A/B on its default terminals.
    decoding : str
        ``X1``, ``X2`` or ``X4`` quadrature decoding.
    resolution_m : float
        Distance of one count after decoding (m): the 0.01 mm of Section 5.1. We read
        the paper's "resolution" as the counted resolution (per edge), so with X4 one
        A/B signal period is ``4 * resolution_m`` = 40 um (:attr:`dist_per_pulse_m`).
    initial_position_m : float
        Piston position (m) when the counter starts: the incremental encoder only
        measures motion, so the rig is homed to this position before a run.
    direction : int
        +1 if the counter counts up when the piston moves in +y (towards B), -1 if
        it counts down (the encoder head mounted the other way round).
    """

    counter: str = "Dev1/ctr0"
    decoding: str = field(default="X4", metadata=_one_of(*ENCODER_EDGES))
    resolution_m: float = field(default=1.0e-5, metadata=_b(
        1e-9, 1e-2, unit="m", why="1 nm (the finest linear encoders) to 10 mm"))
    initial_position_m: float = field(default=0.0, metadata=_b(
        0.0, 10.0, unit="m", why="a position on the stroke [0, L] (checked against the "
                                 "plant's stroke)"))
    direction: int = field(default=1, metadata=_one_of(1, -1))

    def __post_init__(self) -> None:
        schema.check_fields(self, "encoder", RigConfigError)

    @property
    def metres_per_count(self) -> float:
        """Signed distance of one count in +y (m)."""
        return self.direction * self.resolution_m

    @property
    def dist_per_pulse_m(self) -> float:
        """nidaqmx's ``dist_per_pulse``: distance per A (or B) pulse (m)."""
        return self.resolution_m * ENCODER_EDGES[self.decoding]


@dataclass(frozen=True)
class PressureSensorConfig:
    """One pressure sensor on an analog input, with a linear volts-to-pressure scale.

    SSI Technologies P51-100 (defaults): 0..100 psi, 0.5 V at zero, 4.5 V at full
    scale. The datasheet could not be consulted here; we assume the common P51
    option (gauge reference, 0.5-4.5 V ratiometric output at 5 V supply). Change
    ``reference``, the range and the voltages for another variant (docs/hil.md).

    Parameters
    ----------
    channel : str
        Analog input physical channel (``Dev1/ai0``).
    range_psi : float
        Full-scale pressure (psi, the datasheet's unit).
    reference : str
        ``gauge`` (reads 0 at atmosphere: absolute = gauge + 1e5 Pa, the plant's P_0)
        or ``absolute``.
    v_at_zero, v_at_full : float
        Output at zero and at full-scale pressure (V).
    fault_low_v, fault_high_v : float
        A reading outside ``[fault_low_v, fault_high_v]`` is a sensor fault: a
        disconnected input reads ~0 V (or floats to a rail), a pressure beyond the
        range saturates the output above ``v_at_full``.
    noise_v : float
        Standard deviation of the noise the virtual rig adds (V); 5.8 mV is about 1 kPa.
    """

    channel: str = "Dev1/ai0"
    range_psi: float = field(default=100.0, metadata=_b(
        0.0, 10000.0, unit="psi", strict_lo=True,
        why="a pressure transducer's full scale; pneumatic supplies stay below 150 psi"))
    reference: str = field(default="gauge", metadata=_one_of("gauge", "absolute"))
    v_at_zero: float = field(default=0.5, metadata=_b(-10.0, 10.0, unit="V"))
    v_at_full: float = field(default=4.5, metadata=_b(-10.0, 10.0, unit="V"))
    fault_low_v: float = field(default=0.25, metadata=_b(-10.0, 10.0, unit="V"))
    fault_high_v: float = field(default=4.75, metadata=_b(-10.0, 10.0, unit="V"))
    noise_v: float = field(default=0.0058, metadata=_b(
        0.0, 1.0, unit="V", why="the standard deviation of the virtual rig's noise; 1 V is "
                                "a quarter of the P51's 4 V span"))

    def __post_init__(self) -> None:
        where = f"sensors[{self.channel}]"
        schema.check_fields(self, where, RigConfigError)
        if self.v_at_full == self.v_at_zero:
            raise RigConfigError(f"{where}.v_at_full = {self.v_at_full!r}: must differ from "
                                 "v_at_zero (V)")
        lo, hi = sorted((self.v_at_zero, self.v_at_full))
        if not self.fault_low_v < lo or not self.fault_high_v > hi:
            raise RigConfigError(
                f"{where}: fault band [{self.fault_low_v!r}, {self.fault_high_v!r}] V must "
                f"enclose the output span [{lo!r}, {hi!r}] V")

    # cached: the bridge converts three readings every sample (a frozen instance's
    # fields cannot change under the cache)
    @cached_property
    def offset_pa(self) -> float:
        """Absolute pressure at zero reading (Pa)."""
        return P_ATM_PA if self.reference == "gauge" else 0.0

    @cached_property
    def pa_per_v(self) -> float:
        """Scale (Pa/V)."""
        return self.range_psi * PSI_PA / (self.v_at_full - self.v_at_zero)

    def to_pa(self, volts: float) -> float:
        """Absolute pressure (Pa) of a reading (V)."""
        return self.offset_pa + (volts - self.v_at_zero) * self.pa_per_v

    def to_volts(self, p_abs: float) -> float:
        """Ideal output (V) at absolute pressure ``p_abs`` (Pa), clipped at the rails."""
        v = self.v_at_zero + (p_abs - self.offset_pa) / self.pa_per_v
        return min(max(v, 0.0), 5.0)

    def in_range(self, volts: float) -> bool:
        """False for a fault reading (disconnected input or pressure beyond range)."""
        return self.fault_low_v <= volts <= self.fault_high_v


@dataclass(frozen=True)
class SensorsConfig:
    """The three pressure sensors: chamber A, chamber B, supply (Section 5.1)."""

    pa: PressureSensorConfig = field(
        default_factory=partial(PressureSensorConfig, channel="Dev1/ai0"))
    pb: PressureSensorConfig = field(
        default_factory=partial(PressureSensorConfig, channel="Dev1/ai1"))
    supply: PressureSensorConfig = field(
        default_factory=partial(PressureSensorConfig, channel="Dev1/ai2"))

    def all(self) -> tuple[PressureSensorConfig, PressureSensorConfig, PressureSensorConfig]:
        """``(pa, pb, supply)``, the order of :attr:`hil.daq.RawSample.volts`."""
        return (self.pa, self.pb, self.supply)


SAFE_STATES = {
    # v1..v4 energized? (V1 fills A, V2 exhausts A, V3 fills B, V4 exhausts B)
    "closed": (False, False, False, False),
    "vent": (False, True, False, True),
}


@dataclass(frozen=True)
class ValvesConfig:
    """The four valves (MAC 34B-AAA-GDFB-1BA) on digital output lines.

    Parameters
    ----------
    lines : list of str
        Lines of V1..V4 (``Dev1/port0/line0`` ..). Port 0 is the X Series port that
        also supports hardware timing and the watchdog.
    active_high : bool
        A high line energizes the valve (through the driver stage).
    do_timing : str
        ``on_demand``: a write reaches the valves immediately (microseconds after the
        control computation), as the model assumes (command acts over [t_k, t_k+Ts)).
        ``hw_timed``: writes are latched at the next sample clock (one extra sample
        of delay, but jitter-free).
    safe_state : str
        ``closed``: all valves de-energized (default; see docs/hil.md) or ``vent``:
        both exhaust valves energized.
    """

    lines: tuple[str, str, str, str] = ("Dev1/port0/line0", "Dev1/port0/line1",
                                        "Dev1/port0/line2", "Dev1/port0/line3")
    active_high: bool = True
    do_timing: str = field(default="on_demand", metadata=_one_of("on_demand", "hw_timed"))
    safe_state: str = field(default="closed", metadata=_one_of(*SAFE_STATES))

    def __post_init__(self) -> None:
        schema.check_fields(self, "valves", RigConfigError)
        lines = self.lines
        if not all(lines):
            raise RigConfigError(f"valves.lines = {self.lines!r}: expected 4 line names "
                                 "(V1..V4)")
        if len(set(lines)) != 4:
            raise RigConfigError(f"valves.lines = {self.lines!r}: a line is used twice")

    @property
    def safe_command(self) -> tuple[bool, bool, bool, bool]:
        """Valve states (True = energized) of the safe state."""
        return SAFE_STATES[self.safe_state]

    def line_levels(self, command: tuple[bool, ...]) -> tuple[bool, bool, bool, bool]:
        """Electrical line levels (True = high) for valve states ``command``."""
        a = self.active_high
        return (command[0] == a, command[1] == a, command[2] == a, command[3] == a)


@dataclass(frozen=True)
class SafetyConfig:
    """Limits that put the valves in the safe state.

    Parameters
    ----------
    stroke_min_m, stroke_max_m : float
        Soft stroke limits (m); the stroke is 0.6 m (Table 1).
    max_speed_m_per_s : float
        An encoder change faster than this (plus one count) between two samples is a
        fault (the plant model's fastest motion is about 1 m/s).
    min_supply_pa : float
        Arming refuses a supply pressure below this (Pa absolute).
    max_lateness_s : float
        A sample taken later than this after its deadline trips (s); at most
        :data:`MAX_LATENESS_S`.
    max_consecutive_overruns : int
        More consecutive missed deadlines than this trips.
    watchdog_timeout_s : float
        Software watchdog (and the card's DO watchdog) timeout (s).
    device_watchdog : bool
        Use the card's digital-output watchdog.
    device_watchdog_required : bool
        Refuse to run if the card rejects the watchdog (otherwise warn and rely on the
        software watchdog).
    reset_tolerance_m : float
        ``reset(initial)`` on hardware cannot move the piston: it warns if the
        measured position is further than this from ``initial.y0`` (m).
    """

    stroke_min_m: float = field(default=0.01, metadata=_b(0.0, 10.0, unit="m", why=_STROKE_WHY))
    stroke_max_m: float = field(default=0.59, metadata=_b(0.0, 10.0, unit="m", why=_STROKE_WHY))
    max_speed_m_per_s: float = field(default=3.0, metadata=_b(
        0.0, 100.0, unit="m/s", strict_lo=True,
        why="the plant model's fastest motion is about 1 m/s"))
    min_supply_pa: float = field(default=4.0e5, metadata=_b(
        0.0, 1.0e7, unit="Pa", why="absolute; pneumatic supplies stay below 1.6 MPa "
                                   "(checked against the supply sensor's full scale)"))
    max_lateness_s: float = field(default=0.005, metadata=_b(
        0.0, MAX_LATENESS_S, unit="s", strict_lo=True, why=_LATENESS_WHY))
    max_consecutive_overruns: int = field(default=5, metadata=_b(
        0, MAX_SAMPLES, why="at most the samples of the longest run"))
    watchdog_timeout_s: float = field(default=0.02, metadata=_b(
        0.0, 10.0, unit="s", strict_lo=True,
        why="the valves stay as last commanded this long after the loop stops (at least "
            "two sample periods; checked against rate_hz)"))
    device_watchdog: bool = True
    device_watchdog_required: bool = False
    reset_tolerance_m: float = field(default=0.005, metadata=_b(
        0.0, 10.0, unit="m", why="a distance on the stroke"))

    def __post_init__(self) -> None:
        schema.check_fields(self, "safety", RigConfigError)
        if self.stroke_max_m <= self.stroke_min_m:
            raise RigConfigError(f"safety.stroke_max_m = {self.stroke_max_m!r}: expected > "
                                 f"stroke_min_m = {self.stroke_min_m!r} (m)")


@dataclass(frozen=True)
class LoopConfig:
    """Real-time loop settings (Linux).

    Parameters
    ----------
    realtime : bool
        Apply the tuning below (SCHED_FIFO, mlockall, no GC); off = plain process.
    priority : int
        SCHED_FIFO priority (1..99).
    cpu : int
        Pin the loop to this CPU; -1 = let ``idle_poll = "loop_cpu"`` choose one (no
        pinning with the other modes, or when that hold is refused).
    mlock : bool
        ``mlockall(MCL_CURRENT | MCL_FUTURE)`` so no page fault stalls the loop.
    disable_gc : bool
        No garbage collection between ``reset`` and ``close``.
    spin_s : float
        Sleep until this long before each deadline, then busy-wait (s). A pure
        busy-wait under SCHED_FIFO is throttled by the kernel (RT throttling).
    idle_poll : str
        ``"loop_cpu"`` (default): while the loop sleeps its CPU polls instead of
        halting, and the loop is pinned (to ``cpu``, or when ``cpu`` is -1 to the
        allowed CPU that device interrupts hit least); ``"all"``: every CPU polls;
        ``"none"``: idle states untouched. Through the kernel's PM QoS files, as root;
        see hil/rt.py.
    solve_deadline_us : float
        Wall-clock deadline of one DVMPC search on the rig (us), applied when the
        controller's own ``deadline_us`` is unset (``DvmpcConfig.deadline_us``): the
        search returns its best incumbent past it, so the sample keeps room for the
        conversion, the safety checks and the log within the 1 ms period.
    """

    realtime: bool = True
    priority: int = field(default=80, metadata=_b(1, 99, why="SCHED_FIFO priorities"))
    cpu: int = field(default=-1, metadata=_b(-1, 8191, why="a CPU number (Linux counts "
                                                       "at most 8192), or -1"))
    mlock: bool = True
    disable_gc: bool = True
    spin_s: float = field(default=2.0e-4, metadata=_b(0.0, 0.01, unit="s"))
    idle_poll: str = field(default="loop_cpu", metadata=_one_of("loop_cpu", "all", "none"))
    solve_deadline_us: float = field(default=600.0, metadata=_b(
        MIN_DEADLINE_US, 1.0e6, unit="us",
        why=f"the wall-clock deadline of one DVMPC search; below {MIN_DEADLINE_US:g} us no "
            "solve gets past its first dive, and it must be below the sample period"))

    def __post_init__(self) -> None:
        schema.check_fields(self, "loop", RigConfigError)


@dataclass(frozen=True)
class VirtualConfig:
    """The virtual rig.

    Parameters
    ----------
    plant : str
        ``inprocess`` (:class:`plant_fmu.model.PlantModel`, the same core as the FMU)
        or ``fmu`` (``PneumaticCylinder.fmu`` through fmpy).
    noise : bool
        Add each sensor's ``noise_v`` to its output.
    filter_hz : float
        Cut-off of the first-order low-pass in front of each pressure input (Hz),
        the testbed's 95 Hz anti-alias filters; 0 = none.
    seed : int
        Noise seed.
    """

    plant: str = field(default="inprocess", metadata=_one_of("inprocess", "fmu"))
    noise: bool = True
    filter_hz: float = field(default=95.0, metadata=_b(
        0.0, 1.0e6, unit="Hz", why="an anti-alias filter's cut-off, 0 = none"))
    seed: int = field(default=0, metadata=_b(0, 2**32 - 1, why="numpy's seed"))

    def __post_init__(self) -> None:
        schema.check_fields(self, "virtual", RigConfigError)


@dataclass(frozen=True)
class LogConfig:
    """Sample log.

    Parameters
    ----------
    flush_interval_s : float
        Rows are handed to the kernel at least this often (s); after a SIGKILL the
        file holds every sample up to this long before the kill.
    """

    flush_interval_s: float = field(default=0.05, metadata=_b(0.0, 0.1, unit="s",
                                                              strict_lo=True))

    def __post_init__(self) -> None:
        schema.check_fields(self, "log", RigConfigError)


@dataclass(frozen=True)
class RigConfig:
    """The whole rig; defaults = the paper's testbed."""

    device: DeviceConfig = field(default_factory=DeviceConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    sensors: SensorsConfig = field(default_factory=SensorsConfig)
    valves: ValvesConfig = field(default_factory=ValvesConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    virtual: VirtualConfig = field(default_factory=VirtualConfig)
    log: LogConfig = field(default_factory=LogConfig)

    def __post_init__(self) -> None:
        check_across(self)

    def replace(self, **tables: Any) -> RigConfig:
        """A copy with some tables replaced (checked across its tables again)."""
        return dataclasses.replace(self, **tables)


def number(v: float, spec: str = "g") -> str:
    """``v`` for a message: with ``spec`` (``".3f"``) while that stays short, else in
    four significant digits (1e+300 V, not its 300 digits)."""
    text = format(v, spec)
    return text if len(text) <= 16 else format(v, ".4g")


#: The physical channel each key names (after normalising, see :func:`channels`):
#: an analog input, a counter, a digital line.
_KINDS = {"ai": (re.compile(r"ai\d+"), "an analog input '<device>/ai<N>'"),
          "ctr": (re.compile(r"ctr\d+"), "a counter '<device>/ctr<N>'"),
          "line": (re.compile(r"port\d+/line\d+"),
                   "a digital line '<device>/port<N>/line<M>' (PFI lines by their "
                   "port name, e.g. port1/line0 for PFI0)")}
_RANGE = re.compile(r"(.*?)(\d+):(\d+)")
#: the most channels one range may name (an X Series card has 32 lines on port 0)
_MAX_RANGE = 256


def channels(spec: str) -> list[str]:
    """The physical channels an NI channel string names, normalised: case and white
    space do not count (``' Dev1/AI0 '`` is ``dev1/ai0``), a comma separates names and
    a range names each of its channels (``Dev1/port0/line0:1`` is line0 and line1).

    Raises ``ValueError`` for a range of more than 256 channels."""
    out: list[str] = []
    for item in "".join(spec.split()).lower().split(","):
        m = _RANGE.fullmatch(item)
        if m is None:
            out.append(item)
            continue
        prefix, a, b = m.group(1), int(m.group(2)), int(m.group(3))
        lo, hi = min(a, b), max(a, b)
        if hi - lo >= _MAX_RANGE:
            raise ValueError(f"a range of {hi - lo + 1} channels (at most {_MAX_RANGE})")
        out += [f"{prefix}{i}" for i in range(lo, hi + 1)]
    return out


def _channel_keys(cfg: RigConfig) -> list[tuple[str, str, str]]:
    """``(key as written in the file, value, kind)`` of every channel of ``cfg``."""
    keys = [(f"[sensors.{n}] channel", s.channel, "ai")
            for n, s in zip(("pa", "pb", "supply"), cfg.sensors.all(), strict=True)]
    keys.append(("[encoder] counter", cfg.encoder.counter, "ctr"))
    keys += [(f"[valves] lines[{i}] (V{i + 1})", line, "line")
             for i, line in enumerate(cfg.valves.lines)]
    return keys


#: X Series default input terminals of a counter in encoder mode: A (Source) and B
#: (Aux) as PFI numbers (Z, Gate, is not used); PFI n is port1/line n for n < 8 and
#: port2/line n-8 for 8 <= n < 16.
COUNTER_AB_PFI = {0: (8, 10), 1: (3, 11), 2: (0, 2), 3: (5, 7)}


def _pfi_line(n: int) -> str:
    return f"port1/line{n}" if n < 8 else f"port2/line{n - 8}"


def _pins(kind: str, rest: str, terminal: str, key: str, value: str) -> dict[str, str]:
    """The card's terminals a checked channel name uses, each with why (empty: its
    own name): an AI channel in DIFF mode also takes its negative input, ai(N+8); a
    counter (ctr0..3) in encoder mode its A/B input lines."""
    n = int(re.findall(r"\d+", rest)[-1])
    if kind == "ai" and terminal == "DIFF":
        if n % 16 >= 8:
            raise RigConfigError(
                f"{key} = {value!r}: with [device] ai_terminal = 'DIFF' ai{n} is the "
                f"negative input of ai{n - 8}; expected ai0..ai7 (of each bank of 16)")
        return {rest: "", f"ai{n + 8}": f"the negative input of ai{n} in DIFF mode"}
    if kind == "ctr" and n in COUNTER_AB_PFI:
        a, b = COUNTER_AB_PFI[n]
        return {rest: "", _pfi_line(a): f"PFI{a}, the encoder's A input on ctr{n}",
                _pfi_line(b): f"PFI{b}, the encoder's B input on ctr{n}"}
    return {rest: ""}


def check_across(cfg: RigConfig) -> None:
    """The rules between the tables of a rig config (each table checks its own fields):

    * every channel, counter and line names one physical channel of its kind on the
      card ``[device] name``, and no terminal of the card is used twice (after
      normalising case, spaces and ranges: :func:`channels`; a DIFF input also takes
      ai(N+8), an encoder counter its A/B lines, :data:`COUNTER_AB_PFI`);
    * the card's input range ``[device] ai_min_v..ai_max_v`` contains each sensor's
      fault band with room on both sides: a disconnected input (or one at a rail),
      clipped at the range's edge, must read outside the band to be detected;
    * ``read_timeout_s``, ``watchdog_timeout_s`` at least two sample periods and
      ``[loop] spin_s`` less than one;
    * ``[safety] min_supply_pa`` below the supply sensor's full scale (arming could
      never pass);
    * ``device_watchdog_required`` only with ``device_watchdog``, and ``do_timing =
      "hw_timed"`` only on port 0's lines (the X Series port with hardware timing).

    Raises :class:`RigConfigError` naming the tables, keys and values. The stroke is
    the plant's: :func:`check_against_plant` checks the limits against it.
    """
    dev = cfg.device
    device = "".join(dev.name.split()).lower()
    seen: dict[str, tuple[str, str, str]] = {}
    for key, value, kind in _channel_keys(cfg):
        pattern, what = _KINDS[kind]
        try:
            names = channels(value)
        except ValueError as exc:
            raise RigConfigError(f"{key} = {value!r}: {exc}; expected {what}") from None
        if len(names) != 1 or not names[0]:
            got = "is empty" if not "".join(names) else f"names {len(names)} channels"
            raise RigConfigError(f"{key} = {value!r}: {got}; expected one channel, {what}")
        name = names[0]
        card, _, rest = name.partition("/")
        if not pattern.fullmatch(rest):
            raise RigConfigError(f"{key} = {value!r}: expected {what}")
        if card != device:
            raise RigConfigError(f"{key} = {value!r}: on device {card!r}, expected the "
                                 f"card [device] name = {dev.name!r}")
        for pin, why in _pins(kind, rest, dev.ai_terminal, key, value).items():
            if pin in seen:
                k0, v0, why0 = seen[pin]
                how = "; ".join(w for w in (why0, why) if w)
                raise RigConfigError(
                    f"{key} = {value!r} and {k0} = {v0!r} use the same physical channel "
                    f"({card}/{pin}{': ' + how if how else ''}): expected every channel, "
                    "counter and line used once")
            seen[pin] = (key, value, why)
    for n, s in zip(("pa", "pb", "supply"), cfg.sensors.all(), strict=True):
        if not dev.ai_min_v < s.fault_low_v or not s.fault_high_v < dev.ai_max_v:
            raise RigConfigError(
                f"[sensors.{n}] fault band fault_low_v..fault_high_v = "
                f"[{s.fault_low_v!r}, {s.fault_high_v!r}] V: expected strictly inside the "
                f"card's input range [device] ai_min_v..ai_max_v = [{dev.ai_min_v!r}, "
                f"{dev.ai_max_v!r}] V (a disconnected input reads at the range's edge and "
                "must fall outside the band)")
    ts = dev.ts
    for key, v in (("[device] read_timeout_s", dev.read_timeout_s),
                   ("[safety] watchdog_timeout_s", cfg.safety.watchdog_timeout_s)):
        if v < 2.0 * ts:
            raise RigConfigError(f"{key} = {v!r} s: expected at least two sample periods, "
                                 f"{number(2.0 * ts)} s at [device] rate_hz = "
                                 f"{dev.rate_hz!r}")
    if cfg.loop.spin_s >= ts:
        raise RigConfigError(f"[loop] spin_s = {cfg.loop.spin_s!r} s: expected less than "
                             f"the sample period, {number(ts)} s at [device] rate_hz = "
                             f"{dev.rate_hz!r} (a pure busy-wait is throttled)")
    sa = cfg.safety
    if sa.device_watchdog_required and not sa.device_watchdog:
        raise RigConfigError("[safety] device_watchdog_required = true with device_watchdog "
                             "= false: the card's watchdog cannot be both required and "
                             "off; expected device_watchdog = true")
    if cfg.valves.do_timing == "hw_timed":
        for i, line in enumerate(cfg.valves.lines):
            if not channels(line)[0].split("/", 1)[1].startswith("port0/"):
                raise RigConfigError(
                    f"[valves] lines[{i}] (V{i + 1}) = {line!r} with do_timing = 'hw_timed': "
                    "expected a line of port0 (the only X Series port with hardware-timed "
                    "output), or do_timing = 'on_demand'")
    sup = cfg.sensors.supply
    full = sup.offset_pa + sup.range_psi * PSI_PA
    if cfg.safety.min_supply_pa >= full:
        raise RigConfigError(
            f"[safety] min_supply_pa = {cfg.safety.min_supply_pa!r} Pa: expected below the "
            f"supply sensor's full scale, {number(full, '.0f')} Pa absolute ([sensors.supply] "
            f"range_psi = {sup.range_psi!r}, reference = {sup.reference!r}): arming would "
            "never pass")


def check_against_plant(cfg: RigConfig, plant: PlantParams, rig_where: str,
                        plant_where: str) -> None:
    """The rig config against the plant it runs (the model the controller uses, and
    the virtual rig's plant): the soft stroke limits and the encoder's initial position
    inside the cylinder ``[0, L]``, every pressure sensor reading up to the supply
    pressure, and ``[safety] min_supply_pa`` at most that pressure. ``rig_where`` and
    ``plant_where`` name the two sources in the message.

    Raises :class:`RigConfigError`."""
    stroke = plant.cylinder.stroke
    s = cfg.safety
    lstr = f"the plant's stroke L = {stroke!r} m ({plant_where})"
    for key, v in (("[safety] stroke_min_m", s.stroke_min_m),
                   ("[safety] stroke_max_m", s.stroke_max_m),
                   ("[encoder] initial_position_m", cfg.encoder.initial_position_m)):
        if not 0.0 <= v <= stroke:
            raise RigConfigError(f"{rig_where}: {key} = {v!r} m: expected a position in the "
                                 f"cylinder [0, L], {lstr}")
    p_supply = plant.supply.p_supply
    if s.min_supply_pa > p_supply:
        raise RigConfigError(
            f"{rig_where}: [safety] min_supply_pa = {s.min_supply_pa!r} Pa: expected at most "
            f"the supply pressure p_supply = {p_supply!r} Pa ({plant_where}): arming would "
            "never pass")
    for n, sc in zip(("pa", "pb", "supply"), cfg.sensors.all(), strict=True):
        full = sc.offset_pa + sc.range_psi * PSI_PA
        if full < p_supply:
            raise RigConfigError(
                f"{rig_where}: [sensors.{n}] range_psi = {sc.range_psi!r} psi (full scale "
                f"{number(full, '.0f')} Pa absolute, reference = {sc.reference!r}): expected "
                f"at least the supply pressure p_supply = {p_supply!r} Pa ({plant_where})")


def _build(cls: type, table: dict[str, Any], where: str) -> Any:
    """``cls`` from a TOML table: keys, types, ranges and choices by
    :mod:`controller.schema` (the rule of every table); the relations between fields by
    the dataclass's own checks."""
    return schema.build(cls, table, where, RigConfigError)


def config_from_dict(data: dict[str, Any], where: str = "rig config") -> RigConfig:
    """Build a :class:`RigConfig` from parsed TOML data (tables as in the module doc)."""
    simple = {"device": DeviceConfig, "encoder": EncoderConfig, "valves": ValvesConfig,
              "safety": SafetyConfig, "loop": LoopConfig, "virtual": VirtualConfig,
              "log": LogConfig}
    unknown = sorted(set(data) - set(simple) - {"sensors"})
    if unknown:
        raise RigConfigError(f"{where}: unknown table(s) {unknown}; expected some of "
                             f"{sorted(list(simple) + ['sensors'])}")
    changes: dict[str, Any] = {}
    for name, cls in simple.items():
        if name in data:
            changes[name] = _build(cls, data[name], f"{where} [{name}]")
    if "sensors" in data:
        table = data["sensors"]
        if not isinstance(table, dict):
            raise RigConfigError(f"{where} [sensors]: expected a table")
        bad = sorted(set(table) - {"pa", "pb", "supply"})
        if bad:
            raise RigConfigError(f"{where} [sensors]: unknown sensor(s) {bad}; expected some "
                                 "of ['pa', 'pb', 'supply']")
        base = SensorsConfig()
        sens: dict[str, Any] = {}
        for key in ("pa", "pb", "supply"):
            if key in table:
                sub = dict(table[key]) if isinstance(table[key], dict) else table[key]
                if isinstance(sub, dict):
                    sub.setdefault("channel", getattr(base, key).channel)
                sens[key] = _build(PressureSensorConfig, sub, f"{where} [sensors.{key}]")
        changes["sensors"] = dataclasses.replace(base, **sens)
    try:
        return RigConfig(**changes)
    except RigConfigError as exc:  # the rules between tables: name the file
        raise RigConfigError(f"{where}: {exc}") from None


def load_rig_config(path: str | Path | None) -> RigConfig:
    """Read a rig TOML file (None: the testbed defaults).

    Raises
    ------
    RigConfigError
        For a missing or malformed file, an unknown table or key, or a bad value.
    """
    if path is None:
        return RigConfig()
    p = Path(path)
    data = read_toml(p, "rig config", RigConfigError)
    return config_from_dict(data, f"rig config {str(p)!r}")


TESTBED_TOML = Path(__file__).with_name("testbed.toml")
