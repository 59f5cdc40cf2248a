"""fake_robot.compiled against Pinocchio, and the compiled arm against the Python path.

The kernels are checked part by part against Pinocchio's own algorithms at seeded random states,
then whole servo sessions of the compiled :class:`PinocchioArm` against the same arm with
``PhysicsConfig(compiled=False)`` (every step through ``pin.aba`` and NumPy): same trajectory,
same torque readings, same refusals.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from numpy.typing import NDArray

from fake_robot import compiled
from fake_robot.dynamics import PinocchioArm
from fake_robot.motion import HoldPosition, ServoTracker
from fake_robot.patient import Patient, patient_preset
from fake_robot.physics_config import PhysicsConfig
from kstpy.models import load_model

MODEL = load_model()
REHAB = np.array(MODEL.homes["rehab"])


def _arm(patient: str = "stroke-spastic", compiled_steps: bool = True) -> PinocchioArm:
    arm = PinocchioArm(
        MODEL,
        PhysicsConfig(compiled=compiled_steps),
        patient=Patient(patient_preset(patient), seed=11),
    )
    arm.reset(REHAB)
    arm.start_session()
    return arm


def _random_states(count: int) -> list[tuple[NDArray[np.float64], ...]]:
    rng = np.random.default_rng(2024)
    return [
        (
            rng.uniform(MODEL.position_min, MODEL.position_max),
            rng.uniform(-MODEL.velocity_max, MODEL.velocity_max),
            rng.uniform(-np.asarray(MODEL.torque_max), np.asarray(MODEL.torque_max)),
        )
        for _ in range(count)
    ]


@pytest.mark.parametrize("patient", ["none", "stroke-spastic"])
def test_forward_dynamics_matches_pinocchio_aba(patient: str) -> None:
    arm = _arm(patient)
    model, data = arm._model, arm._model.createData()
    chain = compiled.chain_from_pinocchio(model, arm._servo_model, arm._flange_id)
    scratch = compiled.make_scratch(MODEL.dof)
    ddq = np.zeros(MODEL.dof)
    for q, dq, tau in _random_states(50):
        compiled.aba(chain, q, dq, tau, scratch, ddq)
        expected = pin.aba(model, data, q, dq, tau)
        np.testing.assert_allclose(ddq, expected, rtol=1e-10, atol=1e-9)


def test_servo_gravity_and_flange_jacobian_match_pinocchio() -> None:
    arm = _arm()
    chain = compiled.chain_from_pinocchio(arm._model, arm._servo_model, arm._flange_id)
    scratch = compiled.make_scratch(MODEL.dof)
    servo_data, data = arm._servo_model.createData(), arm._model.createData()
    gravity, position = np.zeros(MODEL.dof), np.zeros(3)
    for q, _, _ in _random_states(50):
        compiled.gravity_torques(chain, q, scratch, gravity)
        expected = pin.computeGeneralizedGravity(arm._servo_model, servo_data, q)
        np.testing.assert_allclose(gravity, expected, rtol=1e-12, atol=1e-10)
        compiled.flange_jacobian(chain, q, scratch, position)
        jacobian = pin.computeFrameJacobian(
            arm._model, data, q, arm._flange_id, pin.LOCAL_WORLD_ALIGNED
        )
        np.testing.assert_allclose(scratch.jacobian, jacobian[:3], atol=1e-12)
        np.testing.assert_allclose(position, data.oMf[arm._flange_id].translation, atol=1e-12)
    # the servo model is deliberately off: its gravity differs from the arm's
    assert not np.allclose(gravity, pin.computeGeneralizedGravity(arm._model, data, q))


def _session(arm: PinocchioArm, samples: int, shaped: bool = True) -> NDArray[np.float64]:
    """Servo a sine on every joint for ``samples`` 33-step periods; the readings per sample."""
    target = REHAB.copy()
    law = ServoTracker(MODEL, target, arm.q, arm.physics_dt, shaped=shaped)
    rows = []
    for k in range(samples):
        target[:] = REHAB + 0.3 * np.sin(2 * np.pi * 0.5 * k / 30 + np.arange(MODEL.dof))
        taken, error = arm.run(law, 33)
        assert (taken, error) == (33, None)
        rows.append(
            np.concatenate(
                [arm.q, arm.dq, arm.measured_torques(), arm.external_torques(), arm.motor_torques()]
            )
        )
    return np.array(rows)


@pytest.mark.parametrize("shaped", [True, False])
def test_a_servo_session_is_the_same_compiled_and_in_python(shaped: bool) -> None:
    # 10 s: 10 000 steps cross the patient's 4096-step blocks twice; the spastic patient's
    # catch fires on the fast stretches.
    fast = _session(_arm(), 300, shaped)
    reference = _session(_arm(compiled_steps=False), 300, shaped)
    np.testing.assert_allclose(fast[:, :7], reference[:, :7], atol=1e-12)  # q, rad
    np.testing.assert_allclose(fast[:, 7:14], reference[:, 7:14], atol=1e-10)  # dq, rad/s
    np.testing.assert_allclose(fast[:, 14:], reference[:, 14:], atol=1e-8)  # torques, N m
    assert np.ptp(fast[:, 21:28], axis=0).max() > 1.0  # the patient's torques vary


def test_hold_and_limits_are_the_same_compiled_and_in_python() -> None:
    arms = [_arm("healthy"), _arm("healthy", compiled_steps=False)]
    edge = REHAB.copy()
    edge[1] = MODEL.position_max[1]  # hold at A2's upper limit: the hard stop engages
    for arm in arms:
        assert arm.run(HoldPosition(edge), 2000) == (2000, None)
    np.testing.assert_allclose(arms[0].q, arms[1].q, atol=1e-12)
    np.testing.assert_allclose(arms[0].dq, arms[1].dq, atol=1e-10)
    assert arms[0].q[1] <= MODEL.position_max[1]


def test_a_set_point_leaving_the_range_is_refused_the_same_way() -> None:
    results = []
    for arm in (_arm(), _arm(compiled_steps=False)):
        target = REHAB.copy()
        target[3] = MODEL.position_min[3] - 0.5  # beyond A4's range: the set-point follows
        law = ServoTracker(MODEL, target, arm.q, arm.physics_dt, shaped=True)
        taken, error = arm.run(law, 5000)
        assert error is not None
        results.append((taken, str(error), arm.q))
    (taken, message, q), (taken_py, message_py, q_py) = results
    assert 0 < taken == taken_py < 5000
    assert message.split(" is ")[0] == message_py.split(" is ")[0] == "set-point for joint A4"
    value, value_py = (float(m.split(" is ")[1].split()[0]) for m in (message, message_py))
    assert value == pytest.approx(value_py, abs=1e-12)
    assert value < MODEL.position_min[3]
    np.testing.assert_allclose(q, q_py, atol=1e-12)
    assert np.all(q >= MODEL.position_min)
