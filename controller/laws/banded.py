"""The lifted FIR model of one joint as a banded matrix, and the banded least-squares step on it.

A joint whose sampled response to its input is the FIR (Markov parameters) h[0], ..., h[b], with
y(t) = sum_i h[i] u(t - i), has over an iteration of T samples the lifted model y = G u with G the
(T, T) lower-triangular Toeplitz matrix G[t, s] = h[t - s] (zero where t - s > b or < 0). G has b
sub-diagonals, so GᵀG, and every normal matrix of norm-optimal ILC built from it, is a symmetric
band matrix with b super-diagonals: it is stored in LAPACK's upper band form ``ab`` of shape
(b + 1, T), ``ab[b - m, c] = H[c - m, c]``, factorised by a banded Cholesky in O(T b²) and solved
in O(T b), instead of the O(T³) and O(T²) of the dense matrix.

Pure numpy and scipy. Signals are (T, n) arrays, one column per joint; the model ``h`` is
(n_taps, n), one FIR per column, n_taps = b + 1.
"""

from __future__ import annotations

from contextlib import AbstractContextManager

import numpy as np
from scipy.linalg import cho_solve_banded, cholesky_banded
from threadpoolctl import ThreadpoolController

from controller.laws.state import FloatArray

_BLAS: list[ThreadpoolController] = []
"""The process's BLAS libraries, found once (finding them reads /proc, 10 ms)."""


def single_blas_thread() -> AbstractContextManager[object]:
    """A context in which BLAS and LAPACK run on one thread.

    The band matrices are n_taps wide: one thread is faster than several, which only contend
    (on a loaded two-core machine a banded Cholesky of T = 1800 took 0.1-2 s with the default
    threads and 1 ms with one).
    """
    if not _BLAS:
        _BLAS.append(ThreadpoolController())
    limited: AbstractContextManager[object] = _BLAS[0].limit(limits=1, user_api="blas")
    return limited


def lifted_apply(h: FloatArray, x: FloatArray) -> FloatArray:
    """G x for every column: out[t, j] = sum_i h[i, j] x[t - i, j], x taken as 0 before t = 0.

    Parameters
    ----------
    h : ndarray, shape (n_taps, n), the FIR of each column.
    x : ndarray, shape (T, n)

    Returns
    -------
    ndarray, shape (T, n)
    """
    n_samples = x.shape[0]
    out = np.empty(x.shape)
    for j in range(x.shape[1]):
        out[:, j] = np.convolve(x[:, j], h[:, j])[:n_samples]
    return out


def lifted_transpose_apply(h: FloatArray, e: FloatArray) -> FloatArray:
    """Gᵀ e for every column: out[s, j] = sum_i h[i, j] e[s + i, j], e taken as 0 after T - 1.

    Parameters
    ----------
    h : ndarray, shape (n_taps, n)
    e : ndarray, shape (T, n)

    Returns
    -------
    ndarray, shape (T, n)
    """
    n_samples = e.shape[0]
    out = np.empty(e.shape)
    for j in range(e.shape[1]):
        out[::-1, j] = np.convolve(e[::-1, j], h[:, j])[:n_samples]
    return out


def normal_band(h: FloatArray, n_samples: int, q: float, r: float, smoothing: float) -> FloatArray:
    """The band of H = q GᵀG + r I + smoothing DᵀD of one joint, upper form.

    D is the (T - 1, T) first difference, so DᵀD penalises the change of the update from one
    sample to the next.

    Parameters
    ----------
    h : ndarray, shape (n_taps,), the joint's FIR.
    n_samples : int, T.
    q, r, smoothing : weights, q > 0, r > 0, smoothing >= 0.

    Returns
    -------
    ndarray, shape (max(n_taps, 2), T), ``ab[b - m, c] = H[c - m, c]``.
    """
    n_taps = max(h.size, 2)
    taps = np.zeros(n_taps)
    taps[: h.size] = h
    b = n_taps - 1
    ab = np.zeros((n_taps, n_samples))
    # (GᵀG)[c - m, c] = sum_l h[l] h[l + m] over the outputs t = c + l that exist (t <= T - 1).
    room = np.arange(n_samples - 1, -1, -1)  # T - 1 - c
    for m in range(n_taps):
        partial = np.cumsum(taps[: n_taps - m] * taps[m:])
        ab[b - m] = q * partial[np.minimum(room, n_taps - 1 - m)]
        ab[b - m, :m] = 0.0
    add_weights(ab, r, smoothing)
    return ab


def add_weights(ab: FloatArray, r: float, smoothing: float) -> None:
    """Add r I + smoothing DᵀD (D the (T - 1, T) first difference) to the upper band ``ab``
    (b + 1, T), b >= 1, in place."""
    b = ab.shape[0] - 1
    ab[b] += r
    if smoothing > 0.0:
        ab[b, 1:-1] += 2.0 * smoothing
        ab[b, [0, -1]] += smoothing
        ab[b - 1, 1:] -= smoothing


def band_matvec(ab: FloatArray, x: FloatArray) -> FloatArray:
    """H x for a symmetric H in upper band form ``ab`` (b + 1, T) and x of shape (T,)."""
    b = ab.shape[0] - 1
    out: FloatArray = ab[b] * x
    for m in range(1, b + 1):
        upper = ab[b - m, m:]  # H[c - m, c] for c = m..T-1
        out[:-m] += upper * x[m:]
        out[m:] += upper * x[:-m]
    return out


class BandCholesky:
    """The banded Cholesky factor of one joint's normal matrix, solving H x = rhs in O(T b).

    Parameters
    ----------
    ab : ndarray, shape (b + 1, T), H in upper band form (see :func:`normal_band`).

    Raises
    ------
    numpy.linalg.LinAlgError
        If H is not positive definite.
    """

    def __init__(self, ab: FloatArray) -> None:
        self.ab = ab
        self._factor = cholesky_banded(ab, lower=False)

    def solve(self, rhs: FloatArray) -> FloatArray:
        """x with H x = rhs, rhs of shape (T,) or (T, m)."""
        solution: FloatArray = cho_solve_banded((self._factor, False), rhs)
        return solution

    def solve_in_box(
        self, rhs: FloatArray, low: FloatArray, high: FloatArray, max_rounds: int = 30
    ) -> tuple[FloatArray, int]:
        """The minimiser of ½ xᵀHx - rhsᵀx with low <= x <= high (primal-dual active set).

        Each round guesses the samples held at a bound from the last iterate and its multipliers
        μ = rhs - Hx (a sample goes to its upper bound where x + μ/H_ss > high, to its lower bound
        where x + μ/H_ss < low), solves the free samples with the held ones fixed (the reduced
        matrix is a band matrix no wider than H) and stops when the guess repeats: then x is the
        exact box minimiser (the KKT conditions hold). After ``max_rounds`` without that, the
        last iterate is clipped into the box, which is feasible but not optimal.

        Parameters
        ----------
        rhs : ndarray, shape (T,)
        low, high : ndarray, shape (T,), low <= high (may be ±inf).
        max_rounds : int, most active-set rounds.

        Returns
        -------
        x : ndarray, shape (T,), inside [low, high].
        held : int, number of samples at a bound.
        """
        b = self.ab.shape[0] - 1
        diagonal = self.ab[b]
        x = self.solve(rhs)
        multiplier = np.zeros_like(x)
        at_high = np.zeros(x.size, dtype=bool)
        at_low = np.zeros(x.size, dtype=bool)
        for _ in range(max_rounds):
            trial = x + multiplier / diagonal
            new_high, new_low = trial > high, trial < low
            if np.array_equal(new_high, at_high) and np.array_equal(new_low, at_low):
                break
            at_high, at_low = new_high, new_low
            held = at_high | at_low
            if not held.any():
                x = self.solve(rhs)
                multiplier = np.zeros_like(x)
                continue
            x = np.where(at_high, high, np.where(at_low, low, 0.0))
            free = np.flatnonzero(~held)
            if free.size:
                reduced = cholesky_banded(_reduced_band(self.ab, free), lower=False)
                reduced_rhs = rhs[free] - band_matvec(self.ab, x)[free]
                x[free] = cho_solve_banded((reduced, False), reduced_rhs)
            multiplier = np.where(held, rhs - band_matvec(self.ab, x), 0.0)
        clipped = np.clip(x, low, high)
        return clipped, int(((clipped == low) | (clipped == high)).sum())


def _reduced_band(ab: FloatArray, keep: np.ndarray) -> FloatArray:
    """The band of H[keep][:, keep] (keep sorted); its width is at most H's."""
    b = ab.shape[0] - 1
    out = np.zeros((b + 1, keep.size))
    for m in range(b + 1):
        cols = np.arange(m, keep.size)
        rows = keep[cols - m]
        distance = keep[cols] - rows
        inside = distance <= b
        out[b - m, cols[inside]] = ab[b - distance[inside], keep[cols[inside]]]
    return out
