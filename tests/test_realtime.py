"""controller.realtime: the stream's section raises only the calling thread, pauses GC, restores."""

from __future__ import annotations

import gc
import os
import threading

import pytest
import structlog
from conftest import fifo_allowed

from controller import realtime
from controller.realtime import realtime_section


def test_without_a_priority_only_the_collector_pauses() -> None:
    policy = os.sched_getscheduler(0)
    assert gc.isenabled()
    with realtime_section(None) as priority:
        assert priority == 0
        assert not gc.isenabled()
        assert os.sched_getscheduler(0) == policy
    assert gc.isenabled()


def test_a_collector_switched_off_before_stays_off() -> None:
    gc.disable()
    try:
        with realtime_section(None):
            pass
        assert not gc.isenabled()
    finally:
        gc.enable()


def test_the_section_restores_the_collector_after_an_error() -> None:
    with pytest.raises(RuntimeError, match="boom"), realtime_section(None):
        raise RuntimeError("boom")
    assert gc.isenabled()


@pytest.mark.skipif(not fifo_allowed(7), reason="SCHED_FIFO not permitted here")
def test_the_calling_thread_streams_at_fifo_and_other_threads_do_not() -> None:
    seen: dict[str, int] = {}
    inside = threading.Event()
    release = threading.Event()

    def other() -> None:
        inside.wait(10)
        seen["other"] = os.sched_getscheduler(0)
        release.set()

    thread = threading.Thread(target=other)
    thread.start()
    with realtime_section(7) as priority:
        seen["policy"] = os.sched_getscheduler(0)
        seen["priority"] = os.sched_getparam(0).sched_priority
        inside.set()
        release.wait(10)
    thread.join(10)
    assert priority == 7
    assert (seen["policy"], seen["priority"]) == (os.SCHED_FIFO, 7)
    assert seen["other"] == os.SCHED_OTHER
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    assert os.sched_getparam(0).sched_priority == 0


def test_a_refused_priority_is_logged_once_and_the_stream_runs_at_the_normal_policy(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(realtime, "_refusal_logged", False)
    # 100 is beyond SCHED_FIFO's 1..99: the kernel refuses it (EINVAL) for every user.
    with structlog.testing.capture_logs() as logs, realtime_section(100) as priority:
        assert priority == 0
        assert os.sched_getscheduler(0) == os.SCHED_OTHER
        assert not gc.isenabled()
    with structlog.testing.capture_logs() as again, realtime_section(100):
        pass
    assert gc.isenabled()
    refused = [entry for entry in logs if entry["event"] == "realtime.priority_refused"]
    assert [entry["priority"] for entry in refused] == [100]
    assert "Invalid argument" in refused[0]["error"]
    assert not [entry for entry in again if entry["event"] == "realtime.priority_refused"]
