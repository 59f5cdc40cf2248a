"""Faithful mode (the one-shot Java server, bugs included) against the default mode.

Faithful: one client, then it stops serving; the ``doPTP!`` misdispatch, the default tool after a
``nak``, the reader dying on a malformed ``jp`` number, partial register updates and the
impedance A1 register are the Java server's. Default: the next client is served, and those
inputs are refused instead.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable

import numpy as np
import pytest
from conftest import RawClient, StartFakeRobot, reply_numbers

from fake_robot.frames import kuka_from_transform
from fake_robot.server import ServerTiming
from kstpy.kinematics import forward_kinematics
from kstpy.models import load_model

Connect = Callable[[int], Awaitable[RawClient]]
MODEL = load_model()
TUTORIAL = MODEL.homes["tutorial"].tolist()


def wire(command: str, values: list[float]) -> str:
    return command + "".join(f"{float(v)!r}_" for v in values)


async def cannot_connect(port: int) -> bool:
    try:
        _, writer = await asyncio.open_connection("127.0.0.1", port)
    except ConnectionRefusedError:
        return True
    writer.close()
    return False


async def test_faithful_stops_serving_after_end(
    start_fake_robot: StartFakeRobot, raw_client: Connect
) -> None:
    server = await start_fake_robot(faithful=True)
    client = await raw_client(server.port)
    assert await client.probe()
    await client.send("end")
    assert await client.at_eof()
    assert await asyncio.wait_for(server.wait_terminated(), 2.0) == "end"
    assert await cannot_connect(server.port)


async def test_faithful_stops_serving_after_an_unclean_disconnect(
    start_fake_robot: StartFakeRobot, raw_client: Connect
) -> None:
    server = await start_fake_robot(faithful=True)
    client = await raw_client(server.port)
    assert await client.probe()
    await client.close()
    reason = await asyncio.wait_for(server.wait_terminated(), 2.0)
    assert reason.startswith("client-lost")
    assert await cannot_connect(server.port)


async def test_default_serves_the_next_client_after_end(
    start_fake_robot: StartFakeRobot, raw_client: Connect
) -> None:
    server = await start_fake_robot()
    for _ in range(3):
        client = await raw_client(server.port)
        assert await client.probe()
        await client.send("end")
        assert await client.at_eof()
    assert not server.terminated


async def test_faithful_stops_if_nobody_connects_in_time(start_fake_robot: StartFakeRobot) -> None:
    server = await start_fake_robot(faithful=True, timing=ServerTiming(accept_timeout_s=0.1))
    assert await asyncio.wait_for(server.wait_terminated(), 2.0) == "accept-timeout"
    assert await cannot_connect(server.port)


async def test_faithful_never_answers_a_second_client(
    start_fake_robot: StartFakeRobot, raw_client: Connect
) -> None:
    server = await start_fake_robot(faithful=True)
    first = await raw_client(server.port)
    assert await first.probe()
    second = await raw_client(server.port)
    await second.send("getPin3")
    assert await second.silent(0.2)
    assert await first.probe()


async def test_faithful_reader_dies_on_a_malformed_joint_number(
    start_fake_robot: StartFakeRobot, raw_client: Connect
) -> None:
    server = await start_fake_robot(faithful=True)
    client = await raw_client(server.port)
    await client.send("jp_0,5_0_0_0_0_0_0_")
    await client.send("getPin3")
    assert await client.silent(0.2)
    assert not server.terminated


async def test_default_refuses_a_malformed_joint_number_and_keeps_answering(
    start_fake_robot: StartFakeRobot, raw_client: Connect
) -> None:
    server = await start_fake_robot()
    client = await raw_client(server.port)
    assert await client.request("jp_0,5_0_0_0_0_0_0_") == b"nak\n"
    assert await client.probe()


async def test_faithful_resets_the_tool_to_the_flange_after_a_nak(
    start_fake_robot: StartFakeRobot, raw_client: Connect
) -> None:
    server = await start_fake_robot(faithful=True)
    client = await raw_client(server.port)
    flange = kuka_from_transform(forward_kinematics(MODEL, TUTORIAL))
    assert await client.request("TFtrans_0_0_100_0_0_0") == b"done\n"
    assert reply_numbers(await client.request("Eef_pos")) != pytest.approx(flange, abs=1.0)
    assert await client.request("jRelVel_abc_") == b"nak\n"
    assert reply_numbers(await client.request("Eef_pos")) == pytest.approx(flange, abs=1e-9)


async def test_default_keeps_the_tool_after_a_nak(
    start_fake_robot: StartFakeRobot, raw_client: Connect
) -> None:
    server = await start_fake_robot()
    client = await raw_client(server.port)
    assert await client.request("TFtrans_0_0_100_0_0_0") == b"done\n"
    with_tool = reply_numbers(await client.request("Eef_pos"))
    assert await client.request("jRelVel_abc_") == b"nak\n"
    assert reply_numbers(await client.request("Eef_pos")) == with_tool


async def test_faithful_short_tftrans_naks_and_terminates(
    start_fake_robot: StartFakeRobot, raw_client: Connect
) -> None:
    server = await start_fake_robot(faithful=True)
    client = await raw_client(server.port)
    assert await client.request("TFtrans_0_0_100") == b"nak\n"
    assert await client.at_eof()
    assert server.terminated


async def test_faithful_conditional_circle_runs_a_joint_ptp(
    start_fake_robot: StartFakeRobot, raw_client: Connect
) -> None:
    server = await start_fake_robot(faithful=True)
    client = await raw_client(server.port)
    target = [*TUTORIAL]
    target[0] = 0.25
    assert await client.request("jRelVel_1_") == b"done\n"
    assert await client.request(wire("jp_", target)) == b"done\n"
    assert await client.request("doPTP!CSCircle1__0_-50_50_") == b"done\n"
    assert await client.recv() == b"done\n"
    assert reply_numbers(await client.request("getJointsPositions")) == target


async def test_default_conditional_circle_runs_the_circle(
    start_fake_robot: StartFakeRobot, raw_client: Connect
) -> None:
    server = await start_fake_robot()
    client = await raw_client(server.port)
    start = np.array(reply_numbers(await client.request("Eef_pos")))
    end = start + np.array([40.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert await client.request("jRelVel_300_") == b"done\n"
    assert await client.request(wire("jp_", [0.25, *TUTORIAL[1:]])) == b"done\n"
    aux = start + np.array([20.0, 20.0, 0.0, 0.0, 0.0, 0.0])
    assert await client.request(wire("cArtixanPositionCirc1_", list(aux))) == b"done\n"
    assert await client.request(wire("cArtixanPositionCirc2_", list(end))) == b"done\n"
    assert await client.request("doPTP!CSCircle1__0_-50_50_") == b"done\n"
    assert await client.recv() == b"done\n"
    assert reply_numbers(await client.request("Eef_pos"))[:3] == pytest.approx(end[:3], abs=1e-3)


async def test_faithful_conditional_relative_line_runs_an_absolute_line(
    start_fake_robot: StartFakeRobot, raw_client: Connect
) -> None:
    server = await start_fake_robot(faithful=True)
    client = await raw_client(server.port)
    start = np.array(reply_numbers(await client.request("Eef_pos")))
    absolute = start + np.array([10.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert await client.request("jRelVel_100_") == b"done\n"
    assert await client.request(wire("cArtixanPosition_", list(absolute))) == b"done\n"
    assert await client.request("doPTP!inCSRelBase__0_-50_50_") == b"done\n"
    assert await client.recv() == b"done\n"
    reached = reply_numbers(await client.request("Eef_pos"))
    assert reached[:3] == pytest.approx(absolute[:3], abs=1e-3)


async def test_faithful_partial_joint_update_keeps_the_other_values(
    start_fake_robot: StartFakeRobot, raw_client: Connect
) -> None:
    server = await start_fake_robot(faithful=True)
    client = await raw_client(server.port)
    assert await client.request(wire("jp_", TUTORIAL)) == b"done\n"
    assert await client.request("jp_0.3_") == b"done\n"
    assert await client.request("jRelVel_1_") == b"done\n"
    assert await client.request("doPTPinJS") == b"done\n"
    assert await client.recv() == b"done\n"
    assert reply_numbers(await client.request("getJointsPositions")) == [0.3, *TUTORIAL[1:]]


async def test_faithful_nan_target_silently_kills_the_servo(
    start_fake_robot: StartFakeRobot, raw_client: Connect
) -> None:
    server = await start_fake_robot(faithful=True)
    client = await raw_client(server.port)
    assert await client.request("startDirectServoJoints") == b"done\n"
    assert await client.request("jp_NaN_0_0_0_0_0_0_") == b"done\n"
    moved = [*TUTORIAL]
    moved[0] = 0.2
    for _ in range(5):
        q = reply_numbers(await client.request(wire("jpJP_", moved)))
    assert q == TUTORIAL
    assert len(reply_numbers(await client.request("Eef_pos"))) == 6  # the main side is idle


async def test_faithful_impedance_mode_keeps_the_stale_a1_target(
    start_fake_robot: StartFakeRobot, raw_client: Connect
) -> None:
    server = await start_fake_robot(faithful=True)
    client = await raw_client(server.port)
    assert await client.request("jp_0.1_0_0_0_0_0_0_") == b"done\n"
    assert await client.request("startSmartImpedneceJoints_0_0_0_0_1000_100_5_") == b"done\n"
    for _ in range(30):
        q = reply_numbers(await client.request("jpJP_"))  # no values: the register stays
    assert q[0] > 0.05
    assert q[1:] == pytest.approx(TUTORIAL[1:], abs=1e-12)
