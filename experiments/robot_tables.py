"""The paper's robot experiments (Section IV-B and IV-C) on the simulator: Tables I and II, Figs.

Usage::

    kst-experiments tables [--seeds N] [--iterations K] [--quick]
        [--variants NAME ...] [--trajectories NAME ...] [--workers W] [--replay R]
        [--samples T] [--out DIR] [--work-dir DIR] [--reuse] [--render-only] [--no-figures]

Every run goes through the real stack (:mod:`experiments.robot_runs`): a lockstep
simulator subprocess with the dynamic arm and the ``stroke-mild`` patient, KST over TCP, the
engine with its guard, the law. Runs are spread over ``--workers`` processes, each run with its
own simulator. The records (inputs and outputs of every iteration) go to ``--work-dir``; the
tables (Markdown and JSON) and the figures (PNG) to ``--out``.

Variants (:func:`~experiments.variants.default_variants`): every law of the registry as the
configuration (``--config``, the shipped ``sim.yaml``) sets it, with u_1 = y_d, and MFAILC at the
gain the paper's Table I implies; ``--variants`` picks others of
:func:`~experiments.variants.catalogue` (the paper's settings, ablations). The converged input of
:data:`~experiments.variants.REPLAY_VARIANT` is replayed without learning to measure the
fixed-input floor.

This module is the orchestration: the catalogue is :mod:`experiments.variants`, the statistics
:mod:`experiments.statistics`, the tables :mod:`experiments.rendering`, the figures
:mod:`experiments.figures`. The results and their reading are in ``docs/results.md``.
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import sys
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from controller import atomic
from controller.config import load_config
from controller.laws import law_parameters
from controller.metrics import iteration_metrics
from experiments.provenance import git_commit
from experiments.rendering import (
    comparison_markdown,
    document,
    markdown,
    parameters_markdown,
    recorded_parameters,
    to_json,
)
from experiments.robot_runs import SIM_CONFIG, RunRecord, RunSpec, run
from experiments.statistics import Summaries, summarise, worst_floors
from experiments.variants import (
    REPLAY_VARIANT,
    VARIANTS,
    Variant,
    catalogue,
    default_variants,
    law_variants,
)

__all__ = ["PATIENT", "TRAJECTORIES", "main", "parse_args"]

TRAJECTORIES = ("circle", "drinking")
PATIENT = "stroke-mild"


def _run_file_name(specs: Sequence[RunSpec]) -> str:
    """Name of the file, in the work folder, that says how a set of runs was recorded.

    The command, commit, end and wall time of the run that recorded exactly these specs; keyed by
    the specs, so that experiments sharing a work folder (``--reuse``) keep their own.
    """
    key = "\n".join(
        sorted(f"{s.path.name} {s.iterations} {s.replay_iterations} {s.samples}" for s in specs)
    )
    return f"run-{hashlib.sha256(key.encode()).hexdigest()[:12]}.json"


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
    # seed by seed, so that a run cut short holds every variant and task at its first seeds;
    # within a seed the longer trajectory first, so that parallel workers finish together
    return sorted(specs, key=lambda s: (s.seed, s.trajectory != "circle"))


def _recorded(spec: RunSpec) -> bool:
    """Whether the work folder already holds this run's record, made with the same settings and
    the same law parameters (a record that does not say its parameters is run again)."""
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
        and record.law == spec.variant.law
        and record.params == law_parameters(spec.variant.law, spec.variant.params)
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
            shift = f", shift {record.shift}"
            print(
                f"[{done}/{len(specs)}] {spec.trajectory} {spec.variant.name} seed {spec.seed}: "
                f"{worst}{shift}{note}; {record.wall_time_s:.0f} s "
                f"(elapsed {elapsed / 60:.1f} min, about {eta / 60:.1f} min left)",
                flush=True,
            )


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """Parse the command line."""
    parser = argparse.ArgumentParser(
        prog="kst-experiments tables",
        description="The paper's Tables I and II and Figs. 3, 6-10 on the simulator.",
    )
    parser.add_argument("--seeds", type=int, default=7, help="patient seeds 0..N-1 (default 7)")
    parser.add_argument("--iterations", type=int, default=40, help="iterations (default 40)")
    parser.add_argument(
        "--quick", action="store_true", help="a short run: 1 seed, 10 iterations, 2 replays"
    )
    parser.add_argument(
        "--variants",
        nargs="+",
        choices=[*law_variants({}), *VARIANTS],
        default=list(default_variants()),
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
        args.out = Path("out", "robot_tables_quick") if args.quick else Path("docs", "results")
    if args.work_dir is None:
        args.work_dir = Path("runs", "robot_tables_quick" if args.quick else "robot_tables")
    if args.seeds < 1 or args.iterations < 1 or args.workers < 1 or args.replay < 0:
        parser.error("--seeds, --iterations and --workers must be positive, --replay >= 0")
    if args.samples is not None and args.samples < 30:
        parser.error("--samples must be at least 30")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Run the experiment (or only render it) and write the tables and figures."""
    args = parse_args(argv)
    command = "kst-experiments tables " + " ".join(sys.argv[1:] if argv is None else argv)
    config = load_config(args.config)
    rate_floor = config.safety.rate_floor_rad
    known = catalogue(config.laws)
    variants = {name: known[name] for name in args.variants}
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
            "git_commit": git_commit(),
            "finished": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "run_time_s": round(time.monotonic() - started, 1),
        }
        atomic.write_bytes(run_file, (json.dumps(run_info, indent=1) + "\n").encode())
    run_time = run_info.get("run_time_s")
    # --render-only renders the records there are (a variant may have run fewer seeds)
    records = [
        RunRecord.load(spec.path) for spec in specs if not args.render_only or spec.path.is_file()
    ]
    # the parameters each variant ran with, from its records (not from --config); refused
    # before anything is written if one variant's records disagree
    parameters = recorded_parameters(records)
    summaries: Summaries = {}
    for trajectory in args.trajectories:
        summaries[trajectory] = {}
        for name in variants:
            runs = [r for r in records if r.trajectory == trajectory and r.variant == name]
            if runs:
                summaries[trajectory][name] = summarise(
                    runs, rate_floor, config.safety.predicted_growth_margin
                )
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
    tables_md = (
        comparison_markdown(summaries, variants)
        + "\n"
        + parameters_markdown(parameters)
        + "\n"
        + markdown(summaries, variants, parameters, seeds, rate_floor, PATIENT)
    )
    atomic.write_bytes(args.out / "tables.md", tables_md.encode())
    doc = document(records, summaries, variants, settings, rate_floor)
    atomic.write_bytes(args.out / "tables.json", to_json(doc).encode())
    print(tables_md)
    if not args.no_figures:
        from experiments.figures import draw_all

        for path in draw_all(records, args.out, rate_floor, worst_floors(summaries)):
            print(f"wrote {path}")
    print(f"wrote {args.out / 'tables.md'} and {args.out / 'tables.json'}")
    if not args.render_only and run_time is not None:
        print(f"run time {run_time / 60:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
