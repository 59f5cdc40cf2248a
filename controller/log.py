"""Structured logging for the daemon and its tools: structlog everywhere, stdlib routed through it.

One call, :func:`configure_logging`, sets up the process: every record, whether it comes from a
structlog logger (:func:`get_logger`) or from the standard :mod:`logging` module (asyncio, Rerun,
third-party code), passes the same processors and leaves through one handler on one stream.

* On a terminal the renderer is structlog's readable console renderer (colours when the stream is
  a TTY); anywhere else (journald, a pipe, a file) it is one JSON object per line, so
  ``journalctl -u kst-controller -o cat | jq`` works.
* Every record carries ``timestamp`` (ISO 8601, UTC), ``level``, ``logger`` and ``event``.
* Events are named by what happened, dotted ``area.what`` (``iteration.finished``,
  ``safety.abort``, ``servo.timeout``), and carry their numbers as fields, never formatted into
  the event text: ``log.info("iteration.finished", k=3, max_abs_error_rad=0.012)``.
"""

from __future__ import annotations

import logging
import sys
from typing import TextIO

import structlog
from structlog.typing import Processor

__all__ = ["LEVELS", "configure_logging", "get_logger"]

LEVELS: tuple[str, ...] = ("debug", "info", "warning", "error", "critical")
"""Level names accepted by :func:`configure_logging`."""

_handler: logging.Handler | None = None


def configure_logging(
    level: str = "info", *, json: bool | None = None, stream: TextIO | None = None
) -> None:
    """Set up structlog and the standard logging module for the whole process.

    Calling it again replaces the previous set-up (its handler is removed), so tests and tools can
    reconfigure freely.

    Parameters
    ----------
    level : str
        Lowest level written: one of :data:`LEVELS`, case-insensitive.
    json : bool or None
        ``True``: JSON lines; ``False``: console renderer; ``None`` (default): console renderer if
        ``stream`` is a terminal, JSON lines otherwise (the journald case).
    stream : text stream or None
        Where records go; ``None`` means ``sys.stderr`` at the time of the call (journald captures
        a service's stderr).

    Raises
    ------
    ValueError
        If ``level`` is not a known level name.
    """
    global _handler
    name = level.lower()
    if name not in LEVELS:
        raise ValueError(f"log level {level!r}: expected one of {', '.join(LEVELS)}")
    level_number = logging.getLevelNamesMapping()[name.upper()]
    out = sys.stderr if stream is None else stream
    is_terminal = out.isatty()
    as_json = not is_terminal if json is None else json

    shared: list[Processor] = [
        structlog.contextvars.merge_contextvars,
        structlog.stdlib.add_log_level,
        structlog.stdlib.add_logger_name,
        structlog.stdlib.ExtraAdder(),
        structlog.processors.TimeStamper(fmt="iso", utc=True),
        structlog.processors.StackInfoRenderer(),
    ]
    renderer: Processor
    if as_json:
        shared.append(structlog.processors.format_exc_info)
        renderer = structlog.processors.JSONRenderer()
    else:
        renderer = structlog.dev.ConsoleRenderer(colors=is_terminal)

    structlog.configure(
        processors=[
            structlog.stdlib.filter_by_level,
            *shared,
            structlog.stdlib.ProcessorFormatter.wrap_for_formatter,
        ],
        logger_factory=structlog.stdlib.LoggerFactory(),
        wrapper_class=structlog.stdlib.BoundLogger,
        cache_logger_on_first_use=False,
    )
    handler = logging.StreamHandler(out)
    handler.setFormatter(
        structlog.stdlib.ProcessorFormatter(
            foreign_pre_chain=shared,
            processors=[structlog.stdlib.ProcessorFormatter.remove_processors_meta, renderer],
        )
    )
    root = logging.getLogger()
    if _handler is not None:
        root.removeHandler(_handler)
    root.addHandler(handler)
    root.setLevel(level_number)
    _handler = handler


def get_logger(name: str) -> structlog.stdlib.BoundLogger:
    """A structlog logger named ``name`` (e.g. ``"controller.engine"``), bound lazily.

    It may be created at import time, before :func:`configure_logging` runs; records follow the
    configuration in force when they are emitted.
    """
    return structlog.stdlib.get_logger(name)
