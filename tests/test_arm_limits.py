"""PinocchioArm never leaves its limits: set-point checks, torque saturation, speed, joint stops."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from fake_robot.arm import UnsafeCommandError
from fake_robot.dynamics import PinocchioArm
from fake_robot.patient import Patient, patient_preset
from fake_robot.physics_config import PhysicsConfig
from kstpy.models import load_model

MODEL = load_model()
REHAB = np.array(MODEL.homes["rehab"])


def joint_value(index: int) -> st.SearchStrategy[float]:
    low, high = float(MODEL.position_min[index]), float(MODEL.position_max[index])
    return st.one_of(st.sampled_from([low, high, 0.0]), st.floats(low, high))


SET_POINTS = st.tuples(*(joint_value(i) for i in range(7))).map(np.array)
SEQUENCES = st.lists(st.tuples(SET_POINTS, st.integers(1, 60)), min_size=1, max_size=8)


def within_limits(arm: PinocchioArm) -> None:
    q, dq, tau = arm.q, arm.dq, arm.motor_torques()
    assert np.all(q >= MODEL.position_min), q
    assert np.all(q <= MODEL.position_max), q
    assert np.all(np.abs(dq) <= MODEL.velocity_max), dq
    assert np.all(np.abs(tau) <= MODEL.torque_max), tau


@settings(max_examples=40, deadline=None)
@given(sequence=SEQUENCES, seed=st.integers(0, 2**16))
def test_random_set_point_sequences_never_leave_the_limits(
    sequence: list[tuple[NDArray[np.float64], int]], seed: int
) -> None:
    arm = PinocchioArm(patient=Patient(patient_preset("stroke-spastic"), seed=seed))
    arm.reset(REHAB)
    arm.start_session()
    for set_point, steps in sequence:
        for _ in range(steps):
            arm.step(set_point)
            within_limits(arm)


def test_a_far_set_point_saturates_the_torque_and_clamps_the_speed() -> None:
    arm = PinocchioArm()
    arm.reset(REHAB)
    target = REHAB.copy()
    target[0] = MODEL.position_max[0]
    speeds, torques = [], []
    for _ in range(400):
        arm.step(target)
        speeds.append(arm.dq[0])
        torques.append(arm.motor_torques()[0])
    assert max(torques) == MODEL.torque_max[0]
    assert max(speeds) == MODEL.velocity_max[0]


def test_a_falling_free_arm_stops_at_its_joint_stop() -> None:
    arm = PinocchioArm(config=PhysicsConfig(servo_enabled=False))
    arm.reset(REHAB)
    for _ in range(3000):
        arm.step(REHAB)
    a2 = arm.q[1]
    assert a2 == MODEL.position_max[1]
    for _ in range(100):
        arm.step(REHAB)
        assert arm.q[1] == MODEL.position_max[1]


def test_set_point_on_the_joint_limit_is_held() -> None:
    arm = PinocchioArm()
    target = MODEL.position_max.copy()
    target[[1, 3, 5]] = 0.0
    arm.reset(target)
    for _ in range(500):
        arm.step(target)
        within_limits(arm)
    np.testing.assert_allclose(arm.q, target, atol=1e-3)


@pytest.mark.parametrize(
    "bad",
    [math.nan, math.inf, -math.inf, 2.1, -3.1],
    ids=["nan", "inf", "-inf", "above", "below"],
)
def test_unsafe_set_points_are_rejected_before_they_move_the_arm(bad: float) -> None:
    arm = PinocchioArm(patient=Patient(patient_preset("healthy"), seed=0))
    arm.reset(REHAB)
    for _ in range(10):
        arm.step(REHAB)
    q, dq = arm.q, arm.dq
    target = REHAB.copy()
    target[5] = bad
    with pytest.raises(UnsafeCommandError, match="joint A6"):
        arm.step(target)
    np.testing.assert_array_equal(arm.q, q)
    np.testing.assert_array_equal(arm.dq, dq)


@pytest.mark.parametrize(
    "bad", [np.zeros(6), np.zeros((7, 1)), np.array(["0"] * 7), "home"], ids=str
)
def test_malformed_set_points_are_rejected(bad: object) -> None:
    arm = PinocchioArm()
    with pytest.raises(UnsafeCommandError):
        arm.step(bad)  # type: ignore[arg-type]


def test_a_list_set_point_is_accepted() -> None:
    arm = PinocchioArm()
    arm.reset(REHAB)
    arm.step(REHAB.tolist())
    np.testing.assert_allclose(arm.q, REHAB, atol=1e-4)


def test_reset_outside_the_range_or_too_fast_is_rejected() -> None:
    arm = PinocchioArm()
    with pytest.raises(UnsafeCommandError, match="reset posture for joint A2"):
        arm.reset(np.array([0.0, 2.2, 0.0, 0.0, 0.0, 0.0, 0.0]))
    with pytest.raises(UnsafeCommandError, match="velocity"):
        arm.reset(REHAB, np.full(7, 5.0))
