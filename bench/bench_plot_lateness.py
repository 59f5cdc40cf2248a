"""What the daemon's convergence plots cost the 30 Hz loop: the lateness of a paced tick.

A :class:`controller.pacing.Pacer` at 30 Hz on uvloop, 2 ms of work per tick, at ``SCHED_FIFO``
PRIORITY as the daemon's stream (``controller.realtime``; 0: normal policy), while plots of a
10-iteration stored run are made back to back (far more often than the daemon's one per
iteration): none; drawn in a thread of this process (``write_convergence_plot``); made by the
daemon's :class:`controller.report.ConvergencePlotter` (numbers in the thread, drawing in a
process). Blocks of TICKS ticks, the three interleaved, ROUNDS rounds.

    .venv/bin/python bench/bench_plot_lateness.py 3 300 20     # ROUNDS TICKS PRIORITY
"""

from __future__ import annotations

import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import uvloop

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from stored_runs import make_run

from controller.pacing import Pacer
from controller.realtime import realtime_section
from controller.report import ConvergencePlotter, write_convergence_plot


async def block(run, plotter, ticks, how, priority):
    """TICKS paced ticks while plots are made the way ``how`` says; the lateness of each."""
    stop = threading.Event()
    drawn = [0]
    draw = {"thread": write_convergence_plot, "process": plotter._draw_in_a_process}.get(how)

    def plots() -> None:
        while not stop.is_set():
            draw(run)
            drawn[0] += 1

    thread = threading.Thread(target=plots) if draw else None
    if thread:
        thread.start()
    pacer, late = Pacer(1 / 30, "realtime"), []
    with realtime_section(priority or None):
        for _ in range(ticks):
            late.append(await pacer.wait_next())
            t = time.perf_counter()
            while time.perf_counter() - t < 0.002:
                pass
    stop.set()
    if thread:
        thread.join()
    return late[1:], drawn[0]


def main() -> int:
    rounds, ticks, priority = (int(a) for a in sys.argv[1:4])
    run = make_run(Path(tempfile.mkdtemp()), iterations=10)
    write_convergence_plot(run)  # matplotlib imported before the first block
    plotter = ConvergencePlotter()
    results = {how: ([], 0) for how in ("none", "thread", "process")}
    for _ in range(rounds):
        for how, (late, count) in results.items():
            more, drawn = uvloop.run(block(run, plotter, ticks, how, priority))
            results[how] = (late + more, count + drawn)
    for how, (late, count) in results.items():
        x = np.array(late) * 1e3
        print(
            f"plots {how:7s}: ticks={x.size} plots={count:3d} p50={np.percentile(x, 50):.3f} ms "
            f"p99={np.percentile(x, 99):.3f} ms max={x.max():.1f} ms, "
            f"ticks later than 3.33 ms: {(x > 3.33).sum()}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
