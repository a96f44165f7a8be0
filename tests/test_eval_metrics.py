"""Evaluation metrics against hand-computed values.

Tolerances: the metrics are float64 arithmetic on small exact inputs, so pytest.approx's
default (relative 1e-6) only absorbs rounding; an absolute 1e-12 where the answer is 0.
"""

from __future__ import annotations

import numpy as np
import pytest

from depthlight_usd.eval import metrics


def test_rmse_by_hand():
    x = np.array([[[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]]])
    y = np.zeros_like(x)
    assert metrics.rmse(x, y) == pytest.approx(np.sqrt(0.5))
    assert metrics.rmse(x, y, mask=np.array([[False, True]])) == 0.0
    assert np.isnan(metrics.rmse(x, y, mask=np.zeros((1, 2), bool)))


def test_si_rmse_scale_in_closed_form():
    rng = np.random.default_rng(0)
    truth = rng.uniform(0.1, 2.0, (8, 8, 3))
    # an estimate off by exposure only has si-RMSE 0 and the inverse scale
    assert metrics.si_rmse(0.25 * truth, truth) == pytest.approx(0.0, abs=1e-12)
    assert metrics.best_scale(0.25 * truth, truth) == pytest.approx(4.0)
    # x = (1, 2), y = (2, 2): a* = (2 + 4) / (1 + 4) = 1.2, residuals (-0.8, 0.4): rmse sqrt(0.4)
    x = np.array([[1.0, 1.0, 1.0], [2.0, 2.0, 2.0]])
    y = np.array([[2.0, 2.0, 2.0], [2.0, 2.0, 2.0]])
    assert metrics.best_scale(x, y) == pytest.approx(1.2)
    assert metrics.si_rmse(x, y) == pytest.approx(np.sqrt((0.8 ** 2 + 0.4 ** 2) / 2))
    # unscaled residuals (-1, 0) in every channel: rmse sqrt(1 / 2)
    assert metrics.rmse(x, y) == pytest.approx(np.sqrt(0.5))


def test_si_rmse_of_a_twice_too_bright_estimate_by_hand():
    # truth (1, 1, 1) and (3, 3, 3), estimate exactly 2x: residuals equal the truth,
    # rmse = sqrt((1 + 9) / 2) = sqrt(5); a* = sum(2 y^2) / sum(4 y^2) = 0.5 undoes it: si-RMSE 0
    truth = np.array([[1.0, 1.0, 1.0], [3.0, 3.0, 3.0]])
    estimate = 2.0 * truth
    assert metrics.rmse(estimate, truth) == pytest.approx(np.sqrt(5.0))
    assert metrics.best_scale(estimate, truth) == pytest.approx(0.5)
    assert metrics.si_rmse(estimate, truth) == pytest.approx(0.0, abs=1e-12)  # float64 rounding only


def test_si_rmse_uses_one_scale_for_all_channels_by_hand():
    # x = (1, 2, 0), y = (1, 1, 1): a* = (1 + 2 + 0) / (1 + 4 + 0) = 0.6, residuals
    # (-0.4, 0.2, -1): si-RMSE sqrt((0.16 + 0.04 + 1) / 3) = sqrt(0.4); one scale per channel
    # would give residuals (0, 0, -1) and sqrt(1/3) instead
    x = np.array([[1.0, 2.0, 0.0]])
    y = np.array([[1.0, 1.0, 1.0]])
    assert metrics.best_scale(x, y) == pytest.approx(0.6)
    assert metrics.si_rmse(x, y) == pytest.approx(np.sqrt(0.4))
    # the mask picks pixels: the second pixel alone is exactly 3x the truth, si-RMSE 0, a* 1/3
    x2 = np.array([[[1.0, 2.0, 0.0], [3.0, 6.0, 9.0]]])
    y2 = np.array([[[1.0, 1.0, 1.0], [1.0, 2.0, 3.0]]])
    only_second = np.array([[False, True]])
    assert metrics.best_scale(x2, y2, mask=only_second) == pytest.approx(1.0 / 3.0)
    assert metrics.si_rmse(x2, y2, mask=only_second) == pytest.approx(0.0, abs=1e-12)
    assert np.isnan(metrics.si_rmse(x2, y2, mask=np.zeros((1, 2), bool)))


def test_angular_error_identical_orthogonal_and_intensity_blind():
    red = np.array([[1.0, 0.0, 0.0]])
    green = np.array([[0.0, 1.0, 0.0]])
    assert metrics.angular_error_deg(red, red) == 0.0
    assert metrics.angular_error_deg(red, green) == pytest.approx(90.0)
    # arccos(1 - eps) ~ sqrt(2 eps) = 2e-8 rad ~ 1e-6 degrees of float64 rounding
    assert metrics.angular_error_deg(5.0 * red, red) == pytest.approx(0.0, abs=1e-6)
    grey = np.array([[1.0, 1.0, 1.0]])
    assert metrics.angular_error_deg(red, grey) == pytest.approx(np.degrees(np.arccos(1 / np.sqrt(3))))


def test_shadow_direction_error():
    true = np.ones((21, 21))
    est = np.ones((21, 21))
    true[10, 15] = 0.0   # right of the contact point
    est[15, 10] = 0.0    # below it: a quarter turn off
    assert metrics.shadow_direction_error_deg(est, true, (10, 10)) == pytest.approx(90.0)
    assert metrics.shadow_direction_error_deg(true, true, (10, 10)) == 0.0
    assert np.isnan(metrics.shadow_direction_error_deg(np.ones((21, 21)), true, (10, 10)))
    # the true shadow 5 px from the contact: a direction at min_offset 4, none at 6
    assert metrics.shadow_direction_error_deg(est, true, (10, 10), min_offset_px=4.0) == pytest.approx(90.0)
    assert np.isnan(metrics.shadow_direction_error_deg(est, true, (10, 10), min_offset_px=6.0))
