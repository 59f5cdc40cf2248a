"""The robot API on the wire: what each call sends, how it reads the replies, what it refuses.

A scripted KST server on 127.0.0.1 (tests/proxy.py) answers as the command table says and
records every request line; tests override single replies (``nak``, ``interrupted``...).
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator

import numpy as np
import pytest
from proxy import Reply, ScriptedServer, table_responder

import kstpy
from kstpy import MotionResult, Pose, TorqueCondition
from kstpy.connection import ConnectionState
from kstpy.errors import KstConnectionLostError, KstProtocolError, KstRefusedError
from kstpy.kinematics_frames import FLANGE

Q = np.array([0.1, -0.2, 0.3, -1.5, 0.0, 1.2, -0.5])
POSE = Pose(500.0, -100.0, 400.0, 0.0, math.pi / 2, -math.pi)


@pytest.fixture
async def server() -> AsyncIterator[ScriptedServer]:
    async with ScriptedServer() as s:
        yield s


@pytest.fixture
async def robot(server: ScriptedServer) -> AsyncIterator[kstpy.Robot]:
    async with await kstpy.connect("127.0.0.1", server.port, timeout=1.0, settle_time=0.0) as r:
        yield r


def script(server: ScriptedServer, **replies: Reply) -> None:
    """Override replies by wire name (``!`` in names written as ``_bang_``)."""
    server.responder = table_responder({k.replace("_bang_", "!"): v for k, v in replies.items()})


# --- connect ------------------------------------------------------------------------


async def test_connect_sends_nothing_without_a_tool(server: ScriptedServer) -> None:
    robot = await kstpy.connect("127.0.0.1", server.port)
    await robot.close()
    assert server.received == ["end"]


async def test_connect_with_a_tool_sends_tftrans(server: ScriptedServer) -> None:
    tool = Pose(0.0, 0.0, 120.5, 0.0, 0.0, 0.0)
    async with await kstpy.connect("127.0.0.1", server.port, tool=tool) as robot:
        assert robot.tool == tool
    assert server.received[0] == "TFtrans_0.0_0.0_120.5_0.0_0.0_0.0_"


async def test_connect_with_a_refused_tool_raises_and_closes(server: ScriptedServer) -> None:
    script(server, TFtrans_=b"nak\n")
    with pytest.raises(KstRefusedError):
        await kstpy.connect("127.0.0.1", server.port, tool=(0, 0, 100, 0, 0, 0))
    assert server.received[-1] == "end"


# --- getters ------------------------------------------------------------------------


async def test_joint_positions_are_seven_radians(robot: kstpy.Robot) -> None:
    q = await robot.get_joint_positions()
    assert q.shape == (7,)
    assert q[3] == -1.2217304763960306


async def test_eef_pose_is_a_pose_in_mm_and_rad(server: ScriptedServer, robot: kstpy.Robot) -> None:
    script(server, Eef_pos=b"500.0_-100.0_400.0_0.1_-0.2_3.0_\n")
    assert await robot.get_eef_pose() == Pose(500.0, -100.0, 400.0, 0.1, -0.2, 3.0)
    assert server.received == ["Eef_pos"]


@pytest.mark.parametrize(
    ("method", "wire", "count"),
    [
        ("get_eef_force", "Eef_force", 3),
        ("get_eef_moment", "Eef_moment", 3),
        ("get_external_torques", "Torques_ext_J", 7),
        ("get_measured_torques", "Torques_m_J", 7),
    ],
)
async def test_getters_send_their_command_and_return_their_count(
    server: ScriptedServer, robot: kstpy.Robot, method: str, wire: str, count: int
) -> None:
    values = await getattr(robot, method)()
    assert values.shape == (count,)
    assert server.received == [wire]


async def test_input_pin_reads_the_double_lf_reply(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    assert await robot.get_input_pin(16) is True
    assert (await robot.get_joint_positions()).shape == (7,)
    assert server.received == ["getPin16", "getJointsPositions"]


async def test_unknown_input_pin_is_refused_before_the_wire(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    with pytest.raises(ValueError, match="input pin"):
        await robot.get_input_pin(5)
    assert server.received == []


# --- outputs and tool ------------------------------------------------------------------


async def test_led_and_output_pins(server: ScriptedServer, robot: kstpy.Robot) -> None:
    await robot.set_blue_led(True)
    await robot.set_blue_led(False)
    await robot.set_output_pin(11, True)
    await robot.set_output_pin(2, False)
    assert server.received == ["blueOn", "blueOff", "pin11on", "pin2off"]


async def test_set_tool_sends_six_values(server: ScriptedServer, robot: kstpy.Robot) -> None:
    await robot.set_tool(Pose(1.0, 2.0, 3.0, 0.1, 0.2, 0.3))
    assert server.received == ["TFtrans_1.0_2.0_3.0_0.1_0.2_0.3_"]
    assert robot.tool == Pose(1.0, 2.0, 3.0, 0.1, 0.2, 0.3)


async def test_a_nak_resets_the_remembered_tool_to_the_flange(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    await robot.set_tool((0, 0, 100, 0, 0, 0))
    script(server, doPTPinJS=[(0.0, b"done\n"), (0.01, b"nak\n")])
    with pytest.raises(KstRefusedError, match="reset its tool"):
        await robot.move_ptp_joints(Q)
    assert robot.tool == FLANGE
    assert robot.connection.state is ConnectionState.IDLE


# --- PTP motions --------------------------------------------------------------------


async def test_ptp_joints_sends_speed_target_and_motion(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    await robot.move_ptp_joints(Q, rel_vel=0.25)
    assert server.received == [
        "jRelVel_0.25_",
        "jp_0.1_-0.2_0.3_-1.5_0.0_1.2_-0.5_",
        "doPTPinJS",
    ]


@pytest.mark.parametrize("rel_vel", [0.0, -0.1, 1.5, math.nan])
async def test_ptp_joints_refuses_a_relative_speed_outside_0_1(
    server: ScriptedServer, robot: kstpy.Robot, rel_vel: float
) -> None:
    with pytest.raises(ValueError, match="rel_vel"):
        await robot.move_ptp_joints(Q, rel_vel=rel_vel)
    assert server.received == []


async def test_ptp_joints_refuses_a_non_finite_target(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    with pytest.raises(KstProtocolError, match="non-finite"):
        await robot.move_ptp_joints([0, 0, 0, math.inf, 0, 0, 0])
    assert server.received == []


async def test_ptp_joints_refuses_a_wrong_shape(server: ScriptedServer, robot: kstpy.Robot) -> None:
    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        await robot.move_ptp_joints(np.zeros(6))
    assert server.received == []


async def test_a_refused_speed_stops_the_motion_sequence(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    script(server, jRelVel_=b"nak\n")
    with pytest.raises(KstRefusedError, match="jRelVel"):
        await robot.move_ptp_joints(Q)
    assert server.received == ["jRelVel_0.1_"]


async def test_line_sends_pose_and_cartesian_speed(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    await robot.move_line(Pose(500.0, -100.0, 400.0, 0.0, 1.5, 3.0), velocity=80.0)
    assert server.received == [
        "jRelVel_80.0_",
        "cArtixanPosition_500.0_-100.0_400.0_0.0_1.5_3.0_",
        "doPTPinCS",
    ]


async def test_relative_lines_send_the_displacement(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    await robot.move_line_relative_base((10.0, 0.0, -5.0), velocity=20.0)
    await robot.move_line_relative_eef((0.0, 0.0, 30.0), velocity=20.0)
    assert server.received == [
        "jRelVel_20.0_",
        "cArtixanPosition_10.0_0.0_-5.0_0.0_0.0_0.0_",
        "doPTPinCSRelBase",
        "jRelVel_20.0_",
        "cArtixanPosition_0.0_0.0_30.0_0.0_0.0_0.0_",
        "doPTPinCSRelEEF",
    ]


async def test_circle_sends_both_frames(server: ScriptedServer, robot: kstpy.Robot) -> None:
    await robot.move_circle(
        (400.0, 0.0, 300.0, 0.0, 0.0, 0.0), (300.0, 100.0, 300.0, 0.0, 0.0, 0.0), velocity=50.0
    )
    assert server.received == [
        "jRelVel_50.0_",
        "cArtixanPositionCirc1_400.0_0.0_300.0_0.0_0.0_0.0_",
        "cArtixanPositionCirc2_300.0_100.0_300.0_0.0_0.0_0.0_",
        "doPTPinCSCircle1",
    ]


async def test_arc_is_computed_from_the_current_pose(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    script(server, Eef_pos=b"600.0_0.0_300.0_0.0_3.14_0.0_\n")
    await robot.move_arc(math.pi, centre=(500.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0), velocity=40.0)
    assert server.received[:2] == ["Eef_pos", "jRelVel_40.0_"]
    aux = [float(v) for v in server.received[2].split("_")[1:-1]]
    end = [float(v) for v in server.received[3].split("_")[1:-1]]
    np.testing.assert_allclose(aux, [500.0, 100.0, 300.0, 0.0, 3.14, 0.0], atol=1e-9)
    np.testing.assert_allclose(end, [400.0, 0.0, 300.0, 0.0, 3.14, 0.0], atol=1e-9)
    assert server.received[4] == "doPTPinCSCircle1"


# --- torque-conditional motions ---------------------------------------------------------


async def test_conditional_ptp_reports_done(server: ScriptedServer, robot: kstpy.Robot) -> None:
    result = await robot.move_ptp_joints_conditional(
        Q, [TorqueCondition(0, -5.0, 5.0), TorqueCondition(3, -2.5, 2.5)], rel_vel=0.2
    )
    assert result is MotionResult.DONE
    assert server.received[-1] == "doPTP!inJS_0.0_-5.0_5.0_3.0_-2.5_2.5_"
    assert server.received[:2] == ["jRelVel_0.2_", "jp_0.1_-0.2_0.3_-1.5_0.0_1.2_-0.5_"]


async def test_conditional_ptp_reports_interrupted(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    script(server, doPTP_bang_inJS_=[(0.0, b"done\n"), (0.01, b"interrupted\n")])
    result = await robot.move_ptp_joints_conditional(Q, [TorqueCondition(1, -1.0, 1.0)])
    assert result is MotionResult.INTERRUPTED
    assert robot.connection.state is ConnectionState.IDLE


async def test_conditional_motion_refused_at_parse_time_is_one_nak(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    script(server, doPTP_bang_inJS_=b"nak\n")
    with pytest.raises(KstRefusedError):
        await robot.move_ptp_joints_conditional(Q, [TorqueCondition(1, -1.0, 1.0)])
    assert robot.connection.state is ConnectionState.IDLE
    assert (await robot.get_joint_positions()).shape == (7,)


async def test_conditional_motion_needs_one_to_seven_conditions(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    with pytest.raises(ValueError, match="1 to 7"):
        await robot.move_ptp_joints_conditional(Q, [])
    with pytest.raises(ValueError, match="1 to 7"):
        await robot.move_ptp_joints_conditional(Q, [TorqueCondition(0, -1.0, 1.0)] * 8)
    assert server.received == []


def test_torque_condition_checks_its_joint_and_bounds() -> None:
    with pytest.raises(ValueError, match=r"0\.\.6"):
        TorqueCondition(7, -1.0, 1.0)
    with pytest.raises(ValueError, match="min_torque < max_torque"):
        TorqueCondition(0, 1.0, -1.0)


async def test_conditional_line(server: ScriptedServer, robot: kstpy.Robot) -> None:
    result = await robot.move_line_conditional(POSE, [TorqueCondition(6, -3.0, 3.0)], 30.0)
    assert result is MotionResult.DONE
    assert server.received[-1] == "doPTP!inCS_6.0_-3.0_3.0_"
    assert server.received[1].startswith("cArtixanPosition_500.0_-100.0_400.0_")


async def test_conditional_relative_line_is_sent_as_an_absolute_line(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    """The real server runs doPTP!inCSRelBase_ as a line to (dx, dy, dz, 0, 0, 0)."""
    script(server, Eef_pos=b"600.0_10.0_300.0_0.5_0.25_-1.0_\n")
    await robot.move_line_relative_base_conditional(
        (5.0, -10.0, 20.0), [TorqueCondition(2, -4.0, 4.0)], 25.0
    )
    assert server.received == [
        "Eef_pos",
        "jRelVel_25.0_",
        "cArtixanPosition_605.0_0.0_320.0_0.5_0.25_-1.0_",
        "doPTP!inCS_2.0_-4.0_4.0_",
    ]
    assert not any("RelBase" in line for line in server.received)


# --- hand guiding -----------------------------------------------------------------------


async def test_hand_guiding(server: ScriptedServer, robot: kstpy.Robot) -> None:
    await robot.hand_guiding()
    assert server.received == ["handGuiding"]


async def test_precise_hand_guiding_sends_newtons_and_metres(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    await robot.precise_hand_guiding(tool_weight=12.0, tool_com=(0.0, 0.0, 80.0))
    assert server.received == ["preciseHandGuiding1_-12.0_0.0_0.0_0.08_"]


async def test_precise_hand_guiding_refuses_a_far_com(
    server: ScriptedServer, robot: kstpy.Robot
) -> None:
    with pytest.raises(ValueError, match="500 mm"):
        await robot.precise_hand_guiding(tool_weight=1.0, tool_com=(0.0, 0.0, 600.0))
    assert server.received == []


async def test_closing_during_a_motion_fails_it_and_sends_end(server: ScriptedServer) -> None:
    started = asyncio.Event()
    table = table_responder({"doPTPinJS": b"done\n"})

    def respond(line: str) -> Reply:
        if line == "doPTPinJS":
            started.set()
        return table(line)

    server.responder = respond
    robot = await kstpy.connect("127.0.0.1", server.port, timeout=1.0)
    motion = asyncio.ensure_future(robot.move_ptp_joints(Q))
    await asyncio.wait_for(started.wait(), 1.0)
    await robot.close()
    with pytest.raises(KstConnectionLostError):
        await motion
    await asyncio.wait_for(server.disconnected.wait(), 1.0)
    assert server.received[-1] == "end"
