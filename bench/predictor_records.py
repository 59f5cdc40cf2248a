"""Predicted against measured growth, re-analysed from recorded runs (no simulator).

Usage::

    .venv/bin/python bench/predictor_records.py RECORD.npz [...] [--windows 2-12 12-25]
        [--replay] [--config FILE]

Each record is an :class:`experiments.robot_runs.RunRecord` (``kst-experiments tables`` and
``bench/bench_noilc_sim.py`` write them). Printed per record, per joint A1..A7:

* ``predicted``: the daemon's prediction as the run recorded it, after the update of the
  identification iteration (:attr:`RunRecord.predicted_growth`), and the worst joint's over the run;
* ``measured W``: the measured growth over each 1-based window W of iterations
  (:func:`experiments.statistics.run_growth`: exp of the slope of log RMS error, one sample ahead);
* ``guard``: the samples the guard changed in each iteration of the windows (a saturated input
  bounds a growing law: the measured growth is then the guard's, not the law's);
* with ``--replay`` (MFAILC and UCHAILC records): the law re-run on the recorded outputs through the
  session's own identification (:class:`controller.stability.StabilityMonitor`, configuration
  ``--config``, the record's variant), which reproduces the recorded prediction, and
  ``window W``: the frozen law's map on the identified response, run from the error of the
  identification iteration with a fresh white error of the identification's residual size in
  every iteration (:func:`controller.laws.predictor.project_errors` with ``noise``), measured over
  W as the runs are. It is what a measurement over W sees if the arm were the identified
  response: the asymptotic growth is reached only once the growing band dominates, and a
  difference between ``window W`` and ``measured W`` is the plant's, not the window's.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from controller.config import load_config
from controller.laws import law_from_config
from controller.laws.mfailc import Mfailc
from controller.laws.predictor import measured_growth, project_errors
from controller.laws.uchailc import Uchailc
from controller.resources import SIM_CONFIG
from controller.safety import SafetyLimits
from controller.stability import StabilityMonitor
from controller.trajectories import initial_input, load_trajectory
from experiments.robot_runs import RunRecord
from experiments.statistics import run_growth
from experiments.variants import catalogue
from kstpy.models import load_model


def window(text: str) -> tuple[int, int]:
    """``"12-25"`` -> (12, 25), 1-based and inclusive."""
    first, _, last = text.partition("-")
    return int(first), int(last)


def joints(values: np.ndarray) -> str:
    return " ".join(f"{v:.3f}" for v in values)


def replayed_windows(
    record: RunRecord, config_path: Path, windows: list[tuple[int, int]]
) -> dict[str, np.ndarray] | None:
    """The law re-run on the record (see the module docstring); None for a law without a map."""
    config = load_config(config_path)
    variant = catalogue(config.laws)[record.variant]
    law = law_from_config(variant.law, dict(variant.params), n_joints=record.y_d.shape[1])
    if not isinstance(law, Mfailc | Uchailc):
        return None
    trajectory = load_trajectory(record.trajectory, config.trajectories_dir)
    limits = SafetyLimits.from_config(config, load_model(config.robot.model))
    monitor = StabilityMonitor(
        config.session.identification_dither_rad,
        config.session.identification_seed,
        limits=limits if config.safety.guard_policy == "saturate" else None,
    )
    state = law.initial_state(
        np.asarray(initial_input(trajectory, variant.initial_input)), record.y_d
    )
    out: dict[str, np.ndarray] = {}
    for k in range(record.completed):
        dither = monitor.dither(law, state)
        data = SimpleNamespace(u_sent=record.u[k], y=record.y[k])
        told, y = monitor.learning_data(law, state, data, dither)  # type: ignore[arg-type]
        response = monitor.response
        if response is not None and monitor.identified_at == k + 1:
            stability = monitor.evaluate(law, law.update(told, y))
            out["asymptotic again"] = np.asarray(stability.asymptotic_per_joint)
            out["predicted (the daemon's now)"] = np.asarray(stability.per_joint)
            last = max(w[1] for w in windows)
            norms = project_errors(law, told, y, response, last - k - 1, noise=response.noise_std)
            guarded = project_errors(
                law, told, y, response, last - k - 1, noise=response.noise_std,
                guard=monitor.guard_for(y),
            )  # fmt: skip
            for first, end in windows:
                out[f"window {first}-{end}"] = measured_growth(norms, first - k - 1, end - k - 1)
                out[f"window {first}-{end}, guard"] = measured_growth(
                    guarded, first - k - 1, end - k - 1
                )
            return out
        state = law.update(told, y)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("records", type=Path, nargs="+")
    parser.add_argument("--windows", type=window, nargs="+", default=[(2, 12), (12, 25)])
    parser.add_argument("--replay", action="store_true", help="re-run the law (MFAILC, UCHAILC)")
    parser.add_argument("--config", type=Path, default=SIM_CONFIG)
    args = parser.parse_args(argv)
    for path in args.records:
        record = RunRecord.load(path)
        print(f"{path.name}: {record.variant}, {record.trajectory}, seed {record.seed}, "
              f"{record.completed} iterations, identified at {record.identified_at}")  # fmt: skip
        known = [
            k for k in range(record.completed) if np.isfinite(record.predicted_growth[k]).any()
        ]
        if known:
            first = record.predicted_growth[known[0]]
            worst = max(float(np.nanmax(record.predicted_growth[k])) for k in known)
            print(f"  predicted (after k = {known[0] + 1}): {joints(first)}; worst over the run "
                  f"{worst:.3f}")  # fmt: skip
        for first_k, last_k in args.windows:
            growth = run_growth(record, (first_k, last_k))
            if growth is None:
                continue
            saturated = record.saturated[first_k - 1 : last_k].tolist()
            print(f"  measured {first_k}-{last_k}: {joints(growth)}; guard {saturated}")
        if args.replay:
            replayed = replayed_windows(record, args.config, args.windows)
            for name, values in (replayed or {}).items():
                print(f"  {name}: {joints(values)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
