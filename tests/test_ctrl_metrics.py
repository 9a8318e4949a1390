"""Metrics against hand-computed values (docs/controllers.md defines OS and SSE)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.metrics import compute_metrics, switches_per_second
from controller.modes import PAPER_THREE_MODES

TS = 0.1
Y_REF_MM = [10.0] * 5 + [0.0] * 5
Y_MM = [0.0, 5.0, 12.0, 11.0, 10.0, 10.0, 4.0, -3.0, -1.0, -1.0]
MODES = [1, 1, 2, 2, 3, 3, 3, 1, 1, 1]


@pytest.fixture()
def metrics():
    t = np.arange(10) * TS
    valves = np.array([PAPER_THREE_MODES.command(m) for m in MODES], dtype=int)
    return compute_metrics(t, np.array(Y_REF_MM) * 1e-3, np.array(Y_MM) * 1e-3, valves, TS,
                           step_times=(0.0, 0.5), lead_s=0.0)


def test_itae_from_last_step(metrics) -> None:
    # e = [10, 5, -2, -1, 0 | -10, -4, 3, 1, 1] mm; time restarts at the step at 0.5 s
    expected = (0.1 * 5 + 0.2 * 2 + 0.3 * 1) * TS + (0.1 * 4 + 0.2 * 3 + 0.3 * 1 + 0.4 * 1) * TS
    assert metrics.itae_s_mm == pytest.approx(expected, rel=1e-12)
    assert metrics.itae_s_mm == pytest.approx(0.29, rel=1e-12)


def test_itae_from_zero(metrics) -> None:
    assert metrics.itae_t0_s_mm == pytest.approx(1.24, rel=1e-12)


def test_rmse(metrics) -> None:
    assert metrics.rmse_mm == pytest.approx(math.sqrt(25.7), rel=1e-12)


def test_overshoot_and_steady_state_error(metrics) -> None:
    assert metrics.os_segments_mm == pytest.approx((2.0, 3.0))
    assert metrics.os_mm == pytest.approx(2.5)
    assert metrics.sse_segments_mm == pytest.approx((0.0, 1.0), abs=1e-12)
    assert metrics.sse_mm == pytest.approx(0.5)


def test_sps_eq_39_40(metrics) -> None:
    # off->1: 2, 1->2: 4, 2->3: 2, 3->1: 2 switches in 10 samples of 0.1 s
    assert metrics.sps_per_s == pytest.approx(10 / (4 * 10 * TS))


def test_sps_counts_each_valve() -> None:
    v = np.array([[1, 0, 0, 0], [1, 1, 0, 0], [0, 0, 0, 0]])
    # off -> V1: 1, + V2: 1, both off: 2
    assert switches_per_second(v, 1e-3) == pytest.approx(4 / (4 * 3 * 1e-3))


def test_no_overshoot_when_approaching_from_below() -> None:
    t = np.arange(100) * 1e-3
    y_ref = np.full(100, 0.1)
    y = 0.1 * (1 - np.exp(-t / 0.01))
    m = compute_metrics(t, y_ref, y, np.zeros((100, 4)), 1e-3)
    assert m.os_mm == 0.0
    assert m.sse_mm == pytest.approx(100 * math.exp(-9.9), rel=1e-9)


def test_bad_shapes() -> None:
    with pytest.raises(ValueError, match="equal non-empty"):
        compute_metrics(np.arange(3), np.zeros(2), np.zeros(3), np.zeros((3, 4)), 1e-3)


def test_settled_window_excludes_the_lead_before_a_step() -> None:
    # the response leaves the first level 0.1 s before the next step (preview)
    t = np.arange(20) * TS
    y_ref = np.where(t < 1.0, 0.01, 0.0)
    y = y_ref.copy()
    y[8:10] = [0.0125, 0.015]  # moving up early: not an overshoot of the first step
    y[0] = 0.0  # a step of +10 mm from 0 at t = 0
    y[5] = 0.0108  # a real 0.8 mm overshoot inside the settled window
    m = compute_metrics(t, y_ref, y, np.zeros((20, 4)), TS, (0.0, 1.0), lead_s=0.2)
    assert m.os_segments_mm[0] == pytest.approx(0.8)
    assert m.sse_segments_mm[0] == pytest.approx(0.0, abs=1e-12)
    whole = compute_metrics(t, y_ref, y, np.zeros((20, 4)), TS, (0.0, 1.0), lead_s=0.0)
    assert whole.os_segments_mm[0] == pytest.approx(5.0)
    assert whole.sse_segments_mm[0] == pytest.approx(5.0)


def test_csv_step_spread_over_samples_is_one_step_without_velocity_spike(tmp_path):
    from controller.references import from_csv

    f = tmp_path / "ref.csv"
    # a 200 mm step between rows 10 ms apart: interpolated over 10 grid samples
    f.write_text("t,y_ref\n0,0.2\n0.5,0.2\n0.51,0.4\n1.0,0.4\n")
    ref = from_csv(f)
    assert ref.step_times == (0.0, pytest.approx(0.501))
    assert np.max(np.abs(ref.vel)) < 1e-9
    assert ref.pos[-1] == pytest.approx(0.4)
