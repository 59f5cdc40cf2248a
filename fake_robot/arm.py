"""The simulated arm's contract (:class:`Arm`) and the ideal position-controlled arm.

The KST server turns each KST mode into a joint position set-point per physics step (the Sunrise
servo destination) and calls :meth:`Arm.step` with it; between steps it reads the measured state.
Two arms implement the contract:

* :class:`KinematicArm` (here): follows the set-point exactly, only clipped to the joint velocity
  limits; its torques are the gravity torques of the URDF (Pinocchio) and, with a patient, the
  patient's quasi-static wrench. For fast protocol tests.
* :class:`fake_robot.dynamics.PinocchioArm`: rigid-body dynamics under a stiff joint impedance,
  with friction, saturation, joint stops and a patient on the handle.

Set-points are checked before they reach any state: a non-finite value, a wrong shape or a value
outside the datasheet joint range raises :class:`UnsafeCommandError`, and the arm is unchanged.
"""

from __future__ import annotations

from operator import le
from typing import Protocol

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from fake_robot.motion import JointPath, SetpointLaw
from fake_robot.patient import Patient
from kstpy.models import RobotModel, load_model, pinocchio_model

__all__ = [
    "Arm",
    "FixedSetpoint",
    "KinematicArm",
    "UnsafeCommandError",
    "check_joint_positions",
]

PHYSICS_DT = 1e-3
"""Default physics step [s]: the Sunrise servo cycle."""


class UnsafeCommandError(ValueError):
    """A joint position set-point that must not reach the arm (NaN, inf, shape, range)."""


class Arm(Protocol):
    """A simulated arm advanced in fixed physics steps of ``physics_dt`` seconds."""

    physics_dt: float
    """Physics step [s], 1e-3."""

    @property
    def q(self) -> NDArray[np.float64]:
        """Measured joint positions, shape (7,), rad (a copy)."""
        ...

    @property
    def dq(self) -> NDArray[np.float64]:
        """Measured joint velocities, shape (7,), rad/s (a copy)."""
        ...

    def step(self, q_dest: NDArray[np.float64]) -> None:
        """Advance one physics step toward the joint position set-point ``q_dest`` (7,), rad.

        Raises :class:`UnsafeCommandError` (and leaves the arm unchanged) for a set-point that is
        not finite or outside the joint range.
        """
        ...

    def run(
        self, law: SetpointLaw, steps: int, motion: JointPath | None = None
    ) -> tuple[int, ValueError | None]:
        """Advance up to ``steps`` physics steps, each toward ``law.setpoint(q)``.

        The law gets the arm's own position buffer (not a copy). Stops before a step once
        ``motion`` has finished, and at the first set-point the arm refuses (the arm unchanged
        by that step).

        Returns
        -------
        steps_taken : int
            Physics steps taken.
        error : ValueError or None
            What refused the set-point that stopped the run, if one did.
        """
        ...

    def measured_torques(self) -> NDArray[np.float64]:
        """Joint torques as the joint torque sensors read them, shape (7,), N m."""
        ...

    def external_torques(self) -> NDArray[np.float64]:
        """Joint torques from the patient / environment, shape (7,), N m."""
        ...

    def flange_pose(self) -> NDArray[np.float64]:
        """Flange pose in the base frame, shape (4, 4), homogeneous, metres."""
        ...

    def external_wrench(self) -> NDArray[np.float64]:
        """Wrench on the flange, shape (6,): force [N] then moment [N m], base frame."""
        ...

    def reset(self, q: NDArray[np.float64]) -> None:
        """Place the arm at rest at ``q`` (7,), rad."""
        ...

    def start_session(self) -> None:
        """A new training repetition begins (servo start): the patient draws its variation."""
        ...


class FixedSetpoint:
    """The set-point law of :meth:`Arm.step`: the same given set-point every step (not copied).

    Parameters
    ----------
    q_dest : array_like, shape (7,), rad
        The set-point, checked by the arm, not here.
    """

    def __init__(self, q_dest: NDArray[np.float64]) -> None:
        self.q_dest = q_dest

    def setpoint(self, q_measured: NDArray[np.float64]) -> NDArray[np.float64]:
        """The given set-point."""
        return self.q_dest


def check_joint_positions(
    q: ArrayLike, model: RobotModel, what: str = "set-point"
) -> NDArray[np.float64]:
    """Return ``q`` as a float array if it is a safe joint position, else raise.

    Parameters
    ----------
    q : array_like, shape (7,), rad
        Joint positions to check.
    model : RobotModel
        Supplies the joint range (datasheet, inclusive).
    what : str
        What ``q`` is, for the error message.

    Returns
    -------
    ndarray, shape (7,), rad
        ``q`` as float64 (the same object if it already was one).

    Raises
    ------
    UnsafeCommandError
        If ``q`` has the wrong shape, a non-finite value or a value outside the range; the
        message names the joint and the value.
    """
    try:
        raw = np.asarray(q)
    except (TypeError, ValueError) as error:
        raise UnsafeCommandError(f"{what} is not an array of numbers: {error}") from None
    if raw.dtype.kind not in "biuf":
        raise UnsafeCommandError(f"{what} is not an array of real numbers (dtype {raw.dtype})")
    array = raw.astype(np.float64, copy=False)
    if array.shape != model.position_max.shape:
        raise UnsafeCommandError(
            f"{what} has shape {array.shape}, expected {model.position_max.shape}"
        )
    values = array.tolist()
    # NaN fails both comparisons, +-inf fails one: one pass in C catches all three.
    if not (
        all(map(le, model.position_min.tolist(), values))
        and all(map(le, values, model.position_max.tolist()))
    ):
        for name, value, low, high in zip(
            model.joint_names, values, model.position_min, model.position_max, strict=True
        ):
            if not low <= value <= high:
                raise UnsafeCommandError(
                    f"{what} for joint {name} is {value!r} rad, outside [{low:.4f}, {high:.4f}]"
                )
    return array


class KinematicArm:
    """An ideal position-controlled arm: it moves to the set-point within one step.

    Each step moves every joint to the set-point, clipped to ``velocity_max * physics_dt``.
    The patient, if any, does not move the arm: its wrench (its force plus the passive arm's
    weight, no inertia) is evaluated when a getter asks, at the current flange pose and velocity.
    Torque sensors read the quasi-static joint torques ``g(q) - J^T F`` (Pinocchio gravity with
    zero velocity and acceleration).

    Parameters
    ----------
    model : RobotModel, optional
        The robot; default ``load_model("iiwa7_r800")``.
    physics_dt : float
        Physics step [s].
    patient : Patient, optional
        The patient holding the handle; None for a free flange. Its ``dt`` must equal
        ``physics_dt``.
    """

    def __init__(
        self,
        model: RobotModel | None = None,
        *,
        physics_dt: float = PHYSICS_DT,
        patient: Patient | None = None,
    ) -> None:
        if not physics_dt > 0.0:
            raise ValueError(f"physics_dt must be positive, got {physics_dt!r} s")
        if patient is not None and patient.dt != physics_dt:
            raise ValueError(
                f"patient dt = {patient.dt!r} s differs from physics_dt = {physics_dt!r} s"
            )
        self.model = model if model is not None else load_model()
        self.physics_dt = physics_dt
        self.patient = patient
        self._session_step = 0
        self._pin_model = pinocchio_model(self.model)
        self._pin_data = self._pin_model.createData()
        self._flange_id = self._pin_model.getFrameId(self.model.flange_frame)
        self._max_step = self.model.velocity_max * physics_dt
        self._min_step = -self._max_step
        self._limits = (self.model.position_min.tolist(), self.model.position_max.tolist())
        self._q = np.array(self.model.homes["zero"], dtype=np.float64)
        self._dq = np.zeros_like(self._q)
        self._increment = np.zeros_like(self._q)
        self._place_patient()

    @property
    def q(self) -> NDArray[np.float64]:
        """Joint positions, shape (7,), rad (a copy)."""
        return self._q.copy()

    @property
    def dq(self) -> NDArray[np.float64]:
        """Joint velocities over the last step, shape (7,), rad/s (a copy)."""
        return self._dq.copy()

    def step(self, q_dest: NDArray[np.float64]) -> None:
        """Move toward ``q_dest`` (7,), rad, by at most ``velocity_max * physics_dt``."""
        error = self.run(FixedSetpoint(q_dest), 1)[1]
        if error is not None:
            raise error

    def run(
        self, law: SetpointLaw, steps: int, motion: JointPath | None = None
    ) -> tuple[int, ValueError | None]:
        """Advance up to ``steps`` steps toward ``law.setpoint(q)``; see :meth:`Arm.run`.

        The velocity is that of the last step, so it is computed once, at the end.
        """
        low, high = self._limits
        shape = self._q.shape
        q, increment = self._q, self._increment
        max_step, min_step = self._max_step, self._min_step
        setpoint = law.setpoint
        taken = 0
        try:
            for taken in range(steps):
                if motion is not None and motion.finished:
                    return taken, None
                q_dest = setpoint(q)
                # Fast path of check_joint_positions; any doubt goes to the full check.
                if not (
                    isinstance(q_dest, np.ndarray)
                    and q_dest.dtype == np.float64
                    and q_dest.shape == shape
                    and all(map(le, low, values := q_dest.tolist()))
                    and all(map(le, values, high))
                ):
                    q_dest = check_joint_positions(q_dest, self.model)
                np.subtract(q_dest, q, out=increment)
                np.minimum(increment, max_step, out=increment)
                np.maximum(increment, min_step, out=increment)
                np.add(q, increment, out=q)
            taken = steps
        except ValueError as error:
            return taken, error
        finally:
            if taken > 0:
                np.divide(increment, self.physics_dt, out=self._dq)
                self._session_step += taken
        return taken, None

    def measured_torques(self) -> NDArray[np.float64]:
        """Quasi-static joint torques ``g(q) - J^T F``, shape (7,), N m."""
        gravity = pin.computeGeneralizedGravity(self._pin_model, self._pin_data, self._q)
        return np.asarray(gravity - self.external_torques(), dtype=np.float64)

    def external_torques(self) -> NDArray[np.float64]:
        """Joint torques ``J^T F`` of :meth:`external_wrench`, shape (7,), N m."""
        return np.asarray(self._jacobian().T @ self.external_wrench(), dtype=np.float64)

    def flange_pose(self) -> NDArray[np.float64]:
        """Flange pose in the base frame, shape (4, 4), metres."""
        pin.framesForwardKinematics(self._pin_model, self._pin_data, self._q)
        return np.array(self._pin_data.oMf[self._flange_id].homogeneous, dtype=np.float64)

    def external_wrench(self) -> NDArray[np.float64]:
        """The patient's wrench, shape (6,): force N (with the arm weight), moment N m; base."""
        wrench = np.zeros(6)
        if self.patient is None:
            return wrench
        jacobian = self._jacobian()
        position = self._pin_data.oMf[self._flange_id].translation.copy()
        self.patient.force(self._session_step, position, jacobian[:3] @ self._dq, wrench[:3])
        gravity = self._pin_model.gravity.linear
        wrench[:3] += self.patient.config.arm_mass * gravity
        return wrench

    def reset(self, q: NDArray[np.float64]) -> None:
        """Place the arm at rest at ``q`` (7,), rad; the patient is anchored there (time 0)."""
        self._q[:] = check_joint_positions(q, self.model, what="reset posture")
        self._dq[:] = 0.0
        self._place_patient()

    def start_session(self) -> None:
        """A new repetition: the patient draws its variation, anchored at the current hand."""
        self._session_step = 0
        if self.patient is not None:
            self.patient.start_session(self.flange_pose()[:3, 3])

    def _place_patient(self) -> None:
        self._session_step = 0
        if self.patient is not None:
            self.patient.place(self.flange_pose()[:3, 3])

    def _jacobian(self) -> NDArray[np.float64]:
        """Flange Jacobian, base-aligned axes, shape (6, 7); also updates the flange placement."""
        return np.asarray(
            pin.computeFrameJacobian(
                self._pin_model,
                self._pin_data,
                self._q,
                self._flange_id,
                pin.LOCAL_WORLD_ALIGNED,
            )
        )
