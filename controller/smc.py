"""SMC3: the three-mode sliding-mode controller of [7], eqs. (20)-(21).

Sliding surface (20): ``s = e_ddot / omega^2 + 2 xi e_dot / omega + e`` with
``e = y_d - y`` (m). Law (21): mode ``push_pos`` (paper: 1) if ``s > eps``,
``push_neg`` (2) if ``s < -eps``, ``hold`` (3) otherwise.

Derivative estimation (the paper does not say how): from the encoder position,
``v_raw[k] = (y[k] - y[k-1]) / Ts`` low-pass filtered at ``f_vel`` (first order,
exact discretisation ``alpha = 1 - exp(-2 pi f Ts)``), then
``a_raw[k] = (v[k] - v[k-1]) / Ts`` filtered at ``f_acc``. The reference
derivatives come from the sampled reference (0 for the multi-step trajectory,
whose steps are not differentiated). Defaults 100 Hz and 50 Hz: the 0.01 mm encoder
then contributes about 0.2 mm of jitter to each of the two derivative terms of s,
under the 0.52 mm dead band (docs/controllers.md).
"""

from __future__ import annotations

from dataclasses import dataclass

from .base import check_int, check_positive, samples_since
from .modes import PAPER_THREE_MODES, ModeSet, ValveCommand
from .plant import Measurement
from .references import Reference
from .sensors import first_order_gain


@dataclass(frozen=True)
class Smc3Config:
    """SMC3 parameters (Section 4 defaults).

    Parameters
    ----------
    omega : float
        Desired natural frequency (rad/s).
    xi : float
        Desired damping ratio (-).
    epsilon_mm : float
        Dead band of (21) (mm, the paper's unit).
    f_vel_hz, f_acc_hz : float
        Cut-offs of the velocity and acceleration filters (Hz).
    hold_samples : int
        Zero-order hold of the command (samples); 1 = a new mode every sample.
    """

    omega: float = 86.9
    xi: float = 1.77
    epsilon_mm: float = 0.52
    f_vel_hz: float = 100.0
    f_acc_hz: float = 50.0
    hold_samples: int = 1

    def __post_init__(self) -> None:
        check_positive("Smc3Config", "omega", self.omega, "rad/s")
        check_positive("Smc3Config", "xi", self.xi, "-")
        check_positive("Smc3Config", "epsilon_mm", self.epsilon_mm, "mm")
        check_positive("Smc3Config", "f_vel_hz", self.f_vel_hz, "Hz")
        check_positive("Smc3Config", "f_acc_hz", self.f_acc_hz, "Hz")
        check_int("Smc3Config", "hold_samples", self.hold_samples)


def sliding_surface(e: float, e_dot: float, e_ddot: float, omega: float, xi: float) -> float:
    """Eq. (20): ``s = e_ddot / omega^2 + 2 xi e_dot / omega + e`` (units of e)."""
    return e_ddot / (omega * omega) + 2.0 * xi * e_dot / omega + e


def smc3_mode(s: float, epsilon: float, mode_set: ModeSet = PAPER_THREE_MODES) -> int:
    """Eq. (21): the 1-based mode for surface value ``s`` and dead band ``epsilon``."""
    if s > epsilon:
        return mode_set.push_pos
    if s < -epsilon:
        return mode_set.push_neg
    return mode_set.hold


class Smc3:
    """The SMC3 controller (one ``step`` per sample).

    Parameters
    ----------
    config : Smc3Config
        Gains and estimator settings.
    mode_set : ModeSet
        Modes; only its ``push_pos``, ``push_neg`` and ``hold`` roles are used.
    ts : float
        Sampling period (s).
    """

    name = "smc3"

    def __init__(self, config: Smc3Config | None = None,
                 mode_set: ModeSet = PAPER_THREE_MODES, ts: float = 1.0e-3) -> None:
        self.config = config if config is not None else Smc3Config()
        self.mode_set = mode_set
        self.ts = check_positive("Smc3", "ts", ts, "s")
        self._av = first_order_gain(self.config.f_vel_hz, self.ts)
        self._aa = first_order_gain(self.config.f_acc_hz, self.ts)
        self.reset()

    def reset(self) -> None:
        """Forget the estimator state and the hold."""
        self._y_prev: float | None = None
        self._v = 0.0
        self._a = 0.0
        self._k_prev = -1  # sample index of the previous measurement
        self._k_solve = -1  # sample index of the last evaluation of (20)-(21)
        self.mode = self.mode_set.hold
        self.solved = False
        self.s = 0.0
        self.velocity = 0.0
        self.acceleration = 0.0
        self._n_solves = 0

    def step(self, measurement: Measurement, reference: Reference) -> ValveCommand:
        """Estimate the derivatives, evaluate (20) and (21), return the valve command."""
        y = measurement.y
        # samples since the previous call: 1, or more after samples a rig skipped
        k_now = int(round(measurement.t / self.ts))
        gap = samples_since(k_now, self._k_prev)
        self._k_prev = k_now
        dt = gap * self.ts
        if self._y_prev is None:
            self._y_prev = y
        v_raw = (y - self._y_prev) / dt
        self._y_prev = y
        v_old = self._v
        av = self._av if gap == 1 else 1.0 - (1.0 - self._av) ** gap  # same filter over dt
        aa = self._aa if gap == 1 else 1.0 - (1.0 - self._aa) ** gap
        self._v += av * (v_raw - self._v)
        self._a += aa * ((self._v - v_old) / dt - self._a)
        self.velocity = self._v
        self.acceleration = self._a
        k = min(max(reference.index(measurement.t), 0), reference.pos.size - 1)
        yd = float(reference.pos[k])
        vd = float(reference.vel[k])
        ad = float((reference.vel[k] - reference.vel[k - 1]) / self.ts) if k > 0 else 0.0
        self.solved = self._k_solve < 0 or k_now - self._k_solve >= self.config.hold_samples
        if self.solved:
            self._k_solve = k_now
            c = self.config
            self.s = sliding_surface(yd - y, vd - self._v, ad - self._a, c.omega, c.xi)
            self.mode = smc3_mode(self.s, c.epsilon_mm * 1e-3, self.mode_set)
            self._n_solves += 1
        return self.mode_set.command(self.mode)

    def stats(self) -> dict[str, float]:
        """``{"solves": ...}`` so far."""
        return {"solves": float(self._n_solves), "infeasible": 0.0}
