"""Fit the plant's parameters to rig logs (multiple shooting, least squares).

The logged valve commands are replayed through the plant core
(:mod:`plant_fmu.replay` calls :func:`plant_fmu.core.step_with_commands`, the code
the FMU runs) in short windows; each window restarts from the state estimated from
the log at its first sample, so one bad stretch cannot drift the whole run.
``scipy.optimize.least_squares`` (trust region reflective, bounds) minimises the
weighted errors in y, pa and pb.

Measurement model (the testbed's, docs/identification.md):

* ``y``: encoder, quantised (0.01 mm); compared directly.
* ``pa``, ``pb``: sensor noise, then a first-order low-pass (95 Hz on the testbed)
  discretised at Ts, ``z[k] = z[k-1] + a (p[k] - z[k-1])``. The fit inverts it,
  ``p^[k] = (z[k] - (1 - a) z[k-1]) / a``, which turns the filtered (coloured) noise
  back into white noise, and compares ``p^`` with the simulated pressure (exactly the
  whitened error of the filtered comparison). ``--sensor-filter-hz 0`` for logs of
  unfiltered pressures.

The valve delays enter least squares like the other parameters: the core cuts every
step at the instants ``command change + tau`` (no sampling of the delay), so the
simulated response is continuous and piecewise smooth in ``tau_open``/``tau_close``
and finite differences of a few microseconds see it.

Standard errors come from the Jacobian at the solution: the larger of the
cluster-robust one (clusters = windows: the errors within a window are correlated
through its estimated initial state) and the classical ``s^2 (J^T J)^-1``; with fewer
windows than twice the free parameters no error estimate is trusted at all. A
parameter counts as *identified* only if three standard errors lie within the
tolerance (5 % of its value, 0.2 ms for the delays). Parameters that fail are
reported with the reason and kept at their start values in the fitted plant. The
identified estimates and their errors are those of the joint fit with every free
parameter free (a refit with the others fixed at start values that may be wrong
biases the rest and understates their errors; ``max_passes > 1`` does it anyway).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import core, replay
from .checks import InputError
from .fitlog import GridLog, LogError, check_period, read_log
from .params import PARAMETER_INFO, PlantParams

#: flat parameter name -> index in the core's parameter vector
INDEX: dict[str, int] = {
    "area_a": core.P_AREA_A, "area_b": core.P_AREA_B, "stroke": core.P_STROKE,
    "temperature": core.P_TEMPERATURE, "p_supply": core.P_SUPPLY, "p_atm": core.P_ATM,
    "mass": core.P_MASS, "tau_open": core.P_TAU_OPEN, "tau_close": core.P_TAU_CLOSE,
    "c_fill": core.P_C_FILL, "c_dis": core.P_C_DIS, "c_choked": core.P_C_CHOKED,
    "f_static_pos": core.P_FS_POS, "f_static_neg": core.P_FS_NEG,
    "f_coulomb_pos": core.P_FC_POS, "f_coulomb_neg": core.P_FC_NEG,
    "c_viscous_pos": core.P_CV_POS, "c_viscous_neg": core.P_CV_NEG,
    "v_stribeck_pos": core.P_VS_POS, "v_stribeck_neg": core.P_VS_NEG,
    "dead_volume_a": core.P_DEAD_VOLUME_A, "dead_volume_b": core.P_DEAD_VOLUME_B,
    "critical_ratio": core.P_CRITICAL_RATIO,
}

#: The default free set: every parameter a valve/position/pressure log can inform.
#: Not in it: the geometry (area, stroke: measured with a calliper; the area only
#: scales forces against mass and friction), the temperature (it multiplies every
#: flow, like the flow coefficients), supply and atmospheric pressure (measured),
#: gamma, R, the critical ratio (gas properties), the sub-step (numerics).
DEFAULT_FREE = ("mass", "tau_open", "tau_close", "c_fill", "c_dis", "c_choked",
                "f_static_pos", "f_static_neg", "f_coulomb_pos", "f_coulomb_neg",
                "c_viscous_pos", "c_viscous_neg", "v_stribeck_pos", "v_stribeck_neg",
                "dead_volume_a", "dead_volume_b")
#: What ``--free`` may name.
FITTABLE = tuple(INDEX)
DELAYS = ("tau_open", "tau_close")
DELAY_MAX_S = 0.02  # s, upper bound of the delays (replay.HISTORY_S must exceed it)
DELAY_TOL_S = 2.0e-4  # s, identification tolerance of the delays
SIGMA_Y_M = 2.0e-4  # m, position weight: the drift of an estimated start velocity
SIGMA_P_PA = 1.0e3  # Pa, weight of the pressure error (about the testbed's noise)
_EST_HALF = 8  # samples either side used to estimate a window's initial state
_FAIL_RESIDUAL = 1.0e3  # weighted residual of a sample whose window failed


class FitError(InputError):
    """The fit cannot run on this input (names the option, file or key)."""


def _rel_bounds(name: str, ref: float) -> tuple[float, float]:
    if name in DELAYS:
        return 0.0, DELAY_MAX_S
    if name == "critical_ratio":
        return 0.3, 0.7
    if name == "mass":
        return 0.02 * ref, 50.0 * ref
    rule_positive = name in ("v_stribeck_pos", "v_stribeck_neg", "area_a", "area_b",
                             "stroke", "temperature", "p_supply", "p_atm")
    return (1e-3 * ref if rule_positive else 0.0), 20.0 * ref


def bounds_of(name: str, start: PlantParams) -> tuple[float, float]:
    """Physical bounds (SI) of a free parameter: a wide box around Table 1."""
    ref = PARAMETER_INFO[name][0]
    del start
    return _rel_bounds(name, ref)


def parse_free(spec: str | None) -> tuple[str, ...]:
    """``--free NAME,...`` (None: :data:`DEFAULT_FREE`)."""
    if spec is None:
        return DEFAULT_FREE
    names = tuple(s.strip() for s in spec.split(",") if s.strip())
    if not names:
        raise FitError(f"--free {spec!r}: expected a comma-separated list of parameters")
    bad = [n for n in names if n not in FITTABLE]
    if bad:
        raise FitError(f"--free: unknown or unfittable parameter(s) {bad}; expected names "
                       f"from {list(FITTABLE)}")
    if len(set(names)) != len(names):
        raise FitError(f"--free {spec!r}: a parameter is named twice")
    return names


def read_start(path: str | Path | None) -> PlantParams:
    """The start parameters: the ``[plant]`` table of a parameters file over Table 1,
    the file read and checked as every command reads one
    (:func:`plant_fmu.paramfile.read_params_file`: unknown tables or keys are refused);
    None: Table 1."""
    if path is None:
        return PlantParams()
    from .paramfile import read_params_file

    return read_params_file(path, FitError, what="--params").plant


# ============================================================================
# The pressure filter: recorded, given or assumed, and checked against the noise
# ============================================================================
#: Hz; the testbed's pressure filter, assumed for a log that records none
TESTBED_FILTER_HZ = 95.0
#: s without a command change (all valves closed) before a sample counts as at rest:
#: beyond the valves' closing delays and the filter's settling
REST_QUIET_S = 0.04
#: samples; the shortest stretch at rest whose noise is used
REST_MIN_SAMPLES = 32
#: samples at rest (pa and pb together) below which the noise tells nothing
NOISE_MIN_SAMPLES = 400
#: Pa; residual noise below this (a noise-free simulation) tells nothing
NOISE_FLOOR_PA = 20.0
#: largest distance of the measured lag-1 autocorrelation from the filter's
#: exp(-2 pi f_c Ts): white noise gives about 0, 95 Hz at 1 kHz 0.55
RHO_TOL = 0.2


@dataclass(frozen=True)
class NoiseCheck:
    """The pressure noise of a log at rest (valves closed, piston still, pressure
    constant in the plant's physics): ``rho`` the lag-1 autocorrelation of the
    residual after a straight line per stretch (None: too few samples or too little
    noise to tell), ``samples`` how many, ``noise_pa`` its standard deviation."""

    rho: float | None
    samples: int
    noise_pa: float

    def expected(self, filter_hz: float, ts: float) -> float:
        """The lag-1 autocorrelation white noise through the filter would have."""
        return math.exp(-2.0 * math.pi * filter_hz * ts) if filter_hz > 0 else 0.0

    def consistent(self, filter_hz: float, ts: float) -> bool | None:
        """True / False: the noise fits / does not fit ``filter_hz``; None: cannot tell."""
        if self.rho is None:
            return None
        return abs(self.rho - self.expected(filter_hz, ts)) <= RHO_TOL

    def looks_like(self, ts: float) -> str:
        """What the noise looks like, for a message."""
        if self.rho is None:
            return "cannot tell"
        if self.rho <= RHO_TOL:
            return "unfiltered pressures (--sensor-filter-hz 0)"
        if self.rho >= 1.0:
            return "pressures filtered far below 1 Hz"
        return (f"a first-order filter near {-math.log(self.rho) / (2 * math.pi * ts):.0f} "
                "Hz")


def rest_noise(log: GridLog) -> NoiseCheck:
    """The :class:`NoiseCheck` of ``log``: pa and pb over every stretch of at least
    :data:`REST_MIN_SAMPLES` samples with all valves closed for :data:`REST_QUIET_S`
    before, the position unchanged and no sample missed."""
    quiet = int(math.ceil(REST_QUIET_S / log.ts))
    closed = ~log.cmd.any(axis=1)
    # closed over the last `quiet` samples: a running count of closed samples
    c = np.concatenate([[0], np.cumsum(closed)])
    k = np.arange(log.n)
    lo = np.maximum(k - quiet, 0)
    calm = (c[k + 1] - c[lo]) == (k + 1 - lo)
    still = np.zeros(log.n, dtype=bool)
    still[1:] = log.y[1:] == log.y[:-1]
    rest = calm & still & log.present
    num = den = 0.0
    sq = 0.0
    count = 0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], rest.astype(np.int8), [0]])))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        if b - a < REST_MIN_SAMPLES:
            continue
        x = np.arange(b - a, dtype=float)
        for z in (log.pa[a:b], log.pb[a:b]):
            r = z - np.polyval(np.polyfit(x, z, 1), x)
            num += float(r[1:] @ r[:-1])
            den += float(r @ r)
            sq += float(r @ r)
            count += r.size
    noise = math.sqrt(sq / count) if count else 0.0
    if count < NOISE_MIN_SAMPLES or noise < NOISE_FLOOR_PA or den <= 0.0:
        return NoiseCheck(None, count, noise)
    return NoiseCheck(num / den, count, noise)


@dataclass(frozen=True)
class SensorFilter:
    """The pressure filter a fit uses: ``hz`` (0: none), where it comes from
    (``source``: ``"option"``, ``"log"`` or ``"assumed"``), the noise check of each log
    and the warnings to print."""

    hz: float
    source: str
    checks: dict[str, NoiseCheck]
    warnings: tuple[str, ...] = ()

    def report(self) -> dict[str, Any]:
        return {"hz": self.hz, "source": self.source,
                "noise_at_rest": {k: {"lag1_autocorrelation": c.rho, "samples": c.samples,
                                      "noise_pa": c.noise_pa} for k, c in self.checks.items()}}


def sensor_filter(logs: Sequence[GridLog], option: float | None) -> SensorFilter:
    """The pressure filter for ``logs``: ``option`` (``--sensor-filter-hz``) if given,
    else the one the logs record (:data:`plant_fmu.fitlog.FILTER_COLUMN`), else the
    testbed's 95 Hz, assumed. Every log that records no filter has its noise at rest
    checked against it (:func:`rest_noise`): a log whose noise contradicts an assumed
    filter is refused (:class:`FitError` naming ``--sensor-filter-hz``), one that
    contradicts the option is warned about, and one whose noise cannot tell is warned
    about when the filter is assumed. Logs recording different filters, or a filter
    other than the option, are refused."""
    recorded = {g.path: g.sensor_filter_hz for g in logs if g.sensor_filter_hz is not None}
    values = sorted(set(recorded.values()))
    if len(values) > 1:
        shown = ", ".join(f"{p!r}: {v:g} Hz" for p, v in recorded.items())
        raise FitError(f"the logs record different pressure filters ({shown}); expected "
                       "logs with one filter (fit them separately)")
    if option is not None:
        for p, v in recorded.items():
            if v != option:
                raise FitError(f"--sensor-filter-hz {option:g}: log {p!r} records its "
                               f"pressures filtered at {v:g} Hz (column sensor_filter_hz; "
                               "0 = unfiltered); expected the option to agree or to be left "
                               "out")
        hz, source = float(option), "option"
    elif values:
        hz, source = values[0], "log"
    else:
        hz, source = TESTBED_FILTER_HZ, "assumed"
    said = {"option": f"--sensor-filter-hz {hz:g}", "log": f"the {hz:g} Hz the logs record",
            "assumed": f"the testbed's {hz:g} Hz filter, assumed (no --sensor-filter-hz and "
                       "no sensor_filter_hz column in the log)"}[source]
    checks: dict[str, NoiseCheck] = {}
    warnings: list[str] = []
    for g in logs:
        if g.sensor_filter_hz is not None:
            continue
        chk = rest_noise(g)
        checks[g.path] = chk
        ok = chk.consistent(hz, g.ts)
        if ok is False:
            text = (f"log {g.path!r}: its pressure noise at rest (lag-1 autocorrelation "
                    f"{chk.rho:.2f} over {chk.samples} samples, {chk.noise_pa:.0f} Pa) looks "
                    f"like {chk.looks_like(g.ts)}, not like {said} (expected about "
                    f"{chk.expected(hz, g.ts):.2f})")
            if source == "assumed":
                raise FitError(f"{text}; give the filter in front of the logged pressures "
                               "with --sensor-filter-hz (0 for unfiltered pressures)")
            warnings.append(f"{text}; the fit uses {hz:g} Hz as told")
        elif ok is None and source == "assumed":
            warnings.append(f"log {g.path!r}: {said}, and its pressure noise at rest cannot "
                            f"confirm it ({chk.samples} samples at rest, {chk.noise_pa:.0f} Pa "
                            "of noise); give --sensor-filter-hz if the log's filter differs")
    return SensorFilter(hz, source, checks, tuple(warnings))


# ============================================================================
# Windows and residuals
# ============================================================================
def pressure_estimate(z: np.ndarray, present: np.ndarray, alpha: float) -> np.ndarray:
    """The unfiltered pressure ``p^`` from the filtered log (NaN where it needs a
    missing sample)."""
    if alpha >= 1.0:
        return np.where(present, z, np.nan)
    out = np.full(z.size, np.nan)
    ok = present[1:] & present[:-1]
    out[1:][ok] = (z[1:][ok] - (1.0 - alpha) * z[:-1][ok]) / alpha
    return out


def _local_fit(vals: np.ndarray, k0: int) -> tuple[float, float] | None:
    """Value and slope (per sample) at ``k0`` of a quadratic through the finite
    samples ``k0 - _EST_HALF .. k0 + _EST_HALF``; None if too few."""
    a = max(k0 - _EST_HALF, 0)
    seg = vals[a:k0 + _EST_HALF + 1]
    j = np.arange(a, a + seg.size) - k0
    ok = np.isfinite(seg)
    if ok.sum() < 7:
        return None
    c = np.polyfit(j[ok].astype(float), seg[ok], 2)
    return float(c[2]), float(c[1])


#: a log whose position moves less than this (m) has no motion to fit: 50 counts of
#: the testbed's 0.01 mm encoder
MIN_Y_RANGE_M = 0.5e-3
#: a log resting within this (m) of an end stop is at the stop, not stuck
END_STOP_M = 1.0e-3
#: the parameters that only motion informs
MOTION = ("mass", "f_static_pos", "f_static_neg", "f_coulomb_pos", "f_coulomb_neg",
          "c_viscous_pos", "c_viscous_neg", "v_stribeck_pos", "v_stribeck_neg")
#: nor does one whose chamber pressure moves less than this (Pa) while its fill valve
#: opens: a stuck sensor
MIN_P_RANGE_PA = 5.0e3
#: absolute chamber pressures sit near P_0 or above whenever an exhaust valve is open;
#: a log with this share of its samples below half of P_0 holds gauge pressures
GAUGE_SHARE = 0.01


def check_units(log: GridLog, stroke: float, p_atm: float) -> None:
    """Refuse a log whose ``y`` or pressures are not in the SI units the fit expects
    (e.g. millimetres, bar or gauge pressures): FitError naming the column."""
    y = log.y[log.present]
    margin = 0.1 * stroke
    if y.min() < -margin or y.max() > stroke + margin:
        raise FitError(f"log {log.path!r}, column 'y': values from {y.min():g} to {y.max():g}; "
                       f"expected metres within the stroke [0, {stroke:g}] m (+-10 %)")
    for c in ("pa", "pb"):
        v = getattr(log, c)[log.present]
        if v.min() < 1.0e4 or v.max() > 5.0e6:
            raise FitError(f"log {log.path!r}, column {c!r}: values from {v.min():g} to "
                           f"{v.max():g}; expected absolute pressures in Pa (about 1e5 to "
                           "1e6)")
        low = float(np.mean(v < 0.5 * p_atm))
        if low > GAUGE_SHARE:
            raise FitError(f"log {log.path!r}, column {c!r}: {100 * low:.3g} % of the samples "
                           f"below {0.5 * p_atm:g} Pa, half of P_0 = {p_atm:g} Pa; expected "
                           "absolute pressures (a gauge sensor reads 0 at the atmosphere: add "
                           "P_0)")


def check_excitation(logs: Sequence[GridLog], free: Sequence[str], stroke: float,
                     p_supply: float) -> None:
    """Refuse logs that cannot inform the plant (FitError naming the log and column):

    * a log whose position stays put away from the end stops while a motion parameter
      (mass, friction) is free: a stuck encoder, or a clamped piston, would be
      "explained" by a friction large enough to hold it (a rest *at* an end stop is
      fine: there the motion parameters have no effect and are reported so);
    * a chamber pressure that barely moves over a log in which its fill valve opens,
      below the supply pressure: a stuck sensor.
    """
    motion = [n for n in free if n in MOTION]
    if motion:
        for g in logs:
            y = g.y[g.present]
            if float(np.ptp(y)) < MIN_Y_RANGE_M and float(y.min()) > END_STOP_M and \
                    float(y.max()) < stroke - END_STOP_M:
                raise FitError(
                    f"log {g.path!r}, column 'y': stays within {1e3 * np.ptp(y):.3g} mm of "
                    f"{float(np.median(y)):g} m over the whole log, away from the end stops, "
                    f"while {', '.join(motion)} are fitted; expected the piston to move (at "
                    f"least {1e3 * MIN_Y_RANGE_M:g} mm): a stuck encoder or a clamped piston "
                    "would be fitted as a friction that holds it (leave the motion "
                    "parameters out of --free, or check the encoder)")
    for g in logs:
        for c, fill, valve in (("pa", 0, "v1"), ("pb", 2, "v3")):
            p = getattr(g, c)[g.present]
            # a fill valve that opens raises the chamber's pressure unless it is at P_s
            if g.cmd[:, fill].any() and float(np.ptp(p)) < MIN_P_RANGE_PA and \
                    float(p.max()) < p_supply - MIN_P_RANGE_PA:
                raise FitError(f"log {g.path!r}, column {c!r}: stays within "
                               f"{1e-3 * float(np.ptp(p)):.3g} kPa over the whole log although "
                               f"{valve} fills the chamber; expected the pressure to rise by at "
                               f"least {1e-3 * MIN_P_RANGE_PA:g} kPa: a stuck pressure sensor?")


@dataclass(kw_only=True)
class Windows:
    """The replay windows of one log and the measurements they are compared with."""

    log: GridLog
    starts: np.ndarray  # grid sample of each window's initial state
    lengths: np.ndarray  # steps simulated per window
    x0s: np.ndarray  # (n_windows, 4) initial states
    offsets: np.ndarray  # first row of each window in the replay buffer
    # residual selections: buffer rows and measured values
    y_rows: np.ndarray
    y_meas: np.ndarray
    y_win: np.ndarray
    p_rows: np.ndarray
    pa_meas: np.ndarray
    pb_meas: np.ndarray
    p_win: np.ndarray
    z0: np.ndarray  # (n_windows, 2) logged (filtered) pressures at each start
    rows: int = 0

    @property
    def n_windows(self) -> int:
        return int(self.starts.size)


def make_windows(log: GridLog, window_s: float, alpha: float, stroke: float,
                 p_atm: float) -> Windows:
    """Cut ``log`` into windows of ``window_s`` and estimate each initial state.

    A window starts where the command has not changed for 20 ms before and 8
    samples after (the pressures then follow a smooth curve that the local fit of
    the initial state can follow), if there is such a sample in its first quarter.
    """
    ts = log.ts
    w = int(round(window_s / ts))
    lead = int(math.ceil(replay.HISTORY_S / ts)) + _EST_HALF
    if w < 4 * _EST_HALF:
        raise FitError(f"--window {window_s!r} s: expected at least {4 * _EST_HALF} samples "
                       f"({4 * _EST_HALF * ts:g} s)")
    if log.n < lead + w + 1:
        raise FitError(f"log {log.path!r}: {log.n} samples, fewer than one window "
                       f"({w} samples of --window {window_s:g} s plus {lead} of lead-in); "
                       "use a longer log or a shorter --window")
    check_units(log, stroke, p_atm)
    pa_hat = pressure_estimate(log.pa, log.present, alpha)
    pb_hat = pressure_estimate(log.pb, log.present, alpha)
    change = np.zeros(log.n, dtype=bool)
    change[1:] = (log.cmd[1:] != log.cmd[:-1]).any(axis=1)
    csum = np.concatenate([[0], np.cumsum(change)])
    quiet_before = 20
    starts, lengths, x0s, z0 = [], [], [], []
    s = lead
    while s + w <= log.n - 1:
        end = s + w
        chosen = None
        fallback = None
        for k0 in range(s, s + w // 4):
            if not log.present[max(k0 - _EST_HALF, 0):k0 + _EST_HALF + 1].all():
                continue
            if fallback is None:
                fallback = k0
            a = max(k0 - quiet_before, 0)
            if csum[k0 + _EST_HALF + 1] - csum[a + 1] == 0:
                chosen = k0
                break
        picked = chosen if chosen is not None else fallback
        s = end
        if picked is None:
            continue
        k0 = picked
        fy = _local_fit(log.y, k0)
        fa = _local_fit(pa_hat, k0)
        fb = _local_fit(pb_hat, k0)
        if fy is None or fa is None or fb is None:
            continue
        seg = log.y[k0 - _EST_HALF:k0 + _EST_HALF + 1]
        at_rest = bool(np.nanmax(seg) == np.nanmin(seg))
        y0 = min(max(fy[0], 0.0), stroke)
        ydot0 = 0.0 if at_rest else fy[1] / ts
        x0 = [y0, ydot0, max(fa[0], 1.0), max(fb[0], 1.0)]
        starts.append(k0)
        lengths.append(end - k0)
        x0s.append(x0)
        z0.append([log.pa[k0], log.pb[k0]])
    if not starts:
        raise FitError(f"log {log.path!r}: no window with enough samples around its start "
                       "(too many missed samples?)")
    starts_a = np.asarray(starts, dtype=np.int64)
    lengths_a = np.asarray(lengths, dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths_a + 1)[:-1]]).astype(np.int64)
    y_rows, y_meas, y_win, p_rows, pa_m, pb_m, p_win = [], [], [], [], [], [], []
    for i, (k0, n) in enumerate(zip(starts_a, lengths_a, strict=True)):
        ks = np.arange(k0 + 1, k0 + n + 1)
        rows = offsets[i] + (ks - k0)
        okp = log.present[ks]
        y_rows.append(rows[okp])
        y_meas.append(log.y[ks][okp])
        y_win.append(np.full(int(okp.sum()), i))
        okq = np.isfinite(pa_hat[ks]) & np.isfinite(pb_hat[ks])
        p_rows.append(rows[okq])
        pa_m.append(pa_hat[ks][okq])
        pb_m.append(pb_hat[ks][okq])
        p_win.append(np.full(int(okq.sum()), i))
    return Windows(log=log, starts=starts_a, lengths=lengths_a,
                   x0s=np.asarray(x0s, dtype=float), offsets=offsets,
                   y_rows=np.concatenate(y_rows), y_meas=np.concatenate(y_meas),
                   y_win=np.concatenate(y_win), p_rows=np.concatenate(p_rows),
                   pa_meas=np.concatenate(pa_m), pb_meas=np.concatenate(pb_m),
                   p_win=np.concatenate(p_win), z0=np.asarray(z0, dtype=float),
                   rows=int((lengths_a + 1).sum()))


class Replayer:
    """Residuals of a parameter vector over a set of windows (counts its work)."""

    def __init__(self, windows: Sequence[Windows]) -> None:
        self.windows = list(windows)
        self.buffers = [np.empty((w.rows, core.N_STATE)) for w in self.windows]
        self.status = [np.zeros(w.n_windows, dtype=np.int64) for w in self.windows]
        self.evaluations = 0
        self.steps = 0
        self.failed_windows = 0
        self.window_ids = np.concatenate(self._cluster_ids())

    def _cluster_ids(self) -> list[np.ndarray]:
        out, base = [], 0
        for w in self.windows:
            out.append(np.concatenate([w.y_win, w.p_win, w.p_win]) + base)
            base += w.n_windows
        return out

    def simulate(self, prm: np.ndarray) -> None:
        for w, buf, st in zip(self.windows, self.buffers, self.status, strict=True):
            replay.replay_windows(prm, w.log.cmd, w.log.ts, w.starts, w.lengths, w.x0s,
                                  w.offsets, buf, st)
            self.steps += int(w.lengths.sum())
        self.evaluations += 1

    def residuals(self, prm: np.ndarray) -> np.ndarray:
        """Weighted residuals: y (per SIGMA_Y_M), then pa, pb (per SIGMA_P_PA)."""
        self.simulate(prm)
        parts = []
        for w, buf in zip(self.windows, self.buffers, strict=True):
            parts.append((buf[w.y_rows, core.X_Y] - w.y_meas) / SIGMA_Y_M)
            parts.append((buf[w.p_rows, core.X_PA] - w.pa_meas) / SIGMA_P_PA)
            parts.append((buf[w.p_rows, core.X_PB] - w.pb_meas) / SIGMA_P_PA)
        r = np.concatenate(parts)
        bad = ~np.isfinite(r)
        if bad.any():
            r[bad] = _FAIL_RESIDUAL
        self.failed_windows = int(sum((st != core.OK).sum() for st in self.status))
        return r


# ============================================================================
# The fit
# ============================================================================
@dataclass
class ParamResult:
    name: str
    unit: str
    start: float
    estimate: float
    se: float
    identified: bool
    reason: str = ""
    max_corr: float = 0.0
    corr_with: str = ""
    lower: float = 0.0
    upper: float = 0.0


@dataclass
class FitResult:
    params: PlantParams
    start: PlantParams
    table: list[ParamResult]
    passes: list[dict[str, Any]] = field(default_factory=list)
    evaluations: int = 0
    steps: int = 0
    wall_s: float = 0.0
    windows: int = 0
    samples: int = 0
    rms_start: dict[str, float] = field(default_factory=dict)
    rms_fit: dict[str, float] = field(default_factory=dict)
    #: why the identified estimates were not applied (``params`` is then ``start``):
    #: set where, with the parameters not identified back at their start values, they
    #: fit the logs worse than the start values do ("" if applied)
    not_applied: str = ""

    def fitted_values(self) -> dict[str, float]:
        if self.not_applied:
            return {}
        return {p.name: p.estimate for p in self.table if p.identified}


def _tolerance(name: str, value: float, rel_tol: float) -> float:
    return DELAY_TOL_S if name in DELAYS else rel_tol * abs(value)


def _covariance(J: np.ndarray, r: np.ndarray, clusters: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """Covariances of the least-squares estimate: ``(cluster_robust, classical)``.

    The cluster-robust (sandwich) one takes the windows as clusters, whose errors
    are correlated through each window's estimated start state; the classical one
    is ``s^2 (J^T J)^-1``. A direction the data does not see (a null column of J)
    gets an infinite variance in both.
    """
    JtJ = J.T @ J
    m, p = J.shape
    try:
        bread = np.linalg.pinv(JtJ, rcond=1e-12, hermitian=True)
    except np.linalg.LinAlgError:
        inf = np.full(JtJ.shape, np.inf)
        return inf, inf
    g = J * r[:, None]
    n_cl = int(clusters.max()) + 1
    S = np.zeros((n_cl, J.shape[1]))
    np.add.at(S, clusters, g)
    meat = S.T @ S
    corr = (n_cl / max(n_cl - 1, 1)) * ((m - 1) / max(m - p, 1))
    robust = corr * bread @ meat @ bread
    classical = float(r @ r) / max(m - p, 1) * bread
    col = np.sqrt(np.diag(JtJ))
    dead = col <= 1e-9 * max(col.max(), 1e-300)
    for cov in (robust, classical):
        cov[dead, :] = np.inf
        cov[:, dead] = np.inf
    return robust, classical


def rms_by_channel(rep: Replayer, r: np.ndarray) -> dict[str, float]:
    """RMS of the unweighted errors: y (mm) and the unfiltered pressures (kPa)."""
    out_y, out_p = [], []
    k = 0
    for w in rep.windows:  # residuals() lays out [y, pa, pb] per log
        out_y.append(r[k:k + w.y_rows.size] * SIGMA_Y_M)
        k += w.y_rows.size
        out_p.append(r[k:k + 2 * w.p_rows.size] * SIGMA_P_PA)
        k += 2 * w.p_rows.size
    yy = np.concatenate(out_y)
    pp = np.concatenate(out_p)
    return {"y_mm": float(np.sqrt(np.mean(yy ** 2)) * 1e3),
            "p_kpa": float(np.sqrt(np.mean(pp ** 2)) / 1e3)}


def fit(logs: Sequence[GridLog], start: PlantParams, free: Sequence[str],
        window_s: float = 0.5, sensor_filter_hz: float = 95.0, rel_tol: float = 0.05,
        max_nfev: int = 60, max_passes: int = 1,
        progress: Any = None) -> FitResult:
    """Fit ``free`` to ``logs`` from ``start``; see the module docstring."""
    from scipy.optimize import least_squares

    flat_start = start.flat()
    for n in free:
        a, b = bounds_of(n, start)
        if not a <= flat_start[n] <= b:
            raise FitError(f"start value {n} = {float(flat_start[n])!r} is outside the fit's "
                           f"bounds [{a:g}, {b:g}] {PARAMETER_INFO[n][1]}")
    ts = check_period(list(logs))
    alpha = 1.0 - math.exp(-2.0 * math.pi * sensor_filter_hz * ts) if sensor_filter_hz > 0 \
        else 1.0
    stroke = start.cylinder.stroke
    wins = [make_windows(g, window_s, alpha, stroke, start.supply.p_atm) for g in logs]
    check_excitation(logs, free, stroke, start.supply.p_supply)
    rep = Replayer(wins)
    base = start.vector()
    flat0 = start.flat()
    t_wall = time.perf_counter()
    r0 = rep.residuals(base)
    rms_start = rms_by_channel(rep, r0)
    active = list(free)
    fixed: dict[str, str] = {}
    results: dict[str, ParamResult] = {}
    current = dict(flat0)
    passes: list[dict[str, Any]] = []
    for _pass in range(max_passes):
        if not active:
            break
        refs = np.array([PARAMETER_INFO[n][0] or 1.0 for n in active])
        lo = np.array([bounds_of(n, start)[0] for n in active]) / refs
        hi = np.array([bounds_of(n, start)[1] for n in active]) / refs
        for n, a, b, ref in zip(active, lo, hi, refs, strict=True):
            v = flat0[n]
            if not a * ref <= v <= b * ref:
                raise FitError(f"start value {n} = {float(v)!r} is outside the fit's bounds "
                               f"[{a * ref:g}, {b * ref:g}] {PARAMETER_INFO[n][1]}")
        theta0 = np.clip(np.array([current[n] for n in active]) / refs, lo, hi)
        idx = np.array([INDEX[n] for n in active])

        def prm_of(theta: np.ndarray, idx: np.ndarray = idx,
                   refs: np.ndarray = refs) -> np.ndarray:
            p = base.copy()
            for n, v in fixed.items():
                del v
                p[INDEX[n]] = flat0[n]
            p[idx] = theta * refs
            return p

        def fun(theta: np.ndarray) -> np.ndarray:
            return rep.residuals(prm_of(theta))

        ev0 = rep.evaluations
        sol = least_squares(fun, theta0, bounds=(lo, hi), method="trf", x_scale="jac",
                            diff_step=1e-4, max_nfev=max_nfev, xtol=1e-8, ftol=1e-8)
        J = sol.jac
        r = sol.fun
        cov, cov_classical = _covariance(J, r, rep.window_ids)
        # the larger of the two: neither is allowed to flatter the estimate
        se = np.sqrt(np.maximum(np.abs(np.diag(cov)), np.abs(np.diag(cov_classical)))) * refs
        n_clusters = int(np.unique(rep.window_ids).size)
        few = n_clusters < 2 * len(active)
        est = sol.x * refs
        with np.errstate(invalid="ignore", divide="ignore"):
            d = np.sqrt(np.abs(np.diag(cov)))
            corr = cov / np.outer(d, d)
        new_flags = []
        for i, n in enumerate(active):
            c = np.abs(np.nan_to_num(corr[i], nan=0.0, posinf=0.0))
            c[i] = 0.0
            j = int(np.argmax(c)) if c.size > 1 else 0
            tol = _tolerance(n, est[i], rel_tol)
            reason = ""
            at_bound = (sol.active_mask[i] != 0)
            if not math.isfinite(se[i]):
                reason = "no information: the residuals do not depend on it"
            elif few:
                reason = (f"only {n_clusters} windows for {len(active)} free parameters: too "
                          f"few to estimate the errors (need >= {2 * len(active)}; use a "
                          "longer log, a shorter --window or fewer --free)")
            elif sol.status == 0:
                reason = (f"the fit did not converge within --max-nfev {max_nfev} "
                          "(its errors are not meaningful)")
            elif at_bound:
                reason = f"at its bound ({est[i]:.4g})"
            elif 3.0 * se[i] > tol:
                what = (f"3 SE = {3e3 * se[i]:.3g} ms > {1e3 * tol:.3g} ms" if n in DELAYS
                        else f"3 SE = {300 * se[i] / max(abs(est[i]), 1e-300):.3g} % > "
                             f"{100 * rel_tol:g} %")
                reason = what
                if c.size > 1 and c[j] > 0.9:
                    reason += f"; correlated with {active[j]} (r = {corr[i, j]:+.3f})"
            results[n] = ParamResult(n, PARAMETER_INFO[n][1], flat0[n], float(est[i]),
                                     float(se[i]), not reason, reason,
                                     float(c[j]) if c.size > 1 else 0.0,
                                     active[j] if c.size > 1 else "",
                                     float(lo[i] * refs[i]), float(hi[i] * refs[i]))
            if reason:
                new_flags.append(n)
        passes.append({"free": list(active), "evaluations": rep.evaluations - ev0,
                       "cost": float(sol.cost), "status": int(sol.status),
                       "message": str(sol.message), "flagged": list(new_flags)})
        if progress is not None:
            progress(f"pass {len(passes)}: {len(active)} free, {rep.evaluations - ev0} "
                     f"evaluations, flagged {new_flags or 'none'}")
        for n in active:
            current[n] = results[n].estimate
        if not new_flags:
            break
        for n in new_flags:
            fixed[n] = results[n].reason
            current[n] = flat0[n]
        active = [n for n in active if n not in new_flags]
    # parameters flagged in an earlier pass keep that pass's row (estimate shown,
    # not used); the identified ones come from the last pass
    values = {n: results[n].estimate for n in free if results[n].identified}
    fitted = start.with_values(**values) if values else start
    r1 = rep.residuals(fitted.vector())
    # the identified estimates come from the joint fit; with a strongly correlated
    # partner back at its start value they can fit worse than the start: then apply
    # nothing rather than write a plant that is worse than the one the fit began from
    not_applied = ""
    cost0 = float(np.sum(r0 * r0))
    cost1 = float(np.sum(r1 * r1))
    if values and not cost1 <= cost0:
        not_applied = (f"with the parameters not identified kept at their start values, the "
                       f"identified estimates fit the logs worse than the start values (cost "
                       f"{0.5 * cost1:.6g} against {0.5 * cost0:.6g}); the start values are "
                       "kept: fit fewer parameters (--free) or use a richer log")
        fitted = start
        r1 = r0
    table = [results[n] for n in free]
    return FitResult(fitted, start, table, passes, rep.evaluations, rep.steps,
                     time.perf_counter() - t_wall, sum(w.n_windows for w in wins),
                     int(sum(g.present.sum() for g in logs)), rms_start,
                     rms_by_channel(rep, r1), not_applied)


# ============================================================================
# Validation: replay with restarts, RMSE per window
# ============================================================================
def filtered(sim: np.ndarray, z0: float, alpha: float) -> np.ndarray:
    """The sensor filter applied to a simulated pressure, started at the logged value."""
    out = np.empty(sim.size)
    z = z0
    out[0] = z
    for i in range(1, sim.size):
        z = z + alpha * (sim[i] - z)
        out[i] = z
    return out


def window_errors(log: GridLog, params: PlantParams, window_s: float = 0.5,
                  sensor_filter_hz: float = 95.0) -> dict[str, Any]:
    """Position RMSE (mm) and pressure RMSE (kPa, pa and pb together, against the
    logged filtered pressures) per window and overall, windows restarted from the
    logged state."""
    alpha = 1.0 - math.exp(-2.0 * math.pi * sensor_filter_hz * log.ts) \
        if sensor_filter_hz > 0 else 1.0
    w = make_windows(log, window_s, alpha, params.cylinder.stroke, params.supply.p_atm)
    rep = Replayer([w])
    rep.simulate(params.vector())
    buf = rep.buffers[0]
    per_y, per_p, sy, sp, ny, npp = [], [], 0.0, 0.0, 0, 0
    traces = []
    for i, (k0, n) in enumerate(zip(w.starts, w.lengths, strict=True)):
        rows = slice(w.offsets[i], w.offsets[i] + n + 1)
        ks = np.arange(k0, k0 + n + 1)
        sim = buf[rows]
        fa = filtered(sim[:, core.X_PA], w.z0[i, 0], alpha)
        fb = filtered(sim[:, core.X_PB], w.z0[i, 1], alpha)
        ok = log.present[ks]
        ok[0] = False
        ey = sim[ok, core.X_Y] - log.y[ks][ok]
        ep = np.concatenate([fa[ok] - log.pa[ks][ok], fb[ok] - log.pb[ks][ok]])
        if not (np.isfinite(ey).all() and np.isfinite(ep).all()):
            ey = np.full(max(ey.size, 1), np.inf)
            ep = np.full(max(ep.size, 1), np.inf)
        per_y.append(float(np.sqrt(np.mean(ey ** 2)) * 1e3))
        per_p.append(float(np.sqrt(np.mean(ep ** 2)) / 1e3))
        sy += float(np.sum(ey ** 2))
        sp += float(np.sum(ep ** 2))
        ny += ey.size
        npp += ep.size
        traces.append((ks, sim[:, core.X_Y], fa, fb))
    return {"windows": len(per_y), "window_s": window_s,
            "position_rmse_mm": math.sqrt(sy / ny) * 1e3,
            "pressure_rmse_kpa": math.sqrt(sp / npp) / 1e3,
            "per_window_position_rmse_mm": per_y, "per_window_pressure_rmse_kpa": per_p,
            "_traces": traces}


__all__ = ["DEFAULT_FREE", "FITTABLE", "FitError", "FitResult", "LogError", "fit",
           "parse_free", "read_log", "read_start", "window_errors"]
