"""``kst-experiments table-i``: the paper's Table I (MFAILC on the circle) at the gain it implies.

Usage::

    kst-experiments table-i [--seeds N] [--iterations K] [--phi1 X | --phi1-per-joint] [--json FILE]
        [--workers W] [--samples T] [--work-dir DIR] [--config FILE]
        [--patient NAME] [--realism ideal|lab|clinic] [--servo shaped|raw] [--sim-config FILE]

Runs the variant ``mfailc_paper_gain_posture`` (:mod:`experiments.variants`: Hou-style steps η = 1,
μ = 1, ρ = 0.6, λ = 0.01, the paper's u_1, φ̂1 fitted to Table I's decay by
:mod:`experiments.paper_gain`) on the circle through the real stack
(:mod:`experiments.robot_runs`), one simulator per seed, and compares the median over seeds of the
eq. (46) rate with the paper's Table I (:mod:`experiments.paper_tables`):

* the decay r_k / r_5 per joint at k = 10, 20, 30, 40, which depends on the learning gain only;
* the absolute levels r_k, which also depend on where the circle sits relative to u_1;
* the denominator the paper's rate must have divided by: per joint, this run's max |e_k| [rad]
  over the paper's r_k (median over k), if the paper's errors were this run's. A joint near 0 rad
  has r floored at ``safety.rate_floor_rad`` (0.05 rad) here; the paper's finite rates there show
  it divided by something else, which this compares with the joint's max |y_d| and with the
  2-norm of the joint vector y_d(t).

The JSON (format ``table-i/1``) holds ``circle`` (joint -> k -> median r), ``law``, ``params`` and
everything printed.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller import atomic
from controller.config import load_config
from experiments.engines import run_all
from experiments.paper_gain import (
    decay_contraction,
    implied_phi1,
    learning_gain,
    paper_contraction,
    paper_decay_contraction,
)
from experiments.paper_tables import JOINTS, TABLE_I, TABLE_ITERATIONS
from experiments.provenance import git_commit
from experiments.robot_runs import SIM_CONFIG, RunRecord, RunSpec, run
from experiments.statistics import run_metrics
from experiments.variants import VARIANTS, Variant
from fake_robot.patient import PATIENT_PRESETS
from fake_robot.realism import REALISM_LEVELS

__all__ = [
    "DOCUMENT_FORMAT",
    "VARIANT",
    "TableI",
    "joint_vector_rate",
    "main",
    "per_joint_phi1",
    "table_i",
]

FloatArray = NDArray[np.float64]

DOCUMENT_FORMAT = "table-i/1"
VARIANT = "mfailc_paper_gain_posture"
TASK = "circle"
PATIENT = "stroke-mild"
TOLERANCE = 0.3
"""A joint's decay matches the paper's when every r_k / r_5 is within ±30 % of it."""


def _per_joint(values: FloatArray, shown: Sequence[int]) -> dict[str, dict[str, float]]:
    """(K, 7) per-iteration values -> joint -> "k" -> value at the shown iterations."""
    return {
        joint: {str(k): float(values[k - 1, j]) for k in shown} for j, joint in enumerate(JOINTS)
    }


def joint_vector_rate(y: FloatArray, y_d: FloatArray) -> FloatArray:
    """The rate (46) read with |y_d(t)| the 2-norm of the desired joint vector.

    ``r_j = max_t |y(t, j) - y_d(t, j)| / ||y_d(t)||_2``: the paper writes |y_d(t)| for the
    7-vector y_d(t); this reading divides every joint's error by its length, which never comes
    near 0 on the paper's postures (1.8-2.1 rad on the circle).

    Parameters
    ----------
    y : ndarray, shape (K, T, 7), rad
        Measured joints of K iterations.
    y_d : ndarray, shape (T, 7), rad
        Desired joints.

    Returns
    -------
    ndarray, shape (K, 7), dimensionless
    """
    norm = np.linalg.norm(y_d, axis=1)[None, :, None]
    return np.asarray(np.max(np.abs(y - y_d[None]) / norm, axis=1), dtype=np.float64)


def per_joint_phi1(params: Mapping[str, Any]) -> tuple[float, ...]:
    """MFAILC's φ̂1 per joint that gives each joint of Table I's circle its own decay.

    φ̂1_j = :func:`~experiments.paper_gain.implied_phi1` of that joint's
    :func:`~experiments.paper_gain.decay_contraction` at the variant's ρ and λ: seven numbers
    fitted to the paper, the test of whether per-joint gains are what the simulator lacks
    (docs/fake-robot-physics.md, "Calibration against Table I").
    """
    rho, lam = float(params["rho"]), float(params["lam"])
    return tuple(
        implied_phi1(decay_contraction(TABLE_I[TASK][joint]), rho, lam) for joint in JOINTS
    )


class TableI:
    """Table I of one run set against the paper's.

    Parameters
    ----------
    records : the runs of one variant on the circle, one per seed, at least 5 iterations each.
    rate_floor : float, rad, the floor of |y_d| in the rate (46).
    """

    def __init__(self, records: Sequence[RunRecord], rate_floor: float) -> None:
        ordered = sorted(records, key=lambda r: r.seed)
        completed = min(r.completed for r in ordered)
        if completed < TABLE_ITERATIONS[0]:
            raise ValueError(f"table-i needs at least 5 completed iterations, got {completed}")
        metrics = [run_metrics(r, rate_floor) for r in ordered]
        self.seeds = [r.seed for r in ordered]
        self.shown = [k for k in TABLE_ITERATIONS if k <= completed]
        self.rate: FloatArray = np.median(
            np.stack([m.max_error_rate[:completed] for m in metrics]), axis=0
        )
        self.abs_error_rad: FloatArray = np.median(
            np.stack([m.max_abs_error_rad[:completed] for m in metrics]), axis=0
        )
        self.y_d_abs_max_rad: FloatArray = np.abs(ordered[0].y_d).max(axis=0)
        self.y_d_norm_rad: FloatArray = np.linalg.norm(ordered[0].y_d, axis=1)
        self.rate_by_norm: FloatArray = np.median(
            np.stack([joint_vector_rate(r.y[:completed], r.y_d) for r in ordered]), axis=0
        )
        """(K, 7) the rate over the 2-norm of the desired joint vector, median over seeds."""

    def decay(self, rate: FloatArray | None = None) -> dict[str, dict[str, float]]:
        """joint -> "k" -> r_k / r_5 (this run's medians), for the shown k > 5.

        ``rate``: (K, 7) another reading of the rate (:attr:`rate_by_norm`); default :attr:`rate`.
        """
        rate = self.rate if rate is None else rate
        first = rate[TABLE_ITERATIONS[0] - 1]
        return {
            joint: {str(k): float(rate[k - 1, j] / first[j]) for k in self.shown[1:]}
            for j, joint in enumerate(JOINTS)
        }

    def paper_decay(self) -> dict[str, dict[str, float]]:
        """joint -> "k" -> the paper's r_k / r_5, for the shown k > 5."""
        paper = TABLE_I[TASK]
        return {
            joint: {str(k): paper[joint][k] / paper[joint][5] for k in self.shown[1:]}
            for joint in JOINTS
        }

    def decay_matches(self, rate: FloatArray | None = None) -> dict[str, bool]:
        """Per joint: every shown r_k / r_5 within ±:data:`TOLERANCE` of the paper's."""
        ours, paper = self.decay(rate), self.paper_decay()
        return {
            joint: all(
                abs(ours[joint][k] / paper[joint][k] - 1.0) <= TOLERANCE for k in ours[joint]
            )
            for joint in JOINTS
        }

    def matches_by_iteration(self, rate: FloatArray | None = None) -> dict[str, int]:
        """ "k" -> how many joints have r_k / r_5 within ±:data:`TOLERANCE` of the paper's."""
        ours, paper = self.decay(rate), self.paper_decay()
        return {
            str(k): sum(
                abs(ours[joint][str(k)] / paper[joint][str(k)] - 1.0) <= TOLERANCE
                for joint in JOINTS
            )
            for k in self.shown[1:]
        }

    def level_ratio(self, rate: FloatArray | None = None) -> dict[str, dict[str, float]]:
        """joint -> "k" -> this run's r_k over the paper's."""
        rate = self.rate if rate is None else rate
        paper = TABLE_I[TASK]
        return {
            joint: {str(k): float(rate[k - 1, j] / paper[joint][k]) for k in self.shown}
            for j, joint in enumerate(JOINTS)
        }

    def implied_denominator_rad(self) -> dict[str, float]:
        """joint -> median over k of this run's max |e_k| [rad] / the paper's r_k."""
        paper = TABLE_I[TASK]
        return {
            joint: float(
                np.median([self.abs_error_rad[k - 1, j] / paper[joint][k] for k in self.shown])
            )
            for j, joint in enumerate(JOINTS)
        }


def table_i(
    records: Sequence[RunRecord], variant: Variant, rate_floor: float, settings: Mapping[str, Any]
) -> dict[str, Any]:
    """The JSON document of a Table I run (format :data:`DOCUMENT_FORMAT`)."""
    table = TableI(records, rate_floor)
    params = dict(variant.params)
    matches = table.decay_matches()
    by_norm = table.rate_by_norm
    norm_matches = table.decay_matches(by_norm)
    phi1 = np.asarray(params["phi1"], dtype=np.float64)
    gain = [
        learning_gain(float(phi), float(params["rho"]), float(params["lam"]))
        for phi in np.atleast_1d(phi1)
    ]
    return {
        "format": DOCUMENT_FORMAT,
        "law": variant.law,
        "variant": variant.name,
        "params": params,
        "fit": {
            "paper_contraction": paper_contraction(TASK),
            "learning_gain": gain[0] if phi1.ndim == 0 else gain,
            "paper_decay_contraction": paper_decay_contraction(TASK),
            "phi1_for_paper_decay": implied_phi1(
                paper_decay_contraction(TASK), float(params["rho"]), float(params["lam"])
            ),
        },
        "settings": {**settings, "seeds": table.seeds, "rate_floor_rad": rate_floor},
        TASK: _per_joint(table.rate, table.shown),
        "max_abs_error_rad": _per_joint(table.abs_error_rad, table.shown),
        "decay": table.decay(),
        "paper": {
            TASK: {j: {str(k): r for k, r in rates.items()} for j, rates in TABLE_I[TASK].items()},
            "decay": table.paper_decay(),
        },
        "decay_within_30_percent": matches,
        "joints_within_30_percent": sum(matches.values()),
        "joints_within_30_percent_by_k": table.matches_by_iteration(),
        "level_ratio": table.level_ratio(),
        "implied_denominator_rad": table.implied_denominator_rad(),
        "y_d_abs_max_rad": dict(zip(JOINTS, table.y_d_abs_max_rad.tolist(), strict=True)),
        "y_d_norm_rad": {
            "min": float(table.y_d_norm_rad.min()),
            "median": float(np.median(table.y_d_norm_rad)),
            "max": float(table.y_d_norm_rad.max()),
        },
        "joint_vector_norm": {
            TASK: _per_joint(by_norm, table.shown),
            "decay": table.decay(by_norm),
            "decay_within_30_percent": norm_matches,
            "joints_within_30_percent": sum(norm_matches.values()),
            "joints_within_30_percent_by_k": table.matches_by_iteration(by_norm),
            "level_ratio": table.level_ratio(by_norm),
        },
    }


def _number(value: float | Sequence[float], spec: str = "g") -> str:
    """One value, or a per-joint list of them, for the terminal."""
    if isinstance(value, int | float):
        return format(value, spec)
    return "[" + " ".join(format(v, spec) for v in value) + "]"


def render(doc: Mapping[str, Any]) -> str:
    """The document as the tables printed on the terminal."""
    shown = list(doc[TASK]["A1"])
    later = shown[1:]
    lines = [
        f"Table I, {TASK}, {doc['variant']} ({doc['law']}: "
        + ", ".join(f"{key} {_number(value)}" for key, value in doc["params"].items())
        + f"; gain L = {_number(doc['fit']['learning_gain'], '.4f')}, paper's decay "
        f"{doc['fit']['paper_contraction']:.4f} per iteration)",
        f"median over seeds {doc['settings']['seeds']}, patient {doc['settings']['patient']}, "
        f"rate floor {doc['settings']['rate_floor_rad']:g} rad",
        "",
        "decay r_k / r_5 at k = " + ", ".join(later) + ": this run | paper | within 30 %",
    ]
    for joint in JOINTS:
        ours = " ".join(f"{doc['decay'][joint][k]:5.3f}" for k in later)
        paper = " ".join(f"{doc['paper']['decay'][joint][k]:5.3f}" for k in later)
        lines.append(f"{joint}  {ours} | {paper} | {doc['decay_within_30_percent'][joint]}")
    lines += [
        f"{doc['joints_within_30_percent']} of 7 joints within 30 % at every k; per k: "
        + ", ".join(f"k = {k}: {n}" for k, n in doc["joints_within_30_percent_by_k"].items()),
        "",
        "levels r_k at k = " + ", ".join(shown) + ": this run / paper (ratio)",
    ]
    for joint in JOINTS:
        cells = "  ".join(
            f"{doc[TASK][joint][k]:.4f}/{doc['paper'][TASK][joint][k]:.4f}"
            f" ({doc['level_ratio'][joint][k]:.2f})"
            for k in shown
        )
        lines.append(f"{joint}  {cells}")
    lines += ["", "implied denominator of the paper's rate [rad] (this run's max |e| / paper's r)"]
    for joint in JOINTS:
        lines.append(
            f"{joint}  {doc['implied_denominator_rad'][joint]:.3f}   "
            f"(max |y_d| {doc['y_d_abs_max_rad'][joint]:.3f})"
        )
    norm = doc["y_d_norm_rad"]
    lines.append(
        f"|y_d(t)| over the 7 joints (2-norm) [rad]: {norm['min']:.3f} to {norm['max']:.3f}, "
        f"median {norm['median']:.3f}"
    )
    by_norm = doc["joint_vector_norm"]
    lines += [
        "",
        "read with |y_d(t)| the 2-norm of the joint vector: decay r_k / r_5 | within 30 %; "
        "levels r_k / paper (ratio)",
    ]
    for joint in JOINTS:
        ours = " ".join(f"{by_norm['decay'][joint][k]:5.3f}" for k in later)
        cells = "  ".join(
            f"{by_norm[TASK][joint][k]:.4f} ({by_norm['level_ratio'][joint][k]:.2f})" for k in shown
        )
        lines.append(f"{joint}  {ours} | {by_norm['decay_within_30_percent'][joint]}  {cells}")
    lines.append(
        f"{by_norm['joints_within_30_percent']} of 7 joints within 30 % at every k; per k: "
        + ", ".join(f"k = {k}: {n}" for k, n in by_norm["joints_within_30_percent_by_k"].items())
    )
    fit = doc["fit"]
    lines.append(
        f"the paper's decay r_k / r_5 fitted through k = 5: {fit['paper_decay_contraction']:.4f} "
        f"per iteration (phi1 {fit['phi1_for_paper_decay']:.2f})"
    )
    return "\n".join(lines)


def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="kst-experiments table-i",
        description="MFAILC on the circle at the gain the paper's Table I implies.",
    )
    parser.add_argument("--seeds", type=int, default=7, help="patient seeds 0..N-1 (default 7)")
    parser.add_argument("--iterations", type=int, default=40, help="iterations (default 40)")
    parser.add_argument(
        "--phi1", type=float, help=f"MFAILC's phi1 (default {VARIANTS[VARIANT].params['phi1']})"
    )
    parser.add_argument(
        "--phi1-per-joint",
        action="store_true",
        help="phi1 per joint fitted to each joint's decay in Table I (a fit, for the calibration)",
    )
    parser.add_argument("--json", type=Path, help="write the document here")
    parser.add_argument("--workers", type=int, default=2, help="parallel runs (default 2)")
    parser.add_argument("--samples", type=int, help="use only the first T samples of the circle")
    parser.add_argument(
        "--work-dir", type=Path, default=Path("runs", "table_i"), help="run records"
    )
    parser.add_argument("--config", type=Path, default=SIM_CONFIG, help="daemon configuration")
    parser.add_argument(
        "--patient",
        choices=sorted(PATIENT_PRESETS),
        default=PATIENT,
        help=f"patient preset (default {PATIENT}, as in every Table I run)",
    )
    parser.add_argument(
        "--realism",
        choices=sorted(REALISM_LEVELS),
        help="the simulator's realism level (default: the simulator's own, lab)",
    )
    parser.add_argument(
        "--servo",
        choices=("shaped", "raw"),
        help="the simulator's DirectServo variant (default: the simulator's own, shaped)",
    )
    parser.add_argument(
        "--sim-config",
        type=Path,
        help="kst-fake-robot --config FILE (e.g. a realism: section switching one term off)",
    )
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.workers < 1 or args.iterations < TABLE_ITERATIONS[0]:
        parser.error("--seeds and --workers must be positive, --iterations at least 5")
    if args.phi1 is not None and args.phi1_per_joint:
        parser.error("--phi1 and --phi1-per-joint exclude each other")
    if args.samples is not None and args.samples < 30:
        parser.error("--samples must be at least 30")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Run the seeds, print the comparison, and write the JSON if asked."""
    args = _parse_args(argv)
    command = "kst-experiments table-i " + " ".join(sys.argv[1:] if argv is None else argv)
    variant = VARIANTS[VARIANT]
    if args.phi1 is not None:
        variant = replace(
            variant, name=f"{VARIANT}_{args.phi1:g}", params={**variant.params, "phi1": args.phi1}
        )
    if args.phi1_per_joint:
        variant = replace(
            variant,
            name=f"{VARIANT}_per_joint",
            params={**variant.params, "phi1": per_joint_phi1(variant.params)},
        )
    rate_floor = load_config(args.config).safety.rate_floor_rad
    simulator_args: tuple[str, ...] = ()
    if args.realism is not None:
        simulator_args += ("--realism", args.realism)
    if args.servo is not None:
        simulator_args += ("--servo", args.servo)
    if args.sim_config is not None:
        simulator_args += ("--config", str(args.sim_config.resolve()))
    specs = [
        RunSpec(
            variant=variant,
            trajectory=TASK,
            seed=seed,
            iterations=args.iterations,
            out_dir=args.work_dir,
            patient=args.patient,
            samples=args.samples,
            config_path=args.config,
            simulator_args=simulator_args,
        )
        for seed in range(args.seeds)
    ]

    def done(spec: RunSpec, record: RunRecord) -> None:
        note = f", ABORTED {record.aborted}" if record.aborted else ""
        print(f"seed {spec.seed}: {record.completed} iterations{note}", flush=True)

    records = run_all(run, specs, workers=args.workers, on_done=done)
    settings = {
        "command": command.strip(),
        "git_commit": git_commit(),
        "iterations": args.iterations,
        "samples": args.samples,
        "patient": args.patient,
        "realism": args.realism or "lab",
        "servo": args.servo or "shaped",
        "simulator_config": None if args.sim_config is None else str(args.sim_config),
    }
    doc = table_i(records, variant, rate_floor, settings)
    print(render(doc))
    if args.json is not None:
        atomic.write_bytes(args.json, (json.dumps(doc, indent=1) + "\n").encode())
        print(f"wrote {args.json}")
    print(f"reproduce: {command.strip()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
