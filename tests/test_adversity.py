"""kstpy's framing and timeouts through a fault-injecting proxy (tests/proxy.py).

The proxy sits between the client and a scripted KST server on 127.0.0.1 and splits,
coalesces, delays, drops, garbles, cuts, stalls or drips lines. Benign faults must be invisible
to the caller; harmful ones must end the call in a typed error within its timeout, after which
the connection is failed (every later call raises KstStateError) rather than out of step.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import pytest
from proxy import FaultProxy, Faults, ScriptedServer, containing, every_line, nth, replace_line

import kstpy
from fake_robot.server import FakeRobotServer
from kstpy.connection import ConnectionState
from kstpy.errors import (
    KstConnectionLostError,
    KstError,
    KstProtocolError,
    KstStateError,
    KstTimeoutError,
)

T = TypeVar("T")
TIMEOUT = 0.3
"""Call timeout, s, in every test here."""
GUARD = 1.0
"""Extra time, s, allowed beyond a call's timeout before the test calls it a hang."""
JOINTS = [0.0, 0.3490658503988659, 0.0, -1.2217304763960306, 0.0, 1.5707963267948966, 0.0]


@dataclass
class Rig:
    server: ScriptedServer
    proxy: FaultProxy
    robot: kstpy.Robot


@pytest.fixture
async def rig() -> AsyncIterator[Rig]:
    async with ScriptedServer() as server, FaultProxy(server.port) as proxy:
        robot = await kstpy.connect(
            "127.0.0.1", proxy.port, timeout=TIMEOUT, motion_timeout=1.0, settle_time=0.0
        )
        yield Rig(server, proxy, robot)
        robot.abort()


async def guarded(call: Awaitable[T], budget: float = TIMEOUT) -> T:
    """Await ``call``, calling it a hang if it takes ``GUARD`` s longer than ``budget``."""
    return await asyncio.wait_for(call, budget + GUARD)


async def assert_unusable(robot: kstpy.Robot) -> None:
    assert robot.connection.state is ConnectionState.FAILED
    with pytest.raises(KstStateError):
        await robot.get_joint_positions()


# --- benign faults: invisible (with a generous timeout: they only cost time) ------------

BENIGN_TIMEOUT = 3.0


async def test_replies_written_one_byte_at_a_time_are_read_whole(rig: Rig) -> None:
    rig.robot.timeout = BENIGN_TIMEOUT
    rig.proxy.to_client = Faults(split=1, split_gap=0.001)
    assert (await rig.robot.get_joint_positions()).tolist() == JOINTS
    assert await rig.robot.get_input_pin(10) is True


async def test_requests_written_one_byte_at_a_time_reach_the_server(rig: Rig) -> None:
    rig.robot.timeout = BENIGN_TIMEOUT
    rig.proxy.to_server = Faults(split=1, split_gap=0.001)
    await rig.robot.move_ptp_joints(np.zeros(7), 0.2)
    assert rig.server.received == ["jRelVel_0.2_", "jp_0.0_0.0_0.0_0.0_0.0_0.0_0.0_", "doPTPinJS"]


async def test_an_acknowledgement_coalesced_with_its_completion_is_read(rig: Rig) -> None:
    rig.robot.timeout = BENIGN_TIMEOUT
    rig.proxy.to_client = Faults(coalesce=2, coalesce_window=0.1)
    async with rig.robot.connection.transaction(BENIGN_TIMEOUT) as tr:
        await tr.request(b"doPTPinJS\n", BENIGN_TIMEOUT, lines=2)
        assert await tr.read_line(BENIGN_TIMEOUT) == "done"


async def test_a_ptp_motion_survives_coalesced_replies(rig: Rig) -> None:
    rig.robot.timeout = BENIGN_TIMEOUT
    rig.proxy.to_client = Faults(coalesce=2, coalesce_window=0.05)
    await guarded(rig.robot.move_ptp_joints(np.zeros(7), 0.2), 2.0)
    assert rig.robot.connection.state is ConnectionState.IDLE


async def test_bytes_dripping_within_the_timeout_arrive(rig: Rig) -> None:
    rig.robot.timeout = BENIGN_TIMEOUT
    rig.proxy.to_client = Faults(drip=0.002)
    assert (await rig.robot.get_eef_force()).tolist() == [1.0, 2.0, 3.0]


async def test_a_delay_shorter_than_the_timeout_is_harmless(rig: Rig) -> None:
    rig.proxy.to_client = Faults(delay=TIMEOUT / 3)
    assert (await rig.robot.get_joint_positions()).tolist() == JOINTS


# --- harmful faults: typed error, then unusable ----------------------------------------


async def test_a_delay_longer_than_the_timeout_times_out(rig: Rig) -> None:
    rig.proxy.to_client = Faults(delay=TIMEOUT * 2)
    with pytest.raises(KstTimeoutError):
        await guarded(rig.robot.get_joint_positions())
    await assert_unusable(rig.robot)


async def test_a_dropped_reply_times_out(rig: Rig) -> None:
    rig.proxy.to_client = Faults(drop=nth(0))
    with pytest.raises(KstTimeoutError):
        await guarded(rig.robot.get_joint_positions())
    await assert_unusable(rig.robot)


async def test_a_dropped_request_times_out(rig: Rig) -> None:
    rig.proxy.to_server = Faults(drop=containing(b"Eef_pos"))
    with pytest.raises(KstTimeoutError):
        await guarded(rig.robot.get_eef_pose())
    await assert_unusable(rig.robot)


async def test_a_dropped_motion_completion_times_out_on_the_motion_timeout(rig: Rig) -> None:
    rig.proxy.to_client = Faults(drop=nth(3))
    with pytest.raises(KstTimeoutError, match="doPTPinJS"):
        await guarded(rig.robot.move_ptp_joints(np.zeros(7)), 1.0 + TIMEOUT)
    await assert_unusable(rig.robot)


async def test_a_comma_decimal_is_a_protocol_error(rig: Rig) -> None:
    rig.proxy.to_client = Faults(garble=lambda _i, line: line.replace(b".", b","))
    with pytest.raises(KstProtocolError):
        await guarded(rig.robot.get_joint_positions())
    await assert_unusable(rig.robot)


async def test_a_truncated_numeric_reply_is_a_protocol_error(rig: Rig) -> None:
    rig.proxy.to_client = Faults(garble=replace_line(nth(0), b"0.0_0.1_0.2_\n"))
    with pytest.raises(KstProtocolError, match="expected 7 numbers, got 3"):
        await guarded(rig.robot.get_joint_positions())
    await assert_unusable(rig.robot)


async def test_a_word_where_numbers_belong_is_a_protocol_error(rig: Rig) -> None:
    rig.proxy.to_client = Faults(garble=replace_line(nth(0), b"done\n"))
    with pytest.raises(KstProtocolError):
        await guarded(rig.robot.get_measured_torques())
    await assert_unusable(rig.robot)


async def test_numbers_where_done_belongs_are_a_protocol_error(rig: Rig) -> None:
    rig.proxy.to_client = Faults(garble=replace_line(nth(0), b"1.0_\n"))
    with pytest.raises(KstProtocolError):
        await guarded(rig.robot.set_blue_led(True))
    await assert_unusable(rig.robot)


async def test_a_duplicated_reply_fails_the_connection_before_the_next_call(rig: Rig) -> None:
    rig.proxy.to_client = Faults(garble=lambda _i, line: line + line)
    assert (await rig.robot.get_joint_positions()).tolist() == JOINTS
    await asyncio.wait_for(asyncio.shield(rig.robot.connection._closed), GUARD)
    with pytest.raises(KstStateError) as info:
        await rig.robot.get_joint_positions()
    assert isinstance(info.value.__cause__, KstProtocolError)


async def test_an_endless_line_is_refused_before_the_timeout(rig: Rig) -> None:
    rig.proxy.to_client = Faults(garble=lambda _i, _line: b"7" * 10_000)
    with pytest.raises(KstProtocolError, match="longer than"):
        await guarded(rig.robot.get_joint_positions())
    await assert_unusable(rig.robot)


async def test_binary_garbage_is_a_protocol_error(rig: Rig) -> None:
    rig.proxy.to_client = Faults(garble=lambda _i, _line: b"\xff\xfe\x00\x01\n")
    with pytest.raises(KstProtocolError):
        await guarded(rig.robot.get_joint_positions())
    await assert_unusable(rig.robot)


async def test_a_cut_connection_fails_the_call_in_flight(rig: Rig) -> None:
    rig.proxy.to_server = Faults(cut_after=0)
    with pytest.raises(KstConnectionLostError):
        await guarded(rig.robot.get_joint_positions())
    await assert_unusable(rig.robot)


async def test_a_cut_connection_fails_every_waiter_at_once(rig: Rig) -> None:
    rig.proxy.to_client = Faults(delay=0.1, cut_after=1)
    rig.server.responder = lambda _line: b"done\n"
    calls = [asyncio.ensure_future(rig.robot.set_blue_led(True)) for _ in range(4)]
    results = await guarded(asyncio.gather(*calls, return_exceptions=True), 0.1 + TIMEOUT)
    assert results[0] is None
    assert all(isinstance(r, KstConnectionLostError) for r in results[1:])


async def test_a_stall_in_the_middle_of_a_line_times_out(rig: Rig) -> None:
    rig.proxy.to_client = Faults(stall=nth(0))
    with pytest.raises(KstTimeoutError):
        await guarded(rig.robot.get_joint_positions())
    await assert_unusable(rig.robot)


async def test_bytes_dripping_past_the_timeout_time_out(rig: Rig) -> None:
    rig.proxy.to_client = Faults(drip=0.02)
    with pytest.raises(KstTimeoutError):
        await guarded(rig.robot.get_joint_positions())
    await assert_unusable(rig.robot)


async def test_a_connection_lost_during_a_servo_session_ends_it(rig: Rig) -> None:
    async def session() -> None:
        async with rig.robot.direct_servo_joints() as servo:
            await servo.step(np.zeros(7))
            rig.proxy.to_server = Faults(cut_after=0)
            await guarded(servo.step(np.zeros(7)))

    with pytest.raises(KstConnectionLostError):
        await session()
    assert rig.robot.servo is None


@pytest.mark.parametrize(
    "faults",
    [
        Faults(delay=1.0),
        Faults(drop=every_line),
        Faults(stall=every_line),
        Faults(drip=0.05),
        Faults(cut_after=0),
        Faults(garble=lambda _i, line: line[:-3] + b"x\n"),
        Faults(garble=lambda _i, line: line.replace(b"_", b"__")[: len(line) // 2] + b"\n"),
    ],
    ids=["delay", "drop", "stall", "drip", "cut", "garble-tail", "garble-half"],
)
async def test_every_servo_step_ends_in_a_typed_error_within_its_timeout(
    rig: Rig, faults: Faults
) -> None:
    async with rig.robot.direct_servo_joints() as servo:
        await servo.step(np.zeros(7))
        rig.proxy.to_client = faults
        with pytest.raises(KstError):
            await guarded(servo.step(np.zeros(7)))
        await assert_unusable(rig.robot)


# --- the real simulator behind the proxy ------------------------------------------------


async def test_servo_streaming_to_the_simulator_survives_split_replies(
    start_fake_robot: Callable[..., Awaitable[FakeRobotServer]],
) -> None:
    server = await start_fake_robot(clock="lockstep")
    async with FaultProxy(server.port) as proxy:
        proxy.to_client = Faults(split=5)
        proxy.to_server = Faults(split=3)
        robot = await kstpy.connect("127.0.0.1", proxy.port, timeout=3.0, settle_time=0.0)
        async with robot:
            q0 = await robot.get_joint_positions()
            async with robot.direct_servo_joints() as servo:
                for _ in range(20):
                    q = await servo.step(q0 + 0.01)
            await robot.move_ptp_joints(q0, rel_vel=0.5)
            np.testing.assert_allclose(await robot.get_joint_positions(), q0, atol=2e-3)
        assert q.shape == (7,)


async def test_a_cut_to_the_simulator_mid_servo_fails_the_step(
    start_fake_robot: Callable[..., Awaitable[FakeRobotServer]],
) -> None:
    server = await start_fake_robot(clock="lockstep")
    async with FaultProxy(server.port) as proxy:
        robot = await kstpy.connect("127.0.0.1", proxy.port, timeout=TIMEOUT, settle_time=0.0)
        servo = await robot.direct_servo_joints().start()
        q0 = await servo.step(await robot.get_joint_positions())
        proxy.to_client = Faults(cut_after=0)
        with pytest.raises(KstConnectionLostError):
            await guarded(servo.step(q0))
        await assert_unusable(robot)
