"""KUKA A, B, C angles, the Pose type and the arc geometry (kstpy.kinematics_frames)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from kstpy.kinematics_frames import Pose, abc_from_matrix, arc_via_points, matrix_from_abc

angles = st.floats(-math.pi + 1e-6, math.pi - 1e-6)
pitch = st.floats(-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3)


def rz(t: float) -> np.ndarray:
    return np.array([[math.cos(t), -math.sin(t), 0], [math.sin(t), math.cos(t), 0], [0, 0, 1]])


def ry(t: float) -> np.ndarray:
    return np.array([[math.cos(t), 0, math.sin(t)], [0, 1, 0], [-math.sin(t), 0, math.cos(t)]])


def rx(t: float) -> np.ndarray:
    return np.array([[1, 0, 0], [0, math.cos(t), -math.sin(t)], [0, math.sin(t), math.cos(t)]])


def test_a_alone_rotates_about_z() -> None:
    np.testing.assert_allclose(
        matrix_from_abc(math.pi / 2, 0, 0) @ [1, 0, 0], [0, 1, 0], atol=1e-15
    )


def test_b_alone_rotates_about_y() -> None:
    np.testing.assert_allclose(
        matrix_from_abc(0, math.pi / 2, 0) @ [0, 0, 1], [1, 0, 0], atol=1e-15
    )


def test_c_alone_rotates_about_x() -> None:
    np.testing.assert_allclose(
        matrix_from_abc(0, 0, math.pi / 2) @ [0, 1, 0], [0, 0, 1], atol=1e-15
    )


@given(angles, pitch, angles)
def test_matrix_is_rz_ry_rx(a: float, b: float, c: float) -> None:
    np.testing.assert_allclose(matrix_from_abc(a, b, c), rz(a) @ ry(b) @ rx(c), atol=1e-12)


@given(angles, pitch, angles)
def test_abc_round_trips_through_the_matrix(a: float, b: float, c: float) -> None:
    np.testing.assert_allclose(abc_from_matrix(matrix_from_abc(a, b, c)), (a, b, c), atol=1e-9)


def test_at_the_singularity_c_is_zero_and_the_rotation_is_kept() -> None:
    r = matrix_from_abc(0.3, math.pi / 2, 0.2)
    a, b, c = abc_from_matrix(r)
    assert c == 0.0
    assert b == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(matrix_from_abc(a, b, c), r, atol=1e-12)


def test_pose_matrix_round_trip() -> None:
    pose = Pose(500.0, -120.5, 300.25, 0.5, -0.25, 2.0)
    back = Pose.from_matrix(pose.matrix())
    np.testing.assert_allclose(back.values(), pose.values(), atol=1e-12)
    assert pose.matrix()[:3, 3].tolist() == [500.0, -120.5, 300.25]


def test_pose_from_values_needs_six() -> None:
    with pytest.raises(ValueError, match="6 values"):
        Pose.from_values([1.0, 2.0])


def test_pose_exposes_position_and_abc_arrays() -> None:
    pose = Pose(1.0, 2.0, 3.0, 0.1, 0.2, 0.3)
    assert pose.position.tolist() == [1.0, 2.0, 3.0]
    assert pose.abc.tolist() == [0.1, 0.2, 0.3]


def test_quarter_arc_about_z() -> None:
    start = Pose(600.0, 0.0, 300.0, 0.0, 3.1, 0.0)
    aux, end = arc_via_points(start, (500.0, 0.0, 0.0), (0.0, 0.0, 1.0), math.pi / 2)
    r = 100.0 / math.sqrt(2.0)
    np.testing.assert_allclose(aux.position, [500.0 + r, r, 300.0], atol=1e-9)
    np.testing.assert_allclose(end.position, [500.0, 100.0, 300.0], atol=1e-9)
    assert end.abc.tolist() == start.abc.tolist()


def test_negative_angle_turns_clockwise() -> None:
    start = Pose(600.0, 0.0, 300.0, 0.0, 0.0, 0.0)
    _, end = arc_via_points(start, (500.0, 0.0, 300.0), (0.0, 0.0, 2.0), -math.pi / 2)
    np.testing.assert_allclose(end.position, [500.0, -100.0, 300.0], atol=1e-9)


def test_a_centre_off_the_start_plane_keeps_the_radius() -> None:
    """The clients treat start - centre as perpendicular to the axis; the arc here does not."""
    start = Pose(600.0, 0.0, 300.0, 0.0, 0.0, 0.0)
    aux, end = arc_via_points(start, (500.0, 0.0, 0.0), (0.0, 0.0, 1.0), math.pi)
    for p in (aux, end):
        assert p.z == pytest.approx(300.0)
        assert math.hypot(p.x - 500.0, p.y) == pytest.approx(100.0)


@pytest.mark.parametrize("angle", [0.0, 2 * math.pi, -7.0])
def test_arc_angle_must_be_inside_one_turn(angle: float) -> None:
    with pytest.raises(ValueError, match="arc angle"):
        arc_via_points(Pose(1, 0, 0, 0, 0, 0), (0, 0, 0), (0, 0, 1), angle)


def test_arc_refuses_a_start_on_the_axis() -> None:
    with pytest.raises(ValueError, match="radius zero"):
        arc_via_points(Pose(0, 0, 5, 0, 0, 0), (0, 0, 0), (0, 0, 1), 1.0)


def test_arc_refuses_a_zero_axis() -> None:
    with pytest.raises(ValueError, match="axis"):
        arc_via_points(Pose(1, 0, 0, 0, 0, 0), (0, 0, 0), (0, 0, 0), 1.0)
