"""The speed-scheduled identification against scripted plants whose response does and does not
depend on the joint's speed.

Plant per joint: y(t+1) = y(0) + Σ_i (g[i] + s(t+1) f[i]) (u(t-i) - y(0)), g the lagging servo of
``test_laws_identification.true_markov``, s the friction schedule of the reference (1 where the
joint reverses, 0.29 at its fastest) and f = -0.5 g: the response at rest is half the response
in motion, as a Coulomb friction's damping makes it. Plus 1e-5 rad of seeded white noise.
Iteration 1 carries the ±2 mrad binary dither, as the daemon's does.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.laws import Uchailc, UchailcParams
from controller.laws.identification import (
    IdentificationError,
    binary_dither,
    friction_schedule,
    identify_iteration,
    scheduled_output_change,
)
from controller.laws.predictor import measured_growth, projected_growth
from controller.laws.scheduled import SpeedScheduledResponse, identify_speed_scheduled
from tests.test_laws_identification import true_markov

T, N_JOINTS, NOISE = 600, 7, 1e-5


def reference() -> np.ndarray:
    t = np.arange(T)[:, None]
    return 0.1 * np.sin(8 * np.pi * t / T + np.arange(N_JOINTS)) + 0.1


def measure(u: np.ndarray, slowing: float, rng: np.random.Generator) -> np.ndarray:
    g = true_markov()
    schedule = friction_schedule(reference())
    start = u[:1]
    y = start + scheduled_output_change(g, -slowing * g, schedule, u - start)
    return y + NOISE * rng.standard_normal(y.shape)


def run(slowing: float, iterations: int) -> tuple[SpeedScheduledResponse, np.ndarray, np.ndarray]:
    """The paper's UCHAILC on the plant: the scheduled fit of iteration 1, the measured growth
    over k = 12-25 (or NaN), and the growth projected from iteration 1 on the per-joint and on
    the scheduled response (2, n)."""
    rng = np.random.default_rng(0)
    y_d = reference()
    law = Uchailc(UchailcParams(), N_JOINTS)
    state = law.initial_state(y_d, y_d)
    dither = binary_dither(T, N_JOINTS, 2e-3, seed=0)
    norms, projected = [], np.zeros((2, N_JOINTS))
    scheduled = None
    for k in range(iterations):
        sent = np.asarray(state.u) + (dither if k == 0 else 0.0)
        y = measure(sent, slowing, rng)
        norms.append(np.sqrt(np.mean((y_d - y)[1:] ** 2, axis=0)))
        if k == 0:
            own = identify_iteration(sent, y)
            scheduled = identify_speed_scheduled(sent, y, own)
            told = state.with_input(sent - dither)
            y = y - own.output_change(dither)
            projected = np.array(
                [
                    projected_growth(law, told, y, own, noise=own.noise_std),
                    projected_growth(law, told, y, own, noise=own.noise_std, plant=scheduled),
                ]
            )
            state = law.update(told, y)
        else:
            state = law.update(state.with_input(sent), y)
    assert scheduled is not None
    measured = measured_growth(norms, 11, 24) if iterations >= 25 else np.full(N_JOINTS, np.nan)
    return scheduled, measured, projected


def test_a_speed_dependent_response_is_found_out_of_sample_and_predicts_the_growth() -> None:
    """The held-out residual drops by 0.10-0.20 on A2, A3, A5, A6, by 0.03 on A7 and stays on A1
    and A4 (0.47-0.73 → 0.44-0.66); the
    split between g and f is not recovered (their sums 0.71-0.77 and -0.04 .. -0.07 against 1
    and -0.5: on one iteration the prior takes the average response), but its sign is. The law
    grows at 1.11-1.24 over k = 12-25; the per-joint response projects 1.15-1.45 (0.28 off on
    the worst joint), the scheduled one 1.11-1.35 (0.17 off): better, not within 0.05."""
    scheduled, measured, (per_joint, with_schedule) = run(0.5, 25)
    assert (scheduled.held_out < scheduled.held_out_plain - 0.05).sum() >= 4
    assert np.all(scheduled.held_out < scheduled.held_out_plain + 0.02)
    assert np.all(scheduled.scheduled.sum(axis=0) < 0.0)
    assert np.abs(with_schedule - measured).max() < 0.75 * np.abs(per_joint - measured).max()


def test_without_a_speed_dependence_the_schedule_adds_nothing() -> None:
    scheduled, _, _ = run(0.0, 1)
    assert scheduled.held_out == pytest.approx(scheduled.held_out_plain, abs=0.005)
    assert np.abs(scheduled.scheduled.sum(axis=0)).max() < 0.05


def test_the_response_follows_the_schedule_of_other_outputs() -> None:
    scheduled, _, _ = run(0.5, 1)
    at_rest = scheduled.at(np.zeros((T, N_JOINTS)))
    assert np.all(at_rest.schedule == 1.0)
    du = np.zeros((T, N_JOINTS))
    du[10:] = 1e-3
    step = at_rest.output_change(du)[-1]
    assert step == pytest.approx(1e-3 * (scheduled.markov + scheduled.scheduled).sum(axis=0))
    with pytest.raises(ValueError, match="expected shape"):
        scheduled.at(np.zeros((T - 1, N_JOINTS)))
    with pytest.raises(IdentificationError, match="expected two arrays"):
        identify_speed_scheduled(du[:, :3], du[:, :3], identify_iteration(du + 1e-3, du))
