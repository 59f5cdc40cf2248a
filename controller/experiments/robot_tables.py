"""The paper's robot experiments (Section IV-B and IV-C) on the simulator: Tables I and II, Figs.

Usage::

    python -m controller.experiments.robot_tables [--seeds N] [--iterations K] [--quick]
        [--variants NAME ...] [--trajectories NAME ...] [--workers W] [--replay R]
        [--samples T] [--out DIR] [--work-dir DIR] [--reuse] [--render-only] [--no-figures]

Every run goes through the real stack (:mod:`controller.experiments.robot_runs`): a lockstep
simulator subprocess with the dynamic arm and the ``stroke-mild`` patient, KST over TCP, the
engine with its guard, the law. Runs are spread over ``--workers`` processes, each run with its
own simulator. The records (inputs and outputs of every iteration) go to ``--work-dir``; the
tables (Markdown and JSON) and the figures (PNG) to ``--out``.

Variants (:data:`DEFAULT_VARIANTS` of :data:`VARIANTS`): UCHAILC with the paper's robot
parameters and u_1; MFAILC with Hou-style step sizes (the paper gives none) and with UCHAILC's
step sizes (the fair comparison); both with this project's improvements (u_1 = the desired
trajectory and the learning shift identified from the first iteration's data); and improved
UCHAILC without its uncertainty compensation. The other variants are ablations. The converged
input of :data:`REPLAY_VARIANT` is replayed without learning to measure the fixed-input floor.

Metrics, per iteration and joint (:func:`controller.metrics.iteration_metrics`, the daemon's):
the max tracking error rate of eq. (46) with the denominator floored at ``rate_floor_rad`` of the
configuration (0.05 rad), and the max absolute error, over all samples and over t >= 1 (without
the start posture, which no input changes). Tables give medians over seeds; "iterations to" is,
per seed, the first iteration at which every joint meets the bound, and its median. The results
and their reading are in ``docs/results.md``.
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import re
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.config import load_config
from controller.experiments.robot_runs import SIM_CONFIG, RunRecord, RunSpec, Variant, run
from controller.metrics import iteration_metrics

__all__ = [
    "DEFAULT_VARIANTS",
    "DOCUMENT_FORMAT",
    "TABLE_ITERATIONS",
    "VARIANTS",
    "LawSummary",
    "document",
    "first_iteration",
    "main",
    "markdown",
    "median_iteration",
    "replay_floor",
    "run_metrics",
    "summarise",
    "to_json",
]

FloatArray = NDArray[np.float64]

DOCUMENT_FORMAT = "robot-tables/1"
JSON_DIGITS = 6
"""Significant digits of the floats in the JSON document."""
TABLE_ITERATIONS = (5, 10, 20, 30, 40)
"""Iterations shown in the paper's Tables I and II."""
RATE_BOUND = 0.01
"""Every joint's eq. (46) rate at or under this counts as reached."""
ABS_BOUND_DEG = 0.5
"""Every joint's max |error| under this [deg] counts as reached."""
TRAJECTORIES = ("circle", "drinking")
PATIENT = "stroke-mild"
REPO = Path(__file__).resolve().parents[2]


_UCHAILC_PAPER: dict[str, Any] = {
    "beta1": 0.9,
    "beta2": 0.6,
    "beta3": 0.6,
    "beta4": 0.9,
    "delta1": 0.01,
    "delta2": 0.02,
    "delta3": 0.02,
    "delta4": 0.01,
    "alpha": [0.5, 0.3, 0.2],
    "mu": [0.5, 0.3, 0.2],
    "phi1": 1.0,
    "psi1": 0.75,
}
_MFAILC_HOU: dict[str, Any] = {"eta": 1.0, "mu": 1.0, "rho": 0.6, "lam": 0.01, "phi1": 1.0}
_MFAILC_MATCHED: dict[str, Any] = {"eta": 0.6, "mu": 0.02, "rho": 0.9, "lam": 0.01, "phi1": 1.0}

_IMPROVED = "u_1 = y_d, identified shift"

VARIANTS: dict[str, Variant] = {
    variant.name: variant
    for variant in (
        Variant(
            "uchailc",
            "uchailc",
            {**_UCHAILC_PAPER, "shift": 0},
            "posture",
            False,
            "UCHAILC, the paper's parameters and u_1",
        ),
        Variant(
            "mfailc",
            "mfailc",
            {**_MFAILC_HOU, "shift": 0},
            "posture",
            False,
            "MFAILC, Hou-style steps (eta 1, mu 1, rho 0.6, lambda 0.01), the paper's u_1",
        ),
        Variant(
            "mfailc_matched",
            "mfailc",
            {**_MFAILC_MATCHED, "shift": 0},
            "posture",
            False,
            "MFAILC at UCHAILC's steps (eta 0.6, mu 0.02, rho 0.9, lambda 0.01), the paper's u_1",
        ),
        Variant(
            "uchailc_improved",
            "uchailc",
            dict(_UCHAILC_PAPER),
            "desired",
            True,
            f"UCHAILC, the paper's parameters, {_IMPROVED}",
        ),
        Variant(
            "mfailc_matched_improved",
            "mfailc",
            dict(_MFAILC_MATCHED),
            "desired",
            True,
            f"MFAILC at UCHAILC's steps, {_IMPROVED}",
        ),
        Variant(
            "uchailc_improved_no_compensation",
            "uchailc",
            {**_UCHAILC_PAPER, "compensation": False},
            "desired",
            True,
            f"UCHAILC without (12), (16), (18), (19), {_IMPROVED}",
        ),
        Variant(
            "uchailc_no_compensation",
            "uchailc",
            {**_UCHAILC_PAPER, "compensation": False, "shift": 0},
            "posture",
            False,
            "UCHAILC without (12), (16), (18), (19), the paper's u_1",
        ),
        Variant(
            "uchailc_first_order",
            "uchailc",
            {**_UCHAILC_PAPER, "alpha": [1.0], "mu": [1.0], "shift": 0},
            "posture",
            False,
            "UCHAILC without the high-order terms (alpha = mu = 1), the paper's u_1",
        ),
        Variant(
            "uchailc_improved_filtered",
            "uchailc",
            {**_UCHAILC_PAPER, "filter_cutoff": 0.2},
            "desired",
            True,
            f"UCHAILC, update filter at 0.2 Nyquist, {_IMPROVED}",
        ),
        Variant(
            "uchailc_improved_small_d",
            "uchailc",
            {**_UCHAILC_PAPER, "d_bar": 0.002},
            "desired",
            True,
            f"UCHAILC, reset (19) at 2 d_bar = 4 mrad, {_IMPROVED}",
        ),
    )
}
"""Every law variant by name: the comparison (:data:`DEFAULT_VARIANTS`) and ablations."""
DEFAULT_VARIANTS = (
    "uchailc",
    "mfailc",
    "mfailc_matched",
    "uchailc_improved",
    "mfailc_matched_improved",
    "uchailc_improved_no_compensation",
)
"""The variants a run without ``--variants`` compares."""
REPLAY_VARIANT = "mfailc_matched_improved"
"""The variant whose final input is replayed to measure the fixed-input floor."""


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
    delays : list of (dict or None), per seed: identified delay, confidence and scores.
    saturated : list of int, per seed: samples the guard changed, over all iterations.
    aborted : list of str, per seed ("" when the run completed).
    floor_rate, floor_abs_rad : ndarray (7,) or None, median over seeds and replays of the
        fixed-input floor (:func:`replay_floor`), when this variant was replayed.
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
    delays: list[dict[str, Any] | None]
    saturated: list[int]
    aborted: list[str]
    floor_rate: FloatArray | None
    floor_abs_rad: FloatArray | None


def summarise(records: Sequence[RunRecord], rate_floor: float) -> LawSummary:
    """Summarise the runs of one variant on one trajectory (one record per seed)."""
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
        delays=[
            None
            if r.delay is None
            else {
                "delay": r.delay,
                "confidence": r.delay_confidence,
                "scores": r.delay_scores.tolist(),
            }
            for r in ordered
        ],
        saturated=[int(r.saturated.sum()) for r in ordered],
        aborted=[r.aborted for r in ordered],
        floor_rate=np.median(np.concatenate([f.max_error_rate for f in floors]), axis=0)
        if floors
        else None,
        floor_abs_rad=np.median(np.concatenate([f.max_abs_error_rad for f in floors]), axis=0)
        if floors
        else None,
    )


Summaries = dict[str, dict[str, LawSummary]]
"""trajectory -> variant -> summary."""


def _table_iterations(summaries: Summaries) -> list[int]:
    completed = min(s.completed for by_variant in summaries.values() for s in by_variant.values())
    shown = [k for k in TABLE_ITERATIONS if k <= completed]
    return shown if shown else [completed]


def _reach(values: Sequence[int | None], median: float | None) -> str:
    def cell(v: float | None) -> str:
        return "-" if v is None else f"{v:g}"

    return f"{cell(median)} ({', '.join(cell(v) for v in values)})"


def markdown(
    summaries: Summaries, variants: Mapping[str, Variant], seeds: Sequence[int], rate_floor: float
) -> str:
    """The tables as Markdown: one paper-style rate table per variant, then the summary."""
    shown = _table_iterations(summaries)
    names = [v for v in variants if any(v in by_variant for by_variant in summaries.values())]
    lines = [
        f"Median over seeds {', '.join(map(str, seeds))} (patient {PATIENT}); rate = eq. (46) "
        f"with |y_d| floored at {rate_floor:g} rad.",
        "",
    ]
    for name in names:
        lines += [f"#### {name}: max tracking error rate ({variants[name].label})", ""]
        header = ["trajectory", "joint", *[f"k = {k}" for k in shown]]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for trajectory, by_variant in summaries.items():
            if name not in by_variant:
                continue
            rate = by_variant[name].median_rate
            for joint in range(rate.shape[1]):
                cells = [f"{rate[k - 1, joint]:.4f}" for k in shown]
                lines.append(f"| {trajectory} | j{joint + 1} | " + " | ".join(cells) + " |")
        lines.append("")
    last = shown[-1]
    lines += [
        "#### Iterations to reach, and the last iteration",
        "",
        f"Per seed, the first iteration at which every joint has r <= {RATE_BOUND:g}, and "
        f"every joint max |e| < {ABS_BOUND_DEG:g} deg: median (per seed), '-' = not reached. "
        f"Worst joint at k = {last}, median over seeds. 't >= 1': without y(0), the start "
        "posture, which no input can change.",
        "",
        f"| trajectory | variant | to r <= {RATE_BOUND:g} | to max abs e < {ABS_BOUND_DEG:g} deg "
        f"| to r <= {RATE_BOUND:g}, t >= 1 | worst r, k = {last} | worst r, k = {last}, t >= 1 "
        f"| worst max abs e, k = {last} [deg] | shift |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for trajectory, by_variant in summaries.items():
        for name in names:
            if name not in by_variant:
                continue
            s = by_variant[name]
            worst_rate = float(s.median_rate[last - 1].max())
            worst_rate_from_1 = float(s.median_rate_from_1[last - 1].max())
            worst_abs = float(np.rad2deg(s.median_abs_rad[last - 1].max()))
            shifts = ", ".join(sorted({str(v) for v in s.shifts}))
            lines.append(
                f"| {trajectory} | {name} | {_reach(s.to_rate, s.median_to_rate)} | "
                f"{_reach(s.to_abs, s.median_to_abs)} | "
                f"{_reach(s.to_rate_from_1, s.median_to_rate_from_1)} | {worst_rate:.4f} | "
                f"{worst_rate_from_1:.4f} | {worst_abs:.3f} | {shifts} |"
            )
    floors = [
        (trajectory, name, s.floor_rate, s.floor_abs_rad)
        for trajectory, by_variant in summaries.items()
        for name, s in by_variant.items()
        if s.floor_rate is not None and s.floor_abs_rad is not None
    ]
    if floors:
        lines += [
            "",
            "#### The fixed-input floor (replays without learning)",
            "",
            "Per joint, median over seeds and replays: what an input whose mean response is "
            "exactly y_d would leave, given the patient's fresh session in every iteration.",
            "",
            "| trajectory | replayed | metric | "
            + " | ".join(f"j{j + 1}" for j in range(7))
            + " |",
            "|---|---|---|" + "---|" * 7,
        ]
        for trajectory, name, floor_rate, floor_abs in floors:
            rates = " | ".join(f"{v:.4f}" for v in floor_rate)
            degs = " | ".join(f"{v:.4f}" for v in np.rad2deg(floor_abs))
            lines.append(f"| {trajectory} | {name} | r | {rates} |")
            lines.append(f"| {trajectory} | {name} | max abs e [deg] | {degs} |")
    return "\n".join(lines) + "\n"


def document(
    records: Sequence[RunRecord],
    summaries: Summaries,
    variants: Mapping[str, Variant],
    settings: Mapping[str, Any],
    rate_floor: float,
) -> dict[str, Any]:
    """The JSON document: settings, variants, every run's per-iteration metrics, the tables."""

    def floats(array: FloatArray | None) -> Any:
        return None if array is None else np.asarray(array).tolist()

    runs = []
    for record in sorted(records, key=lambda r: (r.trajectory, r.variant, r.seed)):
        metrics = run_metrics(record, rate_floor)
        runs.append(
            {
                "trajectory": record.trajectory,
                "variant": record.variant,
                "seed": record.seed,
                "completed": record.completed,
                "aborted": record.aborted,
                "shift": record.shift,
                "delay": None if record.delay is None else record.delay,
                "delay_confidence": None if record.delay is None else record.delay_confidence,
                "saturated_samples": record.saturated.tolist(),
                "wall_time_s": record.wall_time_s,
                "max_error_rate": metrics.max_error_rate.tolist(),
                "max_abs_error_rad": metrics.max_abs_error_rad.tolist(),
            }
        )
    shown = _table_iterations(summaries)
    tables: dict[str, Any] = {}
    for trajectory, by_variant in summaries.items():
        tables[trajectory] = {}
        for name, s in by_variant.items():
            tables[trajectory][name] = {
                "seeds": s.seeds,
                "completed": s.completed,
                "max_error_rate_median": {str(k): floats(s.median_rate[k - 1]) for k in shown},
                "max_abs_error_rad_median": {
                    str(k): floats(s.median_abs_rad[k - 1]) for k in shown
                },
                "median_rate_per_iteration": floats(s.median_rate),
                "median_abs_error_rad_per_iteration": floats(s.median_abs_rad),
                "iterations_to_rate": {"per_seed": s.to_rate, "median": s.median_to_rate},
                "iterations_to_abs": {"per_seed": s.to_abs, "median": s.median_to_abs},
                "median_rate_from_t1_per_iteration": floats(s.median_rate_from_1),
                "iterations_to_rate_from_t1": {
                    "per_seed": s.to_rate_from_1,
                    "median": s.median_to_rate_from_1,
                },
                "shifts": s.shifts,
                "delays": s.delays,
                "saturated_samples": s.saturated,
                "aborted": s.aborted,
                "floor_rate": floats(s.floor_rate),
                "floor_abs_rad": floats(s.floor_abs_rad),
            }
    return {
        "format": DOCUMENT_FORMAT,
        "settings": dict(settings),
        "thresholds": {"max_error_rate": RATE_BOUND, "max_abs_error_deg": ABS_BOUND_DEG},
        "table_iterations": shown,
        "variants": {name: variant.to_dict() for name, variant in variants.items()},
        "runs": runs,
        "tables": tables,
    }


def _significant(value: Any) -> Any:
    if isinstance(value, float):
        return float(f"{value:.{JSON_DIGITS}g}")
    if isinstance(value, list):
        return [_significant(item) for item in value]
    if isinstance(value, dict):
        return {key: _significant(item) for key, item in value.items()}
    return value


_ATOM = r"(?:-?[0-9][-0-9.e+]*|null|true|false)"
_FLAT_LIST = re.compile(rf"\[\s*({_ATOM}(?:,\s*{_ATOM})*)\s*\]")


def to_json(doc: Mapping[str, Any]) -> str:
    """The document as JSON text, floats to :data:`JSON_DIGITS` significant digits.

    Lists of plain values are written on one line each, so that the file stays small and
    readable (a (K, 7) array becomes K lines).
    """
    text = json.dumps(_significant(dict(doc)), indent=1)

    def one_line(match: re.Match[str]) -> str:
        return "[" + ", ".join(part.strip() for part in match.group(1).split(",")) + "]"

    return _FLAT_LIST.sub(one_line, text) + "\n"


def _floors(summaries: Summaries) -> dict[str, tuple[float, float]]:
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


def _run_file_name(specs: Sequence[RunSpec]) -> str:
    """Name of the file, in the work folder, that says how a set of runs was recorded.

    The command, commit, end and wall time of the run that recorded exactly these specs; keyed by
    the specs, so that experiments sharing a work folder (``--reuse``) keep their own.
    """
    key = "\n".join(
        sorted(f"{s.path.name} {s.iterations} {s.replay_iterations} {s.samples}" for s in specs)
    )
    return f"run-{hashlib.sha256(key.encode()).hexdigest()[:12]}.json"


def _git_commit() -> str:
    try:
        result = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        )
    except (OSError, subprocess.CalledProcessError):
        return ""
    return result.stdout.strip()


def _specs(args: argparse.Namespace, variants: Mapping[str, Variant]) -> list[RunSpec]:
    specs = [
        RunSpec(
            variant=variant,
            trajectory=trajectory,
            seed=seed,
            iterations=args.iterations,
            out_dir=args.work_dir,
            patient=PATIENT,
            samples=args.samples,
            replay_iterations=args.replay if variant.name == REPLAY_VARIANT else 0,
            config_path=args.config,
        )
        for trajectory in args.trajectories
        for variant in variants.values()
        for seed in range(args.seeds)
    ]
    # the longer trajectory first, so the two workers finish together
    return sorted(specs, key=lambda s: s.trajectory != "circle")


def _recorded(spec: RunSpec) -> bool:
    """Whether the work folder already holds this run's record, made with the same settings."""
    if not spec.path.is_file():
        return False
    try:
        record = RunRecord.load(spec.path)
    except (OSError, ValueError):
        return False
    return (
        record.iterations_planned == spec.iterations
        and record.replay_y.shape[0] == spec.replay_iterations
        and (spec.samples is None or record.y_d.shape[0] == spec.samples)
    )


def _run_all(specs: Sequence[RunSpec], workers: int, reuse: bool) -> None:
    started = time.monotonic()
    kept = [spec for spec in specs if reuse and _recorded(spec)]
    if kept:
        print(f"{len(kept)} runs already recorded in the work folder, kept", flush=True)
    specs = [spec for spec in specs if spec not in kept]
    print(f"{len(specs)} runs on {workers} worker(s)", flush=True)
    done = 0
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(run, spec): spec for spec in specs}
        for future in as_completed(futures):
            spec = futures[future]
            record = future.result()
            done += 1
            elapsed = time.monotonic() - started
            eta = elapsed / done * (len(specs) - done)
            last = iteration_metrics(record.y[-1], record.y_d) if record.completed else None
            worst = (
                f"k={record.completed}: worst r {last.max_error_rate.max():.4f}, "
                f"worst max|e| {np.rad2deg(last.max_abs_error_rad.max()):.3f} deg"
                if last is not None
                else "no iteration"
            )
            note = f", ABORTED {record.aborted}" if record.aborted else ""
            shift = f", shift {record.shift}" + (
                f" (identified, confidence {record.delay_confidence:.2f})"
                if record.delay is not None
                else ""
            )
            print(
                f"[{done}/{len(specs)}] {spec.trajectory} {spec.variant.name} seed {spec.seed}: "
                f"{worst}{shift}{note}; {record.wall_time_s:.0f} s "
                f"(elapsed {elapsed / 60:.1f} min, about {eta / 60:.1f} min left)",
                flush=True,
            )


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """Parse the command line."""
    parser = argparse.ArgumentParser(
        prog="python -m controller.experiments.robot_tables",
        description="The paper's Tables I and II and Figs. 3, 6-10 on the simulator.",
    )
    parser.add_argument("--seeds", type=int, default=7, help="patient seeds 0..N-1 (default 7)")
    parser.add_argument("--iterations", type=int, default=40, help="iterations (default 40)")
    parser.add_argument(
        "--quick", action="store_true", help="a short run: 1 seed, 10 iterations, 2 replays"
    )
    parser.add_argument(
        "--variants", nargs="+", choices=list(VARIANTS), default=list(DEFAULT_VARIANTS)
    )
    parser.add_argument(
        "--trajectories", nargs="+", choices=TRAJECTORIES, default=list(TRAJECTORIES)
    )
    parser.add_argument("--workers", type=int, default=2, help="parallel runs (default 2)")
    parser.add_argument(
        "--replay",
        type=int,
        default=5,
        help=f"replays of {REPLAY_VARIANT}'s last input without learning (default 5)",
    )
    parser.add_argument(
        "--samples", type=int, help="use only the first T samples of each trajectory"
    )
    parser.add_argument("--config", type=Path, default=SIM_CONFIG, help="daemon configuration")
    parser.add_argument(
        "--out",
        type=Path,
        help="tables and figures (default docs/results; --quick: out/robot_tables_quick)",
    )
    parser.add_argument(
        "--work-dir",
        type=Path,
        help="run records (default runs/robot_tables; --quick: runs/robot_tables_quick)",
    )
    parser.add_argument(
        "--render-only",
        action="store_true",
        help="do not run: write tables and figures from the records in --work-dir",
    )
    parser.add_argument(
        "--reuse",
        action="store_true",
        help="keep the records already in --work-dir that have the same settings",
    )
    parser.add_argument("--no-figures", action="store_true", help="tables only")
    args = parser.parse_args(argv)
    if args.quick:
        args.seeds, args.iterations, args.replay = 1, 10, 2
    # a quick run must not overwrite the full run's records and results
    if args.out is None:
        args.out = REPO / "out" / "robot_tables_quick" if args.quick else REPO / "docs" / "results"
    if args.work_dir is None:
        args.work_dir = REPO / "runs" / ("robot_tables_quick" if args.quick else "robot_tables")
    if args.seeds < 1 or args.iterations < 1 or args.workers < 1 or args.replay < 0:
        parser.error("--seeds, --iterations and --workers must be positive, --replay >= 0")
    if args.samples is not None and args.samples < 30:
        parser.error("--samples must be at least 30")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Run the experiment (or only render it) and write the tables and figures."""
    args = parse_args(argv)
    command = "python -m controller.experiments.robot_tables " + " ".join(
        sys.argv[1:] if argv is None else argv
    )
    rate_floor = load_config(args.config).safety.rate_floor_rad
    variants = {name: VARIANTS[name] for name in args.variants}
    specs = _specs(args, variants)
    now = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    run_file = args.work_dir / _run_file_name(specs)
    if args.render_only:
        run_info = json.loads(run_file.read_text()) if run_file.is_file() else {}
    else:
        started = time.monotonic()
        _run_all(specs, args.workers, args.reuse)
        run_info = {
            "command": command.strip(),
            "git_commit": _git_commit(),
            "finished": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "run_time_s": round(time.monotonic() - started, 1),
        }
        run_file.write_text(json.dumps(run_info, indent=1) + "\n")
    run_time = run_info.get("run_time_s")
    records = [RunRecord.load(spec.path) for spec in specs]
    summaries: Summaries = {}
    for trajectory in args.trajectories:
        summaries[trajectory] = {
            name: summarise(
                [r for r in records if r.trajectory == trajectory and r.variant == name],
                rate_floor,
            )
            for name in variants
        }
    seeds = list(range(args.seeds))
    settings = {
        "command": run_info.get("command"),
        "git_commit": run_info.get("git_commit"),
        "finished": run_info.get("finished"),
        "rendered_by": command.strip(),
        "rendered": now,
        "seeds": seeds,
        "iterations": args.iterations,
        "replay_iterations": args.replay,
        "replay_variant": REPLAY_VARIANT,
        "samples": args.samples,
        "patient": PATIENT,
        "simulator": "--clock lockstep --arm dynamic",
        "rate_floor_rad": rate_floor,
        "run_time_s": run_time,
        "run_cpu_s": round(sum(r.wall_time_s for r in records), 1),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "tables.md").write_text(markdown(summaries, variants, seeds, rate_floor))
    doc = document(records, summaries, variants, settings, rate_floor)
    (args.out / "tables.json").write_text(to_json(doc))
    print((args.out / "tables.md").read_text())
    if not args.no_figures:
        from controller.experiments.figures import draw_all

        for path in draw_all(records, args.out, rate_floor, _floors(summaries)):
            print(f"wrote {path}")
    print(f"wrote {args.out / 'tables.md'} and {args.out / 'tables.json'}")
    if not args.render_only and run_time is not None:
        print(f"run time {run_time / 60:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
