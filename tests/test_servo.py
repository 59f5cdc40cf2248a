"""Servo sessions on the wire: start, settle, per-sample commands, stop, and what they refuse.

Against the scripted KST server of tests/proxy.py on 127.0.0.1.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

import numpy as np
import pytest
from proxy import Reply, ScriptedServer, table_responder

import kstpy
from kstpy import Pose
from kstpy.connection import ConnectionState
from kstpy.errors import KstProtocolError, KstRefusedError, KstStateError
from kstpy.kinematics_frames import FLANGE

Q = np.array([0.1, -0.2, 0.3, -1.5, 0.0, 1.2, -0.5])
Q_WIRE = "0.1_-0.2_0.3_-1.5_0.0_1.2_-0.5_"
POSE = Pose(500.0, -100.0, 400.0, 0.0, 1.5, 3.0)
POSE_WIRE = "500.0_-100.0_400.0_0.0_1.5_3.0_"
JOINTS = [0.0, 0.3490658503988659, 0.0, -1.2217304763960306, 0.0, 1.5707963267948966, 0.0]


@pytest.fixture
async def server() -> AsyncIterator[ScriptedServer]:
    async with ScriptedServer() as s:
        yield s


@pytest.fixture
async def robot(server: ScriptedServer) -> AsyncIterator[kstpy.Robot]:
    async with await kstpy.connect("127.0.0.1", server.port, timeout=1.0, settle_time=0.0) as r:
        yield r


# --- joint DirectServo ----------------------------------------------------------------


async def test_a_joint_session_starts_and_stops(server: ScriptedServer, robot: kstpy.Robot) -> None:
    async with robot.direct_servo_joints() as servo:
        assert servo.active
        assert robot.servo is servo
    assert not servo.active
    assert robot.servo is None
    assert server.received == ["startDirectServoJoints", "stopDirectServoJoints"]


async def test_step_sends_jpjp_and_returns_the_measured_joints(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    async with robot.direct_servo_joints() as servo:
        q = await servo.step(Q)
    assert q.tolist() == JOINTS
    assert server.received[1] == "jpJP_" + Q_WIRE


async def test_cancelling_a_step_in_flight_fails_the_connection(server: ScriptedServer) -> None:
    # The step's own path (Connection.request_now): the late reply must not be taken for the
    # next request's, so the connection fails, as for any call cancelled on the wire.
    line = ("_".join(map(repr, JOINTS)) + "_\n").encode()
    server.responder = table_responder({"jpJP_": [(0.5, line)]})
    robot = await kstpy.connect("127.0.0.1", server.port, timeout=2.0, settle_time=0.0)
    servo = await robot.direct_servo_joints().start()
    step = asyncio.ensure_future(servo.step(Q))
    await asyncio.sleep(0.05)
    step.cancel()
    with pytest.raises(asyncio.CancelledError):
        await step
    assert robot.connection.state is ConnectionState.FAILED
    with pytest.raises(KstStateError):
        await servo.step(Q)
    await robot.close()


async def test_steps_issued_together_go_out_one_after_the_other(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    # The first owns the free connection; the others wait for it in order (Connection.request).
    async with robot.direct_servo_joints() as servo:
        replies = await asyncio.gather(*(servo.step(Q + k) for k in range(3)))
    assert [r.tolist() for r in replies] == [JOINTS] * 3
    wire = [f"jpJP_{'_'.join(repr(v) for v in (Q + k).tolist())}_" for k in range(3)]
    assert server.received[1:4] == wire


async def test_every_joint_feedback_variant(server: ScriptedServer, robot: kstpy.Robot) -> None:
    async with robot.direct_servo_joints() as servo:
        await servo.step_ack(Q)
        await servo.send(Q)
        assert (await servo.step_external_torques(Q)).shape == (7,)
        assert (await servo.step_measured_torques(Q)).shape == (7,)
        assert await servo.step_eef_pose(Q) == Pose(1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
        assert (await servo.step_eef_force(Q)).tolist() == [1.0, 2.0, 3.0]
    names = [line.split("_", 1)[0] for line in server.received[1:-1]]
    assert names == ["jp", "jf", "jpExT", "jpMT", "jpEEfP", "jpEEfFrelEEF"]


async def test_the_settle_time_passes_before_the_first_sample(server: ScriptedServer) -> None:
    loop = asyncio.get_running_loop()
    stamps: list[float] = []
    responder = table_responder()

    def stamp(line: str) -> Reply:
        stamps.append(loop.time())
        return responder(line)

    server.responder = stamp
    robot = await kstpy.connect("127.0.0.1", server.port, settle_time=0.2)
    async with robot, robot.direct_servo_joints() as servo:
        await servo.step(Q)
    assert stamps[1] - stamps[0] >= 0.2


async def test_main_thread_getters_are_refused_during_a_session(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    async with robot.direct_servo_joints():
        for call in (robot.get_eef_pose, robot.get_external_torques, robot.get_eef_force):
            with pytest.raises(KstStateError, match="main-thread"):
                await call()
        with pytest.raises(KstStateError):
            await robot.move_ptp_joints(Q)
        with pytest.raises(KstStateError):
            await robot.set_tool(POSE)
    assert server.received == ["startDirectServoJoints", "stopDirectServoJoints"]


async def test_reader_thread_calls_work_during_a_session(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    async with robot.direct_servo_joints():
        assert (await robot.get_joint_positions()).tolist() == JOINTS
        assert await robot.get_input_pin(3) is True
        await robot.set_blue_led(True)
    assert server.received[1:4] == ["getJointsPositions", "getPin3", "blueOn"]


async def test_a_second_session_is_refused(server: ScriptedServer, robot: kstpy.Robot) -> None:
    async with robot.direct_servo_joints():
        with pytest.raises(KstStateError, match="already open"):
            async with robot.velocity_servo_joints():
                pass
    assert server.received == ["startDirectServoJoints", "stopDirectServoJoints"]


async def test_a_session_cannot_be_used_after_it_stopped(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    async with robot.direct_servo_joints() as servo:
        pass
    with pytest.raises(KstStateError, match="has ended"):
        await servo.step(Q)
    with pytest.raises(KstStateError, match="started once"):
        await servo.start()
    assert len(server.received) == 2


async def test_an_error_in_the_body_still_stops_the_servo(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    with pytest.raises(ZeroDivisionError):
        async with robot.direct_servo_joints():
            _ = 1 / 0
    assert server.received[-1] == "stopDirectServoJoints"
    assert robot.servo is None


async def test_a_non_finite_target_never_reaches_the_wire(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    async with robot.direct_servo_joints() as servo:
        with pytest.raises(KstProtocolError, match="non-finite"):
            await servo.step([0, 0, np.nan, 0, 0, 0, 0])
        with pytest.raises(KstProtocolError, match="non-finite"):
            await servo.send([0, 0, 0, 0, 0, 0, -np.inf])
    assert server.received == ["startDirectServoJoints", "stopDirectServoJoints"]


async def test_explicit_start_and_stop(server: ScriptedServer, robot: kstpy.Robot) -> None:
    servo = await robot.direct_servo_joints().start()
    await servo.step(Q)
    await servo.stop()
    assert server.received == ["startDirectServoJoints", "jpJP_" + Q_WIRE, "stopDirectServoJoints"]


# --- smart-servo impedance ---------------------------------------------------------------


async def test_impedance_start_writes_the_measured_joints_first(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    server.responder = table_responder(
        {"stopDirectServoJoints": [(0.0, b"done\n"), (0.02, b"done\n")]}
    )
    session = robot.smart_servo_impedance(
        tool_mass=0.5,
        tool_com=(0.0, 0.0, 50.0),
        translational_stiffness=1000.0,
        rotational_stiffness=100.0,
        null_space_stiffness=10.0,
    )
    async with session as servo:
        await servo.step(Q)
    assert server.received == [
        "getJointsPositions",
        "jp_" + "_".join(repr(v) for v in JOINTS) + "_",
        "startSmartImpedneceJoints_0.5_0.0_0.0_50.0_1000.0_100.0_10.0_",
        "jpJP_" + Q_WIRE,
        "stopDirectServoJoints",
    ]
    assert robot.connection.is_open
    assert (await robot.get_eef_pose()) == Pose(1.0, 2.0, 3.0, 4.0, 5.0, 6.0)


async def test_impedance_parameters_are_checked(robot: kstpy.Robot) -> None:
    with pytest.raises(ValueError, match=">= 0"):
        robot.smart_servo_impedance(
            tool_mass=0.5,
            tool_com=(0.0, 0.0, 0.0),
            translational_stiffness=-1.0,
            rotational_stiffness=100.0,
            null_space_stiffness=10.0,
        )


# --- Cartesian DirectServo ---------------------------------------------------------------


async def test_cartesian_session_and_its_variants(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    async with robot.direct_servo_cartesian() as servo:
        assert await servo.step(POSE) == Pose(1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
        await servo.send(POSE)
        assert (await servo.step_joint_positions(POSE)).tolist() == JOINTS
        assert (await servo.step_external_torques(POSE)).shape == (7,)
        assert (await servo.step_measured_torques(POSE)).shape == (7,)
        assert (await servo.step_eef_force(POSE)).tolist() == [1.0, 2.0, 3.0]
    assert server.received[0] == "stDcEEf_"
    assert server.received[-1] == "stopDirectServoJoints"
    assert server.received[1:-1] == [
        f"{name}_{POSE_WIRE}"
        for name in ("DcSeCarEEfP", "DcSeCar", "DcSeCarJP", "DcSeCarExT", "DcSeCarMT")
    ] + [f"DcSeCarEEfFrelEEF_{POSE_WIRE}"]
    assert not any(line.startswith("DcSeCarW") for line in server.received)


async def test_a_cartesian_target_needs_six_values(robot: kstpy.Robot) -> None:
    async with robot.direct_servo_cartesian() as servo:
        with pytest.raises(ValueError, match=r"shape \(6,\)"):
            await servo.step([1.0, 2.0, 3.0])


# --- joint velocity ------------------------------------------------------------------------


async def test_velocity_session_commands_zero_before_stopping(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    qd = np.full(7, 0.05)
    async with robot.velocity_servo_joints() as servo:
        assert (await servo.step(qd)).tolist() == JOINTS
        await servo.step_ack(qd)
        assert (await servo.step_external_torques(qd)).shape == (7,)
        assert (await servo.step_measured_torques(qd)).shape == (7,)
        assert await servo.step_eef_pose(qd) == Pose(1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    names = [line.split("_", 1)[0] for line in server.received]
    assert names == [
        "stVelDcJoint",
        "velJDCJP",
        "velJDC",
        "velJDCExT",
        "velJDCMT",
        "velJDCEEfP",
        "velJDC",
        "stopDirectServoJoints",
    ]
    assert server.received[-2] == "velJDC_0.0_0.0_0.0_0.0_0.0_0.0_0.0_"


async def test_a_refused_impedance_start_leaves_the_connection_usable(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    await robot.set_tool((0.0, 0.0, 100.0, 0.0, 0.0, 0.0))
    server.responder = table_responder({"startSmartImpedneceJoints_": b"nak\n"})
    session = robot.smart_servo_impedance(
        tool_mass=0.5,
        tool_com=(0.0, 0.0, 50.0),
        translational_stiffness=1000.0,
        rotational_stiffness=100.0,
        null_space_stiffness=10.0,
    )
    with pytest.raises(KstRefusedError, match="ImpedanceServo"):
        await session.start()
    assert robot.servo is None
    assert robot.tool == FLANGE
    assert (await robot.get_eef_pose()) == Pose(1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
