"""Predicted against measured growth, re-analysed from recorded runs (no simulator).

Usage::

    .venv/bin/python bench/predictor_records.py RECORD.npz [...] [--windows 2-12 12-25]
        [--replay [--every-update] [--table 12-25] [--unexplained 11-19 20-22]] [--config FILE]

Each record is an :class:`experiments.robot_runs.RunRecord` (``kst-experiments tables`` and
``bench/bench_noilc_sim.py`` write them). Printed per record, per joint A1..A7:

* ``predicted``: the daemon's prediction as the run recorded it, after the update of the
  identification iteration (:attr:`RunRecord.predicted_growth`: the asymptotic growth for the
  records made before the predicted growth became the projection), and the worst over the run;
* ``measured W``: the measured growth over each 1-based window W of iterations
  (:func:`experiments.statistics.run_growth`: exp of the slope of log RMS error, one sample ahead);
* ``guard``: the samples the guard changed in each iteration of the windows (a saturated input
  bounds a growing law: the measured growth is then the guard's, not the law's);
* with ``--replay`` (MFAILC and UCHAILC records): the law re-run on the recorded outputs through the
  session's own identification and prediction (:class:`controller.stability.StabilityMonitor`
  with the configuration's guard, ``--config``, the record's variant): ``asymptotic again``
  (reproduces the recorded prediction of the older records), ``predicted (the daemon's now)``
  (the projection through the guard over k + 11 .. k + 24); ``window W`` and ``window W, guard``:
  the frozen law's map on the identified response, run from the error of the identification
  iteration with a fresh white error of the identification's residual size in every iteration
  (:func:`controller.laws.predictor.project_errors` with ``noise``), without and with the guard,
  measured over W as the runs are. A difference between ``window W, guard`` and ``measured W`` is
  the plant's (it is not the identified response), not the window's or the guard's;
* ``--every-update``: the prediction after every update to the end (where the daemon would stop);
* ``--table W``: a markdown row per record at the end, predicted against measured over W;
* ``--unexplained TRAIN TEST``: what explains the change between consecutive iterations that the
  identified response leaves out (:func:`unexplained_shares`).

The prediction is a function of the recorded u and y only, so these figures are the ones the
daemon would report for the same runs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from controller.config import load_config
from controller.laws import law_from_config
from controller.laws.identification import ImpulseResponse, friction_schedule, output_change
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
    record: RunRecord,
    config_path: Path,
    windows: list[tuple[int, int]],
    every_update: bool = False,
) -> tuple[dict[str, np.ndarray], ImpulseResponse | None] | None:
    """The law re-run on the record (see the module docstring); None for a law without a map.

    With ``every_update`` the replay goes on to the record's last iteration and ``"after each
    update"`` holds the worst joint's predicted growth after every update (K,), NaN before the
    identification: what the daemon would have said, and so where it would have stopped. The
    identified response comes back with the figures (None if the record was not identified)."""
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
    after = np.full(record.completed, np.nan)
    for k in range(record.completed):
        dither = monitor.dither(law, state)
        data = SimpleNamespace(u_sent=record.u[k], y=record.y[k])
        told, y = monitor.learning_data(law, state, data, dither)  # type: ignore[arg-type]
        response = monitor.response
        if response is not None and monitor.identified_at != k + 1:
            state = law.update(told, y)
            if every_update:
                growth = monitor.evaluate(law, state).predicted_growth
                after[k] = np.nan if growth is None else growth
            continue
        if response is not None:
            stability = monitor.evaluate(law, law.update(told, y))
            after[k] = np.nan if stability.predicted_growth is None else stability.predicted_growth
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
            if not every_update:
                return out, response
        state = law.update(told, y)
    if every_update:
        out["after each update"] = after
    return out, monitor.response


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("records", type=Path, nargs="+")
    parser.add_argument("--windows", type=window, nargs="+", default=[(2, 12), (12, 25)])
    parser.add_argument("--replay", action="store_true", help="re-run the law (MFAILC, UCHAILC)")
    parser.add_argument("--config", type=Path, default=SIM_CONFIG)
    parser.add_argument(
        "--every-update", action="store_true",
        help="with --replay: predict after every update to the end of the record",
    )  # fmt: skip
    parser.add_argument(
        "--table", type=window, default=None, metavar="W",
        help="with --replay: end with a markdown row per record, predicted against measured over W",
    )  # fmt: skip
    parser.add_argument(
        "--unexplained", type=window, nargs=2, default=None, metavar=("TRAIN", "TEST"),
        help="with --replay: what explains the change between consecutive iterations that the "
        "identified response does not (fitted over TRAIN, scored over TEST, 1-based)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    rows: list[str] = []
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
            result = replayed_windows(record, args.config, args.windows, args.every_update)
            replayed, response = result if result is not None else ({}, None)
            for name, values in replayed.items():
                if name != "after each update":
                    print(f"  {name}: {joints(values)}")
            if replayed and "after each update" in replayed:
                after = replayed["after each update"]
                margin = load_config(args.config).safety.predicted_growth_margin
                over = np.flatnonzero(after > 1.0 + margin)
                known = np.flatnonzero(np.isfinite(after))
                first_over = f"first after k = {over[0] + 1}" if over.size else "never"
                print(f"  predicted after each update (worst joint): {np.nanmin(after):.3f}"
                      f"-{np.nanmax(after):.3f}, last {after[known[-1]]:.3f}; above 1 + "
                      f"{margin:g} after {over.size} of {known.size} updates, "
                      f"{first_over}")  # fmt: skip
            if args.unexplained is not None and response is not None:
                for name, values in unexplained_shares(record, response, *args.unexplained).items():
                    print(f"  unexplained by the own response, held-out share explained by {name}: "
                          f"{joints(values)}")  # fmt: skip
            measured = None if args.table is None else run_growth(record, args.table)
            if replayed and measured is not None:
                rows.append(table_row(path.stem, replayed, measured))
    if rows:
        print(f"\n| record | asymptotic | predicted | measured {args.table[0]}-{args.table[1]} "
              "| worst - worst | largest \\|predicted - measured\\| per joint |")  # fmt: skip
        print("|---|---|---|---|---|---|")
        print("\n".join(rows))
    return 0


UNEXPLAINED_TAPS = 15
"""Taps of the own corrections and 10 of each cross response in :func:`unexplained_shares`."""


def _lagged(x: np.ndarray, n_taps: int) -> np.ndarray:
    """Regressors X[t, i] = x(t - i), zero before t = 0, shape (T, n_taps)."""
    out = np.zeros((x.shape[0], n_taps))
    for i in range(n_taps):
        out[i:, i] = x[: x.shape[0] - i]
    return out


def unexplained_shares(
    record: RunRecord, response: ImpulseResponse, train: tuple[int, int], test: tuple[int, int]
) -> dict[str, np.ndarray]:
    """What explains the part of Δy_k = y_k - y_{k-1} that the identified response leaves out.

    For every joint j, the residual r = Δy_j - G_j Δu_j of the iteration pairs (k-1, k) with k in
    ``train`` (1-based; the law's updates, mrad, far above the fresh error once it grows) is
    fitted by ridge regression (1e-2 of the mean diagonal) on: a correction of the joint's own
    response (15 taps); the same plus one scaled by the friction schedule s(t) of the two
    iterations (:func:`controller.laws.identification.friction_schedule`: 1 where the joint
    moves slowly, towards 0 above 0.08 rad/s; a response that depends on the joint's speed, as a
    Coulomb friction's does); and that plus 10 taps of every other joint's Δu (linear coupling).
    Returned per model: the share of r's energy over ``test`` it explains (1 - Σe²/Σr²; 0 or less:
    nothing out of sample), shape (n,).
    """
    models = ("own", "own + speed-scheduled own", "own + speed-scheduled own + cross")
    n = record.y_d.shape[1]
    shares = {name: np.zeros(n) for name in models}
    for j in range(n):

        def rows(k: int, model: str, joint: int = j) -> tuple[np.ndarray, np.ndarray]:
            du, dy = record.u[k - 1] - record.u[k - 2], record.y[k - 1] - record.y[k - 2]
            residual = (dy - output_change(response.markov, du))[1:, joint]
            speed = friction_schedule(record.y[k - 1]) + friction_schedule(record.y[k - 2])
            schedule = 0.5 * speed[1:, joint : joint + 1]
            own = _lagged(du[:-1, joint], UNEXPLAINED_TAPS)
            columns = [own]
            if model != "own":
                columns.append(schedule * own)
            if model == models[2]:
                columns += [_lagged(du[:-1, m], 10) for m in range(n) if m != joint]
            return np.hstack(columns), residual

        for model in models:
            x, r = (
                np.concatenate(parts)
                for parts in zip(
                    *(rows(k, model) for k in range(train[0], train[1] + 1)), strict=True
                )
            )
            ridge = 1e-2 * np.trace(x.T @ x) / x.shape[1]
            g = np.linalg.solve(x.T @ x + ridge * np.eye(x.shape[1]), x.T @ r)
            errors = energy = 0.0
            for k in range(test[0], test[1] + 1):
                x_test, r_test = rows(k, model)
                e = r_test - x_test @ g
                errors, energy = errors + float(e @ e), energy + float(r_test @ r_test)
            shares[model][j] = 1.0 - errors / energy
    return shares


def table_row(name: str, replayed: dict[str, np.ndarray], measured: np.ndarray) -> str:
    """One markdown row: the worst joint of each figure, and the differences."""

    def worst(values: np.ndarray) -> str:
        return f"{values.max():.3f} (A{int(np.argmax(values)) + 1})"

    asymptotic = replayed["asymptotic again"]
    predicted = replayed["predicted (the daemon's now)"]
    difference = predicted - measured
    joint = int(np.argmax(np.abs(difference)))
    return (
        f"| {name} | {worst(asymptotic)} | {worst(predicted)} | {worst(measured)} "
        f"| {predicted.max() - measured.max():+.3f} | {difference[joint]:+.3f} (A{joint + 1}) |"
    )


if __name__ == "__main__":
    sys.exit(main())
