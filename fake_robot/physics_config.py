"""Parameters of the simulated arm's physics and of KUKA's joint position servo.

:class:`PhysicsConfig` is a frozen dataclass; every field says its unit and its source
(docs/fake-robot-physics.md, "Sources"). Values that need no robot model
are checked on construction; the checks that need the model (closed-loop stability at the step
size) are made by :class:`fake_robot.dynamics.PinocchioArm`.

Bandwidth: KUKA does not publish its position-servo gains; its position mode is "really stiff,
much more than JointImpedanceControlMode allows" (epfl-lasa/iiwa_ros issue 36), whose stiffness
tops out at 5000 N m/rad. Each joint's PD is set to a natural frequency of ``bandwidth_hz`` =
20 Hz, critically damped, on that joint's inertia at the ``rehab`` posture (link inertia plus
reflected rotor inertia). 20 Hz is the stiff end of a 5-20 Hz sweep [assumption]; it gives
22,000-120,000 N m/rad (4-24 times the joint impedance maximum), a velocity-tracking lag of
2 zeta / omega = 16 ms (about half a 30 Hz KST period, enough for learning control to have
something to learn), and omega h = 0.126 at 1 kHz, well inside the semi-implicit Euler
stability bound.
"""

from __future__ import annotations

from dataclasses import dataclass

from fake_robot.parameters import check_numbers

__all__ = ["DRAKE_ROTOR_INERTIA", "PhysicsConfig"]

Vector7 = tuple[float, float, float, float, float, float, float]

DRAKE_ROTOR_INERTIA: Vector7 = (7.17e-5, 1.737e-4, 1.266e-4, 7.10e-5, 5.44e-5, 5.48e-5, 5.44e-5)
"""Rotor inertia per joint [kg m^2]: Drake's iiwa 7 assumption from the DLR LWR II."""


@dataclass(frozen=True)
class PhysicsConfig:
    """Physics and servo parameters of :class:`fake_robot.dynamics.PinocchioArm`.

    Attributes
    ----------
    physics_dt : float
        Physics step [s]: 1 ms, the Sunrise servo cycle.
    bandwidth_hz : float
        Natural frequency of each joint's closed position loop at the ``rehab`` posture [Hz]
        (module docstring). Ignored for a joint whose ``stiffness`` is given.
    damping_ratio : float
        Damping ratio of each joint's closed loop [-]; 1 is critically damped.
    stiffness : tuple of 7 float or None
        Position gain kp per joint [N m/rad]; None derives it from ``bandwidth_hz``.
    damping : tuple of 7 float or None
        Velocity gain kd per joint [N m s/rad]; None derives it from ``damping_ratio``.
    servo_enabled : bool
        False switches the motors off (no PD, no gravity compensation): a free arm, for energy
        checks.
    gravity : tuple of 3 float
        Gravity in the base frame [m/s^2].
    mass_error : float
        Relative error of every link mass in the servo's gravity-compensation model [-]
        [assumption: CAD masses are only guesses, 3]; must be > -1.
    com_error : tuple of 3 float
        Offset of every link's centre of mass in the servo's model, link frame [m] [assumption].
    rotor_inertia : tuple of 7 float
        Motor rotor inertia per joint [kg m^2] (Drake).
    gear_ratio : float
        Gear ratio of every joint [-] (Drake: 160). Armature = gear_ratio^2 rotor_inertia.
    viscous_friction : tuple of 7 float or None
        Viscous friction per joint [N m s/rad]; None takes the URDF ``<dynamics damping>``
        (iiwa 14 values of Stuerz et al. 2017, orders of magnitude only).
    coulomb_friction : tuple of 7 float or None
        Coulomb friction per joint [N m]; None takes the URDF ``<dynamics friction>``.
    coulomb_velocity : float
        Velocity scale of the smooth Coulomb law ``fc tanh(dq / coulomb_velocity)`` [rad/s].
    slow_period : int
        Physics steps between two samples of the slowly varying torques [-]: the patient's force
        and the servo's gravity feed-forward, held in between (zero-order hold). 4 steps
        (250 Hz) is over 20 times the highest patient frequency (12 Hz tremor); over 4 ms the
        gravity torques change by less than 0.1 N m at 0.5 rad/s, below 5 % of the deliberate
        model error. It saves three quarters of their per-step cost.
    """

    physics_dt: float = 1e-3
    bandwidth_hz: float = 20.0
    damping_ratio: float = 1.0
    stiffness: Vector7 | None = None
    damping: Vector7 | None = None
    servo_enabled: bool = True
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    mass_error: float = 0.05
    com_error: tuple[float, float, float] = (0.0, 0.0, 0.005)
    rotor_inertia: Vector7 = DRAKE_ROTOR_INERTIA
    gear_ratio: float = 160.0
    viscous_friction: Vector7 | None = None
    coulomb_friction: Vector7 | None = None
    coulomb_velocity: float = 0.01
    slow_period: int = 4

    def __post_init__(self) -> None:
        check_numbers(self, "physics")
        positive = ("physics_dt", "bandwidth_hz", "damping_ratio", "gear_ratio", "coulomb_velocity")
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise ValueError(f"physics {name} must be > 0, got {getattr(self, name)!r}")
        if not self.mass_error > -1.0:
            raise ValueError(
                f"physics mass_error = {self.mass_error!r} would make the servo model's link "
                "masses zero or negative; it must be > -1"
            )
        for name in ("gravity", "com_error"):
            if len(getattr(self, name)) != 3:
                raise ValueError(
                    f"physics {name} needs 3 values (x, y, z), got {getattr(self, name)!r}"
                )
        if not self.slow_period >= 1:
            raise ValueError(f"physics slow_period must be >= 1, got {self.slow_period!r}")
        joint_fields = (
            "stiffness",
            "damping",
            "rotor_inertia",
            "viscous_friction",
            "coulomb_friction",
        )
        for name in joint_fields:
            self._check_joint_values(name)

    def _check_joint_values(self, name: str) -> None:
        values = getattr(self, name)
        if values is None:
            return
        if len(values) != 7:
            raise ValueError(f"physics {name} needs 7 values (A1..A7), got {len(values)}")
        for index, value in enumerate(values, start=1):
            if value < 0.0:
                raise ValueError(f"physics {name} of joint A{index} must be >= 0, got {value!r}")
