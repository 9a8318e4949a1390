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

from dataclasses import dataclass, field

import numpy as np

from plant_fmu.checks import bounds, check_fields

from . import kernels
from .clock import TS, check_ts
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

    omega: float = field(default=86.9, metadata=bounds(0.0, unit="rad/s", strict_lo=True))
    xi: float = field(default=1.77, metadata=bounds(0.0, unit="-", strict_lo=True))
    epsilon_mm: float = field(default=0.52, metadata=bounds(0.0, unit="mm", strict_lo=True))
    f_vel_hz: float = field(default=100.0, metadata=bounds(0.0, unit="Hz", strict_lo=True))
    f_acc_hz: float = field(default=50.0, metadata=bounds(0.0, unit="Hz", strict_lo=True))
    hold_samples: int = field(default=1, metadata=bounds(1, unit="samples"))

    def __post_init__(self) -> None:
        check_fields(self, "Smc3Config")


def sliding_surface(e: float, e_dot: float, e_ddot: float, omega: float, xi: float) -> float:
    """Eq. (20): ``s = e_ddot / omega^2 + 2 xi e_dot / omega + e`` (units of e)."""
    return kernels.sliding_surface(e, e_dot, e_ddot, omega, xi)


def smc3_mode(s: float, epsilon: float, mode_set: ModeSet = PAPER_THREE_MODES) -> int:
    """Eq. (21): the 1-based mode for surface value ``s`` and dead band ``epsilon``."""
    return kernels.smc3_mode(s, epsilon, mode_set.push_pos, mode_set.push_neg, mode_set.hold)


class Smc3:
    """The SMC3 controller (one ``step`` per sample), a wrapper of
    :func:`controller.kernels.smc3_step`.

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
                 mode_set: ModeSet = PAPER_THREE_MODES, ts: float = TS) -> None:
        self.config = config if config is not None else Smc3Config()
        self.mode_set = mode_set
        self.ts = check_ts("Smc3", ts)
        c = self.config
        self.pf = np.empty(kernels.N_SMC_PF)
        self.pf[kernels.SMC_OMEGA] = c.omega
        self.pf[kernels.SMC_XI] = c.xi
        self.pf[kernels.SMC_EPS] = c.epsilon_mm * 1e-3
        self.pf[kernels.SMC_AV] = first_order_gain(c.f_vel_hz, self.ts)
        self.pf[kernels.SMC_AA] = first_order_gain(c.f_acc_hz, self.ts)
        self.pf[kernels.SMC_TS] = self.ts
        self.pi = np.empty(kernels.N_SMC_PI, dtype=np.int64)
        self.pi[kernels.SMC_HOLD_SAMPLES] = c.hold_samples
        self.pi[kernels.SMC_PUSH_POS] = mode_set.push_pos
        self.pi[kernels.SMC_PUSH_NEG] = mode_set.push_neg
        self.pi[kernels.SMC_HOLD] = mode_set.hold
        self._commands = [mode_set.command(m) for m in range(1, mode_set.n_modes + 1)]
        self.reset()

    def reset(self) -> None:
        """Forget the estimator state and the hold."""
        self.state = kernels.new_smc_state(self.mode_set.hold)

    @property
    def mode(self) -> int:
        """1-based mode of the last command."""
        return int(self.state.i[kernels.SMC_MODE])

    @property
    def solved(self) -> bool:
        """True if the last ``step`` evaluated (20)-(21)."""
        return bool(self.state.i[kernels.SMC_SOLVED])

    @property
    def s(self) -> float:
        """Sliding surface value of the last evaluation (m)."""
        return float(self.state.f[kernels.SMC_S])

    @property
    def velocity(self) -> float:
        """Filtered velocity estimate (m/s)."""
        return float(self.state.f[kernels.SMC_V])

    @property
    def acceleration(self) -> float:
        """Filtered acceleration estimate (m/s^2)."""
        return float(self.state.f[kernels.SMC_A])

    def step(self, measurement: Measurement, reference: Reference) -> ValveCommand:
        """Estimate the derivatives, evaluate (20) and (21), return the valve command."""
        mode = kernels.smc3_step(self.pf, self.pi, self.state, measurement.y, measurement.t,
                                 reference.pos, reference.vel, reference.index(measurement.t))
        return self._commands[mode - 1]

    def stats(self) -> dict[str, float]:
        """``{"solves": ...}`` so far."""
        return {"solves": float(self.state.i[kernels.SMC_N_SOLVES]), "infeasible": 0.0}
