"""The patient on the handle as the arms see it: J^T F, sensor readings, sessions, seeds."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from numpy.typing import NDArray

from fake_robot.arm import KinematicArm
from fake_robot.dynamics import PinocchioArm
from fake_robot.patient import Patient, PatientConfig, patient_preset
from kstpy.models import load_model, pinocchio_model

REHAB = np.array(load_model().homes["rehab"])
GRAVITY = np.array([0.0, 0.0, -9.81])
STATIC_PATIENT = PatientConfig(arm_mass=3.5, stiffness=400.0, rest_offset=(-0.03, 0.02, -0.04))


def flange_jacobian(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Independent model from the URDF: flange Jacobian with base-aligned axes, (6, 7)."""
    model = pinocchio_model(load_model())
    frame = model.getFrameId("flange")
    return np.asarray(
        pin.computeFrameJacobian(model, model.createData(), q, frame, pin.LOCAL_WORLD_ALIGNED)
    )


def circle_set_point(step: int) -> NDArray[np.float64]:
    phase = 2.0 * np.pi * 0.5 * step * 1e-3
    return REHAB + 0.15 * np.array([np.sin(phase), 0.5 * np.cos(phase), 0, np.sin(phase), 0, 0, 0])


def drive(arm: PinocchioArm | KinematicArm, steps: int) -> NDArray[np.float64]:
    """Follow the circle-like set-point from its start; return q per step, (steps, 7)."""
    arm.reset(circle_set_point(0))
    arm.start_session()
    trajectory = np.empty((steps, 7))
    for step in range(steps):
        arm.step(circle_set_point(step))
        trajectory[step] = arm.q
    return trajectory


@pytest.mark.parametrize("name", ["healthy", "stroke-mild", "stroke-spastic"])
def test_external_torques_are_j_transpose_of_the_external_wrench(name: str) -> None:
    arm = PinocchioArm(patient=Patient(patient_preset(name), seed=1))
    drive(arm, 777)
    wrench = arm.external_wrench()
    assert np.linalg.norm(wrench[:3]) > 5.0
    np.testing.assert_array_equal(wrench[3:], 0.0)
    np.testing.assert_allclose(
        arm.external_torques(), flange_jacobian(arm.q).T @ wrench, rtol=0, atol=1e-9
    )


def test_at_rest_the_wrench_is_the_patient_force_plus_the_arm_weight() -> None:
    patient = Patient(STATIC_PATIENT, seed=0)
    arm = PinocchioArm(patient=patient)
    arm.reset(REHAB)
    for _ in range(2000):
        arm.step(REHAB)
    position = arm.flange_pose()[:3, 3]
    spring = 400.0 * (patient.rest_position - position)
    np.testing.assert_allclose(arm.external_wrench()[:3], spring + 3.5 * GRAVITY, atol=1e-3)


def test_at_rest_the_sensors_read_gravity_minus_the_external_torques() -> None:
    arm = PinocchioArm(patient=Patient(STATIC_PATIENT, seed=0))
    arm.reset(REHAB)
    for _ in range(2000):
        arm.step(REHAB)
    model = pinocchio_model(load_model())
    gravity = pin.computeGeneralizedGravity(model, model.createData(), arm.q)
    np.testing.assert_allclose(arm.measured_torques(), gravity - arm.external_torques(), atol=1e-3)


def test_a_3_5_kg_arm_adds_the_probe_torques_at_a2_and_a4() -> None:
    """Section 5: a 3.5 kg arm on the flange adds 21.9 N m at A2 and 13.7 N m at A4."""
    arm = PinocchioArm(patient=Patient(PatientConfig(arm_mass=3.5), seed=0))
    arm.reset(REHAB)
    for _ in range(1000):
        arm.step(REHAB)
    external = arm.external_torques()
    assert external[1] == pytest.approx(21.9, abs=0.1)
    assert external[3] == pytest.approx(-13.7, abs=0.1)
    gravity = arm.measured_torques() + external
    assert gravity[1] == pytest.approx(-45.9, abs=0.2)


def test_the_patient_pushes_the_stiff_servo_off_its_set_point_by_under_a_milliradian() -> None:
    arm = PinocchioArm(patient=Patient(patient_preset("stroke-spastic"), seed=0))
    arm.reset(REHAB)
    for _ in range(1000):
        arm.step(REHAB)
    offset = np.abs(arm.q - REHAB)
    assert 1e-5 < offset.max() < 1e-3


def test_the_same_seed_replays_the_same_arm_trajectory() -> None:
    first = drive(PinocchioArm(patient=Patient(patient_preset("stroke-mild"), seed=9)), 600)
    second = drive(PinocchioArm(patient=Patient(patient_preset("stroke-mild"), seed=9)), 600)
    np.testing.assert_array_equal(first, second)


def test_each_session_disturbs_the_arm_differently() -> None:
    arm = PinocchioArm(patient=Patient(patient_preset("stroke-mild"), seed=9))
    first, second = drive(arm, 600), drive(arm, 600)
    assert np.max(np.abs(first - second)) > 1e-6


def test_no_patient_no_external_wrench() -> None:
    arm = PinocchioArm()
    drive(arm, 50)
    np.testing.assert_array_equal(arm.external_wrench(), 0.0)
    np.testing.assert_array_equal(arm.external_torques(), 0.0)


def test_patient_time_step_must_match_the_physics_step() -> None:
    with pytest.raises(ValueError, match="differs from physics_dt"):
        PinocchioArm(patient=Patient(patient_preset("healthy"), dt=2e-3))
    with pytest.raises(ValueError, match="differs from physics_dt"):
        KinematicArm(patient=Patient(patient_preset("healthy"), dt=2e-3))


def test_kinematic_arm_reports_the_patient_wrench_quasi_statically() -> None:
    patient = Patient(STATIC_PATIENT, seed=0)
    arm = KinematicArm(patient=patient)
    arm.reset(REHAB)
    arm.step(REHAB)
    wrench = arm.external_wrench()
    position = arm.flange_pose()[:3, 3]
    np.testing.assert_allclose(
        wrench[:3], 400.0 * (patient.rest_position - position) + 3.5 * GRAVITY, atol=1e-9
    )
    external = flange_jacobian(arm.q).T @ wrench
    np.testing.assert_allclose(arm.external_torques(), external, atol=1e-9)
    model = pinocchio_model(load_model())
    gravity = pin.computeGeneralizedGravity(model, model.createData(), arm.q)
    np.testing.assert_allclose(arm.measured_torques(), gravity - external, atol=1e-9)


def test_right_after_reset_the_sensors_read_the_holding_torques() -> None:
    arm = PinocchioArm(patient=Patient(STATIC_PATIENT, seed=0))
    arm.reset(REHAB)
    model = pinocchio_model(load_model())
    gravity = pin.computeGeneralizedGravity(model, model.createData(), REHAB)
    np.testing.assert_allclose(arm.measured_torques(), gravity - arm.external_torques(), atol=1e-9)
