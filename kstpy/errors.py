"""Typed errors of the KST driver.

Each error subclasses the builtin a caller would naturally catch, so that
``except TimeoutError`` or ``except ValueError`` keeps working for code that does
not know about ``kstpy``.
"""

from __future__ import annotations


class KstError(Exception):
    """Base class of every error raised by ``kstpy``."""


class KstProtocolError(KstError, ValueError):
    """A line or a number that does not follow the KST wire protocol."""


class KstTimeoutError(KstError, TimeoutError):
    """The robot did not answer within the call's timeout.

    If the request was already on the wire the connection is closed
    afterwards: a late reply would put every later exchange out of step. A
    call that timed out while waiting for another call to finish sent nothing
    and leaves the connection usable.
    """


class KstRefusedError(KstError, RuntimeError):
    """The server answered ``nak``: it could not parse or execute the command.

    After a ``nak`` the real server has silently re-attached the default tool
    (the flange), so any ``TFtrans`` tool must be sent again.
    """


class KstConnectError(KstError, ConnectionError):
    """The TCP connect to the server failed (refused, unreachable, reset)."""


class KstConnectionLostError(KstError, ConnectionError):
    """The TCP connection closed or failed; every pending call gets this error."""


class KstStateError(KstError, RuntimeError):
    """The command is not valid in the client's current state.

    Examples: a main-thread getter during a servo session (the real server
    would silently drop it), a second servo session, a servo call after its
    session ended, or any call
    on a connection that has already failed or closed (the error that failed it
    is the ``__cause__``).
    """
