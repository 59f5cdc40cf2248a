"""Predicted against measured growth of the error, on the simulator through the real stack.

Usage: ``.venv/bin/python bench/bench_predictor.py [--seeds 0 1] [--json FILE]``

Each case is one learning run on ``kst-fake-robot --clock lockstep --arm dynamic --patient
stroke-mild --seed S`` (circle, 721 samples), driven by the daemon's engine
(:class:`controller.engine.IterationEngine` with ``configs/sim.yaml``), as the daemon runs it:
the first iteration whose input moves (1, or 2 after the paper's constant u_1) carries a seeded
±2 mrad binary dither; the response is identified from that iteration alone
(:func:`controller.laws.identification.identify_iteration`); the law learns from the input
without the dither and the outputs without the dither's identified response; the predictions
are made then, from the law's state. The run continues without any intervention, and the growth
is measured afterwards per joint as exp(slope) of log RMS error over a window of iterations
(:func:`controller.laws.predictor.measured_growth`).

Cases and what is compared (every case, the daemon's predicted growth first):

* ``predicted``: the daemon's figure (:func:`controller.laws.predictor.projected_growth`, as
  :class:`controller.stability.StabilityMonitor` computes it): the frozen map run forward from the
  error of the identification iteration k through the engine's guard, with a fresh error of the
  identification's residual size per iteration, measured over k + 11 .. k + 24 (12-25 after
  k = 1, 13-26 after the paper's constant u_1), against the growth measured over the same window.
* ``uchailc-paper`` (the paper's parameters; u_1 = y_d, and its posture u_1): also the asymptotic
  growth (the frozen law's iteration-domain characteristic roots, no guard) against the growth
  measured over the same window.
* ``uchailc`` (the registry's law at its defaults, u_1 = y_d), ``mfailc phi1=7.3`` and
  ``mfailc phi1=3`` (Hou's steps η = μ = 1, ρ = 0.6, λ = 0.01, u_1 = y_d): also the noise-free
  projection from the measured error of the identification iteration, against the growth measured
  over k = 3..12, while the error is far above the noise floor.

``--patient none`` runs the same cases without the patient (the simulator's ``--patient``).
"""

from __future__ import annotations

import argparse
import asyncio
import functools
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import kstpy
from controller.config import load_config
from controller.engine import IterationEngine
from controller.laws import law_from_config
from controller.laws.alignment import advance
from controller.laws.identification import binary_dither, identify_iteration
from controller.laws.mfailc import Mfailc
from controller.laws.predictor import (
    PROJECTION_WINDOW,
    measured_growth,
    predict_stability,
    project_errors,
    projected_growth,
)
from controller.laws.uchailc import Uchailc
from controller.metrics import iteration_metrics
from controller.resources import SIM_CONFIG
from controller.safety import GuardPolicy, SafetyLimits, guard_input
from controller.simulator import start_simulator
from controller.trajectories import initial_input, load_trajectory
from kstpy.models import load_model

DITHER_RAD = 2e-3
STARTUP_TIMEOUT_S = 180.0
"""Longest wait for the simulator's listening line (minutes on a loaded machine)."""
MOVING_RAD = 0.01
"""An input moves if some joint's range over the iteration exceeds this; the dither goes on the
first iteration that moves (iteration 2 after the paper's constant u_1)."""
HOU = {"eta": 1.0, "mu": 1.0, "rho": 0.6, "lam": 0.01, "shift": 0}
PAPER = {
    **{f"beta{i}": b for i, b in enumerate((0.9, 0.6, 0.6, 0.9), start=1)},
    **{f"delta{i}": d for i, d in enumerate((0.01, 0.02, 0.02, 0.01), start=1)},
    "alpha": (0.5, 0.3, 0.2),
    "mu": (0.5, 0.3, 0.2),
    "phi1": 1.0,
    "psi1": 0.75,
    "d_bar": 0.1,
    "shift": 0,
    "compensation": True,
}


@dataclass(frozen=True)
class Case:
    """One law, how long it runs, and which prediction is compared over which window.

    ``compare`` is ``"predicted"`` (the daemon's figure: the projection through the guard with
    the fresh noise, over k + 11 .. k + 24 after the identification iteration k, which sets the
    window), ``"asymptotic"`` (against ``window``) or ``"projected"`` (noise-free, no guard,
    over ``window``)."""

    name: str
    law: str
    params: dict[str, Any]
    iterations: int
    compare: tuple[str, ...]
    window: tuple[int, int]  # 1-based iterations, inclusive (asymptotic, projected)
    initial_input: str = "desired"


ASYMPTOTIC = ("predicted", "asymptotic")
PROJECTED = ("predicted", "projected")
CASES = (
    Case("uchailc-paper", "uchailc-paper", PAPER, 25, ASYMPTOTIC, (12, 25)),
    Case("uchailc-paper, posture u_1", "uchailc-paper", PAPER, 26, ASYMPTOTIC, (13, 26), "posture"),
    Case("uchailc", "uchailc", {}, 25, PROJECTED, (3, 12)),
    Case("mfailc phi1=7.3", "mfailc", {**HOU, "phi1": 7.3}, 25, PROJECTED, (3, 12)),
    Case("mfailc phi1=3", "mfailc", {**HOU, "phi1": 3.0}, 25, PROJECTED, (3, 12)),
)


def saturated(u: np.ndarray, start: np.ndarray, limits: SafetyLimits) -> np.ndarray:
    """``u`` (T, 7) rad as the engine's guard sends it from ``start`` (7,) rad (saturate)."""
    return guard_input(u, start, limits, GuardPolicy.SATURATE)[0]


async def learning_run(
    law_name: str,
    params: dict[str, Any],
    initial: str,
    iterations: int,
    seed: int,
    address: tuple[str, int],
    window: tuple[int, int] = (3, 12),
    replays: int = 0,
    track_growth: bool = False,
) -> dict[str, Any]:
    """One learning run with the identification flow of the module docstring.

    The identified Markov parameters go into the law's state (``LawState.with_model``), so a
    UCHAILC with ``innovation="model"`` uses them. Returns the per-iteration RMS error norms
    (K, 7) rad and eq. (46) rates (K, 7), the inputs and outputs, and the predictions made when
    the response was identified (``window`` is the 1-based window of the projected growth).
    After the ``iterations``, the last learned input is sent ``replays`` more times unchanged:
    their eq. (46) rates (replays, 7) are the fixed-input floor (``replay_rates``). With
    ``track_growth`` the asymptotic growth is predicted again after every update, as the daemon
    does (``growth_per_update``, worst joint).
    """
    host, port = address
    # a loaded machine stalls lockstep replies past the shipped 15 periods
    overrides = {"robot.host": host, "robot.port": port, "control.reply_timeout_periods": 30}
    config = load_config(SIM_CONFIG, overrides)
    trajectory = load_trajectory("circle", config.trajectories_dir)
    y_d = np.array(trajectory.q)
    u1 = np.array(initial_input(trajectory, initial))
    limits = SafetyLimits.from_model(
        load_model(config.robot.model),
        position_margin=float(np.deg2rad(config.safety.position_margin_deg)),
        velocity_fraction=config.safety.velocity_fraction,
        period=config.control.period,
        tracking_error_max=config.safety.tracking_error_max_rad,
    )
    engine = IterationEngine(config, limits)
    law = law_from_config(law_name, params, n_joints=7)
    assert isinstance(law, Mfailc | Uchailc)
    state = law.initial_state(u1, y_d)
    dither = binary_dither(y_d.shape[0], y_d.shape[1], DITHER_RAD, seed=seed)
    robot = await kstpy.connect(host, port=port, timeout=3.0, motion_timeout=120.0)
    norms, rates, prediction, sent_inputs, outputs = [], [], {}, [], []
    identified: int | None = None
    growths: list[float] = []
    try:
        for k in range(1, iterations + 1):
            moving = bool(np.ptp(np.asarray(state.u), axis=0).max() > MOVING_RAD)
            added = dither if identified is None and moving else 0.0
            sent = np.asarray(state.u) + added
            data = await engine.run_iteration(robot, sent, y_d, stop=asyncio.Event())
            sent_inputs.append(data.u_sent)
            outputs.append(data.y)
            norms.append(np.sqrt(np.mean(advance(y_d - data.y, 1) ** 2, axis=0)))
            rates.append(iteration_metrics(data.y, y_d).max_error_rate)
            y = data.y
            if identified is None and moving:
                identified = k
                response = identify_iteration(data.u_sent, data.y)
                y = data.y - response.output_change(dither)
            state = state.with_input(data.u_sent - added)
            if identified == k:
                state = state.with_model(response.markov, response.noise_std)
                stability = predict_stability(law, state, response)
                projected = project_errors(law, state, y, response, window[1] - k)
                # the engine's guard as configs/sim.yaml has it (guard_policy: saturate)
                guard = functools.partial(saturated, start=np.asarray(data.y[0]), limits=limits)

                started = time.process_time()
                predicted = projected_growth(
                    law, state, y, response, guard=guard, noise=response.noise_std
                )
                prediction = {
                    "asymptotic": stability.per_joint,
                    "projected": measured_growth(projected, window[0] - k, window[1] - k),
                    "predicted": predicted,
                    "predicted_window": [k + w for w in PROJECTION_WINDOW],
                    "predicted_cpu_s": time.process_time() - started,
                    "residual": response.residual,
                    "reliable": response.reliable,
                }
            state = law.update(state, y)
            if track_growth and identified is not None:
                growths.append(float(predict_stability(law, state, response).growth))
        replay_rates = []
        for _ in range(replays):
            data = await engine.run_iteration(robot, np.asarray(state.u), y_d, stop=asyncio.Event())
            replay_rates.append(iteration_metrics(data.y, y_d).max_error_rate)
    finally:
        await robot.close()
    return {
        "norms": np.array(norms),
        "rates": np.array(rates),
        "u": np.array(sent_inputs),
        "y": np.array(outputs),
        "y_d": y_d,
        "identified_at": identified,
        "replay_rates": np.array(replay_rates).reshape(replays, y_d.shape[1]),
        "growth_per_update": growths,
        **prediction,
    }


def on_simulator(
    seed: int,
    log_dir: Path,
    run: Callable[[tuple[str, int]], Any],
    realism: str = "lab",
    patient: str = "stroke-mild",
) -> Any:
    """``run((host, port))`` against a fresh lockstep simulator with the patient ``patient`` (the
    stroke-mild one by default) at the realism level ``realism`` (the simulator's default
    ``lab``)."""
    simulator = start_simulator(
        "--host", "127.0.0.1", "--clock", "lockstep", "--arm", "dynamic",
        "--patient", patient, "--seed", str(seed), "--realism", realism,
        log_path=log_dir / f"simulator-{seed}.log", startup_timeout=STARTUP_TIMEOUT_S,
    )  # fmt: skip
    try:
        return run((simulator.host, simulator.port))
    finally:
        simulator.stop()


def run_case(
    case: Case, seed: int, log_dir: Path, save_dir: Path | None, patient: str = "stroke-mild"
) -> dict[str, Any]:
    """One case on its own simulator process; the growth measured over the case's window and
    over the predicted growth's."""
    result = on_simulator(
        seed,
        log_dir,
        lambda address: asyncio.run(
            learning_run(
                case.law, case.params, case.initial_input, case.iterations, seed, address,
                case.window,
            )
        ),
        patient=patient,
    )  # fmt: skip
    if save_dir is not None:
        save_dir.mkdir(parents=True, exist_ok=True)
        name = case.name.replace(" ", "_").replace(",", "").replace("=", "")
        np.savez(
            save_dir / f"{name}-seed{seed}.npz", u=result["u"], y=result["y"], y_d=result["y_d"]
        )
    first, last = result["predicted_window"]
    return {
        "measured": measured_growth(result["norms"], case.window[0] - 1, case.window[1] - 1),
        "measured_predicted_window": measured_growth(result["norms"], first - 1, last - 1),
        **{
            k: result[k]
            for k in (
                "identified_at", "asymptotic", "projected", "predicted", "predicted_window",
                "predicted_cpu_s", "residual", "reliable",
            )
        },
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--log-dir", type=Path, default=Path("runs/bench_predictor"))
    parser.add_argument("--save-dir", type=Path, default=None, help="write each run's u, y")
    parser.add_argument("--cases", nargs="+", default=None, help="names of the cases to run")
    parser.add_argument("--patient", default="stroke-mild", help="the simulator's patient")
    args = parser.parse_args(argv)
    rows: list[dict[str, Any]] = []
    worst = 0.0
    print("| case | seed | compared | window | joint | predicted | measured | diff |")
    print("|---|---|---|---|---|---|---|---|")
    for case in CASES:
        if args.cases is not None and case.name not in args.cases:
            continue
        for seed in args.seeds:
            started = time.monotonic()
            sys.stdout.flush()
            result = run_case(case, seed, args.log_dir, args.save_dir, args.patient)
            for compared in case.compare:
                predicted = result[compared]
                measured = result[
                    "measured_predicted_window" if compared == "predicted" else "measured"
                ]
                first, last = result["predicted_window"] if compared == "predicted" else case.window
                for joint in range(7):
                    diff = float(predicted[joint] - measured[joint])
                    worst = max(worst, abs(diff))
                    print(
                        f"| {case.name} | {seed} | {compared} | {first}-{last} | A{joint + 1} "
                        f"| {predicted[joint]:.3f} | {measured[joint]:.3f} | {diff:+.3f} |"
                    )
                print(
                    f"| {case.name} | {seed} | {compared} | {first}-{last} | worst joint "
                    f"| {predicted.max():.3f} | {measured.max():.3f} "
                    f"| {predicted.max() - measured.max():+.3f} |"
                )
            rows.append(
                {
                    "case": case.name,
                    "seed": seed,
                    "compared": case.compare,
                    "window": list(case.window),
                    **{key: np.asarray(v).tolist() for key, v in result.items()},
                    "wall_s": time.monotonic() - started,
                }
            )
            print(
                f"<!-- {case.name} seed {seed}: asymptotic max {max(result['asymptotic']):.3f},"
                f" fit residual {np.round(result['residual'], 2).tolist()}, predicted growth"
                f" {result['predicted_cpu_s']:.2f} s CPU, {time.monotonic() - started:.0f} s -->"
            )
    print(f"largest |predicted - measured| = {worst:.3f} (goal <= 0.05)")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
