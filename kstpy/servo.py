"""Servo sessions: streaming targets to a KST server in direct-servo and smart-servo modes.

A session is an async context manager: entering sends the mode's start command
and waits a settle time, leaving sends ``stopDirectServoJoints`` (the one stop
command of every mode). Per-sample calls are reader-thread commands, answered
at once by the server:

===========================  ===========  ========================================
session                      start        per-sample commands
===========================  ===========  ========================================
:class:`JointServo`          ``startDirectServoJoints``  ``jp…`` family and ``jf_``
:class:`ImpedanceServo`      ``startSmartImpedneceJoints_``  ``jp…`` family and ``jf_``
:class:`CartesianServo`      ``stDcEEf_``  ``DcSeCar…`` family
:class:`JointVelocityServo`  ``stVelDcJoint_``  ``velJDC…`` family
===========================  ===========  ========================================

Decisions, each against a real-server or real-client quirk (docs/kst-protocol.md,
"Servo modes", "What the clients do"):

* The server acknowledges a start *before* it initialises the target from the
  current state, so samples sent at once would be overwritten. A session waits
  ``settle_time`` (default 0.3 s, as iiwaPy3) after the acknowledgement; 0 is
  allowed for a lockstep simulator.
* While a session is open, main-thread commands (``Eef_pos``, ``Torques_*``,
  motions, ``TFtrans``...) are refused client-side with
  :class:`~kstpy.errors.KstStateError`: the real server would drop them
  silently and the call would only time out.
* Force feedback uses the server's mapping: ``jpEEfFrelEEF_`` in joint space,
  ``DcSeCarEEfFrelEEF_`` in Cartesian space. The MATLAB and iiwaPy3 clients
  swap them, which writes Cartesian numbers into the joint target.
  ``DcSeCarW_``, which no server implements, is never sent.
* The impedance start uses the server's spelling ``startSmartImpedneceJoints_``
  (iiwaPy3's "fixed" spelling gets no reply); its stop reads both ``done``
  lines. Before starting, the session writes the measured joints into the
  target register, because the server initialises only joints 2 to 7 of it and
  joint 1 would otherwise jump to a stale target.
* Leaving a velocity session first commands zero velocity: the server's
  velocity mode is open loop and keeps the last velocity until told otherwise.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import ClassVar, Self

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kstpy.connection import Connection, Transaction
from kstpy.errors import KstError, KstProtocolError, KstRefusedError, KstStateError
from kstpy.exchange import sends
from kstpy.kinematics_frames import Pose
from kstpy.protocol import BY_WIRE, DONE, NAK, build, parse_values, parse_word

__all__ = [
    "CartesianServo",
    "ImpedanceServo",
    "JointServo",
    "JointVelocityServo",
    "PoseLike",
    "ServoSession",
    "SessionSlot",
]

PoseLike = Pose | Sequence[float] | NDArray[np.float64]
"""A :class:`~kstpy.kinematics_frames.Pose`, or six numbers ``(x, y, z, a, b, c)`` in mm and rad."""

_N_JOINTS = 7
_STEP_COUNT = BY_WIRE["jpJP_"].reply_values


def joint_values(values: ArrayLike, name: str = "q") -> list[float]:
    """Seven finite-or-not floats from an array-like of shape (7,).

    Non-finite values are refused later, by the codec, before the wire.

    Raises
    ------
    ValueError
        If ``values`` does not have shape (7,).
    """
    array = np.asarray(values, dtype=float)
    if array.shape != (_N_JOINTS,):
        raise ValueError(f"{name} must have shape (7,), got {array.shape}")
    values_list: list[float] = array.tolist()
    return values_list


def pose_values(pose: PoseLike, name: str = "pose") -> tuple[float, ...]:
    """The six wire values of a pose (mm, rad).

    Raises
    ------
    ValueError
        If ``pose`` is neither a :class:`Pose` nor six numbers.
    """
    if isinstance(pose, Pose):
        return pose.values()
    array = np.asarray(pose, dtype=float)
    if array.shape != (6,):
        raise ValueError(f"{name} must be a Pose or have shape (6,), got {array.shape}")
    return tuple(array.tolist())


def parse_reply_values(connection: Connection, reply: str, count: int) -> NDArray[np.float64]:
    """Parse a numeric reply; a malformed one fails the connection (it is out of step).

    Raises
    ------
    KstProtocolError
        If the reply does not hold exactly ``count`` numbers.
    """
    try:
        return np.array(parse_values(reply, count))
    except KstProtocolError as error:
        connection.fail(error)
        raise


def parse_reply_done(connection: Connection, reply: str) -> None:
    """Check a ``done`` reply; anything else fails the connection.

    Raises
    ------
    KstProtocolError
        If the reply is not ``done``.
    """
    try:
        parse_word(reply, (DONE,))
    except KstProtocolError as error:
        connection.fail(error)
        raise


class SessionSlot:
    """The one servo session a robot may have open at a time."""

    def __init__(self) -> None:
        self.active: ServoSession | None = None
        """The open session, or ``None``."""

    def claim(self, session: ServoSession) -> None:
        """Make ``session`` the open one.

        Raises
        ------
        KstStateError
            If another session is open.
        """
        if self.active is not None and self.active is not session:
            raise KstStateError(f"a {type(self.active).__name__} session is already open")
        self.active = session

    def release(self, session: ServoSession) -> None:
        """Forget ``session`` if it is the open one."""
        if self.active is session:
            self.active = None

    def refuse_main_thread(self) -> None:
        """Precondition of main-thread commands: no session may be open.

        Raises
        ------
        KstStateError
            If a session is open (the real server would drop the command silently).
        """
        if self.active is not None:
            raise KstStateError(
                f"main-thread commands are not answered during a {type(self.active).__name__}"
                " session; stop it first (or use the servo's feedback variants)"
            )


class ServoSession:
    """Base of the servo sessions: start, settle, stream, stop.

    Parameters
    ----------
    connection : Connection
        The robot's connection.
    slot : SessionSlot
        The robot's session slot.
    timeout : float, s
        Default timeout of every call in the session.
    settle_time : float, s
        Wait after the start acknowledgement before the first sample.
    on_refused : callable
        Called when the server answers ``nak`` (it has then reset its tool).
    """

    _START: ClassVar[bytes] = b""
    _STOP = build("stopDirectServoJoints")

    def __init__(
        self,
        connection: Connection,
        slot: SessionSlot,
        *,
        timeout: float,
        settle_time: float,
        on_refused: Callable[[], None] = lambda: None,
    ) -> None:
        if settle_time < 0.0:
            raise ValueError(f"settle_time must be >= 0, got {settle_time}")
        self._connection = connection
        self._slot = slot
        self._on_refused = on_refused
        self._timeout = timeout
        self._settle_time = settle_time
        self._active = False
        self._ended = False

    @property
    def active(self) -> bool:
        """Whether the session has started and not yet stopped."""
        return self._active

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if not self._active:
            return
        if not self._connection.is_open:
            self._end()
            return
        try:
            await self.stop()
        except KstError as stop_error:
            if exc is None:
                raise
            exc.add_note(f"stopping the servo session also failed: {stop_error!r}")

    async def start(self) -> Self:
        """Send the start command, wait for ``done``, then wait the settle time.

        Raises
        ------
        KstStateError
            If this session already ran, or another session is open.
        KstTimeoutError, KstProtocolError, KstConnectionLostError
            From the exchange.
        """
        if self._active or self._ended:
            raise KstStateError("a servo session object can be started once")
        try:
            async with self._connection.transaction(self._timeout, self._claim) as tr:
                await self._start_exchange(tr)
        except BaseException:
            self._slot.release(self)
            raise
        self._active = True
        if self._settle_time > 0.0:
            try:
                await asyncio.sleep(self._settle_time)
            except BaseException:
                with contextlib.suppress(KstError):
                    await self.stop()
                raise
        return self

    @sends("stopDirectServoJoints")
    async def stop(self, *, timeout: float | None = None) -> None:
        """Send ``stopDirectServoJoints`` and wait for its reply.

        Raises
        ------
        KstStateError
            If the session is not active.
        KstTimeoutError, KstProtocolError, KstConnectionLostError
            From the exchange.
        """
        t = self._timeout if timeout is None else timeout
        async with self._connection.transaction(t, self._require_active) as tr:
            try:
                await self._stop_exchange(tr, t)
            finally:
                # Once the stop is on the wire the session is over, whatever the reply.
                self._end()

    def _end(self) -> None:
        self._active = False
        self._ended = True
        self._slot.release(self)

    def _claim(self) -> None:
        self._slot.claim(self)

    def _require_active(self) -> None:
        if not self._active:
            state = "has ended" if self._ended else "has not started"
            raise KstStateError(f"the {type(self).__name__} session {state}")

    def _done(self, reply: str) -> None:
        """Check a ``done``: ``nak`` raises KstRefusedError, anything else fails the connection."""
        if reply.strip() == NAK:
            self._on_refused()
            raise KstRefusedError(
                f"the server refused starting the {type(self).__name__} session (nak);"
                " it has reset its tool to the flange"
            )
        parse_reply_done(self._connection, reply)

    async def _start_exchange(self, tr: Transaction) -> None:
        self._done(await tr.request(self._START, self._timeout))

    async def _stop_exchange(self, tr: Transaction, timeout: float) -> None:
        parse_reply_done(self._connection, await tr.request(self._STOP, timeout))

    # --- per-sample helpers -------------------------------------------------------

    async def _values(
        self, wire: str, values: Sequence[float], timeout: float | None
    ) -> NDArray[np.float64]:
        """A sample whose reply is a ``quantity`` (its count from the table)."""
        t = self._timeout if timeout is None else timeout
        reply = await self._connection.request(build(wire, values), t, self._require_active)
        return parse_reply_values(self._connection, reply, BY_WIRE[wire].reply_values)

    async def _ack(self, wire: str, values: Sequence[float], timeout: float | None) -> None:
        """A sample answered ``done``."""
        t = self._timeout if timeout is None else timeout
        reply = await self._connection.request(build(wire, values), t, self._require_active)
        parse_reply_done(self._connection, reply)

    async def _send(self, wire: str, values: Sequence[float], timeout: float | None) -> None:
        """A sample without a reply."""
        t = self._timeout if timeout is None else timeout
        await self._connection.send(build(wire, values), t, self._require_active)


class JointServo(ServoSession):
    """Joint-space DirectServo (``startDirectServoJoints``): stream joint targets.

    Every method takes a joint target ``q`` of shape (7,) in rad, writes it as
    the servo target and returns the feedback its command asks for. The real
    server limits each ~1 ms cycle's step to 0.07 rad from the measured
    position and shapes small errors (docs/kst-protocol.md, "Servo step shaping").
    ``timeout`` (s) overrides
    the session's default per call.
    """

    _START = build("startDirectServoJoints")

    @sends("jpJP_")
    async def step(self, q: ArrayLike, *, timeout: float | None = None) -> NDArray[np.float64]:
        """``jpJP_``: send the target, return the measured joint angles, shape (7,), rad."""
        # The servo hot path: joint_values() and parse_reply_values() inlined, and, while the
        # connection is free, Connection.request_now() instead of the request() coroutine (the
        # precondition, an open session, checked here: nothing can intervene before the write).
        t = self._timeout if timeout is None else timeout
        connection = self._connection
        target = np.asarray(q, dtype=float)
        if target.shape != (_N_JOINTS,):
            raise ValueError(f"q must have shape (7,), got {target.shape}")
        line = build("jpJP_", target.tolist())
        if self._active and (waiter := connection.request_now(line, t)) is not None:
            try:
                reply = await waiter
            except asyncio.CancelledError:
                connection.abandon(waiter)
                raise
        else:
            reply = await connection.request(line, t, self._require_active)
        try:
            return np.array(parse_values(reply, _STEP_COUNT))
        except KstProtocolError as error:
            connection.fail(error)
            raise

    @sends("jp_")
    async def step_ack(self, q: ArrayLike, *, timeout: float | None = None) -> None:
        """``jp_``: send the target and wait for ``done``."""
        await self._ack("jp_", joint_values(q), timeout)

    @sends("jf_")
    async def send(self, q: ArrayLike, *, timeout: float | None = None) -> None:
        """``jf_``: send the target, fire-and-forget (no reply; returns once written)."""
        await self._send("jf_", joint_values(q), timeout)

    @sends("jpExT_")
    async def step_external_torques(
        self, q: ArrayLike, *, timeout: float | None = None
    ) -> NDArray[np.float64]:
        """``jpExT_``: send the target, return the external joint torques, shape (7,), N m."""
        return await self._values("jpExT_", joint_values(q), timeout)

    @sends("jpMT_")
    async def step_measured_torques(
        self, q: ArrayLike, *, timeout: float | None = None
    ) -> NDArray[np.float64]:
        """``jpMT_``: send the target, return the measured joint torques, shape (7,), N m."""
        return await self._values("jpMT_", joint_values(q), timeout)

    @sends("jpEEfP_")
    async def step_eef_pose(self, q: ArrayLike, *, timeout: float | None = None) -> Pose:
        """``jpEEfP_``: send the target, return the TCP pose (mm, rad; LTS servers only)."""
        return Pose.from_values(await self._values("jpEEfP_", joint_values(q), timeout))

    @sends("jpEEfFrelEEF_")
    async def step_eef_force(
        self, q: ArrayLike, *, timeout: float | None = None
    ) -> NDArray[np.float64]:
        """``jpEEfFrelEEF_``: send the target, return the force at the TCP, shape (3,), N."""
        return await self._values("jpEEfFrelEEF_", joint_values(q), timeout)


class ImpedanceServo(JointServo):
    """SmartServo with Cartesian impedance (``startSmartImpedneceJoints_``).

    Streams joint targets like :class:`JointServo`; the server sends each raw
    target to the SmartServo every 30 ms, the arm yielding with the given
    stiffness.

    Parameters
    ----------
    connection, slot, timeout, settle_time, on_refused
        As for :class:`ServoSession`.
    tool_mass : float, kg
        Mass of the tool on the flange.
    tool_com : sequence of 3 float, mm
        Tool centre of mass in the flange frame.
    translational_stiffness : float, N/m
        Cartesian stiffness along x, y, z (the clients document 0 to 4000).
    rotational_stiffness : float, N m/rad
        Cartesian stiffness about A, B, C (the clients document 0 to 300).
    null_space_stiffness : float, N m/rad
        Stiffness of the redundant (elbow) motion.
    """

    def __init__(
        self,
        connection: Connection,
        slot: SessionSlot,
        *,
        timeout: float,
        settle_time: float,
        on_refused: Callable[[], None] = lambda: None,
        tool_mass: float,
        tool_com: Sequence[float],
        translational_stiffness: float,
        rotational_stiffness: float,
        null_space_stiffness: float,
    ) -> None:
        super().__init__(
            connection, slot, timeout=timeout, settle_time=settle_time, on_refused=on_refused
        )
        com = [float(v) for v in tool_com]
        if len(com) != 3:
            raise ValueError(f"tool_com must hold 3 numbers (mm), got {len(com)}")
        params = (
            tool_mass,
            translational_stiffness,
            rotational_stiffness,
            null_space_stiffness,
        )
        if any(not p >= 0.0 for p in params):
            raise ValueError(f"mass and stiffnesses must be >= 0, got {params}")
        self._start_line = build(
            "startSmartImpedneceJoints_",
            (
                tool_mass,
                *com,
                translational_stiffness,
                rotational_stiffness,
                null_space_stiffness,
            ),
        )

    async def _start_exchange(self, tr: Transaction) -> None:
        measured = await tr.request(build("getJointsPositions"), self._timeout)
        count = BY_WIRE["getJointsPositions"].reply_values
        q = parse_reply_values(self._connection, measured, count)
        parse_reply_done(self._connection, await tr.request(build("jp_", q), self._timeout))
        self._done(await tr.request(self._start_line, self._timeout))

    async def _stop_exchange(self, tr: Transaction, timeout: float) -> None:
        parse_reply_done(self._connection, await tr.request(self._STOP, timeout, lines=2))
        parse_reply_done(self._connection, await tr.read_line(timeout))


class CartesianServo(ServoSession):
    """Cartesian DirectServo on the TCP frame (``stDcEEf_``): stream TCP poses.

    Every method takes a target pose (a :class:`Pose` or six numbers, mm and
    rad, in the base frame) and returns the feedback its command asks for. The
    server sends the raw target every cycle, without step limiting, so the
    caller must keep consecutive targets close.
    """

    _START = build("stDcEEf_")

    @sends("DcSeCarEEfP_")
    async def step(self, pose: PoseLike, *, timeout: float | None = None) -> Pose:
        """``DcSeCarEEfP_``: send the target, return the measured TCP pose."""
        return Pose.from_values(await self._values("DcSeCarEEfP_", pose_values(pose), timeout))

    @sends("DcSeCar_")
    async def send(self, pose: PoseLike, *, timeout: float | None = None) -> None:
        """``DcSeCar_``: send the target, fire-and-forget."""
        await self._send("DcSeCar_", pose_values(pose), timeout)

    @sends("DcSeCarJP_")
    async def step_joint_positions(
        self, pose: PoseLike, *, timeout: float | None = None
    ) -> NDArray[np.float64]:
        """``DcSeCarJP_``: send the target, return the measured joint angles, shape (7,), rad."""
        return await self._values("DcSeCarJP_", pose_values(pose), timeout)

    @sends("DcSeCarExT_")
    async def step_external_torques(
        self, pose: PoseLike, *, timeout: float | None = None
    ) -> NDArray[np.float64]:
        """``DcSeCarExT_``: send the target, return the external joint torques, (7,), N m."""
        return await self._values("DcSeCarExT_", pose_values(pose), timeout)

    @sends("DcSeCarMT_")
    async def step_measured_torques(
        self, pose: PoseLike, *, timeout: float | None = None
    ) -> NDArray[np.float64]:
        """``DcSeCarMT_``: send the target, return the measured joint torques, (7,), N m."""
        return await self._values("DcSeCarMT_", pose_values(pose), timeout)

    @sends("DcSeCarEEfFrelEEF_")
    async def step_eef_force(
        self, pose: PoseLike, *, timeout: float | None = None
    ) -> NDArray[np.float64]:
        """``DcSeCarEEfFrelEEF_``: send the target, return the force at the TCP, (3,), N."""
        return await self._values("DcSeCarEEfFrelEEF_", pose_values(pose), timeout)


class JointVelocityServo(ServoSession):
    """Joint velocity mode (``stVelDcJoint_``): stream joint velocities.

    Every method takes joint velocities ``qd`` of shape (7,) in rad/s. The
    server integrates the last velocity open loop, without limits or watchdog,
    until it is changed; leaving the session commands zero velocity first.
    """

    _START = build("stVelDcJoint_")
    _ZERO = build("velJDC_", (0.0,) * 7)

    @sends("velJDCJP_")
    async def step(self, qd: ArrayLike, *, timeout: float | None = None) -> NDArray[np.float64]:
        """``velJDCJP_``: send the velocities, return the measured joint angles, (7,), rad."""
        return await self._values("velJDCJP_", joint_values(qd, "qd"), timeout)

    @sends("velJDC_")
    async def step_ack(self, qd: ArrayLike, *, timeout: float | None = None) -> None:
        """``velJDC_``: send the velocities and wait for ``done``."""
        await self._ack("velJDC_", joint_values(qd, "qd"), timeout)

    @sends("velJDCExT_")
    async def step_external_torques(
        self, qd: ArrayLike, *, timeout: float | None = None
    ) -> NDArray[np.float64]:
        """``velJDCExT_``: send the velocities, return the external joint torques, (7,), N m."""
        return await self._values("velJDCExT_", joint_values(qd, "qd"), timeout)

    @sends("velJDCMT_")
    async def step_measured_torques(
        self, qd: ArrayLike, *, timeout: float | None = None
    ) -> NDArray[np.float64]:
        """``velJDCMT_``: send the velocities, return the measured joint torques, (7,), N m."""
        return await self._values("velJDCMT_", joint_values(qd, "qd"), timeout)

    @sends("velJDCEEfP_")
    async def step_eef_pose(self, qd: ArrayLike, *, timeout: float | None = None) -> Pose:
        """``velJDCEEfP_``: send the velocities, return the TCP pose (LTS servers only)."""
        values = await self._values("velJDCEEfP_", joint_values(qd, "qd"), timeout)
        return Pose.from_values(values)

    async def _stop_exchange(self, tr: Transaction, timeout: float) -> None:
        parse_reply_done(self._connection, await tr.request(self._ZERO, timeout))
        parse_reply_done(self._connection, await tr.request(self._STOP, timeout))
