"""One client's conversation with the simulated KST server: registers, mode and dispatch.

The Java server's two threads become one state machine per connection
(docs/kst-protocol.md, "Threads"):

* reader commands (``R`` in :data:`kstpy.protocol.COMMANDS`) are answered at once in every
  state, also during motions and servo modes;
* main commands (``M``) are executed only while the main side is idle; during a motion, a servo
  mode or a servo start they are lost, silently, as on the robot;
* a point-to-point motion is acknowledged with ``done`` at once and completed with a second line
  (``done``, ``interrupted`` or ``nak``) when it has ended, never sooner than
  :attr:`ServerTiming.min_motion_s` of wall time after the acknowledgement;
* a servo start is acknowledged first; the target register is reset to the measured posture
  :attr:`ServerTiming.servo_setup_s` later, so early samples are overwritten as on the robot;
* ``stopDirectServoJoints`` ends every servo mode; in impedance mode a second ``done`` follows.

A request line is matched to its command by :func:`kstpy.protocol.dispatch` and run by the
handler :attr:`Session.HANDLERS` names for it; a test checks that the table covers every
command. Where the hardened and the faithful server differ, the session asks its
:class:`~fake_robot.policy.ServerPolicy`.

Two places are meant to be extended: every byte to the client leaves through
:meth:`Session.write` (one write per reply, on a TCP_NODELAY socket), and every servo mode gets
its set-point law from :meth:`Session.servo_law`.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from operator import le
from typing import ClassVar

import numpy as np
import structlog
from numpy.typing import NDArray

from fake_robot.arm import Arm
from fake_robot.clock import Clock, Physics
from fake_robot.frames import kuka_from_transform, transform_from_kuka, wrench_in_tcp_frame
from fake_robot.motion import (
    SMART_SERVO_HORIZON_S,
    SMART_SERVO_SPEED_FRACTION,
    CartesianPath,
    JointPath,
    MotionPlanningError,
    ServoTracker,
    VelocityIntegrator,
    plan_cartesian,
    plan_joint_ptp,
)
from fake_robot.policy import ServerPolicy
from kstpy.errors import KstProtocolError
from kstpy.kinematics import forward_kinematics, solve_ik
from kstpy.models import RobotModel
from kstpy.protocol import (
    DONE,
    INTERRUPTED,
    NAK,
    PIN_REPLY,
    Command,
    LineSplitter,
    Quantity,
    ReplyKind,
    Thread,
    dispatch,
    format_values,
    format_word,
    parse_arguments,
)

__all__ = ["Mode", "ServerTiming", "Session", "SessionEnd"]

READ_CHUNK = 65536
"""Bytes asked of the socket per read."""
JOINT_TOLERANCE_RAD = math.radians(0.1)
"""Conditional joint PTP: farther than this from the target counts as interrupted."""
CARTESIAN_TOLERANCE_MM = 0.2
"""Conditional Cartesian motion: farther than this from the target counts as interrupted."""
CARTESIAN_SETTLE_S = 0.02
"""Conditional Cartesian motion: the Java server waits this long before checking the position."""

_log = structlog.get_logger("fake_robot.server")

_DONE = format_word(DONE)
_NAK = format_word(NAK)
_INTERRUPTED = format_word(INTERRUPTED)

Values = tuple[float, ...]
"""The numbers of a request, as parsed (possibly more or fewer than the command takes)."""


class Mode(Enum):
    """What the main side (the Java main thread) is doing."""

    IDLE = "idle"
    MOTION = "motion"
    SERVO_STARTING = "servo-starting"
    SERVO_JOINT = "servo-joint"
    SERVO_CARTESIAN = "servo-cartesian"
    SERVO_VELOCITY = "servo-velocity"
    IMPEDANCE = "impedance"
    IMPEDANCE_STOPPING = "impedance-stopping"


SERVO_MODES = frozenset(
    {Mode.SERVO_JOINT, Mode.SERVO_CARTESIAN, Mode.SERVO_VELOCITY, Mode.IMPEDANCE}
)
"""The modes in which servo samples drive the arm."""

SERVO_STARTS: dict[str, Mode] = {
    "startDirectServoJoints": Mode.SERVO_JOINT,
    "stDcEEf_": Mode.SERVO_CARTESIAN,
    "stVelDcJoint_": Mode.SERVO_VELOCITY,
    "startSmartImpedneceJoints_": Mode.IMPEDANCE,
}
"""The command that starts each servo mode."""


@dataclass(frozen=True)
class ServerTiming:
    """Wall-clock constants of the server, s (the same for both clocks).

    Attributes
    ----------
    accept_timeout_s : float, s
        Faithful mode: terminate if no client connects within this time (Java: 60 s).
    min_motion_s : float, s
        Least time between a motion's acknowledgement and its completion line; iiwaPy3 reads
        one ``recv`` per reply and needs the two lines to arrive apart.
    servo_setup_s : float, s
        Time between a servo start's ``done`` and the reset of its target register (the
        Sunrise DirectServo set-up); samples sent sooner are overwritten. MATLAB waits 0.5 s,
        iiwaPy3 0.3 s.
    impedance_stop_s : float, s
        Time between the two ``done`` of an impedance stop (the SmartServo stopping).
    max_waiting_clients : int
        Default mode: clients queued behind the one being served; more are closed at once.
    """

    accept_timeout_s: float = 60.0
    min_motion_s: float = 0.1
    servo_setup_s: float = 0.05
    impedance_stop_s: float = 0.05
    max_waiting_clients: int = 4


@dataclass
class Registers:
    """The Java server's shared variables, as a fresh application run has them.

    Attributes
    ----------
    jpos : ndarray, shape (7,), rad
        Joint target (``jp…``, ``jf_``).
    eef_pos : ndarray, shape (6,), mm and rad
        Cartesian target or displacement (``cArtixanPosition_``).
    circ1, circ2 : ndarray, shape (6,), mm and rad
        Circle auxiliary and end points.
    eef_servo_pos : ndarray, shape (6,), mm and rad
        Cartesian servo target (``DcSeCar…``).
    jvel : ndarray, shape (7,), rad/s
        Joint velocity target (``velJDC…``).
    rel_vel : float
        ``jRelVel_``: fraction of the joint speed, or mm/s for Cartesian motions.
    tool : ndarray, shape (4, 4), m
        The TCP relative to the flange.
    """

    jpos: NDArray[np.float64] = field(default_factory=lambda: np.zeros(7))
    eef_pos: NDArray[np.float64] = field(default_factory=lambda: np.zeros(6))
    circ1: NDArray[np.float64] = field(default_factory=lambda: np.zeros(6))
    circ2: NDArray[np.float64] = field(default_factory=lambda: np.zeros(6))
    eef_servo_pos: NDArray[np.float64] = field(default_factory=lambda: np.zeros(6))
    jvel: NDArray[np.float64] = field(default_factory=lambda: np.zeros(7))
    rel_vel: float = 0.0
    tool: NDArray[np.float64] = field(default_factory=lambda: np.eye(4))


class SessionEnd(Exception):
    """Raised inside a session to end it (``end``, or a faithful termination)."""


Handler = Callable[["Session", Command, Values], None]
"""Runs one request: the session, the command (after the policy's dispatch) and its numbers."""

TorqueConditions = list[tuple[int, float, float]]
"""``(joint, min N m, max N m)`` triples of a ``doPTP!`` command."""


class Session:
    """One client's conversation: the registers, the main side's mode and its tasks.

    Parameters
    ----------
    arm : Arm
        The simulated arm.
    model : RobotModel
        Joint range, velocity limits and kinematics.
    physics : Physics
        The arm and its set-point law.
    clock : Clock
        How simulated time advances.
    policy : ServerPolicy
        Hardened or faithful behaviour.
    timing : ServerTiming
        Wall-clock constants.
    writer : asyncio.StreamWriter
        The client's socket.
    terminate : callable
        Ends the whole server with a reason (a faithful ``TFtrans`` with too few numbers).
    servo_shaped : bool
        Joint DirectServo with KST's step shaping, or the raw displacement.
    """

    def __init__(
        self,
        *,
        arm: Arm,
        model: RobotModel,
        physics: Physics,
        clock: Clock,
        policy: ServerPolicy,
        timing: ServerTiming,
        writer: asyncio.StreamWriter,
        terminate: Callable[[str], None],
        servo_shaped: bool = True,
    ) -> None:
        self.arm = arm
        self.model = model
        self.physics = physics
        self.clock = clock
        self.policy = policy
        self.timing = timing
        self.servo_shaped = servo_shaped
        self.writer = writer
        self._terminate = terminate
        self.registers = Registers()
        self.mode = Mode.IDLE
        self.reader_dead = False
        """Faithful: the Java reader thread has died; nothing is answered any more."""
        self._main_task: asyncio.Task[None] | None = None
        self._starting: Mode | None = None
        self._motion: JointPath | None = None
        self._cartesian_target = np.zeros(7)
        self._cartesian_seed = np.zeros(7)
        self._cartesian_null = np.zeros(7)
        self._sampled = False
        self._position_min = model.position_min.tolist()
        self._position_max = model.position_max.tolist()
        self._loop = asyncio.get_running_loop()

    # --- I/O -----------------------------------------------------------------------

    async def run(self, reader: asyncio.StreamReader) -> str:
        """Read and answer lines until the client leaves; return why it ended."""
        splitter = LineSplitter(discard_long=True)
        writer = self.writer
        transport = self.arm.transport
        delayed = transport.enabled and self.clock.name == "realtime"
        try:
            while True:
                data = await reader.read(READ_CHUNK)
                if not data:
                    return "eof"
                dropped = splitter.dropped
                lines = splitter.feed(data)
                if splitter.dropped != dropped:
                    _log.warning("line.dropped", reason="longer than the line limit")
                if not self.reader_dead:
                    for raw in lines:
                        if delayed:
                            # The realism level's transport: each line's own seeded delay.
                            await asyncio.sleep(transport.next_delay())
                        self._handle_guarded(raw)
                        if self.reader_dead:
                            break
                await writer.drain()
                if self._sampled:
                    # Replied to a servo sample: the next period passes while the client works.
                    self._sampled = False
                    if self.mode in SERVO_MODES:
                        self.clock.run_ahead()
        except SessionEnd as end:
            return str(end)
        except ConnectionError as exc:
            return type(exc).__name__

    def _handle_guarded(self, raw: bytes) -> None:
        """:meth:`handle_line`, with an unexpected error logged instead of ending the session."""
        try:
            self.handle_line(raw)
        except SessionEnd:
            raise
        except Exception:  # a bug must not cost the client its connection; it is logged
            _log.exception("request.failed", line=raw[:80].decode("latin-1"))

    def write(self, data: bytes) -> None:
        """Send one reply in one write: the one path every byte to the client takes."""
        if not self.writer.is_closing():
            self.writer.write(data)

    def reply(self, command: Command) -> None:
        """Send ``command``'s normal reply: ``done``, the pin state or its values (or nothing)."""
        kind = command.reply
        if kind is ReplyKind.ACK:
            self.write(_DONE)
        elif kind is ReplyKind.PIN:
            self.write(PIN_REPLY)
        elif kind is ReplyKind.VALUES:
            assert command.quantity is not None
            self.write(format_values(self.measure(command.quantity).tolist()))

    def nak(self) -> None:
        """Reply ``nak`` from the main side (the policy may re-attach the default tool)."""
        self.write(_NAK)
        if self.policy.nak_resets_tool:
            self.registers.tool = np.eye(4)

    def refuse(self, command: Command, reason: str) -> None:
        """Refuse a request: log why, ``nak`` where the command has a reply."""
        _log.warning("request.refused", command=command.wire, reason=reason)
        if command.reply is not ReplyKind.NONE:
            self.write(_NAK)

    def terminate_application(self, reason: str) -> None:
        """Faithful: the Java application ends (``nak``, then the server stops).

        Raises
        ------
        SessionEnd
            Always.
        """
        self.write(_NAK)
        self._terminate(reason)
        raise SessionEnd("terminated")

    def finish(self) -> None:
        """The client has gone: cancel the main side's work and stop the arm where it is."""
        self.clock.discard_ahead()
        if self._main_task is not None and not self._main_task.done():
            self._main_task.cancel()
        if self.mode is not Mode.IDLE:
            self.physics.hold()
            self.mode = Mode.IDLE

    # --- dispatch ------------------------------------------------------------------

    def handle_line(self, raw: bytes) -> None:
        """Answer one request line (without its terminator)."""
        # Non-ASCII bytes become U+FFFD (as a UTF-8 Scanner reads them), never a Unicode space or
        # digit that the number parser would accept where Java's parseDouble refuses it.
        text = raw.decode("ascii", errors="replace")
        command = dispatch(text)
        if command is None:
            return
        if command.wire not in _SAMPLES:
            self.clock.discard_ahead()
        if command.thread is Thread.MAIN and self.mode is not Mode.IDLE:
            _log.info("command.lost", command=command.wire, mode=self.mode.value)
            return
        if command.wire in _UNPARSED:
            values: Values = ()
        else:
            try:
                values = parse_arguments(command, text)
            except KstProtocolError as exc:
                self.clock.discard_ahead()
                self.policy.malformed(self, command, str(exc))
                return
        command = self.policy.dispatched(command)
        self.HANDLERS[command.wire](self, command, values)

    def measure(self, quantity: Quantity) -> NDArray[np.float64]:
        """The arm's current ``quantity`` in the units of :class:`kstpy.protocol.Quantity`."""
        arm = self.arm
        if quantity is Quantity.JOINTS:
            return arm.q
        if quantity is Quantity.EXTERNAL_TORQUES:
            return arm.external_torques()
        if quantity is Quantity.MEASURED_TORQUES:
            return arm.measured_torques()
        flange = arm.flange_pose()
        tcp = flange @ self.registers.tool
        if quantity is Quantity.TCP_POSE:
            return kuka_from_transform(tcp)
        wrench = wrench_in_tcp_frame(arm.external_wrench(), flange, tcp)
        return wrench[:3] if quantity is Quantity.TCP_FORCE else wrench[3:]

    # --- reader-thread handlers ----------------------------------------------------

    def _answer(self, command: Command, values: Values) -> None:
        """Getters, outputs, pins and the hand-guiding stubs: the normal reply, nothing else."""
        self.reply(command)

    def _end(self, command: Command, values: Values) -> None:
        raise SessionEnd("end")

    def _joint_target(self, command: Command, values: Values) -> None:
        """``jf_`` and the ``jp…`` family: a joint target (PTP target and servo sample)."""
        self._sample()
        if self.policy.write_vector(
            self, command, self.registers.jpos, values, self._joint_problem
        ):
            self.reply(command)

    def _velocity_target(self, command: Command, values: Values) -> None:
        """The ``velJDC…`` family: a joint velocity sample."""
        self._sample()
        if self.policy.write_vector(
            self, command, self.registers.jvel, values, self._velocity_problem
        ):
            self.reply(command)

    def _cartesian_register(self, command: Command, values: Values) -> None:
        """``cArtixanPosition…``: a Cartesian motion target, displacement or circle point."""
        register = {
            "cArtixanPosition_": self.registers.eef_pos,
            "cArtixanPositionCirc1_": self.registers.circ1,
            "cArtixanPositionCirc2_": self.registers.circ2,
        }[command.wire]
        if self.policy.write_vector(self, command, register, values, _finite_problem):
            self.reply(command)

    def _cartesian_sample(self, command: Command, values: Values) -> None:
        """The ``DcSeCar…`` family: a Cartesian servo sample, solved to a joint target."""
        self._sample()
        register = self.registers.eef_servo_pos
        previous = register.copy()
        if not self.policy.write_vector(self, command, register, values, _finite_problem):
            return
        if self.mode is Mode.SERVO_CARTESIAN:
            problem = self._solve_cartesian_target(register)
            if problem is not None and not self.policy.cartesian_target_failed(
                self, command, previous, problem
            ):
                return
        self.reply(command)

    def _sample(self) -> None:
        """A servo sample arrives: in lockstep, the period since the previous one passes first.

        The physics advances one period toward the previous target, then the new target is
        written and the reply reports the state at the sample's arrival, as on the real robot,
        where the reader thread answers at once: u(t) first shows in the reply to sample t+1.
        """
        if self.mode in SERVO_MODES:
            self.clock.on_servo_sample()
            self._sampled = True

    def _joint_problem(self, q: NDArray[np.float64]) -> str | None:
        values = q.tolist()
        # NaN fails both comparisons, +-inf one: the usual case in one pass, in C.
        if all(map(le, self._position_min, values)) and all(map(le, values, self._position_max)):
            return None
        reason = _finite_problem(q)
        if reason is not None:
            return reason
        outside = (q < self.model.position_min) | (q > self.model.position_max)
        if np.any(outside):
            joint = int(np.argmax(outside))
            return (
                f"joint {self.model.joint_names[joint]} target {float(q[joint])!r} rad outside "
                f"[{self.model.position_min[joint]:.4f}, {self.model.position_max[joint]:.4f}]"
            )
        return None

    def _velocity_problem(self, v: NDArray[np.float64]) -> str | None:
        reason = _finite_problem(v)
        if reason is not None:
            return reason
        too_fast = np.abs(v) > self.model.velocity_max
        if np.any(too_fast):
            joint = int(np.argmax(too_fast))
            return (
                f"joint {self.model.joint_names[joint]} velocity {float(v[joint])!r} rad/s above "
                f"{self.model.velocity_max[joint]:.4f}"
            )
        return None

    def _solve_cartesian_target(self, pose: NDArray[np.float64]) -> str | None:
        if not np.all(np.isfinite(pose)):
            return "non-finite Cartesian target"
        flange = transform_from_kuka(pose) @ np.linalg.inv(self.registers.tool)
        result = solve_ik(self.model, flange, self._cartesian_seed, q_null=self._cartesian_null)
        if not result.converged and result.position_error_m > 1e-5:
            return f"Cartesian target unreachable ({1e3 * result.position_error_m:.2f} mm off)"
        self._cartesian_seed[:] = result.q
        self._cartesian_target[:] = result.q
        return None

    # --- servo modes ---------------------------------------------------------------

    def _stop_servo(self, command: Command, values: Values) -> None:
        """``stopDirectServoJoints``: ends every servo mode (impedance: a second ``done``)."""
        self.write(_DONE)
        mode = self.mode
        if mode is Mode.SERVO_STARTING:
            assert self._main_task is not None
            self._main_task.cancel()
            self.mode = Mode.IDLE
            if self._starting is Mode.IMPEDANCE:
                self._stop_impedance()
        elif mode is Mode.IMPEDANCE:
            self._stop_impedance()
        elif mode in SERVO_MODES:
            self.physics.hold()
            self.mode = Mode.IDLE

    def _stop_impedance(self) -> None:
        self.mode = Mode.IMPEDANCE_STOPPING
        self._main_task = self._loop.create_task(self._finish_impedance())

    async def _finish_impedance(self) -> None:
        await asyncio.sleep(self.timing.impedance_stop_s)
        self.physics.hold()
        self.write(_DONE)
        self.mode = Mode.IDLE

    def end_servo_silently(self) -> None:
        """The Java servo loop exits (parse failure or Sunrise error): hold, back to idle."""
        if self.mode in SERVO_MODES:
            self.physics.hold()
            self.mode = Mode.IDLE
        elif self.mode is Mode.SERVO_STARTING and self._main_task is not None:
            self._main_task.cancel()
            self.mode = Mode.IDLE

    def on_fault(self, exc: ValueError) -> None:
        """The arm refused a set-point; the physics holds. The servo (or motion) has died."""
        _log.warning("servo.died", reason=str(exc), mode=self.mode.value)
        if self.mode in SERVO_MODES:
            self.mode = Mode.IDLE
        if self._motion is not None:
            self._motion.stop()

    def _start_servo(self, command: Command, values: Values) -> None:
        """A servo start: acknowledge, then set the mode up.

        In real time after ``servo_setup_s``; in lockstep at once (simulated time stands
        still, so no sample can arrive meanwhile).
        """
        mode = SERVO_STARTS[command.wire]
        if mode is Mode.IMPEDANCE and not self.policy.impedance_parameters_ok(
            self, command, values
        ):
            return
        self.write(_DONE)
        if self.clock.name == "lockstep":
            self._initialise_servo(mode)
            return
        self.mode = Mode.SERVO_STARTING
        self._starting = mode
        self._main_task = self._loop.create_task(self._set_up_servo(mode))

    async def _set_up_servo(self, mode: Mode) -> None:
        await asyncio.sleep(self.timing.servo_setup_s)
        self._initialise_servo(mode)

    def _initialise_servo(self, mode: Mode) -> None:
        self.arm.start_session()
        self.physics.law = self.servo_law(mode)
        self.mode = mode
        _log.info("servo.started", mode=mode.value)

    def servo_law(self, mode: Mode) -> ServoTracker | VelocityIntegrator:
        """Reset ``mode``'s target register to the measured state; return its set-point law."""
        registers = self.registers
        model, dt = self.model, self.physics.dt
        q = self.arm.q
        if mode is Mode.SERVO_JOINT:
            registers.jpos[:] = q
            return ServoTracker(model, registers.jpos, q, dt, shaped=self.servo_shaped)
        if mode is Mode.SERVO_CARTESIAN:
            registers.eef_servo_pos[:] = kuka_from_transform(
                self.arm.flange_pose() @ registers.tool
            )
            self._cartesian_target[:] = q
            self._cartesian_seed[:] = q
            self._cartesian_null[:] = q
            return ServoTracker(model, self._cartesian_target, q, dt, shaped=False)
        if mode is Mode.SERVO_VELOCITY:
            registers.jvel[:] = 0.0
            return VelocityIntegrator(model, registers.jvel, q, dt)
        start = self.policy.impedance_first_joint
        registers.jpos[start:] = q[start:]
        return ServoTracker(
            model,
            registers.jpos,
            q,
            dt,
            shaped=False,
            horizon_s=SMART_SERVO_HORIZON_S,
            speed_fraction=SMART_SERVO_SPEED_FRACTION,
        )

    # --- main-thread handlers ------------------------------------------------------

    def _attach_tool(self, command: Command, values: Values) -> None:
        self.policy.attach_tool(self, command, values)

    def set_tool(self, values: Values) -> None:
        """Attach the tool ``values`` (mm, rad) and answer ``done``."""
        self.registers.tool = transform_from_kuka(values)
        self.write(_DONE)

    def _relative_velocity(self, command: Command, values: Values) -> None:
        self.policy.relative_velocity(self, command, values)

    def set_relative_velocity(self, value: float) -> None:
        """Set the ``jRelVel_`` register and answer ``done``."""
        self.registers.rel_vel = value
        self.write(_DONE)

    def _torque_conditions(self, values: Values) -> TorqueConditions | None:
        """The ``(joint, min, max)`` triples of a ``doPTP!`` command, or None if malformed."""
        if len(values) % 3 or len(values) > 21:
            _log.warning(
                "request.refused", command="doPTP!", reason="not (joint, min, max) triples"
            )
            return None
        conditions = []
        for index in range(0, len(values), 3):
            joint, low, high = values[index : index + 3]
            if not (joint.is_integer() and 0 <= joint <= 6) or not low <= high:
                _log.warning(
                    "request.refused",
                    command="doPTP!",
                    reason=f"bad triple {values[index : index + 3]}",
                )
                return None
            conditions.append((int(joint), low, high))
        return conditions

    # --- motions -------------------------------------------------------------------

    def _motion_command(self, command: Command, values: Values) -> None:
        """``doPTPin…``: a point-to-point motion to the registers' target."""
        self._start_motion(command.wire, [])

    def _conditional_motion(self, command: Command, values: Values) -> None:
        """``doPTP!…``: a motion that stops on joint torque conditions."""
        conditions = self._torque_conditions(values)
        if conditions is None:
            self.nak()
        else:
            self._start_motion(command.wire, conditions)

    def _start_motion(self, wire: str, conditions: TorqueConditions) -> None:
        self.write(_DONE)
        self.mode = Mode.MOTION
        self._main_task = self._loop.create_task(
            self._run_motion(wire, conditions, self._loop.time())
        )

    async def _run_motion(
        self, wire: str, conditions: TorqueConditions, acknowledged_at: float
    ) -> None:
        conditional = wire.startswith("doPTP!")
        outcome = _DONE
        if not (conditional and not conditions):
            try:
                motion = await self._plan(wire, conditions)
                limit = self.policy.max_motion_s
                if motion.duration > limit:
                    raise MotionPlanningError(
                        f"the motion would take {motion.duration:.0f} s, over {limit:.0f} s"
                    )
            except (MotionPlanningError, ValueError) as exc:
                _log.warning("motion.refused", command=wire, reason=str(exc))
                outcome = _NAK
            else:
                self._motion = motion
                self.physics.law = motion
                await self.clock.run_motion(motion)
                self._motion = None
                if conditional and wire != "doPTP!inJS_":
                    await self.clock.run_for(CARTESIAN_SETTLE_S)
                outcome = self._motion_outcome(wire, motion, conditional)
        await asyncio.sleep(
            max(0.0, acknowledged_at + self.timing.min_motion_s - self._loop.time())
        )
        self.mode = Mode.IDLE
        if outcome is _NAK:
            self.nak()
        else:
            self.write(outcome)

    async def _plan(self, wire: str, conditions: TorqueConditions) -> JointPath:
        registers = self.registers
        model, dt = self.model, self.physics.dt
        q = self.arm.q
        if wire in ("doPTPinJS", "doPTP!inJS_"):
            return plan_joint_ptp(
                model, q, registers.jpos.copy(), registers.rel_vel, dt, conditions
            )
        tcp = self.arm.flange_pose() @ registers.tool
        if wire in ("doPTPinCS", "doPTP!inCS_"):
            path = CartesianPath.line(tcp, transform_from_kuka(registers.eef_pos))
        elif wire in ("doPTPinCSRelBase", "doPTP!inCSRelBase_"):
            target = tcp.copy()
            target[:3, 3] += registers.eef_pos[:3] / 1000.0
            path = CartesianPath.line(tcp, target)
        elif wire == "doPTPinCSRelEEF":
            offset = np.eye(4)
            offset[:3, 3] = registers.eef_pos[:3] / 1000.0
            path = CartesianPath.line(tcp, tcp @ offset)
        else:
            path = CartesianPath.circle(
                tcp, transform_from_kuka(registers.circ1), transform_from_kuka(registers.circ2)
            )
        return await asyncio.to_thread(
            plan_cartesian, model, path, registers.tool, q, registers.rel_vel, dt, conditions
        )

    def _motion_outcome(self, wire: str, motion: JointPath, conditional: bool) -> bytes:
        if not conditional:
            return _NAK if motion.interrupted else _DONE
        if wire == "doPTP!inJS_":
            off = float(np.max(np.abs(self.arm.q - motion.target)))
            return _INTERRUPTED if off > JOINT_TOLERANCE_RAD else _DONE
        tool = self.registers.tool
        reached = (self.arm.flange_pose() @ tool)[:3, 3]
        planned = (forward_kinematics(self.model, motion.target) @ tool)[:3, 3]
        off_mm = 1000.0 * float(np.linalg.norm(reached - planned))
        return _INTERRUPTED if motion.interrupted or off_mm > CARTESIAN_TOLERANCE_MM else _DONE

    # --- the dispatch table ----------------------------------------------------------

    HANDLERS: ClassVar[dict[str, Handler]] = {
        # reader thread
        "jf_": _joint_target,
        "end": _end,
        "jpExT_": _joint_target,
        "jpMT_": _joint_target,
        "jpEEfP_": _joint_target,
        "jpJP_": _joint_target,
        "jpEEfFrelEEF_": _joint_target,
        "jp_": _joint_target,
        "velJDCExT_": _velocity_target,
        "velJDCMT_": _velocity_target,
        "velJDCEEfP_": _velocity_target,
        "velJDCJP_": _velocity_target,
        "velJDC_": _velocity_target,
        "cArtixanPositionCirc1_": _cartesian_register,
        "cArtixanPositionCirc2_": _cartesian_register,
        "cArtixanPosition_": _cartesian_register,
        "stopDirectServoJoints": _stop_servo,
        "DcSeCarExT_": _cartesian_sample,
        "DcSeCarMT_": _cartesian_sample,
        "DcSeCarEEfP_": _cartesian_sample,
        "DcSeCarJP_": _cartesian_sample,
        "DcSeCarEEfFrelEEF_": _cartesian_sample,
        "DcSeCar_": _cartesian_sample,
        "getJointsPositions": _answer,
        "blueOn": _answer,
        "blueOff": _answer,
        "pin1on": _answer,
        "pin1off": _answer,
        "pin2on": _answer,
        "pin2off": _answer,
        "pin11on": _answer,
        "pin11off": _answer,
        "pin12on": _answer,
        "pin12off": _answer,
        "getPin10": _answer,
        "getPin16": _answer,
        "getPin13": _answer,
        "getPin3": _answer,
        "getPin4": _answer,
        # main thread
        "TFtrans_": _attach_tool,
        "startDirectServoJoints": _start_servo,
        "stDcEEf_": _start_servo,
        "stVelDcJoint_": _start_servo,
        "startSmartImpedneceJoints_": _start_servo,
        "handGuiding": _answer,
        "preciseHandGuiding": _answer,
        "doPTPinJS": _motion_command,
        "doPTPinCSRelEEF": _motion_command,
        "doPTPinCSRelBase": _motion_command,
        "doPTPinCSCircle1": _motion_command,
        "doPTPinCS": _motion_command,
        "doPTP!inJS_": _conditional_motion,
        "doPTP!inCSRelBase_": _conditional_motion,
        "doPTP!inCS_": _conditional_motion,
        "doPTP!CSCircle1_": _conditional_motion,
        "jRelVel_": _relative_velocity,
        "Torques_ext_J": _answer,
        "Torques_m_J": _answer,
        "Eef_pos": _answer,
        "Eef_force": _answer,
        "Eef_moment": _answer,
    }
    """The handler of every command of :data:`kstpy.protocol.COMMANDS`, by wire name."""


_SAMPLES = frozenset(
    wire
    for wire, handler in Session.HANDLERS.items()
    if handler in (Session._joint_target, Session._velocity_target, Session._cartesian_sample)
)
"""The servo samples: the lines that find the period before them already run ahead."""
_UNPARSED = frozenset({"handGuiding", "preciseHandGuiding"})
"""Stubs on the LTS server: answered ``done`` whatever follows their name."""


def _finite_problem(values: NDArray[np.float64]) -> str | None:
    if not np.all(np.isfinite(values)):
        return f"non-finite value in {values.tolist()}"
    return None
