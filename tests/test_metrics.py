"""controller.metrics against hand-computed arrays."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from controller.metrics import (
    IterationMetrics,
    converged,
    iteration_metrics,
    max_tracking_error_rate,
)

# Three samples, two joints. Joint 0 stays far from zero, joint 1 passes through 0 rad.
Y_D = np.array([[1.0, 0.0], [2.0, 0.02], [-0.5, 0.2]])
Y = np.array([[1.1, 0.01], [1.9, 0.02], [-0.5, 0.17]])
# errors: joint 0: 0.1, -0.1, 0 ; joint 1: 0.01, 0, -0.03


def test_rate_is_eq_46_where_the_desired_angle_is_above_the_floor() -> None:
    rate = max_tracking_error_rate(Y, Y_D, rate_floor=0.05)
    # joint 0: max(0.1/1, 0.1/2, 0/0.5) = 0.1
    assert rate[0] == pytest.approx(0.1)


def test_rate_divides_by_the_floor_where_the_desired_angle_is_near_zero() -> None:
    rate = max_tracking_error_rate(Y, Y_D, rate_floor=0.05)
    # joint 1: max(0.01/0.05, 0/0.05, 0.03/0.2) = 0.2
    assert rate[1] == pytest.approx(0.2)


def test_a_smaller_floor_makes_the_near_zero_ratio_larger() -> None:
    rate = max_tracking_error_rate(Y, Y_D, rate_floor=0.001)
    assert rate[1] == pytest.approx(0.01 / 0.001)


def test_rate_at_y_d_exactly_zero_is_finite() -> None:
    rate = max_tracking_error_rate(np.array([[1e-3]]), np.array([[0.0]]))
    assert rate[0] == pytest.approx(1e-3 / 0.05)


@pytest.mark.parametrize("floor", [0.0, -0.1, math.nan, math.inf])
def test_rate_floor_must_be_positive_and_finite(floor: float) -> None:
    with pytest.raises(ValueError, match="rate_floor"):
        max_tracking_error_rate(Y, Y_D, rate_floor=floor)


def test_rate_rejects_mismatched_shapes() -> None:
    with pytest.raises(ValueError, match="equal shapes"):
        max_tracking_error_rate(Y, Y_D[:2])


def test_iteration_metrics_max_abs_and_rms() -> None:
    metrics = iteration_metrics(Y, Y_D)
    np.testing.assert_allclose(metrics.max_abs_error_rad, [0.1, 0.03])
    np.testing.assert_allclose(
        metrics.rms_error_rad, [math.sqrt(0.02 / 3), math.sqrt((1e-4 + 9e-4) / 3)]
    )
    np.testing.assert_allclose(metrics.max_error_rate, [0.1, 0.2])


def test_iteration_metrics_of_perfect_tracking_are_zero() -> None:
    metrics = iteration_metrics(Y_D, Y_D)
    assert metrics.max_error_rate.tolist() == [0.0, 0.0]
    assert metrics.rms_error_rad.tolist() == [0.0, 0.0]


def test_metrics_round_trip_through_json() -> None:
    metrics = iteration_metrics(Y, Y_D)
    data = json.loads(json.dumps(metrics.to_dict()))
    back = IterationMetrics.from_dict(data)
    for name in ("max_error_rate", "max_abs_error_rad", "rms_error_rad"):
        np.testing.assert_array_equal(getattr(back, name), getattr(metrics, name))
    assert data["max_abs_error_rad"] == pytest.approx([0.1, 0.03])


def test_metrics_from_dict_names_a_missing_field() -> None:
    with pytest.raises(ValueError, match="rms_error_rad"):
        IterationMetrics.from_dict({"max_error_rate": [0.1], "max_abs_error_rad": [0.1]})


def test_metrics_arrays_are_read_only() -> None:
    metrics = iteration_metrics(Y, Y_D)
    with pytest.raises(ValueError, match="read-only"):
        metrics.max_error_rate[0] = 0.0


def test_converged_when_every_joint_is_at_or_under_the_thresholds() -> None:
    metrics = IterationMetrics(np.array([0.1, 0.2]), np.array([0.1, 0.03]), np.array([0.05, 0.01]))
    assert converged(metrics, max_error_rate=0.2)
    assert converged(metrics, max_error_rate=0.2, max_abs_error_rad=0.1)
    assert converged(metrics, max_abs_error_rad=[0.1, 0.03])


def test_not_converged_when_one_joint_is_over_a_threshold() -> None:
    metrics = IterationMetrics(np.array([0.1, 0.2]), np.array([0.1, 0.03]), np.array([0.05, 0.01]))
    assert not converged(metrics, max_error_rate=0.15)
    assert not converged(metrics, max_error_rate=0.3, max_abs_error_rad=0.05)


def test_not_converged_with_a_nan_metric() -> None:
    metrics = IterationMetrics(np.array([math.nan, 0.0]), np.zeros(2), np.zeros(2))
    assert not converged(metrics, max_error_rate=1.0)


def test_converged_needs_a_threshold() -> None:
    with pytest.raises(ValueError, match="give max_error_rate"):
        converged(iteration_metrics(Y, Y_D))
