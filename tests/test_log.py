"""Structured logging: JSON lines off a terminal, console on one, stdlib routed through it."""

from __future__ import annotations

import datetime as dt
import io
import json
import logging
import os
from collections.abc import Iterator

import pytest

from controller.log import configure_logging, get_logger


@pytest.fixture(autouse=True)
def _restore_logging() -> Iterator[None]:
    yield
    configure_logging("warning", json=True, stream=io.StringIO())


def _records(stream: io.StringIO) -> list[dict[str, object]]:
    return [json.loads(line) for line in stream.getvalue().splitlines()]


def test_event_is_one_json_line_with_its_numbers_as_fields() -> None:
    stream = io.StringIO()
    configure_logging("info", json=True, stream=stream)
    get_logger("controller.engine").info("iteration.finished", k=3, max_abs_error_rad=0.0125)
    (record,) = _records(stream)
    assert record["event"] == "iteration.finished"
    assert record["k"] == 3
    assert record["max_abs_error_rad"] == 0.0125
    assert record["level"] == "info"
    assert record["logger"] == "controller.engine"


def test_timestamp_is_iso_8601_utc() -> None:
    stream = io.StringIO()
    configure_logging("info", json=True, stream=stream)
    get_logger("t").info("servo.timeout", periods=3)
    (record,) = _records(stream)
    stamp = dt.datetime.fromisoformat(str(record["timestamp"]).replace("Z", "+00:00"))
    assert stamp.utcoffset() == dt.timedelta(0)
    assert abs((dt.datetime.now(dt.UTC) - stamp).total_seconds()) < 60


def test_stream_that_is_not_a_terminal_gets_json_by_default() -> None:
    stream = io.StringIO()
    configure_logging("info", stream=stream)
    get_logger("t").warning("safety.abort", reason="tracking error", joint="A4")
    (record,) = _records(stream)
    assert (record["event"], record["joint"], record["level"]) == ("safety.abort", "A4", "warning")


def test_terminal_gets_the_console_renderer_by_default() -> None:
    leader, follower = os.openpty()
    with open(follower, "w", encoding="utf-8") as terminal, open(leader, "rb", 0) as reader:
        configure_logging("info", stream=terminal)
        get_logger("t").info("iteration.finished", k=7)
        terminal.flush()
        text = reader.read(4096).decode("utf-8")
    assert "iteration.finished" in text
    assert "k" in text
    assert not text.lstrip().startswith("{")


def test_stdlib_logging_is_routed_through_structlog() -> None:
    stream = io.StringIO()
    configure_logging("info", json=True, stream=stream)
    logging.getLogger("asyncio").warning("socket %s closed", "control.sock")
    (record,) = _records(stream)
    assert record["event"] == "socket control.sock closed"
    assert record["logger"] == "asyncio"
    assert record["level"] == "warning"
    assert "timestamp" in record


def test_records_below_the_level_are_dropped() -> None:
    stream = io.StringIO()
    configure_logging("warning", json=True, stream=stream)
    get_logger("t").info("iteration.started", k=0)
    logging.getLogger("other").info("ignored")
    get_logger("t").error("servo.timeout", periods=4)
    assert [record["event"] for record in _records(stream)] == ["servo.timeout"]


def test_exception_is_rendered_into_the_json_record() -> None:
    stream = io.StringIO()
    configure_logging("info", json=True, stream=stream)
    try:
        raise TimeoutError("no reply in 0.1 s")
    except TimeoutError:
        get_logger("t").exception("servo.timeout")
    (record,) = _records(stream)
    assert "TimeoutError: no reply in 0.1 s" in str(record["exception"])


def test_reconfiguring_replaces_the_previous_handler() -> None:
    first, second = io.StringIO(), io.StringIO()
    configure_logging("info", json=True, stream=first)
    configure_logging("info", json=True, stream=second)
    get_logger("t").info("service.ready")
    assert first.getvalue() == ""
    assert len(_records(second)) == 1


def test_unknown_level_is_refused() -> None:
    with pytest.raises(ValueError, match="loud"):
        configure_logging("loud")
