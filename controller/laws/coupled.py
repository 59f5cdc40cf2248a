"""A coupled (multi-joint) response identified from one dithered iteration, one output at a time.

The per-joint response of :mod:`controller.laws.identification` explains each joint's output by
its own input only. The coupled model adds, for every output joint j, the response to the other
joints' inputs:

    Δy_j(t+1) = Σ_m Σ_{i=0}^{n_jm - 1} g_jm[i] Δu_m(t-i) + noise,   n_jj own taps, n_jm cross taps,

fitted on the same data and bands as :func:`~controller.laws.identification.identify_iteration`
(u and y relative to the start posture; the high band above 0.1 Nyquist at full weight, the band
below at ``LOW_BAND_WEIGHT``). Each output row is its own least-squares problem with
n_jj + (n - 1) n_jm parameters (40 + 6 x 10 = 100 by default, against T - 1 = 270 samples of the
9-s drinking iteration and 720 of the circle's): the full 7 x 7 x 40 model of 1960 parameters is
not needed to ask whether the other joints' inputs explain part of an output.

Estimator: ridge regression under a Gaussian prior, g_jj ~ N(0, c K), g_jm ~ N(0, c s K') with K
the TC kernel λ^max(i, i') at the decay the per-joint fit chose for joint j (``own.decay``) and K'
its first n_jm rows and columns. The noise-to-prior ratio σ²/c and the cross scale s (s = 0 is the
per-joint model) are chosen per output joint by held-out error: the fitted samples are cut into
blocks of ``FOLD_BLOCK`` samples, every ``FOLDS``-th block is held out in turn, and the pair with
the smallest held-out residual is refitted on all samples. ``held_out`` is that residual
(normalised as :attr:`ImpulseResponse.residual`, high band only); ``held_out_own`` the same
figure for s = 0, so ``held_out < held_out_own`` is the coupling the data support out of sample.
(The zero-phase high-pass spreads each sample over a few neighbours, so a held-out block is not
perfectly independent of its neighbours; with 30-sample blocks that leak is a few samples per
block.)

Measured on the recorded runs (docs/laws.md "Identification and the convergence predictor"):
the coupled model does not fit held-out samples better than the per-joint one, and the predictor
does not use it.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy import linalg, signal

from controller.laws.identification import (
    HIGHPASS_ORDER,
    ITERATION_HIGHPASS,
    LOW_BAND_WEIGHT,
    IdentificationError,
    ImpulseResponse,
)
from controller.laws.state import FloatArray

CROSS_TAPS = 10
"""Markov parameters of each cross response g_jl: 0.33 s at 30 Hz, where the own responses have
most of their weight (settling in ~15 samples)."""
CROSS_SCALES = (0.0, 0.01, 0.03, 0.1, 0.3, 1.0)
"""Grid of the cross blocks' prior variance relative to the own block's (0: per-joint model)."""
RATIOS = np.logspace(-4.0, 1.0, 11)
"""Grid of σ²/c relative to the mean diagonal of the whitened normal matrix."""
FOLDS = 4
FOLD_BLOCK = 30
"""Held-out blocks: samples [b·30, (b+1)·30) with b mod 4 = fold are held out in fold ``fold``."""


@dataclass(frozen=True, eq=False)
class CoupledResponse:
    """Identified coupled responses and their fit out of sample.

    Attributes
    ----------
    markov : ndarray, shape (n_taps, n, n), rad/rad
        markov[i, j, m] = g_jm[i], the change of y_j(t+1+i) per unit change of u_m(t); cross
        responses are zero beyond their taps.
    held_out : ndarray, shape (n,)
        Normalised held-out residual of each output with the chosen cross scale.
    held_out_own : ndarray, shape (n,)
        The same with no cross responses (the per-joint model on the same folds).
    cross_scale : ndarray, shape (n,)
        The chosen s per output joint (0: the data chose the per-joint model).
    noise_std : ndarray, shape (n,), rad
        Standard deviation of the fit's residual in the high band (as
        :attr:`ImpulseResponse.noise_std`).
    """

    markov: FloatArray
    held_out: FloatArray
    held_out_own: FloatArray
    cross_scale: FloatArray
    noise_std: FloatArray

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return int(self.markov.shape[1])

    def output_change(self, du: ArrayLike) -> FloatArray:
        """Predicted output change as measured, out[0] = 0, out[t] = Δy(t), shape (T, n)."""
        inputs = np.asarray(du, dtype=np.float64)
        if inputs.ndim != 2 or inputs.shape[1] != self.n_joints:
            raise ValueError(f"du: expected shape (T, {self.n_joints}), got {inputs.shape}")
        out = np.zeros_like(inputs)
        for j, m in itertools.product(range(self.n_joints), repeat=2):
            if self.markov[:, j, m].any():
                out[1:, j] += signal.lfilter(self.markov[:, j, m], [1.0], inputs[:-1, m])
        return out


def _lagged(x: FloatArray, n_taps: int) -> FloatArray:
    """Regressors X[t, i] = x(t - i), zero before t = 0, shape (T, n_taps)."""
    out = np.zeros((x.shape[0], n_taps))
    for i in range(min(n_taps, x.shape[0])):
        out[i:, i] = x[: x.shape[0] - i]
    return out


def _prior_factor(decay: float, n_taps: int) -> FloatArray:
    """L with L Lᵀ = the TC kernel λ^max(i, i') of ``n_taps`` taps."""
    index = np.arange(n_taps)
    kernel = decay ** np.maximum.outer(index, index)
    factor: FloatArray = linalg.cholesky(kernel + 1e-12 * np.eye(n_taps), lower=True)
    return factor


def _design(own_block: FloatArray, cross_blocks: list[FloatArray], scale: float) -> FloatArray:
    """Whitened regressors X L for the cross scale ``scale``: the own block, then the others'."""
    if scale <= 0.0:
        return own_block
    return np.hstack([own_block, *(np.sqrt(scale) * block for block in cross_blocks)])


def identify_coupled(
    u: ArrayLike, y: ArrayLike, own: ImpulseResponse, cross_taps: int = CROSS_TAPS
) -> CoupledResponse:
    """Identify the coupled responses from one dithered iteration (see the module docstring).

    Parameters
    ----------
    u : array_like, shape (T, n), rad, the inputs sent (with the dither), as sent.
    y : array_like, shape (T, n), rad, the outputs measured; y[0] is the start posture.
    own : ImpulseResponse, the per-joint fit of the same iteration (its taps and decays).
    cross_taps : int, 1 <= cross_taps <= own.n_taps.

    Raises
    ------
    IdentificationError
        For arrays of other shapes than (T, own.n_joints) or a bad ``cross_taps``.
    """
    inputs, outputs = np.asarray(u, dtype=np.float64), np.asarray(y, dtype=np.float64)
    n = own.n_joints
    if inputs.ndim != 2 or inputs.shape[1] != n or outputs.shape != inputs.shape:
        raise IdentificationError(
            f"u, y: expected two arrays of shape (T, {n}), got {inputs.shape} and {outputs.shape}"
        )
    if not 1 <= cross_taps <= own.n_taps:
        raise IdentificationError(f"cross_taps: expected 1..{own.n_taps}, got {cross_taps!r}")
    start = outputs[:1]
    du, dy = inputs - start, outputs - start
    sos = signal.butter(HIGHPASS_ORDER, ITERATION_HIGHPASS, "high", output="sos")

    def bands(values: FloatArray) -> FloatArray:
        """The high band stacked on the weighted low band, along axis 0."""
        high: FloatArray = signal.sosfiltfilt(sos, values, axis=0)
        return np.concatenate((high, LOW_BAND_WEIGHT * (values - high)))

    n_fit = du.shape[0] - 1
    blocks = [bands(_lagged(du[:-1, m], own.n_taps)) for m in range(n)]
    held = (np.arange(n_fit) // FOLD_BLOCK) % FOLDS
    fold_of = np.concatenate((held, held))  # the high band's rows, then the low band's
    high_rows = np.arange(2 * n_fit) < n_fit
    markov = np.zeros((own.n_taps, n, n))
    held_out, held_out_own, scale, noise_std = (np.zeros(n) for _ in range(4))
    for j in range(n):
        target = bands(dy[1:, j])
        own_factor = _prior_factor(float(own.decay[j]), own.n_taps)
        cross_factor = own_factor[:cross_taps, :cross_taps]
        others = [m for m in range(n) if m != j]
        own_block = blocks[j] @ own_factor
        cross_blocks = [blocks[m][:, :cross_taps] @ cross_factor for m in others]

        best: tuple[float, float, float] | None = None  # (held-out residual, s, ratio)
        for s in CROSS_SCALES:
            x = _design(own_block, cross_blocks, s)
            normal_all, moment_all = x.T @ x, x.T @ target
            normal_scale = float(np.trace(normal_all)) / x.shape[1]
            squared, energy = np.zeros(len(RATIOS)), 0.0  # held out: Σ residual² per ratio, Σ y²
            for fold in range(FOLDS):
                rows, test = fold_of == fold, (fold_of == fold) & high_rows
                # the training normal equations: all samples' minus the held-out block's
                normal = normal_all - x[rows].T @ x[rows]
                moment = moment_all - x[rows].T @ target[rows]
                eigenvalues, vectors = linalg.eigh(normal)
                shrunk = 1.0 / (np.maximum(eigenvalues, 0.0)[:, None] + RATIOS * normal_scale)
                thetas = vectors @ ((vectors.T @ moment)[:, None] * shrunk)  # (p, ratios)
                residual = target[test][:, None] - x[test] @ thetas
                squared += np.einsum("ij,ij->j", residual, residual)
                energy += float(target[test] @ target[test])
            scores = np.sqrt(squared / max(energy, 1e-300))
            r = int(np.argmin(scores))
            if s == 0.0:
                held_out_own[j] = scores[r]
            if best is None or scores[r] < best[0]:
                best = (float(scores[r]), s, float(RATIOS[r]))
        assert best is not None
        held_out[j], scale[j], ratio = best
        x = _design(own_block, cross_blocks, float(scale[j]))
        normal = x.T @ x
        normal_scale = float(np.trace(normal)) / x.shape[1]
        theta = linalg.solve(
            normal + ratio * normal_scale * np.eye(x.shape[1]), x.T @ target, assume_a="pos"
        )
        fitted = (target - x @ theta)[high_rows]
        noise_std[j] = float(np.std(fitted))
        markov[:, j, j] = own_factor @ theta[: own.n_taps]
        if scale[j] > 0.0:
            cross = theta[own.n_taps :].reshape(len(others), cross_taps)
            for index, m in enumerate(others):
                markov[:cross_taps, j, m] = np.sqrt(scale[j]) * cross_factor @ cross[index]
    return CoupledResponse(
        markov=markov,
        held_out=held_out,
        held_out_own=held_out_own,
        cross_scale=scale,
        noise_std=noise_std,
    )
