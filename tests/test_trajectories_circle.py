"""The 3-circle task's geometry and timing (controller.trajectories.circle)."""

from __future__ import annotations

import numpy as np
import pytest

from controller.trajectories.circle import (
    Circle,
    circle_positions,
    circle_start_phase,
    phase_profile,
)
from controller.trajectories.profiles import hold_ends, minimum_jerk

RATE = 1000.0  # Hz, fine enough for finite differences


def _phase() -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(24001) / RATE
    return t, phase_profile(t, total_angle=6 * np.pi, duration=24.0, ramp=2.0)


def test_phase_goes_round_the_loops_exactly() -> None:
    _, phase = _phase()
    assert phase[0] == 0.0
    assert phase[-1] == pytest.approx(6 * np.pi, abs=1e-12)
    assert np.all(np.diff(phase) >= 0.0)


def test_phase_starts_and_stops_with_zero_speed_and_acceleration() -> None:
    _, phase = _phase()
    speed = np.gradient(phase, 1.0 / RATE)
    acceleration = np.gradient(speed, 1.0 / RATE)
    cruise = 6 * np.pi / 22.0
    assert abs(speed[0]) < 1e-6 * cruise
    assert abs(speed[-1]) < 1e-6 * cruise
    assert abs(acceleration[1]) < 1e-3
    assert abs(acceleration[-2]) < 1e-3


def test_phase_cruises_at_constant_speed_between_the_ramps() -> None:
    t, phase = _phase()
    speed = np.gradient(phase, 1.0 / RATE)
    middle = (t > 2.0) & (t < 22.0)
    np.testing.assert_allclose(speed[middle], 6 * np.pi / 22.0, rtol=1e-9)
    assert np.abs(np.diff(speed)).max() < 1e-3  # no speed step anywhere


def test_ramp_longer_than_half_the_duration_is_refused() -> None:
    with pytest.raises(ValueError, match="ramp"):
        phase_profile(np.zeros(1), 2 * np.pi, duration=10.0, ramp=6.0)


def test_circle_points_lie_on_the_circle_in_its_plane() -> None:
    circle = Circle(centre=np.array([0.5, 0.1, 0.4]), radius=0.1, normal=np.array([0.0, 1.0, 1.0]))
    t, points = circle_positions(circle, loops=3, duration=24.0, ramp=2.0, rate=30.0)
    offset = points - circle.centre
    np.testing.assert_allclose(np.linalg.norm(offset, axis=1), 0.1, atol=1e-12)
    np.testing.assert_allclose(offset @ circle.normal, 0.0, atol=1e-12)
    assert t.size == 721
    np.testing.assert_allclose(points[-1], points[0], atol=1e-12)


def test_circle_turns_counter_clockwise_about_its_normal() -> None:
    circle = Circle(centre=np.zeros(3), radius=1.0, normal=np.array([0.0, 0.0, 1.0]))
    _, points = circle_positions(circle, loops=1, duration=4.0, ramp=1.0, rate=30.0)
    swept = np.cross(points[:-1], points[1:])[:, 2]
    assert np.all(swept >= 0.0)


def test_start_phase_is_the_nearest_circle_point() -> None:
    circle = Circle(centre=np.array([0.5, 0.0, 0.4]), radius=0.1, normal=np.array([0.0, 0.0, 1.0]))
    phase, distance = circle_start_phase(circle, np.array([0.5, 0.2, 0.45]))
    np.testing.assert_allclose(circle.point(np.zeros(1), phase)[0], [0.5, 0.1, 0.4], atol=1e-12)
    assert distance == pytest.approx(np.hypot(0.1, 0.05))


def test_hold_ends_keeps_the_end_values_and_brings_the_curve_to_rest() -> None:
    t = np.arange(301) / 100.0
    curve = np.column_stack([np.sin(t), t**2])
    held = hold_ends(t, curve, blend=0.5)
    np.testing.assert_allclose(held[[0, -1]], curve[[0, -1]], atol=1e-15)
    np.testing.assert_allclose(held[100:200], curve[100:200], atol=1e-15)
    step = np.abs(np.diff(held, axis=0))
    assert step[0].max() < 1e-6
    assert step[-1].max() < 1e-5


def test_minimum_jerk_runs_from_0_to_1_with_flat_ends() -> None:
    s = minimum_jerk(np.array([-1.0, 0.0, 0.5, 1.0, 2.0]))
    np.testing.assert_allclose(s, [0.0, 0.0, 0.5, 1.0, 1.0])
    slope = np.gradient(minimum_jerk(np.linspace(0.0, 1.0, 1001)), 1e-3)
    assert abs(slope[0]) < 1e-5
    assert abs(slope[-1]) < 1e-5
