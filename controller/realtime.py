"""The stream's real-time section: FIFO scheduling of the control thread, no automatic GC.

While an iteration streams at 30 Hz (and only then), :func:`realtime_section`

* raises the calling thread, the event loop's, to ``SCHED_FIFO`` at ``priority`` when one is
  configured (``control.realtime_priority``): on a 2-core lab PC a woken loop otherwise waits
  behind the simulator, the Rerun SDK's threads or anything else runnable, and ticks arrive
  milliseconds late. Only this thread: threads started earlier (telemetry, Rerun's writers, the
  store's executor) keep the normal policy, so they cannot starve the loop or be starved by the
  spin of :class:`controller.pacing.Pacer`;
* switches the cyclic garbage collector off, so a collection never lands on a deadline; it is
  switched back on (as it was) when the section ends, and the few cycles one stream leaves
  are collected then.

A refused priority (no ``CAP_SYS_NICE`` and no ``RLIMIT_RTPRIO``, e.g. systemd's
``RestrictRealtime=yes``) is logged as ``realtime.priority_refused`` once per process and the
stream runs at the normal policy: lateness is measured and recorded either way
(``docs/safety-and-data.md``, ``bench/bench_daemon_loop.py``).
"""

from __future__ import annotations

import gc
import os
from collections.abc import Iterator
from contextlib import contextmanager

import structlog

__all__ = ["realtime_section"]

log = structlog.get_logger("controller.realtime")

_refusal_logged = False


@contextmanager
def realtime_section(priority: int | None) -> Iterator[int]:
    """Run the body with the calling thread at ``SCHED_FIFO`` ``priority`` and GC off.

    Parameters
    ----------
    priority : int or None
        1 ... 99, or None to leave the scheduling policy alone.

    Yields
    ------
    int
        The FIFO priority in force (0 when none was asked for or it was refused).
    """
    collecting = gc.isenabled()
    gc.disable()
    previous = _raise_priority(priority) if priority else None
    try:
        yield 0 if previous is None else int(priority or 0)
    finally:
        if previous is not None:
            os.sched_setscheduler(0, *previous)
        if collecting:
            gc.enable()


def _raise_priority(priority: int) -> tuple[int, os.sched_param] | None:
    """Set the calling thread to FIFO ``priority``; the previous policy, or None if refused."""
    global _refusal_logged
    previous = (os.sched_getscheduler(0), os.sched_getparam(0))
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        if not _refusal_logged:
            _refusal_logged = True
            log.warning("realtime.priority_refused", priority=priority, error=str(exc))
        return None
    return previous
