"""Identification of lifted impulse responses from the differences of two iterations.

Plant per joint: a second-order servo sampled at 30 Hz, y(t+1) = Σ g[i] u(t-i) with the true
Markov parameters of :func:`true_markov` (one-step response 0.08-0.3 of the gain, settling in
about 15 samples, as the simulated iiwa's joints), plus a slow start-posture drift and white
measurement noise. The identification sees only (Δu, Δy) of two iterations, as the daemon does.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from controller.laws.identification import (
    IdentificationError,
    binary_dither,
    friction_schedule,
    identify_response,
    identify_scheduled,
    scheduled_output_change,
)

T, N_JOINTS = 721, 7


def true_markov(n_taps: int = 40) -> np.ndarray:
    """Markov parameters (n_taps, 7): DC gain 1, poles 0.35-0.85."""
    columns = []
    for j in range(N_JOINTS):
        pole = 0.35 + 0.07 * j
        impulse = signal.lfilter([1.0 - pole], [1.0, -pole], np.r_[1.0, np.zeros(n_taps - 1)])
        smoothed = np.convolve(impulse, [0.5, 0.5])[:n_taps]
        columns.append(smoothed / smoothed.sum())
    return np.column_stack(columns)


def plant_difference(du: np.ndarray, rng: np.random.Generator, noise: float) -> np.ndarray:
    """Δy(t) for the input change du(t): Δy(t+1) = Σ g[i] du(t-i) + drift + noise."""
    g = true_markov()
    response = np.column_stack([signal.lfilter(g[:, j], [1.0], du[:, j]) for j in range(N_JOINTS)])
    dy = np.zeros_like(du)
    dy[1:] = response[:-1]
    t = np.arange(T)[:, None]
    drift = 8e-4 * np.exp(-t / 90.0) * rng.uniform(-1.0, 1.0, N_JOINTS)
    return dy + drift + noise * rng.standard_normal(du.shape)


def test_recovers_markov_parameters_from_a_dithered_iteration_pair() -> None:
    rng = np.random.default_rng(0)
    smooth_update = 0.01 * np.sin(2 * np.pi * np.arange(T) / 240.0)[:, None] * np.ones(N_JOINTS)
    du = smooth_update - binary_dither(T, N_JOINTS, 1e-3, seed=3)
    response = identify_response(du, plant_difference(du, rng, noise=1e-4))
    g = true_markov()
    error = np.linalg.norm(response.markov - g, axis=0) / np.linalg.norm(g, axis=0)
    assert error.max() < 0.05
    assert np.allclose(response.dc_gain, 1.0, atol=0.05)
    assert response.reliable
    assert (response.residual < 0.5).all()
    assert np.allclose(response.noise_std, 1e-4, rtol=0.2)


def test_one_step_plant_has_its_whole_response_in_the_first_markov_parameter() -> None:
    du = binary_dither(T, N_JOINTS, 1e-3, seed=1)
    dy = np.zeros_like(du)
    dy[1:] = 0.7 * du[:-1]  # u(t) shows in y(t+1) only
    response = identify_response(du, dy, n_taps=10, drift_terms=0)
    assert response.markov[0] == pytest.approx(np.full(N_JOINTS, 0.7), abs=1e-6)
    assert np.abs(response.markov[1:]).max() < 1e-6
    assert response.residual.max() < 1e-6


def test_lifted_matrix_is_lower_triangular_toeplitz_and_agrees_with_predict() -> None:
    rng = np.random.default_rng(2)
    du = binary_dither(T, N_JOINTS, 1e-3, seed=2)
    response = identify_response(du, plant_difference(du, rng, noise=1e-5))
    lifted = response.lifted(4, T)
    assert lifted.shape == (T, T)
    assert np.array_equal(lifted, np.tril(lifted))
    assert lifted[10, 7] == response.markov[3, 4]
    assert lifted[5, 5] == response.markov[0, 4]
    assert lifted @ du[:, 4] == pytest.approx(response.predict(du)[:, 4], abs=1e-15)


def test_frequency_response_at_zero_is_the_gain_at_rest() -> None:
    du = binary_dither(T, N_JOINTS, 1e-3, seed=4)
    response = identify_response(du, plant_difference(du, np.random.default_rng(4), 1e-5))
    at_rest = response.frequency_response([0.0])[0]
    assert at_rest.real == pytest.approx(response.dc_gain, rel=1e-12)
    assert np.abs(at_rest.imag).max() < 1e-12


def test_a_smooth_input_change_is_flagged_as_not_reliable() -> None:
    rng = np.random.default_rng(5)
    du = 0.01 * np.sin(2 * np.pi * np.arange(T) / 240.0)[:, None] * np.ones(N_JOINTS)
    response = identify_response(du, plant_difference(du, rng, noise=1e-4))
    assert response.excitation.max() < 0.1
    assert not response.reliable


def test_binary_dither_is_seeded_bounded_and_quiet_at_both_ends() -> None:
    first = binary_dither(100, 3, [1e-3, 2e-3, 0.0], seed=7, quiet=4)
    assert np.array_equal(first, binary_dither(100, 3, [1e-3, 2e-3, 0.0], seed=7, quiet=4))
    assert not np.array_equal(first, binary_dither(100, 3, [1e-3, 2e-3, 0.0], seed=8, quiet=4))
    assert set(np.abs(first[4:96, 0])) == {1e-3}
    assert set(np.abs(first[4:96, 1])) == {2e-3}
    assert not first[:, 2].any()
    assert not first[:4].any()
    assert not first[96:].any()


@pytest.mark.parametrize(
    ("du", "dy", "message"),
    [
        (np.zeros((T, 2)), np.zeros((T, 3)), "same shape"),
        (np.full((T, 2), np.nan), np.zeros((T, 2)), "non-finite"),
        (np.ones((50, 2)), np.zeros((50, 2)), "too short"),
        (np.c_[np.ones(T), np.zeros(T)], np.zeros((T, 2)), r"joint\(s\) \[2\]"),
    ],
)
def test_bad_data_raise_identification_error(du: np.ndarray, dy: np.ndarray, message: str) -> None:
    with pytest.raises(IdentificationError, match=message):
        identify_response(du, dy)


def test_identification_error_is_a_value_error() -> None:
    assert issubclass(IdentificationError, ValueError)


def scheduled_plant_difference(du: np.ndarray, schedule: np.ndarray) -> np.ndarray:
    """Δy of a time-varying plant: Δy(t+1) = Σ (g[i] + s(t+1) f[i]) du(t-i), f = slower - g.

    Where s = 1 (the joint stands or reverses) the response is a slower servo's (pole 0.9), as
    a steep friction law makes it; where s = 0 it is :func:`true_markov`'s.
    """
    g = true_markov()
    slow = signal.lfilter([0.1], [1.0, -0.9], np.r_[1.0, np.zeros(g.shape[0] - 1)])
    f = slow[:, None] / slow.sum() - g
    dy = np.zeros_like(du)
    for j in range(N_JOINTS):
        dy[1:, j] = signal.lfilter(g[:, j], [1.0], du[:-1, j]) + schedule[1:, j] * signal.lfilter(
            f[:, j], [1.0], du[:-1, j]
        )
    return dy


def test_friction_schedule_is_one_at_rest_and_a_half_at_the_speed_scale() -> None:
    speed = 0.08 / 30.0
    t = np.arange(T)
    path = np.column_stack([np.zeros(T), speed * t, np.sin(2 * np.pi * t / T)])
    schedule = friction_schedule(path, speed)
    assert np.allclose(schedule[:, 0], 1.0)
    assert np.allclose(schedule[10:-10, 1], 0.5, atol=1e-3)
    # the sine turns at T / 4 and 3 T / 4 (s = 1 there) and runs fastest at T / 2 (3.3 speed)
    assert schedule[T // 4, 2] > 0.99
    assert schedule[T // 2, 2] < 0.09
    with pytest.raises(IdentificationError, match="speed"):
        friction_schedule(path, 0.0)


def test_scheduled_fit_predicts_a_held_out_change_of_a_time_varying_plant_better() -> None:
    t = np.arange(T)
    path = 0.3 * np.sin(2 * np.pi * (1 + np.arange(N_JOINTS))[None, :] * t[:, None] / T)
    schedule = friction_schedule(path)
    smooth = 0.01 * np.sin(2 * np.pi * t / 240.0)[:, None] * np.ones(N_JOINTS)
    du = smooth - binary_dither(T, N_JOINTS, 2e-3, seed=3)  # as u_2 - u_1 of noilc
    dy = scheduled_plant_difference(du, schedule)
    slow_change = 0.004 * np.cos(2 * np.pi * t / 180.0) * np.sin(np.pi * t / T)
    du_held = slow_change[:, None] + binary_dither(T, N_JOINTS, 1e-3, seed=5)  # another step
    dy_held = scheduled_plant_difference(du_held, schedule)
    fit = identify_scheduled(du, dy, schedule, n_taps=40, drift_terms=0)
    plain = identify_response(du, dy, n_taps=40, drift_terms=0)

    def error(prediction: np.ndarray) -> np.ndarray:
        return np.linalg.norm(dy_held - prediction, axis=0) / np.linalg.norm(dy_held, axis=0)

    scheduled_error = error(scheduled_output_change(fit.markov, fit.scheduled, schedule, du_held))
    plain_error = error(plain.output_change(du_held))
    assert plain_error.min() > 0.03  # one FIR cannot be both responses: 0.04-0.09
    assert scheduled_error.max() < 1e-3  # the plant is in the model's class (no noise): 1e-4
    assert (fit.residual < 1e-3).all()
    g = true_markov()
    assert np.abs(fit.markov.sum(axis=0) - g.sum(axis=0)).max() < 0.02  # gain at rest, s = 0
