"""The line connection: framing, one request in flight, the state machine, closing.

Every test talks to a real TCP server on 127.0.0.1 (tests/proxy.py's ScriptedServer or a raw
asyncio server written here).
"""

from __future__ import annotations

import asyncio
import socket
from collections.abc import AsyncIterator, Callable

import pytest
import uvloop
from proxy import Reply, ScriptedServer, table_responder

from kstpy.connection import KEEPALIVE, Connection, ConnectionState, open_connection
from kstpy.errors import (
    KstConnectError,
    KstConnectionLostError,
    KstProtocolError,
    KstStateError,
)

GET = b"getJointsPositions\n"
JOINTS = "0.0_0.3490658503988659_0.0_-1.2217304763960306_0.0_1.5707963267948966_0.0_"


@pytest.fixture
async def server() -> AsyncIterator[ScriptedServer]:
    async with ScriptedServer() as s:
        yield s


@pytest.fixture
async def conn(server: ScriptedServer) -> AsyncIterator[Connection]:
    c = await open_connection("127.0.0.1", server.port, timeout=1.0)
    yield c
    await c.close()


async def until_failed(c: Connection, budget: float = 2.0) -> None:
    """Wait until a connection that fails on a line still to arrive has closed its socket."""
    await asyncio.wait_for(asyncio.shield(c._closed), budget)
    assert c.state is ConnectionState.FAILED


def answer(reply: Reply) -> Callable[[str], Reply]:
    return lambda _line: reply


async def test_nagle_is_off(conn: Connection) -> None:
    transport = conn._transport
    assert transport is not None
    sock = transport.get_extra_info("socket")
    assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) != 0


async def test_a_request_returns_its_reply_line(conn: Connection) -> None:
    assert await conn.request(GET, 1.0) == JOINTS


async def test_a_reply_split_into_pieces_is_one_line(server: ScriptedServer) -> None:
    server.responder = answer([(0.0, b"0.0_1."), (0.01, b"5_2.0"), (0.01, b"_\n")])
    async with await _connect(server) as c:
        assert await c.request(GET, 1.0) == "0.0_1.5_2.0_"


async def test_a_crlf_reply_is_one_line(server: ScriptedServer) -> None:
    server.responder = answer(b"done\r\n")
    async with await _connect(server) as c:
        assert await c.request(b"blueOn\n", 1.0) == "done"
        assert await c.request(b"blueOn\n", 1.0) == "done"


async def test_the_pin_double_lf_does_not_shift_later_replies(conn: Connection) -> None:
    assert await conn.request(b"getPin3\n", 1.0) == "1"
    assert await conn.request(GET, 1.0) == JOINTS


async def test_two_reply_lines_in_one_segment_are_both_read(server: ScriptedServer) -> None:
    server.responder = answer(b"done\ndone\n")
    async with await _connect(server) as c:
        async with c.transaction(1.0) as tr:
            assert await tr.request(b"doPTPinJS\n", 1.0, lines=2) == "done"
            assert await tr.read_line(1.0) == "done"
        assert c.state is ConnectionState.IDLE


async def test_concurrent_calls_are_sent_one_after_the_other() -> None:
    """The second request reaches the server only after the first reply left it."""
    overlaps: list[bool] = []

    async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        while await reader.readline():
            try:
                await asyncio.wait_for(reader.readline(), 0.05)
                overlaps.append(True)
            except TimeoutError:
                overlaps.append(False)
                writer.write(b"done\n")

    listener = await asyncio.start_server(serve, "127.0.0.1", 0)
    port = listener.sockets[0].getsockname()[1]
    c = await open_connection("127.0.0.1", port, timeout=1.0)
    replies = await asyncio.gather(*(c.request(b"blueOn\n", 2.0) for _ in range(4)))
    c.abort()
    listener.close()
    assert replies == ["done"] * 4
    assert overlaps == [False] * 4


async def test_close_sends_end_and_moves_to_closed(
    server: ScriptedServer, conn: Connection
) -> None:
    await conn.close()
    await asyncio.wait_for(server.disconnected.wait(), 1.0)
    assert server.received[-1] == "end"
    assert conn.state is ConnectionState.CLOSED


async def test_a_call_after_close_raises_state_error(conn: Connection) -> None:
    await conn.close()
    with pytest.raises(KstStateError):
        await conn.request(GET, 1.0)


async def test_close_twice_is_harmless(conn: Connection) -> None:
    await conn.close()
    await conn.close()
    assert conn.state is ConnectionState.CLOSED


async def test_abort_does_not_send_end(server: ScriptedServer, conn: Connection) -> None:
    await conn.request(GET, 1.0)
    conn.abort()
    await asyncio.wait_for(server.disconnected.wait(), 1.0)
    assert server.received == ["getJointsPositions"]


async def test_a_lost_connection_fails_the_call_in_flight_and_every_waiter(
    server: ScriptedServer,
) -> None:
    async def hang_up(_line: str) -> Reply:
        await asyncio.sleep(0.05)
        await server.close()
        return None

    server.responder = hang_up
    c = await _connect(server)
    calls = [asyncio.ensure_future(c.request(GET, 5.0)) for _ in range(3)]
    results = await asyncio.wait_for(asyncio.gather(*calls, return_exceptions=True), 2.0)
    assert [type(r) for r in results] == [KstConnectionLostError] * 3
    assert c.state is ConnectionState.FAILED


async def test_an_unsolicited_line_fails_the_connection(server: ScriptedServer) -> None:
    server.responder = answer(b"done\ndone\n")
    c = await _connect(server)
    assert await c.request(b"blueOn\n", 1.0) == "done"
    await until_failed(c)
    with pytest.raises(KstStateError) as info:
        await c.request(b"blueOn\n", 1.0)
    assert isinstance(info.value.__cause__, KstProtocolError)


@pytest.mark.parametrize("loop_factory", [asyncio.new_event_loop, uvloop.new_event_loop])
def test_a_stray_line_read_with_a_reply_is_never_taken_for_the_next_reply(
    loop_factory: Callable[[], asyncio.AbstractEventLoop],
) -> None:
    # The caller resumes inside the read callback, but only after the whole read is handled:
    # the stray second "done" fails the connection before the next request is sent.
    async def back_to_back() -> tuple[str, BaseException | str]:
        async with ScriptedServer(answer(b"done\ndone\n")) as s:
            c = await open_connection("127.0.0.1", s.port, timeout=1.0)
            first = await c.request(b"blueOn\n", 1.0)
            try:
                second: BaseException | str = await c.request(b"blueOn\n", 1.0)
            except KstStateError as error:
                second = error
            await c.close()
            return first, second

    with asyncio.Runner(loop_factory=loop_factory) as runner:
        first, second = runner.run(back_to_back())
    assert first == "done"
    assert isinstance(second, KstStateError)
    assert isinstance(second.__cause__, KstProtocolError)


async def test_an_over_long_line_fails_the_call(server: ScriptedServer) -> None:
    server.responder = answer(b"1" * 5000)
    c = await _connect(server)
    with pytest.raises(KstProtocolError, match="longer than 4096"):
        await c.request(GET, 1.0)
    assert c.state is ConnectionState.FAILED


async def test_an_over_long_line_read_whole_with_its_lf_fails_the_call(
    server: ScriptedServer,
) -> None:
    server.responder = answer(b"1" * 5000 + b"\n")
    c = await _connect(server)
    with pytest.raises(KstProtocolError, match="longer than 4096"):
        await c.request(GET, 1.0)
    assert c.state is ConnectionState.FAILED


async def test_a_non_ascii_line_fails_the_call(server: ScriptedServer) -> None:
    server.responder = answer("d\u00f6ne\n".encode())
    c = await _connect(server)
    with pytest.raises(KstProtocolError, match="non-ASCII"):
        await c.request(GET, 1.0)


async def test_send_writes_without_waiting_for_a_reply(server: ScriptedServer) -> None:
    c = await _connect(server)
    await c.send(b"jf_0.0_0.0_0.0_0.0_0.0_0.0_0.0_\n", 1.0)
    assert await c.request(GET, 1.0) == JOINTS
    assert server.received == ["jf_0.0_0.0_0.0_0.0_0.0_0.0_0.0_", "getJointsPositions"]
    await c.close()


async def test_a_failed_precondition_sends_nothing_and_keeps_the_connection(
    server: ScriptedServer, conn: Connection
) -> None:
    def refuse() -> None:
        raise KstStateError("not now")

    with pytest.raises(KstStateError, match="not now"):
        await conn.request(GET, 1.0, refuse)
    assert conn.state is ConnectionState.IDLE
    assert await conn.request(GET, 1.0) == JOINTS
    assert server.received == ["getJointsPositions"]


async def test_cancelling_a_call_in_flight_fails_the_connection(server: ScriptedServer) -> None:
    server.responder = answer([(0.5, b"done\n")])
    c = await _connect(server)
    call = asyncio.ensure_future(c.request(GET, 5.0))
    await asyncio.sleep(0.05)
    call.cancel()
    with pytest.raises(asyncio.CancelledError):
        await call
    assert c.state is ConnectionState.FAILED


async def test_cancelling_a_queued_call_keeps_the_connection(server: ScriptedServer) -> None:
    server.responder = answer([(0.1, b"done\n")])
    c = await _connect(server)
    first = asyncio.ensure_future(c.request(b"blueOn\n", 2.0))
    queued = asyncio.ensure_future(c.request(b"blueOn\n", 2.0))
    await asyncio.sleep(0.02)
    queued.cancel()
    assert await first == "done"
    assert queued.cancelled()
    assert c.state is ConnectionState.IDLE
    assert await c.request(b"blueOn\n", 2.0) == "done"
    assert server.received == ["blueOn", "blueOn"]
    await c.close()


async def test_reading_a_line_no_request_announced_is_refused(conn: Connection) -> None:
    async with conn.transaction(1.0) as tr:
        await tr.request(GET, 1.0)
        with pytest.raises(KstStateError, match="no further reply"):
            await tr.read_line(1.0)


async def test_an_unread_reply_line_fails_the_connection(server: ScriptedServer) -> None:
    server.responder = answer(b"done\ndone\n")
    c = await _connect(server)
    async with c.transaction(1.0) as tr:
        await tr.request(b"doPTPinJS\n", 1.0, lines=2)
    await until_failed(c)


async def test_connect_to_a_closed_port_raises_connect_error() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(KstConnectError):
        await open_connection("127.0.0.1", port, timeout=1.0)


def test_the_connection_runs_on_uvloop() -> None:
    async def exchange() -> tuple[str, int]:
        async with ScriptedServer(table_responder()) as s:
            c = await open_connection("127.0.0.1", s.port, timeout=1.0)
            reply = await c.request(GET, 1.0)
            assert c._transport is not None
            sock = c._transport.get_extra_info("socket")
            nodelay = sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY)
            await c.close()
            return reply, nodelay

    with asyncio.Runner(loop_factory=uvloop.new_event_loop) as runner:
        reply, nodelay = runner.run(exchange())
    assert reply == JOINTS
    assert nodelay != 0


async def _connect(server: ScriptedServer) -> Connection:
    return await open_connection("127.0.0.1", server.port, timeout=1.0)


async def test_tcp_keepalive_is_on_so_a_silent_dead_cabinet_is_noticed(conn: Connection) -> None:
    transport = conn._transport
    assert transport is not None
    sock = transport.get_extra_info("socket")
    assert sock.getsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE) == 1
    options = (socket.TCP_KEEPIDLE, socket.TCP_KEEPINTVL, socket.TCP_KEEPCNT)
    assert tuple(sock.getsockopt(socket.IPPROTO_TCP, o) for o in options) == KEEPALIVE
