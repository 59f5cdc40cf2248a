"""The arm as rigid-body dynamics under KUKA's stiff joint position servo, with a patient.

:class:`PinocchioArm` implements :class:`fake_robot.arm.Arm`. Per physics step ``h`` (1 ms):

1. The set-point is checked (:func:`fake_robot.arm.check_joint_positions`); a bad one raises
   :class:`fake_robot.arm.UnsafeCommandError` before any state changes.
2. Servo: ``tau_m = sat(kp (q_dest - q) - kd dq + g_hat(q))``, a joint PD with gravity
   compensation from a deliberately imperfect model (link masses and centres of mass off by
   :attr:`PhysicsConfig.mass_error` and :attr:`PhysicsConfig.com_error`), saturated at the
   datasheet torques.
3. Friction in the gears: ``tau_f = fv dq + fc tanh(dq / v_c)`` (viscous plus smooth Coulomb).
4. Forward dynamics with Pinocchio's ABA, with the reflected rotor inertia as armature and the
   patient's passive arm mass as a point mass on the flange:
   ``(M(q) + A) ddq + c(q, dq) + g(q) = tau_m - tau_f + J^T F_patient``.
5. Semi-implicit Euler: ``dq += h ddq``, ``q += h dq``. Joint speeds are clamped to the datasheet
   limits; a joint that reaches its range limit stops there (an inelastic hard stop).
6. Every :attr:`PhysicsConfig.slow_period` steps (4 ms) the slowly varying torques are sampled
   and held: the servo's gravity feed-forward ``g_hat(q)`` and the patient's force at the
   flange's pose and velocity (with its joint torques ``J^T F``).

Batches under a joint servo or a hold (every step of a DirectServo session) run in the Numba
kernel of :mod:`fake_robot.compiled`, which does the same per step in one native call per batch;
other motions (PTP and Cartesian paths, velocity mode), and every step when
:attr:`PhysicsConfig.compiled` is False, run the Python loop of :meth:`PinocchioArm.run`.

Torque readings:

* :meth:`PinocchioArm.measured_torques` is what the output-side joint torque sensors read: the
  motor torque minus the gear friction minus the torque that accelerates the rotors,
  ``tau_m - tau_f - A ddq``, which equals ``M ddq + c + g - J^T F`` of the links (with the
  patient's mass). At rest it is ``g(q) - J^T F_patient`` plus the weight of the arm load.
* :meth:`PinocchioArm.external_torques` is ``J(q)^T`` times :meth:`external_wrench`, the whole
  patient wrench: its force plus the passive arm's weight and inertial reaction
  ``m (g - a_flange)`` (with the acceleration of the last step).
"""

from __future__ import annotations

from operator import le
from typing import NamedTuple

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from fake_robot import compiled
from fake_robot.arm import FixedSetpoint, UnsafeCommandError, check_joint_positions
from fake_robot.motion import (
    SHAPING_A,
    SHAPING_B,
    HoldPosition,
    JointPath,
    ServoTracker,
    SetpointLaw,
)
from fake_robot.patient import Patient
from fake_robot.physics_config import PhysicsConfig
from kstpy.models import RobotModel, load_model, pinocchio_model

__all__ = ["PinocchioArm", "UnstableServoError"]

_STABILITY_MARGIN = 2.0
"""Largest allowed h^2 kp / m + 2 h kd / m per joint: half the semi-implicit Euler bound of 4."""

_KERNEL_BATCH = 1024
"""Most steps per kernel call (the patient's rows of a batch then span at most two blocks)."""

_STABILITY_POSTURES = 16
"""Random postures (fixed seed) at which the coupled closed loop is checked, besides the homes."""


class UnstableServoError(ValueError):
    """The servo parameters would make the closed loop unstable at the physics step."""


class _StepBuffers(NamedTuple):
    """What :meth:`PinocchioArm.step` uses, unpacked into locals once per step.

    The arrays are views into the arm's workspace (``w``, blocks of 7: g_hat, q_dest, q, dq, ddq,
    tanh(dq / v_c), tau_ext, tau_m) or constant matrices acting on its slices.
    """

    dest_min: list[float]
    dest_max: list[float]
    shape: tuple[int]
    slow_period: int
    q_dest_block: NDArray[np.float64]
    servo_matrix: NDArray[np.float64]
    servo_input: NDArray[np.float64]
    tau_motor: NDArray[np.float64]
    tau_max: NDArray[np.float64]
    tau_min: NDArray[np.float64]
    dq: NDArray[np.float64]
    inverse_coulomb_velocity: float
    coulomb_shape: NDArray[np.float64]
    net_matrix: NDArray[np.float64]
    net_input: NDArray[np.float64]
    tau_net: NDArray[np.float64]
    model: pin.Model
    data: pin.Data
    q: NDArray[np.float64]
    ddq: NDArray[np.float64]
    integrator: NDArray[np.float64]
    increment: NDArray[np.float64]
    state: NDArray[np.float64]
    integrator_input: NDArray[np.float64]
    state_min: list[float]
    state_max: list[float]


class PinocchioArm:
    """A simulated iiwa: Pinocchio dynamics at 1 kHz under a stiff joint impedance servo.

    Parameters
    ----------
    model : RobotModel, optional
        The robot; default ``load_model("iiwa7_r800")``.
    config : PhysicsConfig, optional
        Physics and servo parameters; default ``PhysicsConfig()``.
    patient : Patient, optional
        The patient holding the handle; None for a free flange. Its ``dt`` must equal the
        physics step.

    Raises
    ------
    UnstableServoError
        If the gains are too high for the step size, for any joint or for the coupled arm at a
        set of reference postures; the message names the joint and the value.
    ValueError
        If the patient's time step differs from the physics step.

    Attributes
    ----------
    stiffness, damping : ndarray, shape (7,)
        Servo gains kp [N m/rad] and kd [N m s/rad] in use.
    armature : ndarray, shape (7,)
        Reflected rotor inertia [kg m^2].
    """

    def __init__(
        self,
        model: RobotModel | None = None,
        config: PhysicsConfig | None = None,
        patient: Patient | None = None,
    ) -> None:
        self.model = model if model is not None else load_model()
        self.config = config if config is not None else PhysicsConfig()
        self.physics_dt = self.config.physics_dt
        self.patient = patient
        if patient is not None and patient.dt != self.physics_dt:
            raise ValueError(
                f"patient dt = {patient.dt!r} s differs from physics_dt = {self.physics_dt!r} s"
            )
        cfg = self.config
        dof = self.model.dof

        self._model = pinocchio_model(self.model)
        self._model.gravity.linear = np.array(cfg.gravity, dtype=np.float64)
        self.armature = np.asarray(cfg.rotor_inertia, dtype=np.float64) * cfg.gear_ratio**2
        self._model.armature = self.armature.copy()
        self._flange_id = self._model.getFrameId(self.model.flange_frame)
        self._viscous = _joint_values(cfg.viscous_friction, self._model.damping)
        self._coulomb = _joint_values(cfg.coulomb_friction, self._model.friction)

        self.stiffness, self.damping = self._servo_gains()
        self._check_stability()

        self._servo_model = _servo_gravity_model(self.model, cfg)
        self._servo_data = self._servo_model.createData()
        self.arm_load = 0.0 if patient is None else patient.config.arm_mass
        """Passive arm mass carried at the flange origin [kg]."""
        if self.arm_load > 0.0:
            frame = self._model.frames[self._flange_id]
            load = pin.Inertia(self.arm_load, frame.placement.translation, np.zeros((3, 3)))
            self._model.inertias[frame.parentJoint] = self._model.inertias[frame.parentJoint] + load
        self._data = self._model.createData()
        # A live view into the data: computeFrameJacobian updates it in place.
        self._flange_translation = self._data.oMf[self._flange_id].translation
        self._getter_data = self._model.createData()

        # Workspace: one buffer, so that the servo, the net torque and the integrator are one
        # matrix product each. Blocks of 7: [g_hat | q_dest | q | dq | ddq | tanh(dq / v_c) |
        # tau_ext | tau_m].
        self._work = np.zeros(8 * dof)
        blocks = [self._work[i * dof : (i + 1) * dof] for i in range(8)]
        self._feedforward, self._q_dest, self._q, self._dq, self._ddq = blocks[:5]
        self._coulomb_shape, self._tau_ext, self._tau_motor = blocks[5:]
        identity, zero = np.eye(dof), np.zeros((dof, dof))
        kp, kd = np.diag(self.stiffness), np.diag(self.damping)
        servo_on = 1.0 if cfg.servo_enabled else 0.0
        servo_matrix = servo_on * np.hstack([identity, kp, -kp, -kd])
        viscous, coulomb = np.diag(self._viscous), np.diag(self._coulomb)
        net_matrix = np.hstack([-viscous, zero, -coulomb, identity, identity])
        h = cfg.physics_dt
        # Semi-implicit Euler: dq' = dq + h ddq, q' = q + h dq' = q + h dq + h^2 ddq.
        integrator = np.block([[h * identity, h * h * identity], [zero, h * identity]])
        self._tau_net = np.zeros(dof)
        self._tau_max = np.array(self.model.torque_max, dtype=np.float64)
        state_min = np.concatenate([self.model.position_min, -self.model.velocity_max])
        state_max = np.concatenate([self.model.position_max, self.model.velocity_max])
        self._patient_force = np.zeros(3)
        self._flange_velocity = np.zeros(3)
        self._session_step = 0
        w = self._work
        self._hot = _StepBuffers(
            dest_min=self.model.position_min.tolist(),
            dest_max=self.model.position_max.tolist(),
            shape=(dof,),
            slow_period=cfg.slow_period,
            q_dest_block=self._q_dest,
            servo_matrix=servo_matrix,
            servo_input=w[0 : 4 * dof],
            tau_motor=self._tau_motor,
            tau_max=self._tau_max,
            tau_min=-self._tau_max,
            dq=self._dq,
            inverse_coulomb_velocity=1.0 / cfg.coulomb_velocity,
            coulomb_shape=self._coulomb_shape,
            net_matrix=net_matrix,
            net_input=w[3 * dof : 8 * dof],
            tau_net=self._tau_net,
            model=self._model,
            data=self._data,
            q=self._q,
            ddq=self._ddq,
            integrator=integrator,
            increment=np.zeros(2 * dof),
            state=w[2 * dof : 4 * dof],
            integrator_input=w[3 * dof : 5 * dof],
            state_min=state_min.tolist(),
            state_max=state_max.tolist(),
        )
        self._kernel = self._compiled_parts() if cfg.compiled else None
        self._kernel_law: tuple[SetpointLaw, compiled.SetpointLaw] | None = None
        self._q[:] = self.model.homes["zero"]
        self._place_patient()

    @property
    def q(self) -> NDArray[np.float64]:
        """Joint positions, shape (7,), rad (a copy)."""
        return self._q.copy()

    @property
    def dq(self) -> NDArray[np.float64]:
        """Joint velocities, shape (7,), rad/s (a copy)."""
        return self._dq.copy()

    def step(self, q_dest: NDArray[np.float64]) -> None:
        """Advance one physics step toward the set-point ``q_dest`` (7,), rad.

        Raises
        ------
        fake_robot.arm.UnsafeCommandError
            If ``q_dest`` is not finite, has the wrong shape or leaves the joint range; the arm
            is unchanged.
        """
        error = self.run(FixedSetpoint(q_dest), 1)[1]
        if error is not None:
            raise error

    def run(
        self, law: SetpointLaw, steps: int, motion: JointPath | None = None
    ) -> tuple[int, ValueError | None]:
        """Advance up to ``steps`` steps toward ``law.setpoint(q)``; see :meth:`Arm.run`.

        A joint servo or a hold goes to the compiled kernel (module docstring); anything else
        runs one Python loop for the whole batch, its buffers bound to locals once.
        """
        if self._kernel is not None and motion is None:
            spec = self._compiled_law(law)
            if spec is not None:
                return self._run_compiled(spec, steps)
        (
            dest_min,
            dest_max,
            shape,
            slow_period,
            q_dest_block,
            servo_matrix,
            servo_input,
            tau_motor,
            tau_max,
            tau_min,
            dq,
            inverse_coulomb_velocity,
            coulomb_shape,
            net_matrix,
            net_input,
            tau_net,
            model,
            data,
            q,
            ddq,
            integrator,
            increment,
            state,
            integrator_input,
            state_min,
            state_max,
        ) = self._hot
        setpoint = law.setpoint
        refresh = self._refresh_slow_torques
        aba, world = pin.aba, pin.Convention.WORLD
        session_step = self._session_step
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
                    and all(map(le, dest_min, values := q_dest.tolist()))
                    and all(map(le, values, dest_max))
                ):
                    q_dest = check_joint_positions(q_dest, self.model)
                if session_step % slow_period == 0:
                    refresh(session_step)
                session_step += 1
                # ndarray.dot and slice assignment: a third of np.dot's and np.copyto's cost.
                q_dest_block[:] = q_dest
                servo_matrix.dot(servo_input, out=tau_motor)
                np.minimum(tau_motor, tau_max, out=tau_motor)
                np.maximum(tau_motor, tau_min, out=tau_motor)
                np.multiply(dq, inverse_coulomb_velocity, out=coulomb_shape)
                np.tanh(coulomb_shape, out=coulomb_shape)
                net_matrix.dot(net_input, out=tau_net)
                ddq[:] = aba(model, data, q, dq, tau_net, world)
                integrator.dot(integrator_input, out=increment)
                np.add(state, increment, out=state)
                values = state.tolist()
                if not (all(map(le, state_min, values)) and all(map(le, values, state_max))):
                    self._enforce_limits()
            taken = steps
        except ValueError as error:
            return taken, error
        finally:
            self._session_step = session_step
        return taken, None

    def _compiled_law(self, law: SetpointLaw) -> compiled.SetpointLaw | ValueError | None:
        """The kernel's form of ``law``; None if it has none; the error of a bad fixed one."""
        if self._kernel_law is not None and self._kernel_law[0] is law:
            return self._kernel_law[1]
        if isinstance(law, ServoTracker):
            mode = compiled.MODE_SHAPED if law.shaped else compiled.MODE_RAW
            target, point, gain = law.target, law.point, law.gain
        elif isinstance(law, HoldPosition | FixedSetpoint):
            try:
                fixed = check_joint_positions(law.setpoint(self._q), self.model)
            except ValueError as error:
                return error
            # An own copy: the kernel is compiled for writable arrays, the hold may be read-only.
            target = point = fixed.copy()
            mode, gain = compiled.MODE_FIXED, 0.0
        else:
            return None
        step_max = law.step_max if isinstance(law, ServoTracker) else np.zeros(self.model.dof)
        spec = compiled.SetpointLaw(
            mode, target, point, gain, -gain * SHAPING_A, -1.0 / SHAPING_B**2, step_max
        )
        self._kernel_law = (law, spec)
        return spec

    def _run_compiled(
        self, spec: compiled.SetpointLaw | ValueError, steps: int
    ) -> tuple[int, ValueError | None]:
        if isinstance(spec, ValueError):
            return 0, spec
        assert self._kernel is not None
        chain, servo, state, scratch = self._kernel
        done = 0
        while done < steps:
            batch = min(steps - done, _KERNEL_BATCH)
            try:
                patient = self._patient_terms(batch)
            except ValueError as error:  # samples out of time order, as on the Python path
                return done, error
            taken, stop, self._session_step = compiled.run_steps(
                chain, servo, state, spec, patient, scratch, self._session_step, batch
            )
            done += taken
            if stop == compiled.STOP_SETPOINT:
                q_dest = spec.target if spec.mode == compiled.MODE_FIXED else spec.setpoint
                try:
                    check_joint_positions(q_dest.copy(), self.model)
                except ValueError as error:
                    return done, error
                return done, UnsafeCommandError(f"set-point {q_dest!r} leaves the joint range")
        return done, None

    def _patient_terms(self, steps: int) -> compiled.PatientTerms:
        """The patient's part of the next ``steps`` steps, for the kernel."""
        patient, first = self.patient, self._session_step
        if patient is None:
            return self._no_patient
        config = patient.config
        return compiled.PatientTerms(
            present=True,
            series=patient.series_rows(first, first + steps - 1),
            first_step=first,
            damping=config.damping_per_stiffness,
            stiffness=patient.stiffness,
            spastic=config.spastic_velocity > 0.0,
            shoulder=patient.shoulder,
            stretch_at_start=patient.stretch_at_start,
            velocity=config.spastic_velocity,
            reflex_damping=config.spastic_damping,
            reflex_stiffness=config.spastic_stiffness,
            threshold=config.spastic_threshold,
            threshold_slope=config.spastic_threshold_slope,
            catch_force=config.catch_force,
            catch_duration=config.catch_duration,
            dt=patient.dt,
            catch=patient.catch,
        )

    def _compiled_parts(
        self,
    ) -> tuple[compiled.Chain, compiled.Servo, compiled.ArmState, compiled.Scratch]:
        """The kernel's view of this arm: its chain, servo constants and live arrays."""
        cfg, model = self.config, self.model
        chain = compiled.chain_from_pinocchio(self._model, self._servo_model, self._flange_id)
        servo = compiled.Servo(
            kp=np.array(self.stiffness),
            kd=np.array(self.damping),
            servo_on=1.0 if cfg.servo_enabled else 0.0,
            tau_max=self._tau_max,
            viscous=self._viscous,
            coulomb=self._coulomb,
            inverse_coulomb_velocity=1.0 / cfg.coulomb_velocity,
            h=cfg.physics_dt,
            q_min=np.array(model.position_min, dtype=np.float64),
            q_max=np.array(model.position_max, dtype=np.float64),
            v_max=np.array(model.velocity_max, dtype=np.float64),
            slow_period=cfg.slow_period,
        )
        state = compiled.ArmState(
            q=self._q,
            dq=self._dq,
            ddq=self._ddq,
            feedforward=self._feedforward,
            tau_motor=self._tau_motor,
            tau_net=self._tau_net,
            tau_ext=self._tau_ext,
            patient_force=self._patient_force,
            flange_position=np.zeros(3),
            flange_velocity=self._flange_velocity,
        )
        self._no_patient = compiled.PatientTerms(
            False, np.zeros((1, 3)), 0, 0.0, 0.0, False, np.zeros(3), 0.0, 0.0, 0.0, 0.0, 0.0,
            0.0, 0.0, 1.0, cfg.physics_dt, np.array([1, -1], dtype=np.int64),
        )  # fmt: skip
        scratch = compiled.make_scratch(model.dof)
        # Load (or compile) the machine code now, not in the first servo sample: ~0.1 s cached.
        compiled.run_steps(
            chain, servo, state, compiled.SetpointLaw(
                compiled.MODE_FIXED, self._q, self._q, 0.0, 0.0, 0.0, np.zeros(model.dof)
            ), self._no_patient, scratch, 0, 0,
        )  # fmt: skip
        return chain, servo, state, scratch

    def motor_torques(self) -> NDArray[np.float64]:
        """Motor torque of the last step, after saturation, shape (7,), N m (joint side)."""
        return self._tau_motor.copy()

    def measured_torques(self) -> NDArray[np.float64]:
        """Joint torque sensor reading of the last step, shape (7,), N m.

        ``tau_m - tau_f - A ddq``: motor torque minus gear friction minus rotor acceleration.
        """
        return np.asarray(self._tau_net - self._tau_ext - self.armature * self._ddq)

    def external_wrench(self) -> NDArray[np.float64]:
        """The patient's wrench on the flange, shape (6,): force N then moment N m, base frame.

        The sampled patient force plus the passive arm's weight and inertial reaction
        ``m (g - a)``, ``a`` the flange acceleration with the last step's joint acceleration.
        The moment is zero: the hand holds the handle at the flange origin.
        """
        wrench = np.zeros(6)
        wrench[:3] = self._patient_force
        if self.arm_load > 0.0:
            model, data = self._model, self._getter_data
            pin.forwardKinematics(model, data, self._q, self._dq, self._ddq)
            pin.updateFramePlacement(model, data, self._flange_id)
            acceleration = pin.getFrameClassicalAcceleration(
                model, data, self._flange_id, pin.LOCAL_WORLD_ALIGNED
            ).linear
            wrench[:3] += self.arm_load * (model.gravity.linear - acceleration)
        return wrench

    def external_torques(self) -> NDArray[np.float64]:
        """Joint torques of :meth:`external_wrench` at the current posture, ``J^T F``, (7,) N m."""
        jacobian = pin.computeFrameJacobian(
            self._model, self._getter_data, self._q, self._flange_id, pin.LOCAL_WORLD_ALIGNED
        )
        return np.asarray(jacobian.T @ self.external_wrench())

    def flange_pose(self) -> NDArray[np.float64]:
        """Flange pose in the base frame, shape (4, 4), metres."""
        pin.framesForwardKinematics(self._model, self._getter_data, self._q)
        return np.array(self._getter_data.oMf[self._flange_id].homogeneous, dtype=np.float64)

    def reset(self, q: NDArray[np.float64], dq: NDArray[np.float64] | None = None) -> None:
        """Place the arm at ``q`` (7,), rad, at rest or moving at ``dq`` (7,), rad/s.

        The patient is anchored at the new flange position (time 0).

        Raises
        ------
        fake_robot.arm.UnsafeCommandError
            If ``q`` is outside the joint range or ``dq`` above the velocity limits.
        """
        q = check_joint_positions(q, self.model, what="reset posture")
        velocity = np.zeros(self.model.dof) if dq is None else np.asarray(dq, dtype=np.float64)
        if velocity.shape != (self.model.dof,) or not np.all(
            np.abs(velocity) <= self.model.velocity_max
        ):
            raise UnsafeCommandError(f"reset velocity {velocity!r} is not within the limits")
        self._q[:] = q
        self._dq[:] = velocity
        self._place_patient()

    def start_session(self) -> None:
        """A new repetition: the patient draws its variation, anchored at the current hand."""
        self._session_step = 0
        if self.patient is not None:
            self.patient.start_session(self._flange_position())
            self._refresh_slow_torques(0)

    def _place_patient(self) -> None:
        """Anchor the patient at the flange and read the torques of holding still there."""
        self._session_step = 0
        if self.patient is not None:
            self.patient.place(self._flange_position())
        self._refresh_slow_torques(0)
        # Until the first step the sensors read the holding torques: the motors carry gravity
        # (with the arm load) less the patient's torques, and nothing accelerates.
        gravity = pin.computeGeneralizedGravity(self._model, self._getter_data, self._q)
        self._ddq[:] = 0.0
        self._tau_net[:] = gravity
        self._tau_motor[:] = gravity - self._tau_ext

    def _flange_position(self) -> NDArray[np.float64]:
        return self.flange_pose()[:3, 3]

    def _refresh_slow_torques(self, session_step: int) -> None:
        """Sample the servo's gravity feed-forward and the patient's force at ``session_step``
        (physics steps since the session start), then hold them."""
        if self.config.servo_enabled:
            np.copyto(
                self._feedforward,
                pin.computeGeneralizedGravity(self._servo_model, self._servo_data, self._q),
            )
        if self.patient is None:
            return
        jacobian = pin.computeFrameJacobian(
            self._model, self._data, self._q, self._flange_id, pin.LOCAL_WORLD_ALIGNED
        )
        linear = jacobian[:3]
        linear.dot(self._dq, out=self._flange_velocity)
        self.patient.force(
            session_step,
            self._flange_translation,
            self._flange_velocity,
            self._patient_force,
        )
        self._patient_force.dot(linear, out=self._tau_ext)

    def _enforce_limits(self) -> None:
        """Redo the position update with clamped speeds; stop joints at their range limits."""
        h = self.physics_dt
        q, dq = self._q, self._dq
        unclamped = dq.copy()
        np.clip(dq, -self.model.velocity_max, self.model.velocity_max, out=dq)
        q -= h * (unclamped - dq)
        above = q > self.model.position_max
        below = q < self.model.position_min
        q[above] = self.model.position_max[above]
        q[below] = self.model.position_min[below]
        dq[above | below] = 0.0

    def _servo_gains(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """kp, kd per joint from the bandwidth on the ``rehab`` posture's inertia, or as given."""
        cfg = self.config
        inertia = np.diag(_mass_matrix(self._model, self.model.homes["rehab"]))
        omega = 2.0 * np.pi * cfg.bandwidth_hz
        if cfg.stiffness is None:
            kp = inertia * omega**2
        else:
            kp = np.asarray(cfg.stiffness, dtype=np.float64)
        if cfg.damping is None:
            kd = 2.0 * cfg.damping_ratio * np.sqrt(kp * inertia)
        else:
            kd = np.asarray(cfg.damping, dtype=np.float64)
        kp.setflags(write=False)
        kd.setflags(write=False)
        return kp, kd

    def _check_stability(self) -> None:
        """Reject gains that the semi-implicit Euler step cannot integrate stably."""
        cfg = self.config
        h = cfg.physics_dt
        kp = self.stiffness if cfg.servo_enabled else np.zeros(self.model.dof)
        kd = self.damping if cfg.servo_enabled else np.zeros(self.model.dof)
        # Friction is damping too; the smooth Coulomb law has slope fc / v_c at rest.
        kd_total = kd + self._viscous + self._coulomb / cfg.coulomb_velocity
        rng = np.random.default_rng(0)
        random_postures = rng.uniform(
            self.model.position_min, self.model.position_max, (_STABILITY_POSTURES, self.model.dof)
        )
        postures = [*self.model.homes.values(), *random_postures]
        matrices = [_mass_matrix(self._model, posture) for posture in postures]
        inertia = np.min([np.diag(m) for m in matrices], axis=0)
        for name, m, p, d, d_servo in zip(
            self.model.joint_names, inertia, kp, kd_total, kd, strict=True
        ):
            stiffness_term, damping_term = h * h * p / m, 2.0 * h * d / m
            if stiffness_term + damping_term >= _STABILITY_MARGIN:
                culprit = (
                    f"kd = {d_servo:.6g} N m s/rad (with friction {d:.6g})"
                    if damping_term >= stiffness_term
                    else f"kp = {p:.6g} N m/rad"
                )
                raise UnstableServoError(
                    f"joint {name}: {culprit} is too high for physics_dt = {h} s: "
                    f"h^2 kp/m + 2 h kd/m = {stiffness_term + damping_term:.3f} must stay below "
                    f"{_STABILITY_MARGIN} (semi-implicit Euler is unstable at 4), "
                    f"m = {m:.4g} kg m^2"
                )
        for posture, mass in zip(postures, matrices, strict=True):
            radius = _closed_loop_spectral_radius(mass, kp, kd_total, h)
            # Undamped joints sit on the unit circle (a free arm conserves energy): allowed.
            if radius > 1.0 + 1e-9:
                raise UnstableServoError(
                    f"the coupled closed loop is unstable at q = {np.round(posture, 3).tolist()} "
                    f"with physics_dt = {h} s: spectral radius {radius:.9f} > 1"
                )


def _joint_values(
    values: tuple[float, ...] | None, default: NDArray[np.float64]
) -> NDArray[np.float64]:
    if values is None:
        return np.array(default, dtype=np.float64)
    return np.asarray(values, dtype=np.float64)


def _mass_matrix(model: pin.Model, q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Joint-space inertia M(q) + armature, symmetric, shape (7, 7) [kg m^2]."""
    upper = pin.crba(model, model.createData(), np.asarray(q, dtype=np.float64))
    return np.asarray(np.triu(upper) + np.triu(upper, 1).T)


def _closed_loop_spectral_radius(
    mass: NDArray[np.float64], kp: NDArray[np.float64], kd: NDArray[np.float64], h: float
) -> float:
    """Spectral radius of one semi-implicit Euler step of ``M ddq = -kp q - kd dq``."""
    dof = len(kp)
    inverse = np.linalg.inv(mass)
    stiffness = inverse @ np.diag(kp)
    damping = inverse @ np.diag(kd)
    identity = np.eye(dof)
    velocity_row = np.hstack([-h * stiffness, identity - h * damping])
    position_row = np.hstack([identity, np.zeros((dof, dof))]) + h * velocity_row
    step = np.vstack([position_row, velocity_row])
    return float(np.max(np.abs(np.linalg.eigvals(step))))


def _servo_gravity_model(model: RobotModel, config: PhysicsConfig) -> pin.Model:
    """The servo's own model for gravity compensation: link masses and COMs deliberately off."""
    servo_model = pinocchio_model(model)
    servo_model.gravity.linear = np.array(config.gravity, dtype=np.float64)
    offset = np.asarray(config.com_error, dtype=np.float64)
    for index in range(1, servo_model.njoints):
        inertia = servo_model.inertias[index]
        servo_model.inertias[index] = pin.Inertia(
            inertia.mass * (1.0 + config.mass_error),
            inertia.lever + offset,
            inertia.inertia,
        )
    return servo_model
