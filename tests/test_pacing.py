"""controller.pacing on a simulated clock: absolute deadlines, re-anchoring, statistics, asap rule.

The pacer takes its clock and its sleep as parameters; here both are a simulated time that
advances only when the pacer sleeps or the test "works", so every number is exact.
"""

from __future__ import annotations

import pytest

from controller.pacing import Pacer, assert_asap_allowed

PERIOD = 0.1


class SimulatedTime:
    """A clock and a sleep on one simulated time line; records every sleep.

    Each reading of the clock costs ``read_cost`` s, so that a busy wait on it ends.
    """

    def __init__(
        self, start: float = 100.0, yield_cost: float = 0.0, read_cost: float = 0.0
    ) -> None:
        self.now = start
        self.yield_cost = yield_cost
        self.read_cost = read_cost
        self.sleeps: list[float] = []
        self.reads = 0

    def clock(self) -> float:
        now = self.now
        self.now += self.read_cost
        self.reads += 1
        return now

    async def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now += seconds if seconds > 0 else self.yield_cost

    def work(self, seconds: float) -> None:
        self.now += seconds


def pacer(time: SimulatedTime, spin: float = 0.0, overrun_fraction: float = 0.1) -> Pacer:
    return Pacer(
        PERIOD,
        "realtime",
        time.clock,
        spin=spin,
        sleep=time.sleep,
        overrun_fraction=overrun_fraction,
    )


async def test_the_first_tick_returns_at_once_and_anchors_the_grid() -> None:
    time = SimulatedTime()
    assert await pacer(time).wait_next() == 0.0
    assert (time.now, time.sleeps) == (100.0, [])


async def test_ticks_fall_on_an_absolute_grid_whatever_the_work() -> None:
    time = SimulatedTime()
    p = pacer(time)
    await p.wait_next()
    seen = []
    for work in (0.01, 0.07, 0.0, 0.05):
        time.work(work)
        await p.wait_next()
        seen.append(round(time.now - 100.0, 9))
    assert seen == [0.1, 0.2, 0.3, 0.4]


async def test_lateness_is_measured_from_the_deadline() -> None:
    time = SimulatedTime()
    p = pacer(time)
    await p.wait_next()
    time.work(0.13)  # 30 ms past the deadline at 0.1
    assert await p.wait_next() == pytest.approx(0.03)
    assert await p.wait_next() == 0.0  # the next deadline (0.2) is still on the grid
    assert time.now == pytest.approx(100.2)


async def test_a_tick_more_than_a_period_late_re_anchors_without_a_burst() -> None:
    time = SimulatedTime()
    p = pacer(time)
    await p.wait_next()
    time.work(0.35)  # deadline 0.1; now 0.35: 0.25 s late, two whole periods
    assert await p.wait_next() == pytest.approx(0.25)
    await p.wait_next()
    assert time.now == pytest.approx(100.45)  # one period after the late tick, not at 0.2, 0.3
    assert p.stats().skipped == 2


async def test_overruns_count_ticks_later_than_the_fraction_of_the_period() -> None:
    time = SimulatedTime()
    p = pacer(time, overrun_fraction=0.2)
    await p.wait_next()
    for n, late in enumerate((0.01, 0.03, 0.021, 0.0), start=1):  # threshold 0.02 s
        time.now = 100.0 + n * PERIOD + late
        await p.wait_next()
    stats = p.stats()
    assert (stats.overruns, stats.ticks, stats.skipped) == (2, 5, 0)
    assert stats.max == pytest.approx(0.03)


async def test_stats_percentiles_of_the_lateness() -> None:
    time = SimulatedTime()
    p = pacer(time)
    await p.wait_next()  # tick 0, lateness 0
    for n in range(1, 100):
        time.now = 100.0 + n * PERIOD + n * 1e-4  # tick n is n * 0.1 ms late
        await p.wait_next()
    stats = p.stats()
    assert stats.p50 == pytest.approx(49.5e-4, rel=1e-6)
    assert stats.p99 == pytest.approx(98.01e-4, rel=1e-6)
    assert stats.max == pytest.approx(99e-4, rel=1e-6)
    assert (stats.ticks, stats.overruns) == (100, 0)


async def test_hybrid_wait_sleeps_to_the_spin_margin_then_spins_without_yielding() -> None:
    time = SimulatedTime(read_cost=0.0001)
    p = pacer(time, spin=0.002)
    await p.wait_next()
    time.work(0.01)
    reads = time.reads
    lateness = await p.wait_next()
    assert time.sleeps == [pytest.approx(0.0879)]  # 0.09 left at the read, minus 2 ms of spin
    assert time.reads - reads == 22  # 2 reads around the sleep, 19 spinning, 1 for the lateness
    assert 0.0 <= lateness < 0.0002


async def test_a_late_tick_neither_sleeps_nor_spins() -> None:
    time = SimulatedTime(read_cost=0.0001)
    p = pacer(time, spin=0.002)
    await p.wait_next()
    time.work(0.12)
    assert await p.wait_next() == pytest.approx(0.0203)  # three clock reads past 0.12
    assert time.sleeps == []


async def test_reset_starts_a_new_grid_and_clears_the_stats() -> None:
    time = SimulatedTime()
    p = pacer(time)
    await p.wait_next()
    time.work(0.15)
    await p.wait_next()
    p.reset()
    time.work(0.013)
    assert await p.wait_next() == 0.0
    await p.wait_next()
    assert time.now == pytest.approx(100.263)
    assert p.stats().ticks == 2
    assert p.stats().max == 0.0


async def test_asap_does_not_wait_but_yields() -> None:
    time = SimulatedTime()
    p = Pacer(PERIOD, "asap", time.clock, sleep=time.sleep)
    for _ in range(3):
        assert await p.wait_next() == 0.0
    assert (time.now, time.sleeps, p.stats().ticks) == (100.0, [0, 0, 0], 3)


def test_stats_before_any_tick_are_zero() -> None:
    stats = Pacer(PERIOD).stats()
    assert (stats.p50, stats.p99, stats.max, stats.overruns, stats.ticks) == (0, 0, 0, 0, 0)


def test_stats_to_dict_is_plain_floats() -> None:
    assert Pacer(PERIOD).stats().to_dict() == {
        "p50": 0.0,
        "p99": 0.0,
        "max": 0.0,
        "overruns": 0.0,
        "ticks": 0.0,
        "skipped": 0.0,
    }


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"period": 0.0}, "period"),
        ({"mode": "fast"}, "mode"),
        ({"overrun_fraction": 0.0}, "overrun_fraction"),
        ({"spin": 0.2}, "spin"),
    ],
)
def test_bad_parameters_are_named(kwargs: dict[str, object], message: str) -> None:
    settings: dict[str, object] = {"period": PERIOD, **kwargs}
    with pytest.raises(ValueError, match=message):
        Pacer(**settings)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "host",
    ["127.0.0.1", "127.8.9.10", "::1", "[::1]", "localhost", "LOCALHOST.", "::ffff:127.0.0.1"],
)
def test_asap_is_allowed_on_loopback(host: str) -> None:
    assert_asap_allowed(host)


@pytest.mark.parametrize(
    "host", ["172.31.1.147", "0.0.0.0", "::", "192.168.1.2", "robot.local", "localhost.evil", ""]
)
def test_asap_is_refused_elsewhere(host: str) -> None:
    with pytest.raises(ValueError, match="only against a simulator on loopback"):
        assert_asap_allowed(host)
