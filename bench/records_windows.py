"""Late iterations of recorded runs, read over windows of iterations instead of one iteration.

Usage::

    .venv/bin/python bench/records_windows.py DIR [--width 5] [--laws uchailc mfailc ...]

DIR holds :class:`experiments.robot_runs.RunRecord` files named ``TASK-LAW-seedN.npz`` (what
``kst-experiments tables --work-dir DIR`` writes). Printed per task and law, for consecutive
windows of ``--width`` iterations from iteration 8 on: the median over seeds and iterations of the
worst joint's eq. (46) rate r (t >= 1, or t >= the comparison's first sample on the drinking task,
as the comparison reads it: ``experiments.statistics.comparison_first_sample``), and of the RMS
error over all joints and samples, mrad.

Why: r is a maximum over every joint and sample, so once a law sits on its floor each iteration's
r is one draw of that maximum. A single iteration's median over 7 seeds moves by 30-40 % from one
k to the next (drinking, ``uchailc``: 0.022 at k = 35, 0.030 at k = 40). A trend shows only in a
window, and the RMS error, an average over the samples, shows it with far less scatter.
"""

from __future__ import annotations

import argparse
import re
from collections import defaultdict
from pathlib import Path

import numpy as np

from controller.metrics import DEFAULT_RATE_FLOOR
from experiments.robot_runs import RunRecord
from experiments.statistics import comparison_first_sample, run_metrics

_NAME = re.compile(r"^(?P<task>[a-z]+)-(?P<law>[a-z_-]+)-seed(?P<seed>\d+)\.npz$")


def windows(count: int, width: int, first: int = 8) -> list[tuple[int, int]]:
    """Consecutive 1-based inclusive windows of ``width`` iterations from ``first`` to ``count``."""
    return [(a, min(a + width - 1, count)) for a in range(first, count + 1, width)]


def summary(records: list[RunRecord], width: int) -> list[str]:
    """One line per window: median worst r and median RMS error [mrad] over seeds and iterations."""
    worst = []
    rms = []
    for record in records:
        start = comparison_first_sample(record.trajectory)
        rates = run_metrics(record, DEFAULT_RATE_FLOOR, first_sample=start).max_error_rate
        worst.append(rates.max(axis=1))
        error = record.y[:, start:] - record.y_d[start:]
        rms.append(np.sqrt(np.mean(error**2, axis=(1, 2))))
    count = min(len(w) for w in worst)
    r = np.array([w[:count] for w in worst])
    e = np.array([x[:count] for x in rms])
    return [
        f"  k {a:2d}-{b:2d}: r {np.median(r[:, a - 1 : b]):.4f}  "
        f"rms {1e3 * np.median(e[:, a - 1 : b]):.3f} mrad"
        for a, b in windows(count, width)
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("directory", type=Path)
    parser.add_argument("--width", type=int, default=5, help="iterations per window")
    parser.add_argument("--laws", nargs="*", help="laws to print (default: every law found)")
    args = parser.parse_args()
    groups: dict[tuple[str, str], list[RunRecord]] = defaultdict(list)
    for path in sorted(args.directory.glob("*.npz")):
        match = _NAME.match(path.name)
        if match is None or (args.laws and match["law"] not in args.laws):
            continue
        groups[(match["task"], match["law"])].append(RunRecord.load(path))
    for (task, law), records in sorted(groups.items()):
        print(f"{task} {law} ({len(records)} seeds)")
        print("\n".join(summary(records, args.width)))


if __name__ == "__main__":
    main()
