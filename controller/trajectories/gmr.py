"""Gaussian mixture model over (t, xi) and Gaussian mixture regression of xi on t, eqs. (3)-(7).

The GMM of eq. (3) is fitted with scikit-learn's ``GaussianMixture`` (EM with full covariances,
regularisation and the BIC), which is well tested and maintained; it is initialised the way
trajectory GMMs usually are, from Z consecutive time slices of the data, which is deterministic
and finds far better optima than k-means on this elongated data. The regression, eqs. (4)-(7),
is a few lines of numpy written here, so that each equation can be read next to the paper.

Before fitting, every column is standardised (zero mean, unit variance) so that seconds, radians
and metres weigh alike and the covariance regularisation is scale-free; the fitted parameters
are mapped back to the original units, which is exact for an affine change of variables.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["GaussianMixture", "fit_gmm", "regress"]


@dataclass(frozen=True)
class GaussianMixture:
    """A fitted mixture over (t, xi), eq. (3).

    Attributes
    ----------
    weights : ndarray, shape (Z,)
        Priors pi_z, summing to 1.
    means : ndarray, shape (Z, 1 + D)
        mu_z; column 0 is time (s), the others xi in their units.
    covariances : ndarray, shape (Z, 1 + D, 1 + D)
        Sigma_z.
    bic : Mapping[int, float]
        BIC of every number of components tried (standardised data); empty if it was given.
    """

    weights: NDArray[np.float64]
    means: NDArray[np.float64]
    covariances: NDArray[np.float64]
    bic: Mapping[int, float]

    @property
    def n_components(self) -> int:
        """Z, the number of Gaussian components."""
        return int(self.weights.size)


def fit_gmm(
    t: ArrayLike,
    xi: ArrayLike,
    n_components: int | None = None,
    candidates: Sequence[int] = tuple(range(2, 16)),
    random_state: int = 0,
) -> GaussianMixture:
    """Fit the GMM of eq. (3) to samples of (t, xi) by EM.

    Parameters
    ----------
    t : array_like, shape (N,), s
        Sample times of all demonstrations, stacked.
    xi : array_like, shape (N, D)
        The samples' values (e.g. poses, eq. (2)).
    n_components : int, optional
        Z. If not given, the Z in ``candidates`` with the lowest BIC is used.
    candidates : sequence of int
        Numbers of components to try when ``n_components`` is not given.
    random_state : int
        Seed passed to EM. The initialisation is time-based and deterministic (the samples,
        ordered by time, split into Z equal groups give the initial means and covariances), so
        the fit is the same for the same data whatever the seed.

    Returns
    -------
    GaussianMixture
        In the units of ``t`` and ``xi``.
    """
    from sklearn.mixture import GaussianMixture as SklearnMixture
    from threadpoolctl import threadpool_limits

    samples = np.column_stack([np.asarray(t, dtype=np.float64), np.asarray(xi, dtype=np.float64)])
    if samples.shape[0] < 2 or not np.all(np.isfinite(samples)):
        raise ValueError("need at least two finite samples")
    centre = samples.mean(axis=0)
    spread = samples.std(axis=0)
    spread[spread == 0.0] = 1.0
    standard = (samples - centre) / spread

    def fit(z: int) -> SklearnMixture:
        bins = np.array_split(standard[np.argsort(standard[:, 0], kind="stable")], z)
        means = np.array([chunk.mean(axis=0) for chunk in bins])
        covariances = np.array([np.cov(chunk.T) + 1e-3 * np.eye(chunk.shape[1]) for chunk in bins])
        return SklearnMixture(
            n_components=z,
            covariance_type="full",
            reg_covar=1e-6,
            max_iter=1000,
            weights_init=np.full(z, 1.0 / z),
            means_init=means,
            precisions_init=np.linalg.inv(covariances),
            random_state=random_state,
        ).fit(standard)

    bic: dict[int, float] = {}
    # 7x7 covariances: one BLAS thread is faster than several, which only contend.
    with threadpool_limits(limits=1):
        if n_components is None:
            if not candidates:
                raise ValueError("no candidate numbers of components")
            fits = {z: fit(z) for z in candidates}
            bic = {z: float(mixture.bic(standard)) for z, mixture in fits.items()}
            best = fits[min(bic, key=bic.__getitem__)]
        else:
            best = fit(n_components)
    scale = np.outer(spread, spread)
    return GaussianMixture(
        weights=np.asarray(best.weights_, dtype=np.float64),
        means=np.asarray(best.means_, dtype=np.float64) * spread + centre,
        covariances=np.asarray(best.covariances_, dtype=np.float64) * scale,
        bic=MappingProxyType(bic),
    )


def regress(
    mixture: GaussianMixture, t: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Conditional mean and covariance of xi given t, eqs. (4)-(7).

    Parameters
    ----------
    mixture : GaussianMixture
        Fitted over (t, xi).
    t : array_like, shape (T,), s
        Query times.

    Returns
    -------
    mean : ndarray, shape (T, D)
        mu_hat_t = E(xi | t), eq. (5).
    covariance : ndarray, shape (T, D, D)
        Sigma_hat_t = D(xi | t), eq. (6); p(xi | t) ~ N(mean, covariance), eq. (7).
    """
    times = np.asarray(t, dtype=np.float64)
    mu_t = mixture.means[:, 0]  # (Z,)
    mu_xi = mixture.means[:, 1:]  # (Z, D)
    sigma_tt = mixture.covariances[:, 0, 0]  # (Z,)
    sigma_xit = mixture.covariances[:, 1:, 0]  # (Z, D)
    sigma_xixi = mixture.covariances[:, 1:, 1:]  # (Z, D, D)

    offset = times[:, None] - mu_t[None, :]  # (T, Z)
    log_density = -0.5 * (offset**2 / sigma_tt + np.log(2.0 * np.pi * sigma_tt))
    log_weighted = np.log(mixture.weights) + log_density
    log_weighted -= log_weighted.max(axis=1, keepdims=True)
    h = np.exp(log_weighted)
    h /= h.sum(axis=1, keepdims=True)  # eq. (4b)

    gain = sigma_xit / sigma_tt[:, None]  # Sigma_xit,z Sigma_tt,z^-1, (Z, D)
    mu_bar = mu_xi[None, :, :] + offset[:, :, None] * gain[None, :, :]  # eq. (4c)
    sigma_bar = sigma_xixi - np.einsum("zi,zj->zij", gain, sigma_xit)  # eq. (4d)
    mean = np.einsum("tz,tzi->ti", h, mu_bar)  # eq. (5)
    second_moment = np.einsum("tz,tzi,tzj->tij", h, mu_bar, mu_bar) + np.einsum(
        "tz,zij->tij", h, sigma_bar
    )
    covariance = second_moment - np.einsum("ti,tj->tij", mean, mean)  # eq. (6)
    return mean, covariance
