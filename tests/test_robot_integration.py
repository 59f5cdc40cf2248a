"""kstpy against the real simulator (fake_robot, kinematic arm, lockstep clock), group by group.

The ``start_fake_robot`` fixture of tests/conftest.py starts the server in the test's loop on an
ephemeral loopback port with the arm at the ``tutorial`` posture.
"""

from __future__ import annotations

import math
from collections.abc import AsyncIterator, Awaitable, Callable

import numpy as np
import pytest

import kstpy
from fake_robot.server import FakeRobotServer
from kstpy import MotionResult, Pose, TorqueCondition
from kstpy.connection import ConnectionState
from kstpy.errors import KstRefusedError, KstStateError
from kstpy.kinematics_frames import FLANGE
from kstpy.models import load_model

TUTORIAL = load_model().homes["tutorial"]
START_TOLERANCE = 1e-9
"""rad: the arm starts exactly at the posture."""
JOINT_TOLERANCE = 2e-3
"""rad: a finished PTP lands within the server's 0.1 deg."""
CARTESIAN_TOLERANCE = 0.5
"""mm: a finished line or circle lands within the server's 0.2 mm, plus IK slack."""

StartFakeRobot = Callable[..., Awaitable[FakeRobotServer]]


@pytest.fixture
async def robot(start_fake_robot: StartFakeRobot) -> AsyncIterator[kstpy.Robot]:
    server = await start_fake_robot(clock="lockstep")
    async with await kstpy.connect(
        "127.0.0.1", server.port, timeout=3.0, motion_timeout=60.0, settle_time=0.0
    ) as r:
        yield r


# --- getters, outputs, tool --------------------------------------------------------------


async def test_getters(robot: kstpy.Robot) -> None:
    np.testing.assert_allclose(await robot.get_joint_positions(), TUTORIAL, atol=START_TOLERANCE)
    pose = await robot.get_eef_pose()
    assert pose.z > 0.0
    assert (await robot.get_eef_force()).shape == (3,)
    assert (await robot.get_eef_moment()).shape == (3,)
    assert (await robot.get_external_torques()).shape == (7,)
    assert (await robot.get_measured_torques()).shape == (7,)
    for pin in kstpy.robot.INPUT_PINS:
        assert await robot.get_input_pin(pin) is True


async def test_outputs(robot: kstpy.Robot) -> None:
    await robot.set_blue_led(True)
    await robot.set_blue_led(False)
    for pin in kstpy.robot.OUTPUT_PINS:
        await robot.set_output_pin(pin, True)
        await robot.set_output_pin(pin, False)
    assert robot.connection.state is ConnectionState.IDLE


async def test_a_tool_moves_the_tcp_along_the_flange_z_axis(robot: kstpy.Robot) -> None:
    flange = await robot.get_eef_pose()
    await robot.set_tool(Pose(0.0, 0.0, 150.0, 0.0, 0.0, 0.0))
    tcp = await robot.get_eef_pose()
    expected = flange.position + flange.rotation()[:, 2] * 150.0
    np.testing.assert_allclose(tcp.position, expected, atol=1e-6)


# --- PTP and Cartesian motions -------------------------------------------------------------


async def test_ptp_joints_reaches_the_target(robot: kstpy.Robot) -> None:
    target = TUTORIAL + np.array([0.2, 0.1, -0.1, 0.15, 0.0, -0.1, 0.3])
    await robot.move_ptp_joints(target, rel_vel=0.5)
    np.testing.assert_allclose(await robot.get_joint_positions(), target, atol=JOINT_TOLERANCE)


async def test_ptp_joints_out_of_range_is_refused_and_the_tool_is_forgotten(
    robot: kstpy.Robot,
) -> None:
    await robot.set_tool((0.0, 0.0, 100.0, 0.0, 0.0, 0.0))
    with pytest.raises(KstRefusedError):
        await robot.move_ptp_joints([0.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0], rel_vel=0.5)
    assert robot.tool == FLANGE
    assert robot.connection.state is ConnectionState.IDLE


async def test_line_reaches_the_pose(robot: kstpy.Robot) -> None:
    start = await robot.get_eef_pose()
    target = Pose(start.x + 30.0, start.y - 20.0, start.z + 10.0, start.a, start.b, start.c)
    await robot.move_line(target, velocity=200.0)
    np.testing.assert_allclose(
        (await robot.get_eef_pose()).position, target.position, atol=CARTESIAN_TOLERANCE
    )


async def test_relative_lines_move_by_the_displacement(robot: kstpy.Robot) -> None:
    start = await robot.get_eef_pose()
    await robot.move_line_relative_base((0.0, 25.0, 0.0), velocity=200.0)
    moved = await robot.get_eef_pose()
    np.testing.assert_allclose(moved.position - start.position, [0.0, 25.0, 0.0], atol=0.5)
    await robot.move_line_relative_eef((0.0, 0.0, 20.0), velocity=200.0)
    end = await robot.get_eef_pose()
    np.testing.assert_allclose(
        end.position - moved.position, moved.rotation()[:, 2] * 20.0, atol=CARTESIAN_TOLERANCE
    )


async def test_arc_ends_where_the_rotation_puts_it(robot: kstpy.Robot) -> None:
    start = await robot.get_eef_pose()
    centre = start.position + np.array([-40.0, 0.0, 0.0])
    await robot.move_arc(math.pi / 2, centre, (0.0, 0.0, 1.0), velocity=200.0)
    expected = centre + np.array([0.0, 40.0, 0.0])
    np.testing.assert_allclose(
        (await robot.get_eef_pose()).position, expected, atol=CARTESIAN_TOLERANCE
    )


# --- torque-conditional motions ---------------------------------------------------------------


async def test_conditional_ptp_with_wide_bounds_is_done(robot: kstpy.Robot) -> None:
    target = TUTORIAL + 0.1
    result = await robot.move_ptp_joints_conditional(
        target, [TorqueCondition(j, -500.0, 500.0) for j in range(7)], rel_vel=0.5
    )
    assert result is MotionResult.DONE
    np.testing.assert_allclose(await robot.get_joint_positions(), target, atol=JOINT_TOLERANCE)


async def test_conditional_ptp_breaks_on_a_violated_bound(robot: kstpy.Robot) -> None:
    result = await robot.move_ptp_joints_conditional(
        TUTORIAL + 0.3, [TorqueCondition(0, 100.0, 200.0)], rel_vel=0.5
    )
    assert result is MotionResult.INTERRUPTED


async def test_conditional_lines(robot: kstpy.Robot) -> None:
    start = await robot.get_eef_pose()
    wide = [TorqueCondition(3, -500.0, 500.0)]
    target = Pose(start.x, start.y, start.z - 20.0, start.a, start.b, start.c)
    assert await robot.move_line_conditional(target, wide, 200.0) is MotionResult.DONE
    result = await robot.move_line_relative_base_conditional((15.0, 0.0, 0.0), wide, 200.0)
    assert result is MotionResult.DONE
    np.testing.assert_allclose(
        (await robot.get_eef_pose()).position,
        target.position + np.array([15.0, 0.0, 0.0]),
        atol=CARTESIAN_TOLERANCE,
    )


# --- hand guiding ---------------------------------------------------------------------------


async def test_hand_guiding_stubs_answer(robot: kstpy.Robot) -> None:
    await robot.hand_guiding(timeout=5.0)
    await robot.precise_hand_guiding(tool_weight=5.0, tool_com=(0.0, 0.0, 60.0), timeout=5.0)
    assert robot.connection.state is ConnectionState.IDLE


# --- servo sessions ---------------------------------------------------------------------------


async def test_joint_servo_converges_on_its_target(robot: kstpy.Robot) -> None:
    target = TUTORIAL + np.array([0.05, -0.05, 0.05, 0.05, -0.05, 0.05, 0.05])
    async with robot.direct_servo_joints() as servo:
        for _ in range(120):
            q = await servo.step(target)
        await servo.step_ack(target)
        await servo.send(target)
        assert (await servo.step_external_torques(target)).shape == (7,)
        assert (await servo.step_measured_torques(target)).shape == (7,)
        assert (await servo.step_eef_pose(target)).z > 0.0
        assert (await servo.step_eef_force(target)).shape == (3,)
        np.testing.assert_allclose(await robot.get_joint_positions(), q, atol=0.01)
        with pytest.raises(KstStateError):
            await robot.get_eef_pose()
    np.testing.assert_allclose(q, target, atol=0.01)
    assert (await robot.get_eef_pose()).z > 0.0


async def test_cartesian_servo_follows_a_small_step(robot: kstpy.Robot) -> None:
    start = await robot.get_eef_pose()
    target = Pose(start.x, start.y, start.z + 5.0, start.a, start.b, start.c)
    async with robot.direct_servo_cartesian() as servo:
        for _ in range(60):
            pose = await servo.step(target)
        await servo.send(target)
        assert (await servo.step_joint_positions(target)).shape == (7,)
        assert (await servo.step_external_torques(target)).shape == (7,)
        assert (await servo.step_measured_torques(target)).shape == (7,)
        assert (await servo.step_eef_force(target)).shape == (3,)
    np.testing.assert_allclose(pose.position, target.position, atol=CARTESIAN_TOLERANCE)


async def test_velocity_servo_moves_the_joint_it_drives(robot: kstpy.Robot) -> None:
    qd = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.3])
    async with robot.velocity_servo_joints() as servo:
        for _ in range(30):
            q = await servo.step(qd)
        await servo.step_ack(qd)
        assert (await servo.step_external_torques(qd)).shape == (7,)
        assert (await servo.step_measured_torques(qd)).shape == (7,)
        assert (await servo.step_eef_pose(qd)).z > 0.0
    assert q[6] - TUTORIAL[6] > 0.1
    np.testing.assert_allclose(q[:6], TUTORIAL[:6], atol=1e-6)
    held = await robot.get_joint_positions()
    np.testing.assert_allclose(await robot.get_joint_positions(), held, atol=1e-12)


async def test_impedance_servo_starts_streams_and_stops_twice(robot: kstpy.Robot) -> None:
    target = TUTORIAL + 0.02
    session = robot.smart_servo_impedance(
        tool_mass=0.5,
        tool_com=(0.0, 0.0, 50.0),
        translational_stiffness=1000.0,
        rotational_stiffness=100.0,
        null_space_stiffness=10.0,
    )
    async with session as servo:
        for _ in range(60):
            q = await servo.step(target)
    np.testing.assert_allclose(q, target, atol=0.01)
    assert robot.connection.state is ConnectionState.IDLE
    np.testing.assert_allclose(await robot.get_joint_positions(), q, atol=0.01)


async def test_impedance_out_of_range_is_refused(robot: kstpy.Robot) -> None:
    session = robot.smart_servo_impedance(
        tool_mass=0.5,
        tool_com=(0.0, 0.0, 50.0),
        translational_stiffness=1000.0,
        rotational_stiffness=1000.0,
        null_space_stiffness=10.0,
    )
    with pytest.raises(KstRefusedError):
        await session.start()
    assert robot.connection.state is ConnectionState.IDLE
    assert robot.servo is None
