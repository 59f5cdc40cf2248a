"""The convergence predictor against the laws run on a lagging servo.

Plant per joint: y(t+1) = y(0) + Σ g[i] (u(t-i) - y(0)) with the Markov parameters of
``test_laws_identification.true_markov`` (one-step response 0.17-0.5 of the gain, settling in
about 15 samples), plus seeded white noise of 1e-5 rad on every measurement, which excites every
frequency in every iteration as a patient does. The laws run on it through their real
``update``; the predictor sees only the true response, as if identified exactly.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from controller.laws import LawState, Mfailc, MfailcParams, Uchailc, UchailcParams
from controller.laws.identification import ImpulseResponse
from controller.laws.predictor import (
    frozen_gains,
    iteration_matrices,
    measured_growth,
    predict_stability,
    project_errors,
    projected_growth,
)
from controller.safety import GuardPolicy, SafetyLimits, guard_input
from tests.test_laws_identification import true_markov

T, N_JOINTS, NOISE = 300, 7, 1e-5


def exact_response() -> ImpulseResponse:
    zeros = np.zeros(N_JOINTS)
    return ImpulseResponse(
        markov=true_markov(), residual=zeros, excitation=zeros + 10.0, noise_std=zeros,
        decay=zeros, samples=T,
    )  # fmt: skip


def reference() -> np.ndarray:
    t = np.arange(T)[:, None]
    return 0.2 * np.sin(2 * np.pi * t / T + np.arange(N_JOINTS)) + 0.1


def servo(u: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    start = u[:1]
    g = true_markov()
    moved = np.column_stack(
        [signal.lfilter(g[:, j], [1.0], u[:, j] - start[0, j]) for j in range(N_JOINTS)]
    )
    y = np.repeat(start, T, axis=0)
    y[1:] += moved[:-1]
    return y + NOISE * rng.standard_normal(y.shape)


def run(
    law: Mfailc | Uchailc, iterations: int
) -> tuple[list[np.ndarray], list[tuple[LawState, np.ndarray]]]:
    """RMS errors (read one sample ahead) per iteration, and the states before each update."""
    rng = np.random.default_rng(0)
    y_d = reference()
    state = law.initial_state(y_d, y_d)
    norms, states = [], []
    for _ in range(iterations):
        y = servo(np.asarray(state.u), rng)
        norms.append(np.sqrt(np.mean((y_d - y)[1:] ** 2, axis=0)))
        states.append((state, y))
        state = law.update(state, y)
    return norms, states


def test_mfailc_map_is_one_minus_learning_gain_times_the_response() -> None:
    law = Mfailc(MfailcParams(rho=0.6, lam=0.01, phi1=3.0), N_JOINTS)
    state = law.initial_state(reference(), reference())
    omega = np.linspace(0.0, np.pi, 9)
    gains = frozen_gains(law, state).quantile(0.5)
    matrices = iteration_matrices(law, gains, exact_response(), omega)
    learning = 0.6 * 3.0 / (0.01 + 9.0)
    expected = 1.0 - learning * exact_response().frequency_response(omega)
    assert matrices.shape == (9, N_JOINTS, 1, 1)
    assert matrices[..., 0, 0] == pytest.approx(expected, abs=1e-12)


def test_uchailc_without_compensation_or_high_order_predicts_what_mfailc_does() -> None:
    uchailc = Uchailc(UchailcParams(compensation=False, alpha=(1.0,), mu=(1.0,)), N_JOINTS)
    mfailc = Mfailc(MfailcParams(eta=0.6, mu=0.02, rho=0.9, lam=0.01), N_JOINTS)
    y_d = reference()
    a = predict_stability(uchailc, uchailc.initial_state(y_d, y_d), exact_response())
    b = predict_stability(mfailc, mfailc.initial_state(y_d, y_d), exact_response())
    assert a.per_joint == pytest.approx(b.per_joint, abs=1e-12)


def test_uchailc_with_the_papers_parameters_grows_at_the_predicted_rate() -> None:
    """Measured over k = 11..26, while the error is small enough for (19) never to fire (by
    k = 40 it is 0.2 rad, resets fire and the estimates wander)."""
    law = Uchailc(UchailcParams(), N_JOINTS)
    norms, states = run(law, 26)
    state, _ = states[1]
    prediction = predict_stability(law, state, exact_response())
    measured = measured_growth(norms, 10, 25)
    assert prediction.growth > 1.1
    assert measured.max() > 1.1
    assert prediction.per_joint == pytest.approx(measured, abs=0.05)


@pytest.mark.parametrize("phi1", [3.0, 7.3])
def test_mfailc_decays_at_the_projected_rate(phi1: float) -> None:
    law = Mfailc(MfailcParams(rho=0.6, lam=0.01, phi1=phi1), N_JOINTS)
    norms, states = run(law, 12)
    state, y = states[0]
    projected = project_errors(law, state, y, exact_response(), 11)
    assert projected[0] == pytest.approx(norms[0], rel=0.01)
    predicted = measured_growth(projected, 2, 11)
    assert predicted == pytest.approx(measured_growth(norms, 2, 11), abs=0.02)
    assert predict_stability(law, state, exact_response()).growth < 1.001


def test_growth_is_fitted_as_the_geometric_rate_per_iteration() -> None:
    norms = np.column_stack((0.9 ** np.arange(10), 3.0 * 1.2 ** np.arange(10)))
    assert measured_growth(norms, 2, 9) == pytest.approx([0.9, 1.2], rel=1e-12)


def test_prediction_refuses_a_response_with_other_joints() -> None:
    law = Mfailc(MfailcParams(), 3)
    y_d = reference()[:, :3]
    with pytest.raises(ValueError, match="expected 3 joints"):
        predict_stability(law, law.initial_state(y_d, y_d), exact_response())


def test_projection_with_the_fresh_noise_grows_from_zero_as_the_run_does() -> None:
    """From no error at all, the noise-free projection stays at zero; with the run's fresh noise
    (1e-5 rad per sample, which the law learns from) the paper's UCHAILC grows as it does on the
    servo, measured over k = 11..26 (1.23-1.25 projected, 1.24-1.26 run)."""
    law = Uchailc(UchailcParams(), N_JOINTS)
    norms, _ = run(law, 26)
    y_d = reference()
    state = law.initial_state(y_d, y_d)
    noise_free = project_errors(law, state, y_d, exact_response(), 25)
    noisy = project_errors(law, state, y_d, exact_response(), 25, noise=np.full(N_JOINTS, NOISE))
    assert np.all(noise_free == 0.0)
    assert measured_growth(noisy, 10, 25) == pytest.approx(measured_growth(norms, 10, 25), abs=0.05)
    assert np.all(measured_growth(noisy, 10, 25) > 1.2)


def test_projection_through_the_guard_predicts_the_saturated_growth() -> None:
    """The paper's UCHAILC behind a guard whose step limit the reference uses 60 % of: from
    k = 11 on its growing input saturates (tens to hundreds of the 300 samples), the law learns
    from the input sent, and the error grows at 1.08-1.15 over k = 12-25 where the unguarded
    map says 1.24. The projection through the same guard, from iteration 1 with the fresh noise,
    predicts it within 0.05 per joint (it runs 0.00-0.04 low: φ̂ and ψ̂ stay frozen in it)."""
    y_d = reference()
    step = np.abs(np.diff(y_d, axis=0)).max(axis=0)
    limits = SafetyLimits(
        position_min=np.full(N_JOINTS, -3.0), position_max=np.full(N_JOINTS, 3.0),
        max_step=step / 0.6, tracking_error_max=np.full(N_JOINTS, 1.0),
        joint_names=tuple(f"A{j + 1}" for j in range(N_JOINTS)),
    )  # fmt: skip

    def guard(u: np.ndarray) -> np.ndarray:
        return guard_input(u, y_d[0], limits, GuardPolicy.SATURATE)[0]

    law = Uchailc(UchailcParams(), N_JOINTS)
    rng = np.random.default_rng(0)
    state = law.initial_state(y_d, y_d)
    norms, saturated, first = [], [], None
    for _ in range(25):
        sent = guard(np.asarray(state.u))
        saturated.append(int((sent != state.u).any(axis=1).sum()))
        y = servo(sent, rng)
        norms.append(np.sqrt(np.mean((y_d - y)[1:] ** 2, axis=0)))
        told = state.with_input(sent)
        first = (told, y) if first is None else first
        state = law.update(told, y)
    assert first is not None
    measured = measured_growth(norms, 11, 24)
    noise = np.full(N_JOINTS, NOISE)
    guarded = projected_growth(law, *first, exact_response(), guard=guard, noise=noise)
    unguarded = projected_growth(law, *first, exact_response(), noise=noise)
    assert min(saturated[11:]) > 10
    assert guarded == pytest.approx(measured, abs=0.05)
    assert np.all(unguarded > measured + 0.08)
    assert np.all(predict_stability(law, law.update(*first), exact_response()).per_joint > 1.2)
