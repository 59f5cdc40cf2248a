"""``kst-experiments sweep``: laws x parameters x seeds x patient presets, one table of results.

Usage::

    kst-experiments sweep --out FILE.csv|FILE.parquet [--laws NAME ...]
        [--grid LAW.KEY=V1,V2 ...] [--seeds N] [--patients NAME ...] [--tasks NAME ...]
        [--iterations K] [--samples T] [--initial-input desired|posture]
        [--engine local|ray] [--workers W] [--ray-address ADDR] [--work-dir DIR] [--config FILE]

For labs that tune on the simulator (the paper tuned by hand on the robot). Each law starts from
its parameters in ``--config`` (``laws.<name>`` of the shipped ``sim.yaml``, else the law's
defaults); ``--grid mfailc.phi1=1,7.35 --grid mfailc.rho=0.6,0.9`` runs every combination of
the values given for that law (values are YAML: ``true``, ``0.01``, ``[0.5, 0.3, 0.2]``). Every
combination runs on every task, patient preset and seed 0..N-1, each run on its own lockstep
simulator through the real stack (:mod:`experiments.robot_runs`), on a local process pool or on
Ray (:mod:`experiments.engines`).

The table has one row per run and iteration: the law, its parameters (``params`` as JSON, and one
``param.KEY`` column per swept key), task, patient, seed, iteration, the eq. (46) rate and the max
|error| [deg] per joint and of the worst joint, the samples the guard changed, and why the run
ended early (empty when it did not). ``.parquet`` is written with pyarrow, anything else as CSV.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from controller import atomic
from controller.config import load_config
from controller.laws import LAWS
from experiments.engines import ENGINES, run_all
from experiments.robot_runs import SIM_CONFIG, RunRecord, RunSpec, run
from experiments.statistics import RATE_BOUND, first_iteration, median_iteration, run_metrics
from experiments.variants import Variant
from fake_robot.patient import PATIENT_PRESETS

__all__ = ["COLUMNS", "GridError", "SweepCell", "cells", "main", "parse_grid", "rows"]

JOINTS = tuple(f"A{j}" for j in range(1, 8))
COLUMNS = (
    "run",
    "law",
    "variant",
    "params",
    "task",
    "patient",
    "seed",
    "iteration",
    "worst_rate",
    "worst_abs_error_deg",
    *(f"rate_{joint}" for joint in JOINTS),
    *(f"abs_error_deg_{joint}" for joint in JOINTS),
    "saturated",
    "aborted",
)
"""The columns every table has; the swept keys' ``param.KEY`` columns follow them."""


class GridError(ValueError):
    """A ``--grid`` entry that does not name a law, a key and at least one value."""


@dataclass(frozen=True)
class SweepCell:
    """One combination of a law and parameter values (a :class:`Variant` of the sweep)."""

    variant: Variant
    swept: Mapping[str, Any]


def _split_values(text: str) -> list[str]:
    """Split at the commas outside brackets: ``1,[0.5, 0.3],2`` -> ``1``, ``[0.5, 0.3]``, ``2``."""
    parts, depth, current = [], 0, ""
    for char in text:
        depth += {"[": 1, "{": 1, "]": -1, "}": -1}.get(char, 0)
        if char == "," and depth == 0:
            parts.append(current)
            current = ""
        else:
            current += char
    parts.append(current)
    return [part.strip() for part in parts]


def parse_grid(entries: Sequence[str], laws: Sequence[str]) -> dict[str, dict[str, list[Any]]]:
    """``LAW.KEY=V1,V2`` entries -> law -> key -> values (YAML-parsed).

    Raises
    ------
    GridError
        If an entry is malformed, or names a law that is not swept.
    """
    grid: dict[str, dict[str, list[Any]]] = {law: {} for law in laws}
    for entry in entries:
        target, sep, values = entry.partition("=")
        law, dot, key = target.partition(".")
        if not sep or not dot or not key or not values.strip():
            raise GridError(f"--grid {entry!r}: expected LAW.KEY=V1[,V2...]")
        if law not in grid:
            raise GridError(f"--grid {entry!r}: law {law!r} is not in --laws {', '.join(laws)}")
        grid[law][key] = [yaml.safe_load(value) for value in _split_values(values)]
    return grid


def cells(
    grid: Mapping[str, Mapping[str, Sequence[Any]]],
    base: Mapping[str, Mapping[str, Any]],
    initial_input: str,
) -> list[SweepCell]:
    """Every combination of the swept values of each law, on top of its base parameters.

    A law with nothing swept gives one cell with its base parameters. Cells are named
    ``LAW-I`` with I counting that law's combinations from 0.
    """
    result = []
    for law, keys in grid.items():
        names = list(keys)
        for index, values in enumerate(itertools.product(*(keys[name] for name in names))):
            swept = dict(zip(names, values, strict=True))
            params = {**base.get(law, {}), **swept}
            label = ", ".join(f"{k} {v}" for k, v in swept.items()) or "base parameters"
            variant = Variant(f"{law}-{index}", law, params, initial_input, label)
            result.append(SweepCell(variant, swept))
    return result


def rows(
    index: int, spec: RunSpec, record: RunRecord, swept: Mapping[str, Any], rate_floor: float
) -> list[dict[str, Any]]:
    """The table rows of one run, one per completed iteration (a run with none gives one row
    with empty metrics, so that an aborted run still shows)."""
    metrics = run_metrics(record, rate_floor)
    common: dict[str, Any] = {
        "run": index,
        "law": spec.variant.law,
        "variant": spec.variant.name,
        "params": json.dumps(dict(spec.variant.params), sort_keys=True),
        "task": spec.trajectory,
        "patient": spec.patient,
        "seed": spec.seed,
        "aborted": record.aborted,
        **{f"param.{key}": json.dumps(value) for key, value in swept.items()},
    }
    if record.completed == 0:
        empty = {column: None for column in COLUMNS if column not in common}
        return [{**empty, **common}]
    result = []
    for k in range(record.completed):
        rate = metrics.max_error_rate[k]
        abs_deg = np.rad2deg(metrics.max_abs_error_rad[k])
        result.append(
            {
                **common,
                "iteration": k + 1,
                "worst_rate": float(rate.max()),
                "worst_abs_error_deg": float(abs_deg.max()),
                **{f"rate_{joint}": float(v) for joint, v in zip(JOINTS, rate, strict=True)},
                **{
                    f"abs_error_deg_{joint}": float(v)
                    for joint, v in zip(JOINTS, abs_deg, strict=True)
                },
                "saturated": int(record.saturated[k]),
            }
        )
    return result


def write_table(table: Sequence[Mapping[str, Any]], columns: Sequence[str], path: Path) -> None:
    """Write the rows as Parquet (``.parquet``, with pyarrow) or CSV (anything else)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        arrow = pa.table({column: [row.get(column) for row in table] for column in columns})
        atomic.write_with(path, lambda target: pq.write_table(arrow, target))
        return

    def write_csv(target: Path) -> None:
        with target.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(columns))
            writer.writeheader()
            for row in table:
                writer.writerow({column: row.get(column) for column in columns})

    atomic.write_with(path, write_csv)


def summary(table: Sequence[Mapping[str, Any]]) -> str:
    """Per variant, task and patient: median over seeds of the last worst r and of the first
    iteration with every joint's r <= 0.01."""
    groups: dict[tuple[str, str, str, str], dict[int, list[float]]] = {}
    for row in table:
        if row["iteration"] is None:
            continue
        key = (row["variant"], row["task"], row["patient"], row["params"])
        groups.setdefault(key, {}).setdefault(row["seed"], []).append(row["worst_rate"])
    lines = [
        f"| variant | task | patient | worst r, last k | to r <= {RATE_BOUND:g} | parameters |",
        "|---|---|---|---|---|---|",
    ]
    for (variant, task, patient, params), by_seed in groups.items():
        last = float(np.median([rates[-1] for rates in by_seed.values()]))
        reach = median_iteration(
            [first_iteration(np.array(rates) <= RATE_BOUND) for rates in by_seed.values()]
        )
        reached = "-" if reach is None else f"{reach:g}"
        lines.append(f"| {variant} | {task} | {patient} | {last:.4f} | {reached} | {params} |")
    return "\n".join(lines)


def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="kst-experiments sweep",
        description="Laws x parameters x seeds x patient presets on the simulator.",
    )
    parser.add_argument("--out", type=Path, required=True, help="table file (.csv or .parquet)")
    parser.add_argument("--laws", nargs="+", choices=tuple(LAWS), default=list(LAWS))
    parser.add_argument(
        "--grid", action="append", default=[], metavar="LAW.KEY=V1,V2", help="values to sweep"
    )
    parser.add_argument("--seeds", type=int, default=3, help="patient seeds 0..N-1 (default 3)")
    parser.add_argument(
        "--patients", nargs="+", choices=list(PATIENT_PRESETS), default=["stroke-mild"]
    )
    parser.add_argument("--tasks", nargs="+", choices=("circle", "drinking"), default=["circle"])
    parser.add_argument("--iterations", type=int, default=10, help="iterations (default 10)")
    parser.add_argument("--samples", type=int, help="use only the first T samples of each task")
    parser.add_argument(
        "--initial-input", choices=("desired", "posture"), default="desired", help="u_1"
    )
    parser.add_argument("--engine", choices=ENGINES, default="local")
    parser.add_argument("--workers", type=int, default=2, help="parallel runs (default 2)")
    parser.add_argument("--ray-address", help="an existing Ray cluster (default: start one here)")
    parser.add_argument("--work-dir", type=Path, default=Path("runs", "sweep"), help="run records")
    parser.add_argument("--config", type=Path, default=SIM_CONFIG, help="daemon configuration")
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.iterations < 1 or args.workers < 1:
        parser.error("--seeds, --iterations and --workers must be positive")
    if args.samples is not None and args.samples < 30:
        parser.error("--samples must be at least 30")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Run the sweep, write the table and print a summary; exit status 2 for a bad grid."""
    args = _parse_args(argv)
    command = "kst-experiments sweep " + " ".join(sys.argv[1:] if argv is None else argv)
    try:
        grid = parse_grid(args.grid, args.laws)
    except GridError as exc:
        print(f"kst-experiments sweep: {exc}", file=sys.stderr)
        return 2
    config = load_config(args.config)
    sweep_cells = cells(grid, config.laws, args.initial_input)
    specs = [
        (
            RunSpec(
                variant=cell.variant,
                trajectory=task,
                seed=seed,
                iterations=args.iterations,
                out_dir=args.work_dir / patient,
                patient=patient,
                samples=args.samples,
                config_path=args.config,
            ),
            cell.swept,
        )
        for cell in sweep_cells
        for task in args.tasks
        for patient in args.patients
        for seed in range(args.seeds)
    ]
    print(f"{len(specs)} runs on {args.engine} ({args.workers} workers)", flush=True)

    def done(spec: RunSpec, record: RunRecord) -> None:
        note = f", ABORTED {record.aborted}" if record.aborted else ""
        print(
            f"{spec.variant.name} {spec.trajectory} {spec.patient} seed {spec.seed}: "
            f"{record.completed} iterations{note}",
            flush=True,
        )

    run_specs = [spec for spec, _ in specs]
    records = run_all(
        run,
        run_specs,
        engine=args.engine,
        workers=args.workers,
        ray_address=args.ray_address,
        on_done=done,
    )
    rate_floor = config.safety.rate_floor_rad
    table = [
        row
        for index, ((spec, swept), record) in enumerate(zip(specs, records, strict=True))
        for row in rows(index, spec, record, swept, rate_floor)
    ]
    swept_keys = sorted({f"param.{key}" for cell in sweep_cells for key in cell.swept})
    write_table(table, [*COLUMNS, *swept_keys], args.out)
    print(summary(table))
    print(f"wrote {args.out} ({len(table)} rows)")
    print(f"reproduce: {command.strip()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
