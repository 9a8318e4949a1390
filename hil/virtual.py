"""The virtual rig: the plant behind the raw signals of the real one.

:class:`VirtualDaq` implements :class:`hil.daq.Daq` on a plant backend
(:class:`controller.plant.InProcessPlant` or :class:`controller.plant.FmuPlant`):

* encoder: ``counts = round((y - initial_position_m) / (direction * resolution_m))``;
* pressure sensors: each pressure through its sensor's linear scale to volts, plus
  optional Gaussian noise (``noise_v``), then the testbed's 95 Hz first-order
  low-pass, discretised exactly at Ts like :mod:`controller.sensors`:
  ``z[k] = z[k-1] + alpha (v[k] - z[k-1])``, ``alpha = 1 - exp(-2 pi f_c Ts)``;
* digital lines: latched on :meth:`VirtualDaq.write`; the valve command held over a
  sample period is the one latched when the period ends (zero output latency, the
  model's convention);
* the card's DO watchdog is emulated: if :meth:`VirtualDaq.kick` is not called for
  ``watchdog_timeout_s``, the lines fall to the safe levels;
* fault injection (:meth:`VirtualDaq.inject`) for the safety tests.

The raw signals are made by :class:`hil.scaling.Scaling`, the same formulas the
bridge inverts. Pacing: ``pacing = "realtime"``: the bridge paces
(``self_paced = False``); :meth:`VirtualDaq.advance` moves the plant on by whole
sample periods with the latched lines, including any periods the loop overran, so
the virtual world never waits for a late loop. ``pacing = "free"``: each read is the
next sample at once (``self_paced = True``, as fast as the loop goes). Either way
``hardware_clock = False``: no card's clock is behind the samples. The emulated
watchdog and the write records use the injected time source (a fake clock in tests).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from controller.plant import InProcessPlant, Measurement, Plant
from controller.sensors import first_order_gain
from plant_fmu.params import InitialState, PlantParams

from .clock import REAL_TIME, TimeSource
from .config import RigConfig
from .daq import DaqBase, RawSample, RigError
from .scaling import Scaling


@dataclass(frozen=True)
class WriteRecord:
    """One write to the digital lines (kept when ``record_writes``)."""

    sample: int
    t_ns: int
    levels: tuple[bool, bool, bool, bool]
    thread: str


class VirtualDaq(DaqBase):
    """A rig made of a plant model and sensor models.

    Parameters
    ----------
    config : RigConfig
        Channel map, scaling, virtual-rig options.
    plant : Plant, optional
        The backend; by default ``config.virtual.plant`` built with ``params``.
    params : PlantParams, optional
        Plant parameters for the default backend.
    record_writes : bool
        Keep every digital write (:attr:`writes`), for tests.
    pacing : str
        ``realtime`` (default): the bridge sleeps to each deadline. ``free``: no
        pacing; each :meth:`read` after the first is the next sample at once (a
        self-paced DAQ, like a card's blocking read but without waiting:
        deterministic and fast, for tests).
    time_source : TimeSource, optional
        The clock of the emulated DO watchdog and of :attr:`writes`
        (:data:`hil.clock.REAL_TIME` by default); the bridge's, in tests.
    """

    hardware_clock = False

    def __init__(self, config: RigConfig | None = None, plant: Plant | None = None,
                 params: PlantParams | None = None, record_writes: bool = False,
                 pacing: str = "realtime", time_source: TimeSource | None = None) -> None:
        super().__init__()
        self.config = config if config is not None else RigConfig()
        if pacing not in ("realtime", "free"):
            raise ValueError(f"VirtualDaq: pacing = {pacing!r}, expected 'realtime' or 'free'")
        self.pacing = pacing
        self.self_paced = pacing == "free"
        self.time = time_source if time_source is not None else REAL_TIME
        self._fresh = True
        self.ts = self.config.device.ts
        if plant is None:
            # at rest mid-stroke until the run's reset: the default InitialState's
            # 0.3 m lies outside a plant shorter than 0.3 m
            p = params if params is not None else PlantParams()
            rest = InitialState(y0=0.5 * p.cylinder.stroke)
            if self.config.virtual.plant == "fmu":
                from controller.plant import FmuPlant

                plant = FmuPlant(params=p, initial=rest, ts=self.ts)
            else:
                plant = InProcessPlant(params=p, initial=rest, ts=self.ts)
        if abs(plant.ts - self.ts) > 1e-15:
            raise RigError(f"virtual rig: plant.ts = {plant.ts!r} s differs from the sample "
                           f"period {self.ts!r} s")
        self.plant = plant
        v = self.config.virtual
        fc = v.filter_hz
        self.alpha = first_order_gain(fc, self.ts) if fc > 0 else 1.0
        self.pressure_filter_hz = float(fc)
        self.scaling = Scaling(self.config)
        self.sensors = self.scaling.sensors
        self.noise = np.array([s.noise_v if v.noise else 0.0 for s in self.sensors])
        self._rng = np.random.default_rng(v.seed)
        self._safe_levels = self.config.valves.line_levels(self.config.valves.safe_command)
        self.levels: tuple[bool, bool, bool, bool] = self._safe_levels
        self.record_writes = record_writes
        self.writes: list[WriteRecord] = []
        self.sample = 0
        self.started = False
        self.closed = False
        self.watchdog_expired = False
        self._wd_enabled = self.config.safety.device_watchdog
        self._wd_timeout_ns = int(self.config.safety.watchdog_timeout_s * 1e9)
        self._last_kick_ns = 0
        self._lock = threading.RLock()
        self._faults: dict[str, object] = {}
        self._z = np.zeros(3)
        self._meas: Measurement  # set by reset_plant, just below
        self.reset_plant(None)
        # one step outside the loop: loads the compiled core (several ms on first use)
        self.plant.step(self.config.valves.safe_command)
        self.reset_plant(None)

    # -- virtual-only ---------------------------------------------------------
    def reset_plant(self, initial: InitialState | None) -> bool:
        """Put the plant at ``initial`` (the virtual rig can: True)."""
        self._meas = self.plant.reset(initial)
        self.sample = 0
        self._fresh = True
        self._z[:] = self._ideal_volts()
        self._faults.clear()
        self.watchdog_expired = False
        return True

    def inject(self, **faults: object) -> None:
        """Inject faults into the raw signals from the next read on.

        Keywords: ``encoder_jump`` (counts added to the reading), ``volts_pa``,
        ``volts_pb``, ``volts_supply`` (a fixed reading in V, e.g. 0.0 for a
        disconnected input or 4.9 for a pressure beyond range).
        """
        known = {"encoder_jump", "volts_pa", "volts_pb", "volts_supply"}
        bad = sorted(set(faults) - known)
        if bad:
            raise ValueError(f"inject: unknown fault(s) {bad}; expected some of {sorted(known)}")
        self._faults.update(faults)

    @property
    def true_state(self) -> tuple[float, float, float, float]:
        """The plant's ``(y, ydot, pa, pb)`` (m, m/s, Pa, Pa) at the current sample."""
        ts = getattr(self.plant, "true_state", None)
        if ts is not None:
            return ts
        m = self._meas
        return m.y, float("nan"), m.pa, m.pb

    def _ideal_volts(self) -> np.ndarray:
        m = self._meas
        return np.array(self.scaling.volts_of(m.pa, m.pb, m.p_supply))

    # -- Daq --------------------------------------------------------------------
    def start(self) -> None:
        """Outputs to the safe levels, watchdog armed."""
        self._check_open()
        self.write(self._safe_levels)
        self._last_kick_ns = self.time.now_ns()
        self.started = True

    def _valves(self) -> tuple[bool, bool, bool, bool]:
        a = self.config.valves.active_high
        lv = self.levels
        return (lv[0] == a, lv[1] == a, lv[2] == a, lv[3] == a)

    def advance(self, n_samples: int) -> None:
        """Move the plant on by ``n_samples`` periods with the latched lines."""
        self._check_open()
        stale = self.time.now_ns() - self._last_kick_ns
        if self._wd_enabled and self.started and stale > self._wd_timeout_ns:
            with self._lock:
                self.levels = self._safe_levels
            self.watchdog_expired = True
        a = self.alpha
        for _ in range(n_samples):
            self._meas = self.plant.step(self._valves())
            v = self._ideal_volts()
            if self.noise.any():
                v = v + self._rng.normal(0.0, 1.0, 3) * self.noise
            self._z += a * (v - self._z)
            self.sample += 1

    def read(self) -> RawSample:
        """The current sample's raw signals (with any injected faults).

        With ``pacing = "free"`` every read but the first after a reset first
        advances one sample (it stands for the card's blocking read).
        """
        self._check_open()
        if self.self_paced:
            if not self._fresh:
                self.advance(1)
            self._fresh = False
        counts = self.scaling.counts_of(self._meas.y)
        z = self._z
        volts = [float(z[0]), float(z[1]), float(z[2])]
        f = self._faults
        if f:
            counts += int(f.get("encoder_jump", 0))  # type: ignore[call-overload]
            for i, key in enumerate(("volts_pa", "volts_pb", "volts_supply")):
                if key in f:
                    volts[i] = float(f[key])  # type: ignore[arg-type]
        return RawSample(counts, (volts[0], volts[1], volts[2]), False, self.sample)

    def write(self, levels: tuple[bool, bool, bool, bool]) -> None:
        """Latch the four line levels (thread-safe: the software watchdog writes too)."""
        if self.closed:
            return
        lv = (bool(levels[0]), bool(levels[1]), bool(levels[2]), bool(levels[3]))
        with self._lock:
            if self.watchdog_expired:
                lv = self._safe_levels  # an expired watchdog locks the outputs
            self.levels = lv
            if self.record_writes:
                self.writes.append(WriteRecord(self.sample, self.time.now_ns(), lv,
                                               threading.current_thread().name))

    def kick(self) -> None:
        """Reset the emulated DO watchdog."""
        self._last_kick_ns = self.time.now_ns()

    def stop(self) -> None:
        """Outputs to the safe levels."""
        if not self.closed:
            self.write(self._safe_levels)
        self.started = False

    def close(self) -> None:
        """Stop and release the plant (idempotent)."""
        if self.closed:
            return
        self.stop()
        self.closed = True
        self.plant.close()

    def _check_open(self) -> None:
        if self.closed:
            raise RigError("virtual rig is closed")
