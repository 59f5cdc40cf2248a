"""Statistics of recorded robot runs: per-iteration metrics, the fixed-input floor, medians.

Metrics, per iteration and joint, are the daemon's own
(:func:`controller.metrics.iteration_metrics`): the max tracking error rate of eq. (46) with the
denominator floored at ``rate_floor`` (the configuration's ``safety.rate_floor_rad``, 0.05 rad),
and the max absolute error, over all samples or over t >= 1 (without the start posture, which no
input changes). Summaries are medians over seeds; "iterations to" is, per seed, the first iteration
at which every joint meets the bound.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.laws.alignment import advance
from controller.laws.predictor import measured_growth
from controller.metrics import iteration_metrics
from experiments.robot_runs import RunRecord

__all__ = [
    "ABS_BOUND_DEG",
    "COMPARISON_ITERATIONS",
    "GROWTH_WINDOWS",
    "RATE_BOUND",
    "LawSummary",
    "RunMetrics",
    "SeedResult",
    "Summaries",
    "comparison_first_sample",
    "error_norms",
    "first_iteration",
    "median_iteration",
    "replay_floor",
    "run_growth",
    "run_metrics",
    "seed_result",
    "summarise",
    "worst_floors",
]

FloatArray = NDArray[np.float64]

GROWTH_WINDOWS = ((2, 12), (12, 25))
"""Iterations (1-based, inclusive) over which the per-iteration growth of the error is measured.
Early: from the first iteration after the identification (iteration 1 for every law with
u_1 = y_d) while a converging law's error is far above the noise floor; late: once a growing
mode dominates a diverging law and before the guard's rate limit bounds it (a converging law
sits on its floor there, growth about 1)."""
COMPARISON_ITERATIONS = (1, 3, 5, 8, 12, 20, 40)
"""Iterations whose median worst-joint rate the comparison table shows."""
RATE_BOUND = 0.01
"""Every joint's eq. (46) rate at or under this counts as reached."""
ABS_BOUND_DEG = 0.5
"""Every joint's max |error| under this [deg] counts as reached."""


@dataclass(frozen=True)
class RunMetrics:
    """Per-iteration metrics of one run.

    Attributes
    ----------
    max_error_rate : ndarray, shape (K, 7), eq. (46) with the floor, per iteration and joint.
    max_abs_error_rad : ndarray, shape (K, 7), rad.
    """

    max_error_rate: FloatArray
    max_abs_error_rad: FloatArray


def run_metrics(record: RunRecord, rate_floor: float, first_sample: int = 0) -> RunMetrics:
    """The metrics of every completed iteration of a run, from its recorded outputs.

    ``first_sample = 1`` leaves out y(0), the start posture, which no input can change.
    """
    y_d = record.y_d[first_sample:]
    metrics = [iteration_metrics(y[first_sample:], y_d, rate_floor=rate_floor) for y in record.y]
    empty = np.zeros((0, record.y_d.shape[1]))
    return RunMetrics(
        max_error_rate=np.array([m.max_error_rate for m in metrics]) if metrics else empty,
        max_abs_error_rad=np.array([m.max_abs_error_rad for m in metrics]) if metrics else empty,
    )


def replay_floor(record: RunRecord, rate_floor: float) -> RunMetrics | None:
    """What a perfect fixed input would leave: the replayed outputs' spread about their mean.

    Each replayed output ``y_r`` gives ``y_d + c (y_r - mean_r y_r)`` with ``c = sqrt(R / (R -
    1))`` (so that the spread is not underestimated by the mean of R samples), measured with
    :func:`~controller.metrics.iteration_metrics`: the error of an input whose mean response is
    exactly ``y_d``, meeting the same patient sessions. None with fewer than 2 replays.

    Returns
    -------
    RunMetrics with one row per replayed iteration, or None.
    """
    replays = record.replay_y
    count = replays.shape[0]
    if count < 2:
        return None
    mean = replays.mean(axis=0)
    scale = np.sqrt(count / (count - 1))
    metrics = [
        iteration_metrics(record.y_d + scale * (y - mean), record.y_d, rate_floor=rate_floor)
        for y in replays
    ]
    return RunMetrics(
        max_error_rate=np.array([m.max_error_rate for m in metrics]),
        max_abs_error_rad=np.array([m.max_abs_error_rad for m in metrics]),
    )


def error_norms(record: RunRecord) -> FloatArray:
    """RMS tracking error per completed iteration and joint, shape (K, 7), rad, read one sample
    ahead as the laws and the convergence predictor read it (``y(t+1)`` against ``y_d(t+1)``)."""
    if record.completed == 0:
        return np.zeros((0, record.y_d.shape[1]))
    errors = np.stack([advance(record.y_d - y, 1) for y in record.y])
    norms: FloatArray = np.sqrt(np.mean(errors**2, axis=1))
    return norms


def run_growth(record: RunRecord, window: tuple[int, int]) -> FloatArray | None:
    """Measured per-iteration growth of the error per joint over ``window`` (1-based iterations,
    inclusive), exp of the least-squares slope of log RMS error
    (:func:`controller.laws.predictor.measured_growth`); None if the run did not get that far."""
    first, last = window
    if record.completed < last:
        return None
    return measured_growth(error_norms(record), first - 1, last - 1)


@dataclass(frozen=True)
class SeedResult:
    """What one run (one seed) of a variant shows, for the comparison table.

    All rates are the worst joint's eq. (46) rate over the samples from
    :func:`comparison_first_sample` on.

    Attributes
    ----------
    seed : int
    completed : int, learning iterations completed.
    first_to_rate : int or None
        First iteration with every joint's r <= :data:`RATE_BOUND`.
    best_rate : float, and best_at : int
        The lowest worst-joint r of the run and its iteration.
    after_best : float or None
        The largest worst-joint r after the best iteration over the best (None when the best is
        the last iteration): how far the run left its best, the "bounded" of issue 12's goals.
    doubled_at : int or None
        First iteration whose worst-joint r exceeds twice the best of the iterations before it.
    identified_at : int or None
        The iteration the daemon's predictor identified the plant from.
    predicted_first, predicted_last : (float, int) or None
        The predictor's worst-joint growth and its joint (1-based) after the first update it
        predicted for (just after the identification) and after the last iteration.
    stopped_at : int or None
        The iteration after which the daemon would have stopped the run: the first whose
        predicted growth exceeds 1 + the configuration's ``safety.predicted_growth_margin``
        (the experiments run past it, as ``safety.allow_predicted_divergence`` does).
    measured : dict
        ``"first-last"`` of :data:`GROWTH_WINDOWS` -> (float, int) or None: the worst joint's
        measured growth (:func:`run_growth`) and the joint (1-based).
    """

    seed: int
    completed: int
    first_to_rate: int | None
    best_rate: float
    best_at: int
    after_best: float | None
    doubled_at: int | None
    identified_at: int | None
    predicted_first: tuple[float, int] | None
    predicted_last: tuple[float, int] | None
    stopped_at: int | None
    measured: dict[str, tuple[float, int] | None]

    def to_dict(self) -> dict[str, Any]:
        """Plain types, for the JSON document."""

        def pair(value: tuple[float, int] | None) -> dict[str, float | int] | None:
            return None if value is None else {"growth": value[0], "joint": value[1]}

        return {
            "seed": self.seed,
            "completed": self.completed,
            "first_to_rate": self.first_to_rate,
            "best_rate": self.best_rate,
            "best_at": self.best_at,
            "after_best": self.after_best,
            "doubled_at": self.doubled_at,
            "identified_at": self.identified_at,
            "predicted_first": pair(self.predicted_first),
            "predicted_last": pair(self.predicted_last),
            "stopped_at": self.stopped_at,
            "measured_growth": {w: pair(g) for w, g in self.measured.items()},
        }


def comparison_first_sample(trajectory: str) -> int:
    """First sample the comparison's rates use: 1 on the drinking task, where y(0) (the start
    posture, set by the PTP, which no input changes) dominates every law's error; else 0."""
    return 1 if trajectory == "drinking" else 0


def _worst(values: FloatArray) -> tuple[float, int] | None:
    """The largest finite value and its 1-based index, or None when none is finite."""
    finite = np.where(np.isfinite(values), values, -np.inf)
    worst = int(np.argmax(finite))
    return (float(values[worst]), worst + 1) if np.isfinite(values[worst]) else None


def seed_result(record: RunRecord, rate_floor: float, margin: float) -> SeedResult:
    """The comparison's figures of one run (see :class:`SeedResult`).

    Parameters
    ----------
    record : RunRecord
    rate_floor : float, rad, the floor of eq. (46)'s denominator.
    margin : float, the daemon's ``safety.predicted_growth_margin``.
    """
    first_sample = comparison_first_sample(record.trajectory)
    worst = run_metrics(record, rate_floor, first_sample).max_error_rate.max(axis=1)
    best_before = np.minimum.accumulate(worst)
    doubled = np.flatnonzero(worst[1:] > 2.0 * best_before[:-1])
    best_at = int(np.argmin(worst)) if worst.size else 0
    after = worst[best_at + 1 :]
    predicted = record.predicted_growth
    known = [k for k in range(predicted.shape[0]) if np.isfinite(predicted[k]).any()]
    stopped = [k + 1 for k in known if float(np.nanmax(predicted[k])) > 1.0 + margin]
    measured = {}
    for first, last in GROWTH_WINDOWS:
        growth = run_growth(record, (first, last))
        measured[f"{first}-{last}"] = None if growth is None else _worst(growth)
    return SeedResult(
        seed=record.seed,
        completed=record.completed,
        first_to_rate=first_iteration(worst <= RATE_BOUND),
        best_rate=float(worst.min()) if worst.size else float("nan"),
        best_at=best_at + 1 if worst.size else 0,
        after_best=float(after.max() / worst[best_at]) if after.size else None,
        doubled_at=int(doubled[0]) + 2 if doubled.size else None,
        identified_at=record.identified_at,
        predicted_first=_worst(predicted[known[0]]) if known else None,
        predicted_last=_worst(predicted[known[-1]]) if known else None,
        stopped_at=stopped[0] if stopped else None,
        measured=measured,
    )


def first_iteration(reached: NDArray[np.bool_]) -> int | None:
    """First iteration (1-based) where ``reached`` is true, or None."""
    hits = np.flatnonzero(reached)
    return int(hits[0]) + 1 if hits.size else None


def median_iteration(values: Sequence[int | None]) -> float | None:
    """Median of per-seed first iterations; a seed that never reached counts as infinitely late.

    Returns None when the median is not reached (half the seeds or more never reached).
    """
    if not values:
        return None
    median = float(np.median([np.inf if v is None else v for v in values]))
    return median if np.isfinite(median) else None


@dataclass(frozen=True)
class LawSummary:
    """One variant on one trajectory, over its seeds.

    Attributes
    ----------
    seeds : list of int
    completed : int, fewest completed iterations over the seeds.
    median_rate : ndarray, shape (K, 7), median over seeds of the eq. (46) rate.
    median_abs_rad : ndarray, shape (K, 7), rad, median over seeds of the max |error|.
    to_rate : list of (int or None), per seed: first iteration with every rate <= RATE_BOUND.
    to_abs : list of (int or None), per seed: first iteration with every max |e| < ABS_BOUND_DEG.
    median_to_rate, median_to_abs : int or None, medians of those (None: not reached by half).
    median_rate_from_1 : ndarray, shape (K, 7), as ``median_rate`` over t >= 1 only.
    to_rate_from_1 : list of (int or None), as ``to_rate`` over t >= 1 only.
    median_to_rate_from_1 : float or None, their median.
    shifts : list of int, per seed.
    saturated : list of int, per seed: samples the guard changed, over all iterations.
    aborted : list of str, per seed ("" when the run completed).
    growth : dict, "first-last" of :data:`GROWTH_WINDOWS` -> ndarray (7,) or None, the median over
        seeds of :func:`run_growth` (None when a seed did not reach the window's end).
    floor_rate, floor_abs_rad : ndarray (7,) or None, median over seeds and replays of the
        fixed-input floor (:func:`replay_floor`), when this variant was replayed.
    per_seed : list of SeedResult, the comparison's figures of every seed.
    median_worst_rate : ndarray, shape (K,), median over seeds of the worst joint's rate over
        the samples from :func:`comparison_first_sample` on.
    """

    seeds: list[int]
    completed: int
    median_rate: FloatArray
    median_abs_rad: FloatArray
    to_rate: list[int | None]
    to_abs: list[int | None]
    median_to_rate: float | None
    median_to_abs: float | None
    median_rate_from_1: FloatArray
    to_rate_from_1: list[int | None]
    median_to_rate_from_1: float | None
    shifts: list[int]
    saturated: list[int]
    aborted: list[str]
    floor_rate: FloatArray | None
    floor_abs_rad: FloatArray | None
    growth: dict[str, FloatArray | None]
    per_seed: list[SeedResult]
    median_worst_rate: FloatArray


def summarise(records: Sequence[RunRecord], rate_floor: float, margin: float = 0.05) -> LawSummary:
    """Summarise the runs of one variant on one trajectory (one record per seed); ``margin`` is
    the daemon's ``safety.predicted_growth_margin`` (:func:`seed_result`)."""
    ordered = sorted(records, key=lambda r: r.seed)
    metrics = [run_metrics(r, rate_floor) for r in ordered]
    completed = min(r.completed for r in ordered)
    rates = np.stack([m.max_error_rate[:completed] for m in metrics])
    errors = np.stack([m.max_abs_error_rad[:completed] for m in metrics])
    abs_bound = np.deg2rad(ABS_BOUND_DEG)
    to_rate = [first_iteration(np.all(m.max_error_rate <= RATE_BOUND, axis=1)) for m in metrics]
    to_abs = [first_iteration(np.all(m.max_abs_error_rad < abs_bound, axis=1)) for m in metrics]
    from_1 = [run_metrics(r, rate_floor, first_sample=1).max_error_rate for r in ordered]
    to_rate_from_1 = [first_iteration(np.all(m <= RATE_BOUND, axis=1)) for m in from_1]
    floors = [f for f in (replay_floor(r, rate_floor) for r in ordered) if f is not None]
    return LawSummary(
        seeds=[r.seed for r in ordered],
        completed=completed,
        median_rate=np.median(rates, axis=0),
        median_abs_rad=np.median(errors, axis=0),
        to_rate=to_rate,
        to_abs=to_abs,
        median_to_rate=median_iteration(to_rate),
        median_to_abs=median_iteration(to_abs),
        median_rate_from_1=np.median(np.stack([m[:completed] for m in from_1]), axis=0),
        to_rate_from_1=to_rate_from_1,
        median_to_rate_from_1=median_iteration(to_rate_from_1),
        shifts=[r.shift for r in ordered],
        saturated=[int(r.saturated.sum()) for r in ordered],
        aborted=[r.aborted for r in ordered],
        floor_rate=np.median(np.concatenate([f.max_error_rate for f in floors]), axis=0)
        if floors
        else None,
        floor_abs_rad=np.median(np.concatenate([f.max_abs_error_rad for f in floors]), axis=0)
        if floors
        else None,
        growth={
            f"{first}-{last}": _median_growth(ordered, (first, last))
            for first, last in GROWTH_WINDOWS
        },
        per_seed=[seed_result(r, rate_floor, margin) for r in ordered],
        median_worst_rate=np.median(
            np.stack(
                [
                    run_metrics(r, rate_floor, comparison_first_sample(r.trajectory))
                    .max_error_rate[:completed]
                    .max(axis=1)
                    for r in ordered
                ]
            ),
            axis=0,
        ),
    )


def _median_growth(records: Sequence[RunRecord], window: tuple[int, int]) -> FloatArray | None:
    growths = [run_growth(r, window) for r in records]
    if any(g is None for g in growths):
        return None
    median: FloatArray = np.median(np.stack([g for g in growths if g is not None]), axis=0)
    return median


Summaries = dict[str, dict[str, LawSummary]]
"""trajectory -> variant -> summary."""


def worst_floors(summaries: Summaries) -> dict[str, tuple[float, float]]:
    """Per trajectory, the worst joint's fixed-input floor: (rate, max |e| in deg)."""
    floors = {}
    for trajectory, by_variant in summaries.items():
        for s in by_variant.values():
            if s.floor_rate is not None and s.floor_abs_rad is not None:
                floors[trajectory] = (
                    float(s.floor_rate.max()),
                    float(np.rad2deg(s.floor_abs_rad.max())),
                )
    return floors
