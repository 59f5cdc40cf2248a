"""The ideal position-controlled arm and the set-point check shared by every arm."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from fake_robot.arm import KinematicArm, UnsafeCommandError, check_joint_positions
from kstpy.models import load_model, pinocchio_model

REHAB = np.array([0.0, 0.64, 0.0, -1.04, 0.0, 1.46, 0.0])


def test_reaches_a_near_set_point_in_one_step() -> None:
    arm = KinematicArm()
    target = np.full(7, 1e-4)
    arm.step(target)
    np.testing.assert_array_equal(arm.q, target)
    np.testing.assert_allclose(arm.dq, target / 1e-3)


def test_step_is_clipped_to_the_velocity_limits() -> None:
    arm = KinematicArm()
    arm.step(np.full(7, 1.0))
    np.testing.assert_allclose(arm.q, load_model().velocity_max * 1e-3, rtol=1e-15)
    np.testing.assert_allclose(arm.dq, load_model().velocity_max, rtol=1e-12)


def test_measured_torques_are_the_gravity_torques_at_the_rehab_posture() -> None:
    arm = KinematicArm()
    arm.reset(REHAB)
    model = pinocchio_model(load_model())
    expected = pin.rnea(model, model.createData(), REHAB, np.zeros(7), np.zeros(7))
    np.testing.assert_allclose(arm.measured_torques(), expected, atol=1e-12)
    assert arm.measured_torques()[1] == pytest.approx(-45.9, abs=0.2)


def test_flange_pose_at_zero_is_straight_up() -> None:
    pose = KinematicArm().flange_pose()
    np.testing.assert_allclose(pose[:3, 3], [0.0, 0.0, 1.266], atol=1e-15)


def test_state_getters_return_copies() -> None:
    arm = KinematicArm()
    arm.q[0] = 1.0
    assert arm.q[0] == 0.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 3.0])
def test_unsafe_set_point_is_rejected_and_the_arm_does_not_move(bad: float) -> None:
    arm = KinematicArm()
    target = np.zeros(7)
    target[3] = bad
    with pytest.raises(UnsafeCommandError, match="joint A4"):
        arm.step(target)
    np.testing.assert_array_equal(arm.q, np.zeros(7))


def test_set_point_of_wrong_shape_is_rejected() -> None:
    with pytest.raises(UnsafeCommandError, match="shape"):
        check_joint_positions(np.zeros(6), load_model())


def test_set_point_on_the_limit_is_accepted() -> None:
    model = load_model()
    check_joint_positions(model.position_max, model)
    check_joint_positions(model.position_min, model)


def test_unsafe_command_error_is_a_value_error() -> None:
    assert issubclass(UnsafeCommandError, ValueError)
