"""The sd_notify protocol, spoken directly: readiness, status and watchdog pings to systemd.

systemd passes a ``Type=notify`` service the address of a datagram socket in ``NOTIFY_SOCKET``:
a filesystem path (``/run/systemd/notify``) or, when it starts with ``@``, a name in the abstract
namespace. A notification is one datagram of newline-separated ``KEY=value`` assignments
(``READY=1``, ``STATUS=...``, ``WATCHDOG=1``, ``STOPPING=1``); see sd_notify(3). No libsystemd
is needed for that, so none is used.

The notifier sits next to the control loop, so it never blocks and never raises: the socket is
non-blocking (a full queue drops the datagram), and a failure is logged once when it starts
(``notify.send_failed``) and once when sending works again (``notify.send_recovered``). Outside
systemd (``NOTIFY_SOCKET`` unset) every call is a no-op that returns ``False``.

The watchdog interval comes from ``WATCHDOG_USEC`` (honoured only when ``WATCHDOG_PID`` is unset
or names this process); the daemon pings at half of it.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Mapping

from controller.log import get_logger

__all__ = ["SystemdNotifier", "watchdog_interval"]

log = get_logger("controller.notify")


def watchdog_interval(
    environ: Mapping[str, str] | None = None, pid: int | None = None
) -> float | None:
    """The service watchdog interval systemd asked for, or ``None`` if there is none.

    Parameters
    ----------
    environ : Mapping[str, str] or None
        Environment to read ``WATCHDOG_USEC`` and ``WATCHDOG_PID`` from; ``os.environ`` if None.
    pid : int or None
        This process's id, for the ``WATCHDOG_PID`` check; ``os.getpid()`` if None.

    Returns
    -------
    float or None
        The interval in s; ``None`` if ``WATCHDOG_USEC`` is unset, not a positive integer, or
        ``WATCHDOG_PID`` names another process (the variables were inherited, not meant for us).
    """
    env = os.environ if environ is None else environ
    own_pid = os.getpid() if pid is None else pid
    usec = env.get("WATCHDOG_USEC", "")
    watchdog_pid = env.get("WATCHDOG_PID", "")
    if not usec.isdigit() or int(usec) == 0:
        return None
    if watchdog_pid and (not watchdog_pid.isdigit() or int(watchdog_pid) != own_pid):
        return None
    return int(usec) / 1e6


def _address(notify_socket: str) -> str | bytes:
    if notify_socket.startswith("@"):
        return b"\0" + notify_socket[1:].encode()
    return notify_socket


class SystemdNotifier:
    """Sends sd_notify messages to the socket systemd gave this service.

    Parameters
    ----------
    environ : Mapping[str, str] or None
        Environment holding ``NOTIFY_SOCKET``, ``WATCHDOG_USEC`` and ``WATCHDOG_PID``;
        ``os.environ`` if None (read once, here).
    """

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        self._environ = {key: env[key] for key in ("WATCHDOG_USEC", "WATCHDOG_PID") if key in env}
        notify_socket = env.get("NOTIFY_SOCKET", "")
        self._address = _address(notify_socket) if notify_socket else None
        self._socket: socket.socket | None = None
        self._failing = False

    @property
    def enabled(self) -> bool:
        """Whether a notify socket was given (the process runs under systemd)."""
        return self._address is not None

    def notify(self, **fields: str | int | float) -> bool:
        """Send one notification made of ``KEY=value`` assignments.

        Parameters
        ----------
        **fields
            Assignments; names are upper-cased (``status="x"`` sends ``STATUS=x``) and newlines in
            values become spaces, since a newline ends an assignment.

        Returns
        -------
        bool
            ``True`` if the datagram was handed to the socket; ``False`` when not under systemd or
            when sending failed (the failure is logged, never raised).
        """
        if self._address is None or not fields:
            return False
        lines = (
            f"{key.upper()}={str(value).replace(chr(10), ' ')}" for key, value in fields.items()
        )
        try:
            if self._socket is None:
                self._socket = socket.socket(
                    socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_NONBLOCK | socket.SOCK_CLOEXEC
                )
            self._socket.sendto("\n".join(lines).encode(), self._address)
        except OSError as exc:
            self._close()
            if not self._failing:
                self._failing = True
                log.warning("notify.send_failed", error=str(exc), errno=exc.errno)
            return False
        if self._failing:
            self._failing = False
            log.info("notify.send_recovered")
        return True

    def ready(self) -> bool:
        """Tell systemd start-up is complete (``READY=1``)."""
        return self.notify(ready=1)

    def status(self, text: str) -> bool:
        """Set the one-line status that ``systemctl status`` shows (``STATUS=text``)."""
        return self.notify(status=text)

    def watchdog(self) -> bool:
        """Ping the service watchdog (``WATCHDOG=1``)."""
        return self.notify(watchdog=1)

    def stopping(self) -> bool:
        """Tell systemd the service is shutting down (``STOPPING=1``)."""
        return self.notify(stopping=1)

    def watchdog_interval(self) -> float | None:
        """The watchdog interval in s, or ``None``; see :func:`watchdog_interval`."""
        return watchdog_interval(self._environ)

    def close(self) -> None:
        """Release the socket; later calls open a new one."""
        self._close()

    def _close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None
