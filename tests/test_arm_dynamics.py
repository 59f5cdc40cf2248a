"""PinocchioArm physics against independent numbers: RNEA, a hand computation, energy, servo."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest
from numpy.typing import NDArray

from fake_robot.arm import KinematicArm
from fake_robot.dynamics import PinocchioArm, UnstableServoError
from fake_robot.physics_config import PhysicsConfig
from kstpy.models import load_model, pinocchio_model

REHAB = np.array([0.0, 0.64, 0.0, -1.04, 0.0, 1.46, 0.0])
HORIZONTAL = np.array([0.0, math.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0])
EXACT_SERVO = PhysicsConfig(mass_error=0.0, com_error=(0.0, 0.0, 0.0))
FREE_ARM = PhysicsConfig(
    servo_enabled=False, viscous_friction=(0.0,) * 7, coulomb_friction=(0.0,) * 7
)
G = 9.81

# Set A (iiwa7-model.md 3.1): link masses and COM heights in their link frames, and the height of
# each link frame above A2 at q = 0 (table 1.2).
LINK_MASS = (4.031991, 3.394011, 4.031989, 1.529239, 2.403626, 0.259474)  # links 2..7
LINK_COM_Z = (0.086944, 0.123299, 0.086944, 0.076267, 0.004950, 0.013782)
FRAME_ABOVE_A2 = (0.0, 0.2075, 0.400, 0.6075, 0.800, 0.891)


def reference_postures() -> list[NDArray[np.float64]]:
    model = load_model()
    rng = np.random.default_rng(3)
    random = rng.uniform(0.6 * model.position_min, 0.6 * model.position_max, (3, 7))
    return [*model.homes.values(), *random]


def settle(arm: PinocchioArm, q: NDArray[np.float64], steps: int = 1500) -> None:
    arm.reset(q)
    for _ in range(steps):
        arm.step(q)


def energy(model: pin.Model, q: NDArray[np.float64], dq: NDArray[np.float64]) -> float:
    """Kinetic (links and rotors) plus potential energy [J]."""
    data = model.createData()
    mass = pin.crba(model, data, q)
    mass = np.triu(mass) + np.triu(mass, 1).T
    return float(0.5 * dq @ mass @ dq + pin.computePotentialEnergy(model, data, q))


@pytest.mark.parametrize("index", range(7))
def test_resting_torques_equal_rnea_at_reference_postures(index: int) -> None:
    q = reference_postures()[index]
    arm = PinocchioArm()
    settle(arm, q)
    model = pinocchio_model(load_model())
    expected = pin.rnea(model, model.createData(), arm.q, np.zeros(7), np.zeros(7))
    np.testing.assert_allclose(arm.measured_torques(), expected, atol=1e-6)
    np.testing.assert_allclose(arm.q, q, atol=2e-4)


def test_horizontal_arm_gravity_torques_match_a_hand_computation() -> None:
    """A2 = 90 deg lays the arm along +x: each COM's lever about A2 is its height at q = 0."""
    levers = [frame + com for frame, com in zip(FRAME_ABOVE_A2, LINK_COM_Z, strict=True)]
    a2 = -G * sum(m * lever for m, lever in zip(LINK_MASS, levers, strict=True))
    # A4 turns about -y, 0.40 m out along the arm; links 4..7 hang on it.
    a4 = G * sum(m * (lever - 0.400) for m, lever in zip(LINK_MASS[2:], levers[2:], strict=True))
    arm = PinocchioArm(config=EXACT_SERVO)
    arm.reset(HORIZONTAL)
    arm.step(HORIZONTAL)
    torques = arm.measured_torques()
    assert torques[1] == pytest.approx(a2, abs=1e-9)
    assert torques[3] == pytest.approx(a4, abs=1e-9)
    assert a2 == pytest.approx(-65.0, abs=0.5)  # the workspace maximum of section 5
    kinematic = KinematicArm()
    kinematic.reset(HORIZONTAL)
    assert kinematic.measured_torques()[1] == pytest.approx(a2, abs=1e-9)


def test_an_exact_servo_model_holds_the_arm_exactly_at_rest() -> None:
    arm = PinocchioArm(config=EXACT_SERVO)
    settle(arm, REHAB, steps=100)
    np.testing.assert_allclose(arm.q, REHAB, atol=1e-12)


def test_servo_model_error_leaves_a_small_gravity_sag() -> None:
    arm = PinocchioArm()
    settle(arm, REHAB)
    sag = arm.q - REHAB
    assert 1e-6 < np.max(np.abs(sag)) < 1e-4


def test_free_arm_without_gravity_conserves_energy_over_10_s() -> None:
    """Semi-implicit Euler, no servo, no friction: kinetic energy drifts < 1e-4 of itself."""
    config = dataclasses.replace(FREE_ARM, gravity=(0.0, 0.0, 0.0))
    arm = PinocchioArm(config=config)
    model = pinocchio_model(load_model())
    model.armature = arm.armature.copy()
    model.gravity.linear = np.zeros(3)
    q0 = np.array([0.2, 0.5, -0.3, -1.0, 0.4, 0.8, 0.0])
    arm.reset(q0, np.array([0.1, -0.05, 0.1, 0.08, -0.1, 0.1, 0.1]))
    start = energy(model, arm.q, arm.dq)
    drift = 0.0
    for step in range(10000):
        arm.step(q0)
        if step % 10 == 9:
            drift = max(drift, abs(energy(model, arm.q, arm.dq) - start))
    assert drift < 1e-4 * start


def test_free_hanging_arm_swings_with_bounded_energy_error_over_10_s() -> None:
    """Ceiling mount (gravity +z): q = 0 hangs stably; the swing's energy error stays < 1 %."""
    config = dataclasses.replace(FREE_ARM, gravity=(0.0, 0.0, G))
    arm = PinocchioArm(config=config)
    model = pinocchio_model(load_model())
    model.armature = arm.armature.copy()
    model.gravity.linear = np.array([0.0, 0.0, G])
    q0 = np.array([0.05, 0.15, -0.1, -0.2, 0.1, 0.2, 0.0])
    arm.reset(q0, np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1]))
    start = energy(model, arm.q, arm.dq)
    swing = start - energy(model, np.zeros(7), np.zeros(7))
    drift = 0.0
    for step in range(10000):
        arm.step(q0)
        if step % 10 == 9:
            drift = max(drift, abs(energy(model, arm.q, arm.dq) - start))
    assert swing > 0.5
    assert drift < 0.01 * swing


@pytest.mark.parametrize("joint", range(7))
def test_step_response_is_critically_damped_at_20_hz(joint: int) -> None:
    arm = PinocchioArm()
    settle(arm, REHAB, steps=500)
    start = arm.q
    target = REHAB.copy()
    target[joint] += 1e-3
    response = []
    for _ in range(200):
        arm.step(target)
        response.append((arm.q[joint] - start[joint]) / 1e-3)
    omega = 2.0 * math.pi * 20.0
    t = np.arange(1, 201) * 1e-3
    analytic = 1.0 - (1.0 + omega * t) * np.exp(-omega * t)
    np.testing.assert_allclose(response, analytic, atol=0.06)
    settled = np.flatnonzero(np.abs(np.array(response) - 1.0) > 0.02)[-1] * 1e-3
    assert settled == pytest.approx(5.83 / omega, abs=0.006)  # 2 % settling, 46 ms


def test_gains_follow_the_bandwidth_on_the_rehab_inertia() -> None:
    arm = PinocchioArm()
    omega = 2.0 * math.pi * 20.0
    np.testing.assert_allclose(arm.damping**2, 4.0 * arm.stiffness * arm.stiffness / omega**2)
    assert arm.stiffness[1] == pytest.approx(7.57 * omega**2, rel=0.01)  # diag M + A at rehab


def test_too_much_damping_for_the_step_size_is_rejected_naming_kd_and_the_joint() -> None:
    damping = (500.0, 500.0, 500.0, 500.0, 500.0, 500.0, 3000.0)
    with pytest.raises(UnstableServoError, match=r"joint A7: kd = 3000"):
        PinocchioArm(config=PhysicsConfig(damping=damping))


def test_too_much_stiffness_for_the_step_size_is_rejected_naming_kp() -> None:
    stiffness = (1e4, 1e4, 1e4, 1e4, 3e6, 1e4, 1e4)
    with pytest.raises(UnstableServoError, match=r"joint A5: kp = 3e\+06"):
        PinocchioArm(config=PhysicsConfig(stiffness=stiffness, damping=(100.0,) * 7))


def test_unstable_error_is_a_value_error() -> None:
    assert issubclass(UnstableServoError, ValueError)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("mass_error", -1.2, "mass_error = -1.2"),
        ("physics_dt", 0.0, "physics_dt"),
        ("stiffness", (1.0, 1.0, 1.0, -1.0, 1.0, 1.0, 1.0), "stiffness of joint A4"),
        ("bandwidth_hz", math.inf, "bandwidth_hz"),
        ("rotor_inertia", (1e-4,) * 6, "7 values"),
        ("slow_period", 0, "slow_period"),
    ],
)
def test_bad_physics_parameters_are_rejected_naming_the_value(
    field: str, value: object, message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        PhysicsConfig(**{field: value})  # type: ignore[arg-type]


def test_motors_off_let_the_arm_fall() -> None:
    arm = PinocchioArm(config=PhysicsConfig(servo_enabled=False))
    arm.reset(REHAB)
    for _ in range(100):
        arm.step(REHAB)
    np.testing.assert_array_equal(arm.motor_torques(), 0.0)
    assert arm.q[1] > REHAB[1] + 0.01  # A2 tips forward under gravity


def test_sensor_reads_motor_torque_minus_friction_and_rotor_torque() -> None:
    arm = PinocchioArm()
    arm.reset(REHAB)
    target = REHAB + 0.002
    for _ in range(5):
        arm.step(target)
    model = pinocchio_model(load_model())
    data = model.createData()
    q_before, dq_before = arm.q, arm.dq
    arm.step(target)
    acceleration = (arm.dq - dq_before) / 1e-3
    link_side = pin.rnea(model, data, q_before, dq_before, acceleration)
    np.testing.assert_allclose(arm.measured_torques(), link_side, atol=1e-6)
