"""NOILC on the simulator through the real stack: iterations to r <= 0.01 per seed, and its growth.

Usage::

    .venv/bin/python bench/bench_noilc_sim.py [--tasks circle drinking] [--seeds 7]
        [--first-seed 0] [--iterations 10] [--replay R] [--set KEY=VALUE ...]
        [--work-dir DIR] [--config FILE] [--realism LEVEL] [--reuse]

Each run is :func:`experiments.robot_runs.run` of the law ``noilc`` with its default parameters
and u_1 = y_d (a lockstep simulator subprocess with the dynamic arm and the ``stroke-mild``
patient, KST over TCP, the engine with its guard). Runs are sequential: under load, two lockstep
runs side by side made the servo replies of one late enough to abort it (``--config`` takes a
copy of ``sim.yaml`` with a longer ``control.reply_timeout_periods`` for a loaded machine).

Printed per task and seed: the worst joint's max tracking error rate r of eq. (46) over t >= 1
(``controller.metrics``, floor 0.05 rad) per iteration and the first iteration at which every
joint has r <= 0.01; then the median over seeds. Growth, per seed: the daemon's predicted growth
as the run recorded it after each update (``RunRecord.predicted_growth``, worst joint; the
session's identification of iteration 1 and :func:`controller.laws.noilc.predicted_growth`), and
the measured growth: exp of the slope of log RMS error per joint over iterations 3..K, and over
iterations 8..K (the later growth, with at least 12 iterations), with the RMS second difference
of each joint's input (mrad) at k = 5, 10, 15 and K (high-band content growing in the input).

The floor (``--replay R``): after the learning iterations the last input is replayed R times
without learning. What of the replays' error is fresh in every iteration, their spread about their
own mean (scaled by sqrt(R / (R - 1))), is what no fixed input and so no learning can remove;
printed per joint as its eq. (46) rate r, the median over the replays, and over seeds.
``--set KEY=VALUE`` runs the law with a parameter changed (values as in YAML: ``--set r=0.02``).
``--realism LEVEL`` starts the simulator at that realism (``kst-fake-robot --realism``: ``ideal``
or ``lab``, the simulator's default); the records of each level belong in their own work dir.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import numpy as np
import yaml

from controller.laws.factory import law_from_config
from controller.laws.noilc import Noilc
from controller.laws.predictor import measured_growth
from controller.metrics import iteration_metrics
from controller.resources import SIM_CONFIG
from experiments.robot_runs import RunRecord, RunSpec, run
from experiments.variants import Variant

RATE_BOUND = 0.01


def variant(settings: list[str]) -> Variant:
    """The law ``noilc`` with u_1 = y_d and the parameters ``KEY=VALUE`` changed."""
    params = {}
    for setting in settings:
        key, _, value = setting.partition("=")
        params[key] = yaml.safe_load(value)
    label = "NOILC, u_1 = y_d, " + (", ".join(settings) or "default parameters")
    return Variant("noilc", "noilc", params, "desired", label)


def floor_rates(record: RunRecord) -> np.ndarray:
    """Per joint, the median over the replays of the eq. (46) rate of their fresh part, (7,)."""
    replays = record.replay_y
    fresh = (replays - replays.mean(axis=0)) * np.sqrt(len(replays) / (len(replays) - 1))
    rates = [
        iteration_metrics(y_d_plus[1:], record.y_d[1:]).max_error_rate
        for y_d_plus in record.y_d + fresh
    ]
    return np.median(np.array(rates), axis=0)


def worst_rates(record: RunRecord) -> list[float]:
    """Worst joint's eq. (46) rate over t >= 1, per completed iteration."""
    return [float(iteration_metrics(y[1:], record.y_d[1:]).max_error_rate.max()) for y in record.y]


def measured_growths(record: RunRecord, first: int = 3) -> np.ndarray:
    """Measured growth per joint: exp of the slope of log RMS error (t >= 1) over k = first..K."""
    rms = np.sqrt(np.mean((record.y_d - record.y)[:, 1:] ** 2, axis=1))
    return measured_growth(rms, first - 1, rms.shape[0] - 1)


LATE_GROWTH_FROM = 8
"""First iteration of the later growth (printed with at least 12 iterations)."""


def input_roughness(record: RunRecord) -> str:
    """RMS second difference of each joint's input (mrad) at k = 5, 10, 15 and K, as text."""
    rough = np.sqrt(np.mean(np.diff(record.u, 2, axis=1) ** 2, axis=1)) * 1e3  # (K, n)
    picks = sorted({k for k in (5, 10, 15, rough.shape[0]) if k <= rough.shape[0]})
    return "; ".join(f"k = {k}: " + " ".join(f"{v:.2f}" for v in rough[k - 1]) for k in picks)


def predicted(record: RunRecord) -> str:
    """The daemon's prediction as the run recorded it: worst joint after each update."""
    known = [
        (k + 1, float(np.nanmax(g)), int(np.nanargmax(g)) + 1)
        for k, g in enumerate(record.predicted_growth)
        if np.isfinite(g).any()
    ]
    if not known:
        return "none"
    top = max(known, key=lambda item: item[1])
    return f"max {top[1]:.3f} (A{top[2]}, after k = {top[0]}); per k " + " ".join(
        f"{g:.3f}" for _, g, _ in known
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["circle", "drinking"])
    parser.add_argument("--seeds", type=int, default=7)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--replay", type=int, default=0, help="replays of the last input (floor)")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    parser.add_argument("--work-dir", type=Path, default=Path("runs/bench-noilc"))
    parser.add_argument("--config", type=Path, default=SIM_CONFIG)
    parser.add_argument(
        "--realism", default=None, help="kst-fake-robot --realism (default: its own)"
    )
    parser.add_argument("--reuse", action="store_true", help="read records already written")
    args = parser.parse_args()
    chosen = variant(args.set)
    assert isinstance(law_from_config("noilc", dict(chosen.params), n_joints=7), Noilc)
    if args.replay == 1:
        parser.error("--replay: the floor needs at least 2 replays")
    for task in args.tasks:
        reached: list[float] = []
        per_k: list[list[float]] = []
        floors: list[np.ndarray] = []
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            spec = RunSpec(
                chosen,
                task,
                seed,
                args.iterations,
                args.work_dir,
                replay_iterations=args.replay,
                config_path=args.config,
                simulator_args=() if args.realism is None else ("--realism", args.realism),
            )
            record = RunRecord.load(spec.path) if args.reuse and spec.path.exists() else run(spec)
            rates = worst_rates(record)
            first = next((k + 1 for k, r in enumerate(rates) if r <= RATE_BOUND), None)
            reached.append(float("inf") if first is None else first)
            per_k.append(rates)
            measured = measured_growths(record) if record.completed >= 4 else []
            print(
                f"{task} seed {seed}: r <= {RATE_BOUND} at k = {first or '-'}; worst r per k "
                + " ".join(f"{r:.4f}" for r in rates)
                + (f"; aborted: {record.aborted}" if record.aborted else "")
            )
            print(f"  the daemon's predicted growth: {predicted(record)}")
            print(
                f"  measured growth k = 3..{record.completed} per joint: "
                + " ".join(f"{g:.2f}" for g in measured)
            )
            if record.completed >= LATE_GROWTH_FROM + 4:
                late = measured_growths(record, LATE_GROWTH_FROM)
                print(
                    f"  measured growth k = {LATE_GROWTH_FROM}..{record.completed} per joint: "
                    + " ".join(f"{g:.3f}" for g in late)
                )
                print(f"  input RMS second difference per joint (mrad): {input_roughness(record)}")
            if len(record.replay_y) >= 2:
                floors.append(floor_rates(record))
                print("  floor r per joint: " + " ".join(f"{f:.4f}" for f in floors[-1]))
        depth = min(len(r) for r in per_k)
        medians = [statistics.median(r[k] for r in per_k) for k in range(depth)]
        print(
            f"{task}: median iteration to r <= {RATE_BOUND}: {statistics.median(reached)} "
            f"(per seed {[int(x) if x != float('inf') else '-' for x in reached]}); median worst "
            "r per k " + " ".join(f"{m:.4f}" for m in medians)
        )
        if floors:
            print(
                f"{task}: median floor r per joint "
                + " ".join(f"{f:.4f}" for f in np.median(np.array(floors), axis=0))
            )


if __name__ == "__main__":
    main()
