"""GMM fit and Gaussian mixture regression, eqs. (3)-(7) (controller.trajectories.gmr)."""

from __future__ import annotations

import numpy as np
import pytest

from controller.trajectories.gmr import GaussianMixture, fit_gmm, regress

NOISE = 0.005  # m, standard deviation of the demonstrations' noise


def _truth(t: np.ndarray) -> np.ndarray:
    return np.column_stack(
        [0.1 * np.sin(2 * np.pi * t / 9.0), 0.05 * np.cos(2 * np.pi * t / 4.5) + 0.02 * t]
    )


@pytest.fixture(scope="module")
def noisy_fit() -> tuple[GaussianMixture, np.ndarray, np.ndarray]:
    """Five noisy 9 s demonstrations of a known smooth function at 100 Hz, fitted by BIC."""
    rng = np.random.default_rng(1)
    t = np.arange(901) / 100.0
    samples = [_truth(t) + NOISE * rng.standard_normal((t.size, 2)) for _ in range(5)]
    mixture = fit_gmm(np.tile(t, 5), np.concatenate(samples), candidates=range(2, 21))
    query = np.arange(271) / 30.0
    mean, covariance = regress(mixture, query)
    return mixture, mean - _truth(query), covariance


def test_gmr_recovers_a_smooth_function_within_3_mm(
    noisy_fit: tuple[GaussianMixture, np.ndarray, np.ndarray],
) -> None:
    _, error, _ = noisy_fit
    assert np.abs(error).max() < 0.6 * NOISE
    assert np.sqrt(np.mean(error**2)) < 0.2 * NOISE


def test_gmr_variance_is_the_demonstrations_noise(
    noisy_fit: tuple[GaussianMixture, np.ndarray, np.ndarray],
) -> None:
    _, _, covariance = noisy_fit
    sigma = np.sqrt(np.diagonal(covariance, axis1=1, axis2=2))
    np.testing.assert_allclose(np.median(sigma, axis=0), NOISE, rtol=0.2)


def test_bic_chooses_among_the_candidates_and_records_them(
    noisy_fit: tuple[GaussianMixture, np.ndarray, np.ndarray],
) -> None:
    mixture, _, _ = noisy_fit
    assert sorted(mixture.bic) == list(range(2, 21))
    assert mixture.bic[mixture.n_components] == min(mixture.bic.values())
    assert mixture.weights.sum() == pytest.approx(1.0)


def test_one_gaussian_regresses_the_least_squares_line() -> None:
    rng = np.random.default_rng(2)
    t = rng.uniform(0.0, 9.0, 2000)
    x = 0.3 * t + 0.1 + 0.01 * rng.standard_normal(t.size)
    mixture = fit_gmm(t, x[:, None], n_components=1)
    mean, covariance = regress(mixture, np.array([0.0, 9.0]))
    slope, intercept = np.polyfit(t, x, 1)
    residual = np.var(x - (slope * t + intercept))
    np.testing.assert_allclose(mean[:, 0], [intercept, intercept + 9.0 * slope], atol=1e-5)
    # eq. (4d); EM's covariance regularisation (1e-6 of the standardised variance) adds 1 %
    np.testing.assert_allclose(covariance[:, 0, 0], residual, rtol=0.02)
    assert mixture.bic == {}


def test_the_fit_is_deterministic() -> None:
    rng = np.random.default_rng(5)
    t = np.tile(np.linspace(0.0, 9.0, 91), 3)
    x = _truth(t) + 0.01 * rng.standard_normal((t.size, 2))
    first = fit_gmm(t, x, candidates=range(2, 8), random_state=7)
    second = fit_gmm(t, x, candidates=range(2, 8), random_state=7)
    np.testing.assert_array_equal(first.means, second.means)
    np.testing.assert_array_equal(first.covariances, second.covariances)
