"""The blocking facade (kstpy.sync) against a scripted KST server running in its own thread."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
from proxy import ScriptedServer

import kstpy.sync
from kstpy import Pose
from kstpy.errors import KstStateError

JOINTS = [0.0, 0.3490658503988659, 0.0, -1.2217304763960306, 0.0, 1.5707963267948966, 0.0]


@pytest.fixture
def server() -> Iterator[ScriptedServer]:
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    scripted = ScriptedServer()
    asyncio.run_coroutine_threadsafe(scripted.__aenter__(), loop).result()
    yield scripted
    asyncio.run_coroutine_threadsafe(scripted.close(), loop).result()
    loop.call_soon_threadsafe(loop.stop)
    thread.join()
    loop.close()


@pytest.mark.parametrize("use_uvloop", [True, False])
def test_blocking_calls_return_what_the_async_api_returns(
    server: ScriptedServer, use_uvloop: bool
) -> None:
    with kstpy.sync.connect(
        "127.0.0.1", server.port, settle_time=0.0, use_uvloop=use_uvloop
    ) as robot:
        assert robot.get_joint_positions().tolist() == JOINTS
        assert robot.get_eef_pose() == Pose(1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
        robot.move_ptp_joints(np.zeros(7), rel_vel=0.2)
        with robot.direct_servo_joints() as servo:
            assert servo.step(np.zeros(7)).tolist() == JOINTS
            servo.send(np.zeros(7))
    deadline = time.monotonic() + 5.0  # the server's thread reads the last line on its own time
    while server.received[-1] != "end" and time.monotonic() < deadline:
        time.sleep(0.01)
    assert server.received[-1] == "end"
    assert server.received[:5] == [
        "getJointsPositions",
        "Eef_pos",
        "jRelVel_0.2_",
        "jp_0.0_0.0_0.0_0.0_0.0_0.0_0.0_",
        "doPTPinJS",
    ]


def test_blocking_calls_raise_the_async_errors(server: ScriptedServer) -> None:
    with kstpy.sync.connect("127.0.0.1", server.port, settle_time=0.0) as robot:
        with robot.direct_servo_joints(), pytest.raises(KstStateError):
            robot.get_eef_pose()
        assert robot.connection.is_open


def test_a_servo_exposes_its_public_attributes_only(server: ScriptedServer) -> None:
    with kstpy.sync.connect("127.0.0.1", server.port, settle_time=0.0) as robot:
        servo = robot.direct_servo_joints()
        assert servo.active is False
        with servo:
            assert servo.active is True
        with pytest.raises(AttributeError):
            servo._values  # noqa: B018
