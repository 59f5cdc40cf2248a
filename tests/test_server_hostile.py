"""Hostile input never crashes or wedges the simulator, and the arm never leaves its joint range.

Default mode refuses what would kill the Java reader or move the arm out of its envelope: ``nak``
where the command has a reply, silence where it has none, registers unchanged.
"""

from __future__ import annotations

import asyncio
import contextlib
import random
import re
from collections.abc import Awaitable, Callable

import numpy as np
import pytest
from conftest import RawClient, StartFakeRobot, reply_numbers
from structlog.testing import capture_logs

from fake_robot.server import FakeRobotServer, ServerTiming
from kstpy.models import load_model
from kstpy.protocol import COMMANDS

Connect = Callable[[int], Awaitable[RawClient]]
MODEL = load_model()
TUTORIAL = MODEL.homes["tutorial"].tolist()


def within_limits(q: list[float]) -> bool:
    return bool(
        np.all(np.array(q) >= MODEL.position_min) and np.all(np.array(q) <= MODEL.position_max)
    )


REFUSED_WITH_NAK = [
    "jp_NaN_0_0_0_0_0_0_",
    "jp_Infinity_0_0_0_0_0_0_",
    "jp_-Infinity_0_0_0_0_0_0_",
    "jp_1e400_0_0_0_0_0_0_",
    "jp_1,5_0_0_0_0_0_0_",
    "jp_0.1_0.2_",
    "jp_0_0_0_0_0_0_0_0_",
    "jp_9_0_0_0_0_0_0_",
    "jp_0_0_0_0_0_0_3.06_",
    "jpJP_0x1p3_0_0_0_0_0_0_",
    "jpExT_0__0_0_0_0_0_abc",
    "velJDC_NaN_0_0_0_0_0_0_",
    "velJDC_5_0_0_0_0_0_0_",
    "velJDCJP_0_0_0_",
    "cArtixanPosition_1_2_3_",
    "cArtixanPosition_1_2_3_4_5_NaN_",
    "DcSeCarJP_1_2_3_4_5_six_",
    "TFtrans_1_2",
    "TFtrans_1_2_3_4_5_6_7",
    "TFtrans_0_0_NaN_0_0_0",
    "jRelVel_abc_",
    "jRelVel_",
    "jRelVel_0.1_0.2_",
    "startSmartImpedneceJoints_1_0_0_0_1000_100_",
    "startSmartImpedneceJoints_1_0_0_0_9000_100_5_",
    "startSmartImpedneceJoints_NaN_0_0_0_1000_100_5_",
    "doPTP!inJS_0_1_",
    "doPTP!inJS_0.5_-1_1_",
]


@pytest.mark.parametrize("line", REFUSED_WITH_NAK)
async def test_a_malformed_or_unsafe_request_is_refused_with_nak(
    fake_robot: FakeRobotServer, raw_client: Connect, line: str
) -> None:
    client = await raw_client(fake_robot.port)
    assert await client.request(line) == b"nak\n"
    assert reply_numbers(await client.request("getJointsPositions")) == TUTORIAL


@pytest.mark.parametrize("line", ["jf_NaN_0_0_0_0_0_0_", "jf_0_0_", "DcSeCar_1_2_3_x_5_6_"])
async def test_a_refused_fire_and_forget_request_stays_silent(
    fake_robot: FakeRobotServer, raw_client: Connect, line: str
) -> None:
    client = await raw_client(fake_robot.port)
    await client.send(line)
    assert await client.probe()


async def test_a_refused_target_keeps_the_previous_one(
    fake_robot: FakeRobotServer, raw_client: Connect
) -> None:
    client = await raw_client(fake_robot.port)
    good = [*TUTORIAL]
    good[0] = 0.2
    assert await client.request("jp_" + "".join(f"{v}_" for v in good)) == b"done\n"
    assert await client.request("jp_NaN_0_0_0_0_0_0_") == b"nak\n"
    assert await client.request("jRelVel_1_") == b"done\n"
    assert await client.request("doPTPinJS") == b"done\n"
    assert await client.recv() == b"done\n"
    assert reply_numbers(await client.request("getJointsPositions")) == good


@pytest.mark.parametrize("seed", [1, 2, 3])
async def test_random_binary_never_crashes_the_server(
    fake_robot: FakeRobotServer, raw_client: Connect, seed: int
) -> None:
    client = await raw_client(fake_robot.port)
    await client.send(random.Random(seed).randbytes(200_000) + b"\ngetPin3\n")
    received = b""
    while not received.endswith(b"1\n\n"):
        received += await client.recv(timeout=5.0)
    assert set(received[: -len(b"1\n\n")].splitlines()) <= {b"nak"}
    assert reply_numbers(await client.request("getJointsPositions")) == TUTORIAL


@pytest.mark.parametrize("size", [100_000, 5_000_000])
async def test_an_over_long_line_is_dropped_and_the_next_line_answered(
    fake_robot: FakeRobotServer, raw_client: Connect, size: int
) -> None:
    client = await raw_client(fake_robot.port)
    await client.send(b"getJointsPositions" + b"9" * size + b"\ngetPin3\n")
    assert await client.recv(timeout=10.0) == b"1\n\n"
    assert await client.probe()


async def test_a_client_that_leaves_in_an_unterminated_line_does_not_wedge_the_server(
    fake_robot: FakeRobotServer, raw_client: Connect
) -> None:
    flooder = await raw_client(fake_robot.port)
    await flooder.send(b"jp_" + b"1" * 5_000_000)
    await flooder.close()
    client = await raw_client(fake_robot.port)
    assert reply_numbers(await client.request("getJointsPositions")) == TUTORIAL


async def test_a_flooding_client_does_not_block_the_event_loop(
    start_fake_robot: StartFakeRobot, raw_client: Connect
) -> None:
    flooded = await start_fake_robot()
    other = await start_fake_robot()
    flooder = await raw_client(flooded.port)
    bystander = await raw_client(other.port)
    chunk = b"x" * 65536

    async def flood() -> None:
        for _ in range(400):  # 26 MB, never terminated
            flooder.writer.write(chunk)
            await flooder.writer.drain()

    flooding = asyncio.create_task(flood())
    await asyncio.sleep(0.01)
    for _ in range(20):
        assert await bystander.request("getPin3", timeout=1.0) == b"1\n\n"
    await flooding
    assert await flooder.request(b"\ngetPin3\n", timeout=5.0) == b"1\n\n"


async def test_a_second_client_waits_until_the_first_leaves(
    fake_robot: FakeRobotServer, raw_client: Connect
) -> None:
    first = await raw_client(fake_robot.port)
    assert await first.probe()
    second = await raw_client(fake_robot.port)
    await second.send("getPin3")
    assert await second.silent(0.2)
    await first.send("end")
    assert await second.recv() == b"1\n\n"


async def test_clients_beyond_the_queue_are_closed_at_once(
    start_fake_robot: StartFakeRobot, raw_client: Connect
) -> None:
    server = await start_fake_robot(timing=ServerTiming(max_waiting_clients=1))
    first = await raw_client(server.port)
    assert await first.probe()
    waiting = await raw_client(server.port)
    await asyncio.sleep(0.05)
    refused = await raw_client(server.port)
    assert await refused.at_eof()
    await first.close()
    assert await waiting.probe()


async def test_a_target_beyond_a_joint_limit_is_refused_during_a_servo(
    fake_robot: FakeRobotServer, raw_client: Connect
) -> None:
    client = await raw_client(fake_robot.port)
    assert await client.request("startDirectServoJoints") == b"done\n"
    beyond = [*TUTORIAL]
    beyond[1] = MODEL.position_max[1] + 0.01
    for _ in range(10):
        assert await client.request("jpJP_" + "".join(f"{v}_" for v in beyond)) == b"nak\n"
    assert reply_numbers(await client.request("getJointsPositions")) == TUTORIAL


async def test_a_target_at_a_joint_limit_is_reached_and_not_passed(
    fake_robot: FakeRobotServer, raw_client: Connect
) -> None:
    client = await raw_client(fake_robot.port)
    assert await client.request("startDirectServoJoints") == b"done\n"
    at_limit = [*TUTORIAL]
    at_limit[6] = float(MODEL.position_max[6])
    for _ in range(150):
        q = reply_numbers(await client.request("jpJP_" + "".join(f"{v!r}_" for v in at_limit)))
        assert within_limits(q)
    assert q[6] == pytest.approx(at_limit[6], abs=1e-3)


async def test_velocity_mode_stops_at_the_joint_limit(
    fake_robot: FakeRobotServer, raw_client: Connect
) -> None:
    client = await raw_client(fake_robot.port)
    assert await client.request("stVelDcJoint_") == b"done\n"
    velocity = [0.0] * 7
    velocity[0] = float(MODEL.velocity_max[0])
    for _ in range(70):  # 2.3 s at 1.71 rad/s: 4 rad, past the 2.97 rad limit
        q = reply_numbers(await client.request("velJDCJP_" + "".join(f"{v!r}_" for v in velocity)))
        assert within_limits(q)
    assert q[0] == float(MODEL.position_max[0])


async def test_a_disconnect_during_velocity_mode_stops_the_arm(
    start_fake_robot: StartFakeRobot, raw_client: Connect
) -> None:
    server = await start_fake_robot(clock="realtime")
    client = await raw_client(server.port)
    assert await client.request("stVelDcJoint_") == b"done\n"
    await asyncio.sleep(server.timing.servo_setup_s + 0.02)
    assert await client.request("velJDC_0.2_0_0_0_0_0_0_") == b"done\n"
    await asyncio.sleep(0.05)
    await client.close()
    await asyncio.sleep(0.05)
    after = await raw_client(server.port)
    first = reply_numbers(await after.request("getJointsPositions"))
    await asyncio.sleep(0.1)
    assert reply_numbers(await after.request("getJointsPositions")) == first
    assert first[0] > 0.0


def fuzz_lines(seed: int, count: int) -> list[bytes]:
    """Lines that start like every command but ``end`` and ``getPin3`` (the probe), with random
    tokens after them."""
    rng = random.Random(seed)
    names = [c.wire for c in COMMANDS if c.wire not in ("end", "getPin3")]
    tokens = ["0", "1", "-1", "0.5", "1e-05", "3.2E7", "NaN", "-Infinity", "1,5", "", " ", "x"]
    tokens += ["1e400", "0x10", "+.5", "7", "-0.0", "\x00", "\xff", "__"]
    lines = []
    for _ in range(count):
        body = "_".join(rng.choice(tokens) for _ in range(rng.randrange(0, 25)))
        lines.append((rng.choice(names) + body).encode("latin-1"))
    return lines


_NUMBER = rb"(-?[0-9]+\.[0-9]+(E-?[0-9]+)?|NaN|-?Infinity)"
REPLY = re.compile(rb"(done|nak|interrupted|1|(" + _NUMBER + rb"_)+)?")
"""A reply line (without its LF): a word, the pin's 1, numbers each followed by _, or blank."""


@pytest.mark.parametrize("seed", [11, 12])
async def test_fuzzed_commands_never_break_the_session_or_the_joint_range(
    fake_robot: FakeRobotServer, raw_client: Connect, seed: int
) -> None:
    client = await raw_client(fake_robot.port)
    with capture_logs() as logs:
        for line in fuzz_lines(seed, 1500):
            await client.send(line + b"\n")
        await client.send("getPin3")
        received = b""
        while b"1\n\n" not in received:
            received += await client.recv(timeout=10.0)
    assert all(REPLY.fullmatch(line) for line in received.split(b"\n"))
    assert [entry for entry in logs if entry["event"] == "request.failed"] == []
    assert within_limits(fake_robot.arm.q.tolist())


async def test_close_returns_while_a_client_floods_without_reading(
    start_fake_robot: StartFakeRobot, raw_client: Connect
) -> None:
    server = await start_fake_robot()
    client = await raw_client(server.port)
    with contextlib.suppress(TimeoutError):
        while True:  # until the server stops reading: its replies fill the socket buffers
            client.writer.write(b"getJointsPositions\n" * 20_000)
            await asyncio.wait_for(client.writer.drain(), 0.5)
    await asyncio.wait_for(server.close(), 3.0)
    assert await client.at_eof()


async def test_a_client_that_leaves_without_reading_its_replies_frees_the_slot(
    fake_robot: FakeRobotServer, raw_client: Connect
) -> None:
    flooder = await raw_client(fake_robot.port)
    with contextlib.suppress(TimeoutError):
        while True:
            flooder.writer.write(b"getJointsPositions\n" * 20_000)
            await asyncio.wait_for(flooder.writer.drain(), 0.5)
    flooder.writer.transport.abort()
    client = await raw_client(fake_robot.port)
    assert await client.probe(timeout=5.0)
