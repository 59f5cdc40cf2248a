"""Fuzzing the simulator over a real socket: hostile lines in every state never kill or wedge it.

The simulator (:class:`fake_robot.server.FakeRobotServer`, default mode) is fed random and
hostile lines on 127.0.0.1: binary, NaN and infinities, huge numbers, comma decimals, wrong
argument counts, 100 kB lines and unterminated multi-MB lines, every command of the table in
every state of the server. After each hostile client the properties are:

* the server still answers, in order: the reply to a final ``getPin3`` arrives after exactly
  the replies the hostile lines earned, and every reply is a well-formed KST reply line;
* nothing failed inside the server (no ``request.failed`` log event, no loop exception);
* the arm is inside its datasheet joint range;
* the next clean client (:mod:`kstpy`) is served correctly: its joint reading is the arm's
  posture, a PTP motion reaches its target, a servo session follows.

Memory is checked on a ``kst-fake-robot`` subprocess: its resident size after floods of
binary, long and unterminated lines stays within a few MB of its size before.
"""

from __future__ import annotations

import asyncio
import contextlib
import random
import re
from collections.abc import AsyncIterator, Iterator, MutableMapping
from contextlib import asynccontextmanager, contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import RawClient, reply_numbers, start_simulator_process
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from structlog.testing import capture_logs

import kstpy
from fake_robot.arm import KinematicArm
from fake_robot.server import FakeRobotServer, Mode, ServerTiming
from kstpy import protocol
from kstpy.models import load_model

MODEL = load_model()
HOME = MODEL.homes["tutorial"]
REPLY = re.compile(rb"done|nak|interrupted|1|((-?(NaN|Infinity|[0-9]+\.[0-9]+(E-?[0-9]+)?))_)+")
"""Every line a KST server may send (``1`` is the pin reply, followed by a blank line)."""
FAST_EXAMPLES = 25
SOAK_EXAMPLES = 400

STATES = (
    "idle",
    "motion",
    "servo-starting",
    "servo-joint",
    "servo-cartesian",
    "servo-velocity",
    "impedance",
    "impedance-stopping",
)
_REALTIME_STATES = {"motion", "servo-starting", "impedance-stopping"}
_START = {
    "servo-starting": "startDirectServoJoints",
    "servo-joint": "startDirectServoJoints",
    "servo-cartesian": "stDcEEf_",
    "servo-velocity": "stVelDcJoint_",
    "impedance": "startSmartImpedneceJoints_1.0_0_0_50_1000_100_5_",
    "impedance-stopping": "startSmartImpedneceJoints_1.0_0_0_50_1000_100_5_",
}
_MODE = {
    "idle": Mode.IDLE,
    "motion": Mode.MOTION,
    "servo-starting": Mode.SERVO_STARTING,
    "servo-joint": Mode.SERVO_JOINT,
    "servo-cartesian": Mode.SERVO_CARTESIAN,
    "servo-velocity": Mode.SERVO_VELOCITY,
    "impedance": Mode.IMPEDANCE,
    "impedance-stopping": Mode.IMPEDANCE_STOPPING,
}

HOSTILE_TOKENS = [
    "NaN",
    "-NaN",
    "Infinity",
    "-Infinity",
    "1e308",
    "-1.7976931348623157E308",
    "1e400",
    "4.9E-324",
    "1,5",
    "0,0",
    "",
    " ",
    "abc",
    "0x1p3",
    "9" * 300,
    "-0.0",
    "1d",
    ".",
    "-",
    "+",
    "e5",
    "\x00",
    "\xff\xfe",
    "\xa00.5",
]


def limit_values() -> list[str]:
    """Numbers on and just beyond every joint limit (rad and rad/s)."""
    edges = np.concatenate([MODEL.position_min, MODEL.position_max, MODEL.velocity_max])
    return [repr(float(x)) for x in np.concatenate([edges, np.nextafter(edges, 10 * edges)])]


def hostile_line(rng: random.Random, wire: str) -> bytes:
    """``wire`` followed by a hostile count of hostile, limit-adjacent or plain numbers."""
    count = rng.choice([0, 1, 2, 3, 5, 6, 7, 8, 20, 21, 22, 100])
    pool = HOSTILE_TOKENS + limit_values()
    tokens = [
        rng.choice(pool) if rng.random() < 0.6 else repr(rng.uniform(-3.5, 3.5))
        for _ in range(count)
    ]
    separator = rng.choice(["_", "__", "_ "])
    return (wire + "".join(t + separator for t in tokens)).encode("latin-1")


def numbers(values: np.ndarray) -> str:
    """Request arguments at full precision, each followed by ``_``."""
    return "".join(f"{float(v)!r}_" for v in values)


def within_range(q: np.ndarray) -> bool:
    return bool(np.all(q >= MODEL.position_min) and np.all(q <= MODEL.position_max))


def pin_replies_earned(data: bytes) -> tuple[int, bool]:
    """How many pin replies the lines of ``data`` earn before any ``end``, and whether one ends it.

    Uses the server's own framing and dispatch: a pin command is a reader command, answered in
    every state, whatever its arguments; over-long lines are dropped unread.
    """
    splitter = protocol.LineSplitter(discard_long=True)
    pins = 0
    for raw in splitter.feed(data):
        command = protocol.dispatch(raw.decode("latin-1"))
        if command is None:
            continue
        if command.wire == "end":
            return pins, True
        if command.reply is protocol.ReplyKind.PIN:
            pins += 1
    return pins, False


@asynccontextmanager
async def simulator(state: str) -> AsyncIterator[FakeRobotServer]:
    """An in-process simulator whose clock and timing let ``state`` be reached and held."""
    arm = KinematicArm(MODEL)
    arm.reset(HOME)
    timing = ServerTiming(servo_setup_s=30.0, impedance_stop_s=30.0)
    server = FakeRobotServer(
        arm,
        model=MODEL,
        clock="realtime" if state in _REALTIME_STATES else "lockstep",
        port=0,
        timing=timing,
    )
    await server.start()
    try:
        yield server
    finally:
        await server.close()


async def enter(client: RawClient, server: FakeRobotServer, state: str) -> None:
    """Drive a fresh session into ``state``."""
    if state == "motion":
        target = HOME.copy()
        target[0] = 1.5 if server.arm.q[0] < 0.5 else -1.5
        for line in ("jRelVel_0.02_", "jp_" + numbers(target), "doPTPinJS"):
            assert await client.request(line) == b"done\n"
    elif state != "idle":
        assert await client.request(_START[state]) == b"done\n"
        if state == "impedance-stopping":
            assert await client.request("stopDirectServoJoints") == b"done\n"
    session = server._session
    assert session is not None
    assert session.mode is _MODE[state], state


async def read_until_pins(client: RawClient, pins: int, timeout: float = 5.0) -> list[bytes]:
    """Read reply lines until ``pins`` pin replies have arrived; return every line read."""
    lines: list[bytes] = []
    buffer = b""
    while sum(line == b"1" for line in lines) < pins:
        chunk = await asyncio.wait_for(client.reader.read(65536), timeout)
        assert chunk, f"the server closed the connection; lines so far {lines[-5:]}"
        buffer += chunk
        *complete, buffer = buffer.split(b"\n")
        lines += complete
    return lines


async def hostile_session(server: FakeRobotServer, state: str, payload: bytes) -> None:
    """One hostile client: reach ``state``, send ``payload``, check the server answers in order."""
    client = await RawClient.connect(server.port)
    try:
        await enter(client, server, state)
        pins, ends = pin_replies_earned(payload + b"\n")  # the probe ends the last line
        await client.send(payload + b"\ngetPin3\n")
        if ends:
            assert await client.at_eof(timeout=10.0), "a line starting with end closes the session"
            return
        for line in await read_until_pins(client, pins + 1):
            assert line == b"" or REPLY.fullmatch(line), line[:120]
        assert within_range(server.arm.q)
    finally:
        await client.close()


async def assert_served_correctly(server: FakeRobotServer) -> None:
    """A clean kstpy client: reads the arm's posture, moves, servos, and leaves."""
    async with await kstpy.connect(
        "127.0.0.1", server.port, timeout=10.0, settle_time=0.0
    ) as robot:
        q = await robot.get_joint_positions()
        assert q.tolist() == server.arm.q.tolist()
        assert within_range(q)
        await robot.move_ptp_joints(HOME, rel_vel=1.0)
        assert np.allclose(await robot.get_joint_positions(), HOME, atol=1e-6)
        if server.clock.name == "lockstep":
            async with robot.direct_servo_joints() as servo:
                for _ in range(3):
                    assert np.allclose(await servo.step(HOME), HOME, atol=1e-6)


@contextmanager
def no_internal_failures() -> Iterator[list[MutableMapping[str, Any]]]:
    """Fail if the server logged an unexpected exception or the loop saw one."""
    loop_errors: list[dict[str, Any]] = []
    loop = asyncio.get_running_loop()
    loop.set_exception_handler(lambda _loop, context: loop_errors.append(context))
    with capture_logs() as logs:
        yield logs
    loop.set_exception_handler(None)
    failures = [e for e in logs if e.get("log_level") in ("error", "critical")]
    failures += [e for e in logs if e.get("event") == "request.failed"]
    assert not failures, failures[:3]
    assert not loop_errors, loop_errors[:3]


# --- every command in every state ----------------------------------------------------------------


@pytest.mark.parametrize("state", STATES)
async def test_every_command_with_hostile_arguments_in_every_state_leaves_the_server_serving(
    state: str,
) -> None:
    rng = random.Random(f"every-command-{state}")
    async with simulator(state) as server:
        with no_internal_failures():
            for command in protocol.COMMANDS:
                if command.wire == "end":
                    continue
                payload = b"\n".join(hostile_line(rng, command.wire) for _ in range(4))
                await hostile_session(server, state, payload)
            await assert_served_correctly(server)


# --- random hostile streams --------------------------------------------------------------------

_pieces = st.one_of(
    st.binary(min_size=1, max_size=300),
    st.sampled_from([c.wire for c in protocol.COMMANDS if c.wire != "end"]).flatmap(
        lambda wire: st.randoms(use_true_random=False).map(lambda r: hostile_line(r, wire))
    ),
    st.sampled_from([b"\n", b"\r", b"\r\n", b"\n\n\n"]),
    st.integers(90_000, 110_000).map(lambda n: b"jp_" + b"1" * n + b"\n"),
)


@st.composite
def hostile_streams(draw: st.DrawFn) -> tuple[str, bytes]:
    """A state and a stream of hostile pieces, maybe ending in an unterminated multi-MB line."""
    state = draw(st.sampled_from([s for s in STATES if s not in _REALTIME_STATES]))
    pieces = draw(st.lists(_pieces, min_size=1, max_size=30))
    stream = b"\n".join(pieces)
    if draw(st.booleans()):
        stream += b"\n" + b"7" * draw(st.integers(1_000_000, 3_000_000))
    return state, stream


async def random_session(state: str, stream: bytes) -> None:
    async with simulator(state) as server:
        with no_internal_failures():
            await hostile_session(server, state, stream)
            await assert_served_correctly(server)


@pytest.mark.parametrize(
    "examples", [FAST_EXAMPLES, pytest.param(SOAK_EXAMPLES, marks=pytest.mark.slow)]
)
def test_random_hostile_streams_never_kill_or_wedge_the_server(examples: int) -> None:
    @settings(
        max_examples=examples,
        derandomize=True,
        database=None,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )
    @given(hostile_streams())
    def check(case: tuple[str, bytes]) -> None:
        asyncio.run(random_session(*case))

    check()


# --- hostile servo streams: the arm never leaves its range -------------------------------------


@pytest.mark.parametrize("state", ["servo-joint", "servo-velocity", "servo-cartesian", "impedance"])
async def test_hostile_servo_targets_never_move_the_arm_out_of_its_range(state: str) -> None:
    rng = random.Random(f"servo-{state}")
    family = {
        "servo-joint": ["jp_", "jf_", "jpJP_", "jpExT_"],
        "impedance": ["jp_", "jf_", "jpJP_", "jpMT_"],
        "servo-velocity": ["velJDC_", "velJDCJP_"],
        "servo-cartesian": ["DcSeCar_", "DcSeCarJP_"],
    }[state]
    async with simulator(state) as server:
        with no_internal_failures():
            client = await RawClient.connect(server.port)
            await enter(client, server, state)
            for _ in range(300):
                wire = rng.choice(family)
                if rng.random() < 0.5:
                    values = MODEL.position_max * rng.uniform(0.9, 1.2) * rng.choice([1, -1])
                    line = (wire + numbers(values)).encode()
                else:
                    line = hostile_line(rng, wire)
                await client.send(line + b"\ngetPin3\n")
                for reply in await read_until_pins(client, 1 + pin_replies_earned(line + b"\n")[0]):
                    if reply.endswith(b"_") and reply.count(b"_") == 7 and wire.endswith("JP_"):
                        assert within_range(np.array(reply_numbers(reply + b"\n")))
                assert within_range(server.arm.q)
            await client.close()
            await assert_served_correctly(server)


# --- memory --------------------------------------------------------------------------------------


def resident_kib(pid: int) -> int:
    """Resident set size of a process, KiB (its high-water mark as far as CPython goes)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


BACKPRESSURE_WAIT = 1.0
"""s a flooding client waits for the server to read on before it gives up and aborts."""


async def flood(port: int, seed: int, megabytes: int) -> int:
    """Binary, 100 kB lines, unterminated multi-MB lines and unread replies, ``megabytes`` MB.

    A client that never reads its replies is stopped by TCP backpressure: the server stops
    reading once its write buffer is full. The flooder then aborts (as a killed client does)
    and floods again from a new connection. Returns how often that happened.
    """
    rng = random.Random(seed)
    client = await RawClient.connect(port)
    sent = aborted = 0
    while sent < megabytes * 1_000_000:
        kind = rng.randrange(4)
        if kind == 0:
            data = rng.randbytes(1_000_000)
        elif kind == 1:
            data = b"".join(b"jpJP_" + b"9" * 100_000 + b"\n" for _ in range(10))
        elif kind == 2:
            data = b"\n" + b"jp_" + b"1" * 4_000_000
        else:
            data = b"\ngetJointsPositions\n" * 20_000  # replies never read
        client.writer.write(data)
        sent += len(data)
        try:
            await asyncio.wait_for(client.writer.drain(), BACKPRESSURE_WAIT)
        except TimeoutError:
            client.writer.transport.abort()
            aborted += 1
            client = await RawClient.connect(port)
    client.writer.transport.abort()
    return aborted


async def check_memory(megabytes: int, tmp_path: Path) -> tuple[int, int]:
    sim = start_simulator_process(
        "--arm", "kinematic", "--clock", "lockstep", stderr_path=tmp_path / "simulator.log"
    )
    try:
        first = await RawClient.connect(sim.port)
        posture = reply_numbers(await first.request("getJointsPositions"))
        await first.close()
        before = resident_kib(sim.process.pid)
        await flood(sim.port, seed=megabytes, megabytes=megabytes)
        client = await RawClient.connect(sim.port)
        assert reply_numbers(await client.request("getJointsPositions", timeout=30.0)) == posture
        await client.close()
        return before, resident_kib(sim.process.pid)
    finally:
        sim.stop()


@pytest.mark.parametrize("megabytes", [24, pytest.param(1000, marks=pytest.mark.slow)])
async def test_floods_of_hostile_bytes_leave_memory_bounded(megabytes: int, tmp_path: Path) -> None:
    before, after = await check_memory(megabytes, tmp_path)
    assert after - before < 16 * 1024, f"resident size grew from {before} to {after} KiB"


async def test_close_returns_while_a_client_is_connected_but_not_reading() -> None:
    """Found by this fuzzing: close() used to wait forever on the unsent replies of a client that
    does not read, so kst-fake-robot ignored SIGTERM (fixed in fake_robot b3aeada)."""
    async with simulator("idle") as server:
        client = await RawClient.connect(server.port)
        try:
            with contextlib.suppress(TimeoutError):
                while True:  # until the server has stopped reading (its write buffer is full)
                    client.writer.write(b"getJointsPositions\n" * 20_000)
                    await asyncio.wait_for(client.writer.drain(), BACKPRESSURE_WAIT)
            closing = asyncio.ensure_future(server.close())
            done, _ = await asyncio.wait({closing}, timeout=2.0)
            assert done, "close() did not return within 2 s"
        finally:
            client.writer.transport.abort()
