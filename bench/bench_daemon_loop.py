"""Lateness of the daemon's 30 Hz loop in real time, with telemetry and persistence running.

Starts ``kst-fake-robot --clock realtime`` and ``kst-controller`` with ``control.pace:
realtime`` and ``telemetry.mode: save``, runs the circle for ``--minutes`` of streaming, and
reads the lateness of every tick back from the iteration files the daemon wrote (each file holds
p50, p99 and max of its ticks, and the count of overruns past 10 % of the period). Prints one
line per iteration and a summary. Goal: p99 under 0.5 ms, no tick later than 10 % of the period.

    .venv/bin/python bench/bench_daemon_loop.py --minutes 10
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from conftest import start_simulator_process  # noqa: E402
from daemon_harness import start_daemon, write_config  # noqa: E402

from controller.cli import FOLLOW_POLL_S  # noqa: E402
from controller.store import RunStore  # noqa: E402

CIRCLE_SECONDS = 24.0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--arm", default="dynamic", choices=("kinematic", "dynamic"))
    parser.add_argument("--telemetry", default="save", choices=("save", "off"))
    parser.add_argument(
        "--priority",
        type=int,
        default=20,
        help="control.realtime_priority (SCHED_FIFO) as in configs/systemd/config.yaml; 0: none",
    )
    args = parser.parse_args()
    iterations = max(1, round(args.minutes * 60 / CIRCLE_SECONDS))
    with tempfile.TemporaryDirectory() as folder:
        tmp = Path(folder)
        sim = start_simulator_process(
            "--clock", "realtime", "--arm", args.arm, stderr_path=tmp / "sim.log"
        )
        config = write_config(
            tmp,
            sim.port,
            control={
                "pace": "realtime",
                "reply_timeout_periods": 3,
                "realtime_priority": args.priority or None,
            },
            telemetry={"mode": args.telemetry, "path": str(tmp / "session.rrd")},
            logging={"level": "info", "json_lines": True},
        )
        daemon = start_daemon(config, tmp / "controller.log")
        try:
            started = time.monotonic()
            daemon.request({"cmd": "run", "iterations": iterations, "new": True})
            # Watched as `kst-ctl run --follow` watches: a status request every 0.25 s.
            daemon.wait_for(
                lambda s: s["state"] != "running",
                timeout=iterations * (CIRCLE_SECONDS + 30),
                interval=FOLLOW_POLL_S,
            )
            wall = time.monotonic() - started
            final = daemon.status()
        finally:
            daemon.stop()
            sim.stop()
        run = RunStore(tmp / "state").open_run(final["run_id"])
        p99s, maxima, overruns, ticks = [], [], 0, 0
        print(" k   p50 [ms]  p99 [ms]  max [ms]  overruns")
        ks = run.completed_iterations()
        for k in ks:
            timing = run.read_iteration(k).timing
            p99s.append(timing["lateness_p99"])
            maxima.append(timing["lateness_max"])
            overruns += int(timing["overruns"])
            ticks += int(timing["ticks"])
            print(
                f"{k:2d}  {timing['lateness_p50'] * 1e3:8.3f}  {timing['lateness_p99'] * 1e3:8.3f}"
                f"  {timing['lateness_max'] * 1e3:8.3f}  {int(timing['overruns']):8d}"
            )
        period_ms = 1000 / 30
        print(
            f"state {final['state']}, {len(p99s)} iterations, {ticks} ticks, {wall:.0f} s wall; "
            f"worst iteration p99 {max(p99s) * 1e3:.3f} ms, max {max(maxima) * 1e3:.3f} ms "
            f"({max(maxima) * 1e3 / period_ms * 100:.1f} % of the period), overruns {overruns}"
        )
        priorities = {int(run.read_iteration(k).timing.get("fifo_priority", 0)) for k in ks}
        print(f"SCHED_FIFO priority of the stream: {sorted(priorities)} (0: normal policy)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
