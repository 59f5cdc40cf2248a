"""The daemon's learning step between iterations, with the default BLAS threads and with one.

Usage::

    .venv/bin/python bench/bench_learning_step.py RECORD.npz [...] [--iterations 3] [--repeats 2]

For each :class:`experiments.robot_runs.RunRecord` (``kst-experiments tables --work-dir DIR``
writes them), the session of its law is made as the daemon makes it
(:meth:`controller.session.LearningSession.from_config`, ``sim.yaml``), and its first
``--iterations`` recorded iterations are learned from in turn: the monitor's identification,
the law's update and the prediction, the body of ``LearningSession._learn``. Printed per update:
wall and CPU time in ms, once with the process's default BLAS threads and once inside
:func:`controller.laws.banded.single_blas_thread` (what the daemon runs since 2026-12-18),
``--repeats`` times each, alternating.
"""

from __future__ import annotations

import argparse
import time
from contextlib import AbstractContextManager, nullcontext
from pathlib import Path

from controller.config import load_config
from controller.engine import IterationData
from controller.laws.banded import single_blas_thread
from controller.resources import SIM_CONFIG
from controller.safety import SafetyLimits, guard_input
from controller.session import LearningSession
from experiments.robot_runs import RunRecord
from kstpy.models import load_model


def timed_updates(
    record: RunRecord, iterations: int, blas: AbstractContextManager[object]
) -> list[tuple[float, float]]:
    """(wall, CPU) seconds of each of the first ``iterations`` learning steps on ``record``."""
    config = load_config(SIM_CONFIG)
    model = load_model(config.robot.model)
    session = LearningSession.from_config(config, record.variant, record.y_d, model=model)
    monitor = session.monitor
    assert monitor is not None
    limits = SafetyLimits.from_config(config, model)
    state = session.initial_state(record.u[0])
    times = []
    for k in range(iterations):
        _, report = guard_input(record.u[k], record.y[k][0], limits, "saturate")
        data = IterationData(u_sent=record.u[k], y=record.y[k], guard=report, timing={})
        wall, cpu = time.perf_counter(), time.process_time()
        with blas:
            told, y = monitor.learning_data(session.law, state, data, None)
            state = session.law.update(told, y)
            monitor.evaluate(session.law, state)
        times.append((time.perf_counter() - wall, time.process_time() - cpu))
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("records", nargs="+", type=Path)
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    for path in args.records:
        record = RunRecord.load(path)
        for _ in range(args.repeats):
            for name, blas in (("default threads", nullcontext()), ("one thread", None)):
                times = timed_updates(record, args.iterations, blas or single_blas_thread())
                cells = " ".join(f"{1e3 * w:.0f}/{1e3 * c:.0f}" for w, c in times)
                print(f"{path.name} ({record.variant}) {name}: wall/CPU ms per update {cells}")


if __name__ == "__main__":
    main()
