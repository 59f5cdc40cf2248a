"""Cost of telemetry to the control loop, and what the background thread sends per second.

Two measurements, both with the real :class:`controller.telemetry.Telemetry` writing a Rerun
recording (``save`` mode into a temporary folder unless ``--mode serve``):

1. The caller's cost of ``tick()`` in a 30 Hz loop of 7 joints, as the daemon calls it, with the
   background thread sending batches at its normal pace: median, p99 and max in microseconds.
2. The background throughput: ``--burst`` ticks queued at once (the thread held off), then the
   time to send them all (one batch) until ``close()`` returns: ticks per second.

Run: ``.venv/bin/python bench/bench_telemetry.py [--seconds 20] [--burst 30000]``
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from controller.log import configure_logging
from controller.telemetry import Telemetry, TelemetryConfig
from kstpy.models import load_model

PERIOD = 1 / 30


def _config(mode: str, folder: Path, **extra: float) -> TelemetryConfig:
    if mode == "serve":
        return TelemetryConfig(mode="serve", path=folder, **extra)  # type: ignore[arg-type]
    return TelemetryConfig(mode="save", path=folder, **extra)  # type: ignore[arg-type]


def tick_cost(mode: str, seconds: float, folder: Path) -> tuple[np.ndarray, int]:
    """Time each tick() of a 30 Hz loop; returns the costs in us and the drops."""
    model = load_model()
    telemetry = Telemetry(_config(mode, folder), model=model, recording_id="bench-loop")
    telemetry.start()
    rng = np.random.default_rng(1)
    home = np.asarray(model.homes["rehab"])
    n = int(seconds / PERIOD)
    costs = np.empty(n)
    deadline = time.monotonic()
    for step in range(n):
        k, i = divmod(step, 300)
        desired = home + 0.3 * np.sin(2 * np.pi * i / 300)
        measured = desired + rng.normal(0.0, 1e-3, 7)
        start = time.perf_counter_ns()
        telemetry.tick(k, i, desired, measured, step * PERIOD)
        costs[step] = (time.perf_counter_ns() - start) / 1e3
        if i == 299:
            telemetry.iteration(k, {"max_abs_error_rad": np.abs(desired - measured).tolist()})
        deadline += PERIOD
        time.sleep(max(0.0, deadline - time.monotonic()))
    telemetry.close()
    return costs, telemetry.drops


def throughput(mode: str, burst: int, folder: Path) -> tuple[float, float]:
    """Queue ``burst`` ticks with the thread held off, then time sending them all."""
    model = load_model()
    config = _config(mode, folder, queue_size=burst + 1, flush_period=10.0)
    telemetry = Telemetry(config, model=model, recording_id="bench-burst")
    telemetry.start()
    q = np.asarray(model.homes["rehab"])
    start = time.perf_counter()
    for step in range(burst):
        telemetry.tick(step // 300, step % 300, q, q, step * PERIOD)
    queued = time.perf_counter() - start
    start = time.perf_counter()
    telemetry.close()
    sent = time.perf_counter() - start
    return burst / queued, burst / sent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="length of the 30 Hz loop")
    parser.add_argument("--burst", type=int, default=30000, help="ticks sent in one batch")
    parser.add_argument("--mode", choices=("save", "serve"), default="save")
    args = parser.parse_args()
    configure_logging("warning")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        os.environ.setdefault("XDG_CONFIG_HOME", str(folder / "xdg-config"))
        costs, drops = tick_cost(args.mode, args.seconds, folder)
        queue_rate, send_rate = throughput(args.mode, args.burst, folder)
    print(f"telemetry bench, mode {args.mode}, 7 joints")
    print(
        f"tick() in a 30 Hz loop, {costs.size} calls: median {np.median(costs):.1f} us, "
        f"p99 {np.percentile(costs, 99):.1f} us, max {costs.max():.1f} us, drops {drops}"
    )
    print(
        f"burst of {args.burst} ticks: queued at {queue_rate:,.0f} ticks/s, "
        f"sent to Rerun at {send_rate:,.0f} ticks/s "
        f"({send_rate * PERIOD:,.0f} x real time)"
    )


if __name__ == "__main__":
    main()
