"""sd_notify over real AF_UNIX datagram sockets: a path in a temporary folder, an abstract name."""

from __future__ import annotations

import io
import json
import os
import socket
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from controller.log import configure_logging
from controller.notify import SystemdNotifier, watchdog_interval


@pytest.fixture
def receiver(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    """A datagram socket bound in a temporary folder, as systemd's notify socket is."""
    path = tmp_path / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(5.0)
    yield sock, str(path)
    sock.close()


def _received(sock: socket.socket) -> str:
    return sock.recv(4096).decode()


def test_ready_sends_ready_1_to_a_path_socket(receiver: tuple[socket.socket, str]) -> None:
    sock, path = receiver
    notifier = SystemdNotifier({"NOTIFY_SOCKET": path})
    assert notifier.ready() is True
    assert _received(sock) == "READY=1"


def test_each_message_reaches_the_socket_in_order(receiver: tuple[socket.socket, str]) -> None:
    sock, path = receiver
    notifier = SystemdNotifier({"NOTIFY_SOCKET": path})
    notifier.status("running, iteration 3/10")
    notifier.watchdog()
    notifier.stopping()
    assert [_received(sock) for _ in range(3)] == [
        "STATUS=running, iteration 3/10",
        "WATCHDOG=1",
        "STOPPING=1",
    ]


def test_notify_joins_fields_as_upper_case_lines(receiver: tuple[socket.socket, str]) -> None:
    sock, path = receiver
    SystemdNotifier({"NOTIFY_SOCKET": path}).notify(ready=1, status="up", mainpid=4242)
    assert _received(sock).split("\n") == ["READY=1", "STATUS=up", "MAINPID=4242"]


def test_newline_in_status_cannot_inject_an_assignment(
    receiver: tuple[socket.socket, str],
) -> None:
    sock, path = receiver
    SystemdNotifier({"NOTIFY_SOCKET": path}).status("fault\nREADY=1")
    assert _received(sock) == "STATUS=fault READY=1"


def test_abstract_socket_name_with_at_sign() -> None:
    name = f"kst-test-{uuid.uuid4().hex}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(b"\0" + name.encode())
        sock.settimeout(5.0)
        assert SystemdNotifier({"NOTIFY_SOCKET": f"@{name}"}).watchdog() is True
        assert _received(sock) == "WATCHDOG=1"


def test_without_notify_socket_every_call_is_a_no_op() -> None:
    notifier = SystemdNotifier({})
    assert notifier.enabled is False
    assert [notifier.ready(), notifier.status("x"), notifier.watchdog(), notifier.stopping()] == [
        False,
        False,
        False,
        False,
    ]


def test_missing_socket_returns_false_and_logs_once(tmp_path: Path) -> None:
    stream = io.StringIO()
    configure_logging("info", json=True, stream=stream)
    notifier = SystemdNotifier({"NOTIFY_SOCKET": str(tmp_path / "nobody-listens")})
    results = [notifier.watchdog() for _ in range(5)]
    events = [json.loads(line)["event"] for line in stream.getvalue().splitlines()]
    assert results == [False] * 5
    assert events == ["notify.send_failed"]


def test_sending_recovers_when_the_socket_appears(tmp_path: Path) -> None:
    stream = io.StringIO()
    configure_logging("info", json=True, stream=stream)
    path = tmp_path / "notify"
    notifier = SystemdNotifier({"NOTIFY_SOCKET": str(path)})
    assert notifier.watchdog() is False
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(str(path))
        assert notifier.watchdog() is True
    events = [json.loads(line)["event"] for line in stream.getvalue().splitlines()]
    assert events == ["notify.send_failed", "notify.send_recovered"]


def test_full_receive_queue_drops_instead_of_blocking(receiver: tuple[socket.socket, str]) -> None:
    _, path = receiver
    notifier = SystemdNotifier({"NOTIFY_SOCKET": path})
    results = [notifier.watchdog() for _ in range(2000)]
    assert results[0] is True
    assert results.count(False) > 0


@pytest.mark.parametrize(
    ("environ", "expected"),
    [
        ({"WATCHDOG_USEC": "5000000"}, 5.0),
        ({"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": str(os.getpid())}, 5.0),
        ({"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": "1"}, None),
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "soon"}, None),
        ({}, None),
    ],
)
def test_watchdog_interval_from_environment(
    environ: dict[str, str], expected: float | None
) -> None:
    assert watchdog_interval(environ) == expected
    assert SystemdNotifier(environ).watchdog_interval() == expected
