"""How fast ``kst-ctl`` answers: wall time of whole ``kst-ctl status`` processes.

Starts the simulator and the daemon, then runs the installed ``kst-ctl --json status`` ``--runs``
times as a user would (a new Python process each time) and prints the median, p90 and max,
next to the time of a bare ``python -c pass`` for the interpreter's own start-up.

    .venv/bin/python bench/bench_ctl.py --runs 30
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from conftest import start_simulator_process  # noqa: E402
from daemon_harness import start_daemon, write_config  # noqa: E402


def timed(command: list[str], runs: int) -> list[float]:
    times = []
    for _ in range(runs):
        started = time.perf_counter()
        subprocess.run(command, check=True, capture_output=True)
        times.append(time.perf_counter() - started)
    return times


def report(name: str, times: list[float]) -> None:
    ordered = sorted(times)
    p90 = ordered[int(0.9 * (len(ordered) - 1))]
    print(
        f"{name:28s} median {statistics.median(times) * 1e3:6.1f} ms  "
        f"p90 {p90 * 1e3:6.1f} ms  max {ordered[-1] * 1e3:6.1f} ms"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=30)
    args = parser.parse_args()
    kst_ctl = str(Path(sys.executable).parent / "kst-ctl")
    with tempfile.TemporaryDirectory() as folder:
        tmp = Path(folder)
        sim = start_simulator_process(
            "--clock", "lockstep", "--arm", "kinematic", stderr_path=tmp / "s"
        )
        daemon = start_daemon(write_config(tmp, sim.port), tmp / "controller.log")
        try:
            report("python -c pass", timed([sys.executable, "-c", "pass"], args.runs))
            report(
                "kst-ctl --json status",
                timed([kst_ctl, "--socket", str(daemon.socket), "--json", "status"], args.runs),
            )
        finally:
            daemon.stop()
            sim.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
