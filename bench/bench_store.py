"""Time to store one iteration of the paper's size, with fsync, and to reopen a run.

One record: T = 1800 samples (60 s at 30 Hz) x 7 joints for u, y, y_d, and a UCHAILC-like law
state (u, y_d, y_prev, dd of (T, 7), three past inputs (3, T, 7), phi and psi of (T, 7)).
Each write is serialise + temporary file + fsync + link + fsync of the directory.

Usage::

    .venv/bin/python bench/bench_store.py [--iterations 100] [--dir DIR]

``--dir`` chooses the file system (default: a temporary directory under $TMPDIR or /tmp).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from controller.metrics import iteration_metrics
from controller.store import IterationRecord, RunStore

SAMPLES, DOF = 1800, 7


def make_record(k: int, rng: np.random.Generator) -> IterationRecord:
    t = np.arange(SAMPLES) / 30
    y_d = 0.3 * np.sin(np.outer(t, np.arange(1, DOF + 1)) * 0.1)
    y = y_d + rng.normal(0, 0.01, y_d.shape)
    law_state = {
        "law": "uchailc",
        "k": k + 1,
        "u": y_d + 0.01,
        "y_d": y_d,
        "y_prev": y,
        "past_inputs": rng.normal(0, 0.01, (3, SAMPLES, DOF)),
        "phi": np.ones((SAMPLES, DOF)),
        "psi": np.full((SAMPLES, DOF), 0.75),
        "dd": np.zeros((SAMPLES, DOF)),
    }
    return IterationRecord(
        k=k,
        u=y_d + 0.01,
        y=y,
        y_d=y_d,
        law_state=law_state,
        metrics=iteration_metrics(y, y_d),
        timing={"started": time.time(), "finished": time.time(), "lateness_p99": 1e-4},
        guard={"samples_saturated": 0, "per_joint_saturated": [0] * DOF, "first": None},
    )


def percentile_ms(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q) * 1e3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--dir", type=Path, default=None)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory(dir=args.dir) as state_dir:
        store = RunStore(Path(state_dir))
        t = np.arange(SAMPLES) / 30
        run = store.create_run(
            law="uchailc",
            trajectory_name="bench",
            trajectory_t=t,
            trajectory_q=np.zeros((SAMPLES, DOF)),
            config={"bench": True},
            iterations_planned=args.iterations,
        )
        records = [make_record(k, rng) for k in range(1, args.iterations + 1)]
        writes = []
        for rec in records:
            start = time.perf_counter()
            path = run.write_iteration(rec)
            writes.append(time.perf_counter() - start)
        size = path.stat().st_size
        start = time.perf_counter()
        reopened = store.open_run(run.run_id)
        open_s = time.perf_counter() - start
        start = time.perf_counter()
        reopened.last_record()
        read_s = time.perf_counter() - start
        print(f"file system of {state_dir}")
        print(f"record: T={SAMPLES} x {DOF}, file {size / 1e6:.2f} MB")
        print(
            f"write_iteration with fsync, n={len(writes)}: "
            f"median {percentile_ms(writes, 50):.2f} ms, p99 {percentile_ms(writes, 99):.2f} ms, "
            f"max {max(writes) * 1e3:.2f} ms"
        )
        print(
            f"open_run validating {len(reopened.completed_iterations())} iterations: "
            f"{open_s * 1e3:.1f} ms; read_iteration: {read_s * 1e3:.2f} ms"
        )


if __name__ == "__main__":
    main()
