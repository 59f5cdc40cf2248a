"""Control-period pacing on absolute deadlines, with lateness statistics (DESIGN section 4).

Tick ``n`` of a :class:`Pacer` is due at ``anchor + n * period``, where the anchor is the time of
the first :meth:`Pacer.wait_next`. Work done inside a tick therefore never shifts later ticks (as
``sleep(period)`` after the work would). A tick more than a whole period late is not followed by a
burst of catch-up ticks: the pacer re-anchors on the late tick and counts the periods skipped.

Waiting is hybrid: ``asyncio.sleep`` until ``spin`` seconds before the deadline, then a busy
wait on the clock until the deadline. The event loop's timers have millisecond granularity (the
selector rounds its timeout up to whole ms), so a plain sleep wakes up to ~1 ms late; the short
spin brings that to tens of microseconds for about ``spin / period`` of one core (see
``docs/safety-and-data.md`` for the measurement). The spin does not yield: the last ``spin``
seconds before a deadline belong to the tick, and whatever else became ready (a ``kst-ctl
status`` request, which costs the loop about a millisecond) runs after the tick's target is
sent. An earlier spin that yielded with ``asyncio.sleep(0)`` let such requests land on the
deadline: status every 0.25 s made 5 % of the ticks 0.5 to 6 ms late.

``asap`` mode does not wait at all (it still yields to the event loop once per tick); DESIGN 4
allows it only against a simulator on loopback, which :func:`assert_asap_allowed` checks.
"""

from __future__ import annotations

import asyncio
import ipaddress
import math
import time
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

__all__ = ["DEFAULT_SPIN", "LatenessStats", "PaceMode", "Pacer", "assert_asap_allowed"]

PaceMode = Literal["realtime", "asap"]

DEFAULT_SPIN = 0.002
"""s before a deadline at which the pacer stops sleeping and starts spinning."""


@dataclass(frozen=True)
class LatenessStats:
    """How late the ticks of a :class:`Pacer` were.

    Attributes
    ----------
    p50, p99, max : float, [s]
        Median, 99th percentile and largest lateness (p50 and p99 over the last ``window``
        ticks).
    overruns : int
        Ticks later than the overrun threshold.
    ticks : int
        Ticks waited for, including the first.
    skipped : int
        Whole periods dropped by re-anchoring after a tick more than a period late.
    """

    p50: float
    p99: float
    max: float
    overruns: int
    ticks: int
    skipped: int

    def to_dict(self) -> dict[str, float]:
        """Plain floats (for the iteration file's ``timing``)."""
        return {key: float(value) for key, value in asdict(self).items()}


class Pacer:
    """Waits for the next control tick on an absolute time grid.

    Parameters
    ----------
    period : float, [s], > 0
        Control period.
    mode : {"realtime", "asap"}
        ``asap`` returns at once (lateness 0), for a lockstep simulator on loopback.
    clock : callable returning float, [s]
        Monotonic clock; must tick at the same rate as ``sleep`` waits.
    overrun_fraction : float, in (0, 1]
        A tick later than ``overrun_fraction * period`` counts as an overrun.
    spin : float, [s], >= 0
        Margin before a deadline spent busy-waiting on ``clock`` instead of sleeping (without
        yielding to the event loop); 0 sleeps only.
    sleep : async callable
        ``asyncio.sleep`` or an equivalent with the same clock.
    window : int, > 0
        Number of recent ticks the percentiles are taken over.
    """

    def __init__(
        self,
        period: float,
        mode: PaceMode = "realtime",
        clock: Callable[[], float] = time.monotonic,
        *,
        overrun_fraction: float = 0.1,
        spin: float = DEFAULT_SPIN,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
        window: int = 65536,
    ) -> None:
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"period: must be > 0 s, got {period}")
        if mode not in ("realtime", "asap"):
            raise ValueError(f"mode: must be 'realtime' or 'asap', got {mode!r}")
        if not (math.isfinite(overrun_fraction) and 0 < overrun_fraction <= 1):
            raise ValueError(f"overrun_fraction: must be in (0, 1], got {overrun_fraction}")
        if not (math.isfinite(spin) and 0 <= spin < period):
            raise ValueError(f"spin: must be in [0, period) s, got {spin}")
        if window < 1:
            raise ValueError(f"window: must be >= 1, got {window}")
        self._period = period
        self._mode: PaceMode = mode
        self._clock = clock
        self._overrun = overrun_fraction * period
        self._spin = spin
        self._sleep = sleep
        self._recent: deque[float] = deque(maxlen=window)
        self.reset()

    @property
    def period(self) -> float:
        """Control period, s."""
        return self._period

    @property
    def mode(self) -> PaceMode:
        """``"realtime"`` or ``"asap"``."""
        return self._mode

    def reset(self) -> None:
        """Forget the anchor and the statistics; the next :meth:`wait_next` is a first tick."""
        self._anchor: float | None = None
        self._index = 0
        self._recent.clear()
        self._ticks = 0
        self._overruns = 0
        self._skipped = 0
        self._max = 0.0

    async def wait_next(self) -> float:
        """Wait for the next tick's deadline.

        The first call after construction or :meth:`reset` returns at once and anchors the grid.

        Returns
        -------
        float, [s]
            How late this tick is (>= 0); always 0 in ``asap`` mode and for the first tick.
        """
        if self._mode == "asap":
            await self._sleep(0)
            return self._record(0.0)
        if self._anchor is None:
            self._anchor = self._clock()
            self._index = 0
            return self._record(0.0)
        self._index += 1
        deadline = self._anchor + self._index * self._period
        await self._until(deadline)
        now = self._clock()
        lateness = now - deadline
        if lateness > self._period:
            self._skipped += int(lateness // self._period)
            self._anchor = now - self._index * self._period
        return self._record(lateness)

    async def _until(self, deadline: float) -> None:
        while (remaining := deadline - self._clock()) > self._spin:
            await self._sleep(remaining - self._spin)
        while self._clock() < deadline:
            pass  # the spin: holds the event loop on purpose (module docstring)

    def _record(self, lateness: float) -> float:
        self._ticks += 1
        self._recent.append(lateness)
        self._max = max(self._max, lateness)
        if lateness > self._overrun:
            self._overruns += 1
        return lateness

    def stats(self) -> LatenessStats:
        """Lateness statistics since construction or the last :meth:`reset` (zeros if none)."""
        if not self._recent:
            return LatenessStats(0.0, 0.0, 0.0, 0, 0, 0)
        p50, p99 = np.percentile(np.fromiter(self._recent, dtype=np.float64), [50, 99])
        return LatenessStats(
            p50=float(p50),
            p99=float(p99),
            max=self._max,
            overruns=self._overruns,
            ticks=self._ticks,
            skipped=self._skipped,
        )


def assert_asap_allowed(host: str) -> None:
    """Allow ``asap`` pacing only against a loopback address.

    Parameters
    ----------
    host : str
        ``localhost`` or a literal IP address; names are not resolved.

    Raises
    ------
    ValueError
        Unless ``host`` is ``localhost``, in 127.0.0.0/8, ``::1`` or an IPv4-mapped loopback.
    """
    name = host.strip().rstrip(".").lower()
    if name == "localhost":
        return
    try:
        address = ipaddress.ip_address(name.strip("[]"))
    except ValueError:
        address = None
    if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped is not None:
        address = address.ipv4_mapped
    if address is None or not address.is_loopback:
        raise ValueError(
            f"pace 'asap' is allowed only against a simulator on loopback (127.0.0.0/8, ::1, "
            f"localhost), not {host!r}"
        )
