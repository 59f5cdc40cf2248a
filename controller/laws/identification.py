"""Identify each joint's sampled response (servo + arm + patient) as a lifted impulse response.

What is identified. An input change Δu(t) and the output change Δy(t) it causes are related, per
joint j and to first order, by the Markov parameters g_j[0..n-1]:

    Δy(t+1) = Σ_{i=0}^{n-1} g_j[i] Δu(t-i) + a slow drift + noise,      t = 0..T-2,

with Δu(t) = 0 for t < 0. g_j[0] is the one-step response (u(t) first shows in y(t+1), the
alignment every law uses, :mod:`controller.laws.state`), Σ g_j[i] the gain at rest. The slow drift
is the free response of the start posture, which the PTP reaches a little differently in every
iteration (about 0.8 mrad on the simulator, decaying over seconds), plus the patient's slow tone
changes; it is fitted by ``drift_terms`` cosines of periods 2T/1, 2T/2, ... and left out of g.

Which data (measured on the simulator, circle, stroke-mild; docs/laws.md "Identification"):

* **One iteration with a dither** (:func:`identify_iteration`, the recommended use): iteration 1
  sends u_1 plus a seeded ±2 mrad binary dither (:func:`binary_dither`); u and y relative to the
  start posture are high-passed by the same zero-phase filter (0.1 Nyquist, 1.5 Hz), which removes
  the response to the smooth trajectory (below 1 Hz) and keeps the dither's. A filter applied to
  both sides keeps the FIR relation. The band below the cut-off enters the fit with a small
  weight, enough to pin the gain at rest. The growth predicted from it was within 0.04 of the one
  predicted from a clean pair of iterations that differ by the dither only. The dither must be
  sent while the arm moves along the trajectory: at rest (the paper's constant u_1) Coulomb
  friction holds the joints and the identified response is another one (up to 0.1 off in the
  predicted growth).
* **Two iterations that differ by a dither only** (:func:`identify_response` on their
  differences): the cleanest, but it costs an iteration that does not learn.
* **Two consecutive iterations of a law** (u_2 - u_1 = the law's update, tens of mrad, plus a
  dither): not good enough. The learned update moves all joints together along the trajectory,
  so the joints' coupling (up to 0.24 of the static gain, A3 on A5) enters each joint's fit
  correlated with its own input; the growth predicted from it was 0.1-0.5 too high for UCHAILC.
  Without a dither, a smooth Δu excites nothing above 1 Hz and the fit is marked not reliable.

Estimator. Regularised least squares with the "tuned/correlated" (TC) kernel of Chen, Ohlsson and
Ljung (Automatica 2012): g ~ N(0, c K), K[i, i'] = λ^max(i, i'), a prior of smooth, exponentially
decaying responses; λ and the ratio σ²/c are chosen per joint by maximising the marginal
likelihood on a grid, after the drift terms are projected out. The estimate is the posterior mean.
Where the data excite the response well this is ordinary least squares; where they do not, the
prior keeps g small and smooth instead of the wild alternating taps plain least squares gives on
a smooth input.

Fit quality. ``residual[j]`` = ||Δy - drift - G Δu|| / ||Δy - drift|| over the fitted samples (0
is a perfect fit, 1 explains nothing). On the simulator with a ±2 mrad binary dither it is
0.30-0.45 with or without the stroke-mild patient: the per-joint linear model leaves out the
coupling between joints (up to 0.24 of the static gain, A3 on A5) and Coulomb friction, both
broadband. ``excitation[j]`` is the RMS of Δu above a quarter of Nyquist over the residual's
standard deviation: near 0 means the one-step and high-frequency response rest on the prior.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy import linalg, signal

from controller.errors import ControllerError
from controller.laws.state import FloatArray

DEFAULT_TAPS = 40
"""Markov parameters identified per joint: 1.3 s at 30 Hz; the simulated servo settles in ~15."""
DEFAULT_DRIFT_TERMS = 12
"""Cosines of the drift model: periods down to 2T/11, 4.4 s on a 24 s trajectory."""
TC_DECAYS = np.linspace(0.40, 0.98, 30)
"""Grid of the TC kernel's decay λ per sample."""
TC_RATIOS = np.logspace(-7.0, 2.0, 46)
"""Grid of σ²/c relative to the mean diagonal of the whitened normal matrix."""
MIN_FITTED_SAMPLES = 32
ITERATION_HIGHPASS = 0.1
"""Cut-off of :func:`identify_iteration`'s high-pass, as a fraction of Nyquist (1.5 Hz at 30 Hz)."""
HIGHPASS_ORDER = 4
LOW_BAND_WEIGHT = 0.1
"""Weight of the band below the high-pass's cut-off in the fit. At full weight the trajectory's
non-linear response distorts the shape; at 0 the gain at rest is left to the prior (a tail of
0.1 per tap and a gain of 2.7 on A7 in one run); at 0.03-0.1 the gains at rest come out 0.98-1.05
and the predicted growth within 0.04 of a clean pair's."""
MIN_EXCITATION = 1.0
"""Least :attr:`ImpulseResponse.excitation` for :attr:`ImpulseResponse.reliable`. A 2 mrad
binary dither on the simulator gives about 5, a law's update of a smooth error 0.01 or less."""
MAX_RESIDUAL = 0.8
"""Largest normalised residual for :attr:`ImpulseResponse.reliable`."""


class IdentificationError(ControllerError, ValueError):
    """The data cannot identify a response (wrong shapes, too short, or an input that is zero)."""


@dataclass(frozen=True, eq=False)
class ImpulseResponse:
    """Identified per-joint impulse responses and how well they fit.

    Attributes
    ----------
    markov : ndarray, shape (n_taps, n_joints), rad/rad
        g_j[i]: the change of y(t+1+i) per unit change of u(t), column j for joint j.
    residual : ndarray, shape (n_joints,)
        Normalised residual of the fit (0 perfect, 1 nothing explained).
    excitation : ndarray, shape (n_joints,)
        RMS of Δu above a quarter of the Nyquist frequency over ``noise_std``: how well the
        one-step and high-frequency response are determined by the data (not the prior).
    noise_std : ndarray, shape (n_joints,), rad
        Standard deviation of the fit's residual.
    decay : ndarray, shape (n_joints,)
        The TC kernel's λ chosen per joint.
    samples : int
        T of the data it was identified from.
    """

    markov: FloatArray
    residual: FloatArray
    excitation: FloatArray
    noise_std: FloatArray
    decay: FloatArray
    samples: int

    @property
    def n_taps(self) -> int:
        """Number n of Markov parameters per joint."""
        return int(self.markov.shape[0])

    @property
    def n_joints(self) -> int:
        """Number of joints (columns)."""
        return int(self.markov.shape[1])

    @property
    def reliable(self) -> bool:
        """Every joint's excitation is >= 1 and its residual <= 0.8.

        Without that excitation the one-step and high-frequency response come from the prior, and
        a prediction built on them means nothing.
        """
        return bool(
            (self.excitation >= MIN_EXCITATION).all() and (self.residual <= MAX_RESIDUAL).all()
        )

    @property
    def dc_gain(self) -> FloatArray:
        """Σ_i g_j[i] per joint, shape (n_joints,)."""
        gain: FloatArray = self.markov.sum(axis=0)
        return gain

    def lifted(self, joint: int, n_samples: int) -> FloatArray:
        """The lifted (T, T) lower-triangular Toeplitz matrix G of one joint.

        ``(G @ du)[t]`` is the predicted Δy(t+1) for an input change ``du`` (T,) rad, with
        G[t, s] = g[t - s] for 0 <= t - s < n_taps and 0 elsewhere. Row T-1 is the model's y(T),
        one sample past the iteration; a law that holds the last sample (reads y(T-1) for
        t >= T-1) should replace it by row T-2.

        Parameters
        ----------
        joint : int, 0-based joint index.
        n_samples : int, T >= 1.
        """
        if not 0 <= joint < self.n_joints:
            raise IndexError(f"joint: expected 0..{self.n_joints - 1}, got {joint}")
        column = np.zeros(n_samples)
        taps = min(self.n_taps, n_samples)
        column[:taps] = self.markov[:taps, joint]
        lifted: FloatArray = np.tril(linalg.toeplitz(column))
        return lifted

    def predict(self, du: ArrayLike) -> FloatArray:
        """Predicted output change out[t] = Δy(t+1) for input changes ``du`` (T, n_joints)."""
        inputs = np.asarray(du, dtype=np.float64)
        if inputs.ndim != 2 or inputs.shape[1] != self.n_joints:
            raise ValueError(f"du: expected shape (T, {self.n_joints}), got {inputs.shape}")
        out: FloatArray = np.stack(
            [signal.lfilter(self.markov[:, j], [1.0], inputs[:, j]) for j in range(self.n_joints)],
            axis=1,
        )
        return out

    def output_change(self, du: ArrayLike) -> FloatArray:
        """Predicted output change as measured, out[0] = 0, out[t] = Δy(t), shape (T, n_joints).

        Use it to take a dither's response out of an iteration's outputs before a law learns
        from them: ``y - response.output_change(dither)``.
        """
        inputs = np.asarray(du, dtype=np.float64)
        if inputs.ndim != 2 or inputs.shape[1] != self.n_joints:
            raise ValueError(f"du: expected shape (T, {self.n_joints}), got {inputs.shape}")
        return output_change(self.markov, inputs)

    def frequency_response(self, omega: ArrayLike) -> FloatArray:
        """G_j(e^{jω}) = Σ_i g_j[i] e^{-jωi} at ω rad/sample, shape (len(omega), n_joints), complex.

        The one-sample delay of the alignment is left out: G_j is the response of y(t+1) to u(t),
        which is what a law that pairs u(t) with e(t+1) multiplies by its gain.
        """
        w = np.atleast_1d(np.asarray(omega, dtype=np.float64))
        phases = np.exp(-1j * np.outer(w, np.arange(self.n_taps)))
        response: FloatArray = phases @ self.markov
        return response

    def to_dict(self) -> dict[str, object]:
        """Plain types for JSON (lists of floats)."""
        return {
            "markov": self.markov.T.tolist(),
            "residual": self.residual.tolist(),
            "excitation": self.excitation.tolist(),
            "noise_std": self.noise_std.tolist(),
            "decay": self.decay.tolist(),
            "samples": self.samples,
            "reliable": self.reliable,
        }


def output_change(markov: FloatArray, du: FloatArray) -> FloatArray:
    """The output change of the response ``markov`` (n_taps, n) to the input changes ``du``
    (T, n), as measured: out[0] = 0, out[t] = Δy(t) = Σ_i markov[i] du[t - 1 - i] (u(t) first
    shows in y(t + 1)), shape (T, n). Per joint, a causal FIR filter."""
    out = np.zeros_like(du)
    for j in range(du.shape[1]):
        out[1:, j] = signal.lfilter(markov[:, j], [1.0], du[:-1, j])
    return out


def binary_dither(
    n_samples: int, n_joints: int, amplitude: float | ArrayLike, seed: int, quiet: int = 5
) -> FloatArray:
    """A seeded random ±amplitude sequence, zero on the first and last ``quiet`` samples.

    Added to the first iteration's input, it makes the difference of the first two iterations
    broadband (see the module docstring). Its largest step between samples is 2 amplitude, which
    must stay below the guard's step limit; it is zero where the iteration starts and ends at rest.

    Parameters
    ----------
    n_samples, n_joints : int, the shape (T, n) of the input it is added to.
    amplitude : float or array_like of shape (n_joints,), rad, >= 0.
    seed : int, the generator's seed (numpy ``default_rng``).
    quiet : int, samples left at zero at each end.

    Returns
    -------
    ndarray, shape (T, n), rad
    """
    amp = np.broadcast_to(np.asarray(amplitude, dtype=np.float64), (n_joints,))
    if not np.isfinite(amp).all() or (amp < 0.0).any():
        raise ValueError(f"amplitude: expected finite values >= 0, got {amplitude!r}")
    rng = np.random.default_rng(seed)
    out: FloatArray = amp * rng.choice(np.array([-1.0, 1.0]), size=(n_samples, n_joints))
    out[:quiet] = 0.0
    out[max(n_samples - quiet, 0) :] = 0.0
    return out


def _lagged(x: FloatArray, n_taps: int) -> FloatArray:
    """Regressors X[t, i] = x(t - i) for t = 0..T-1 (zero before t = 0), shape (T, n_taps)."""
    n_samples = x.shape[0]
    out = np.zeros((n_samples, n_taps))
    for i in range(min(n_taps, n_samples)):
        out[i:, i] = x[: n_samples - i]
    return out


def _drift_basis(n_samples: int, n_terms: int) -> FloatArray:
    """Cosines cos(π k (t + 1/2) / T), k = 0..n_terms-1, shape (T, n_terms)."""
    t = (np.arange(n_samples) + 0.5) / n_samples
    return np.cos(np.pi * np.outer(t, np.arange(n_terms)))


def _tc_fit(x: FloatArray, y: FloatArray, blocks: int = 1) -> tuple[FloatArray, float]:
    """Posterior mean of g under the TC prior with ML hyperparameters, and the chosen λ.

    With ``blocks`` > 1 the columns of ``x`` are that many FIRs of equal length side by side,
    each with its own TC prior of the same λ and scale (a block-diagonal kernel).
    """
    n_fit, n_columns = x.shape
    n_taps = n_columns // blocks
    index = np.arange(n_taps)
    normal, moment, energy = x.T @ x, x.T @ y, float(y @ y)
    best: tuple[float, FloatArray, float] | None = None
    for decay in TC_DECAYS:
        kernel = decay ** np.maximum.outer(index, index)
        if blocks > 1:
            kernel = linalg.block_diag(*([kernel] * blocks))
        factor = linalg.cholesky(kernel + 1e-12 * np.eye(n_columns), lower=True)
        eigenvalues, vectors = linalg.eigh(factor.T @ normal @ factor)
        eigenvalues = np.maximum(eigenvalues, 0.0)
        projected = vectors.T @ (factor.T @ moment)
        ratios = TC_RATIOS * max(float(np.mean(eigenvalues)), np.finfo(np.float64).tiny)
        shrunk = 1.0 / (eigenvalues[None, :] + ratios[:, None])  # (ratios, taps)
        noise = (energy - shrunk @ projected**2) / n_fit
        valid = noise > 0.0
        if not valid.any():
            continue
        cost = np.full(ratios.shape, np.inf)
        cost[valid] = n_fit * np.log(noise[valid]) + np.log1p(
            eigenvalues[None, :] / ratios[valid, None]
        ).sum(axis=1)
        i = int(np.argmin(cost))
        if best is None or cost[i] < best[0]:
            best = (float(cost[i]), factor @ (vectors @ (projected * shrunk[i])), float(decay))
    if best is None:
        plain = np.asarray(np.linalg.lstsq(x, y, rcond=None)[0], dtype=np.float64)
        return plain, float(TC_DECAYS[-1])
    return best[1], best[2]


def identify_iteration(
    u: ArrayLike, y: ArrayLike, n_taps: int = DEFAULT_TAPS, cutoff: float = ITERATION_HIGHPASS
) -> ImpulseResponse:
    """Identify each joint's Markov parameters from one iteration whose input carries a dither.

    Parameters
    ----------
    u : array_like, shape (T, n), rad, the inputs sent (u_1 plus the dither), as sent.
    y : array_like, shape (T, n), rad, the outputs measured, as measured; y[0] is the start.
    n_taps : int, Markov parameters per joint.
    cutoff : float in (0, 1), the high-pass's cut-off as a fraction of Nyquist.

    Raises
    ------
    IdentificationError
        As :func:`identify_response`.
    """
    inputs = np.asarray(u, dtype=np.float64)
    outputs = np.asarray(y, dtype=np.float64)
    if inputs.ndim != 2 or outputs.shape != inputs.shape:
        raise IdentificationError(
            f"u, y: expected two arrays of the same shape (T, n), got {inputs.shape} and "
            f"{outputs.shape}"
        )
    start = outputs[:1]
    return identify_response(
        inputs - start, outputs - start, n_taps=n_taps, drift_terms=0, highpass=cutoff
    )


def identify_response(
    du: ArrayLike,
    dy: ArrayLike,
    n_taps: int = DEFAULT_TAPS,
    drift_terms: int = DEFAULT_DRIFT_TERMS,
    highpass: float | None = None,
) -> ImpulseResponse:
    """Identify each joint's Markov parameters from an input change and its output change.

    Parameters
    ----------
    du : array_like, shape (T, n), rad
        Input change Δu(t) = u_k(t) - u_{k-1}(t), sample t as sent (not shifted).
    dy : array_like, shape (T, n), rad
        Output change Δy(t) = y_k(t) - y_{k-1}(t), sample t as measured (not shifted); Δy(0),
        the start posture, is not fitted.
    n_taps : int, >= 1
        Number of Markov parameters per joint.
    drift_terms : int, >= 0
        Cosines of the slow drift model (0: none).
    highpass : float in (0, 1) or None
        Cut-off (fraction of Nyquist) of a zero-phase Butterworth high-pass. With it, the fit
        weights the band below the cut-off by ``LOW_BAND_WEIGHT`` only, and ``residual`` is the
        high band's. None: one band.

    Returns
    -------
    ImpulseResponse

    Raises
    ------
    IdentificationError
        If the shapes differ, a value is not finite, T - 1 < n_taps + drift_terms + 32, or a
        joint's Δu is exactly zero.
    """
    inputs = np.asarray(du, dtype=np.float64)
    outputs = np.asarray(dy, dtype=np.float64)
    if inputs.ndim != 2 or outputs.shape != inputs.shape:
        raise IdentificationError(
            f"du, dy: expected two arrays of the same shape (T, n), got {inputs.shape} and "
            f"{outputs.shape}"
        )
    if not (np.isfinite(inputs).all() and np.isfinite(outputs).all()):
        raise IdentificationError("du, dy: contain non-finite values")
    if isinstance(n_taps, bool) or not isinstance(n_taps, int) or n_taps < 1:
        raise IdentificationError(f"n_taps: expected a positive integer, got {n_taps!r}")
    if isinstance(drift_terms, bool) or not isinstance(drift_terms, int) or drift_terms < 0:
        raise IdentificationError(
            f"drift_terms: expected a non-negative integer, got {drift_terms!r}"
        )
    n_samples, n_joints = inputs.shape
    n_fit = n_samples - 1
    if n_fit < n_taps + drift_terms + MIN_FITTED_SAMPLES:
        raise IdentificationError(
            f"du: T = {n_samples} samples is too short for {n_taps} taps and {drift_terms} "
            "drift terms"
        )
    silent = [j + 1 for j in range(n_joints) if not np.any(inputs[:, j])]
    if silent:
        raise IdentificationError(f"du: the input of joint(s) {silent} does not change")
    if highpass is not None and not 0.0 < highpass < 1.0:
        raise IdentificationError(f"highpass: expected a value in (0, 1), got {highpass!r}")
    sos = (
        None if highpass is None else signal.butter(HIGHPASS_ORDER, highpass, "high", output="sos")
    )

    def bands(values: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(high band, low band weighted by LOW_BAND_WEIGHT) of ``values`` along axis 0."""
        if sos is None:
            return values, values[:0]
        high: FloatArray = signal.sosfiltfilt(sos, values, axis=0)
        return high, LOW_BAND_WEIGHT * (values - high)

    drift = _drift_basis(n_fit, drift_terms)
    drift_q = linalg.qr(drift, mode="economic")[0] if drift_terms else np.zeros((n_fit, 0))

    def without_drift(values: FloatArray) -> FloatArray:
        out: FloatArray = values - drift_q @ (drift_q.T @ values)
        return out

    markov = np.zeros((n_taps, n_joints))
    residual, noise_std, decay = (np.zeros(n_joints) for _ in range(3))
    for j in range(n_joints):
        x, x_low = bands(without_drift(_lagged(inputs[:-1, j], n_taps)))  # row t: Δy(t+1)
        y, y_low = bands(without_drift(outputs[1:, j]))
        g, decay[j] = _tc_fit(np.vstack((x, x_low)), np.concatenate((y, y_low)))
        markov[:, j] = g
        error = y - x @ g
        residual[j] = np.linalg.norm(error) / max(float(np.linalg.norm(y)), 1e-300)
        noise_std[j] = float(np.std(error))

    spectrum = np.fft.rfft(inputs, axis=0)
    spectrum[np.fft.rfftfreq(n_samples) < 0.125] = 0.0  # keep above a quarter of Nyquist
    high_rms = np.sqrt(np.mean(np.fft.irfft(spectrum, n=n_samples, axis=0) ** 2, axis=0))
    excitation = high_rms / np.maximum(noise_std, np.finfo(np.float64).tiny)
    return ImpulseResponse(
        markov=markov,
        residual=residual,
        excitation=excitation,
        noise_std=noise_std,
        decay=decay,
        samples=n_samples,
    )


SCHEDULE_SPEED = 0.08 / 30.0
"""Default speed scale v_s of :func:`friction_schedule`, rad per sample (0.08 rad/s at 30 Hz)."""
SCHEDULE_SMOOTHING = 0.2
"""Cut-off (fraction of Nyquist) of the zero-phase low-pass on the measured speed of
:func:`friction_schedule` (3 Hz at 30 Hz: the encoder's step and the transport jitter out)."""


def friction_schedule(y: ArrayLike, speed: float = SCHEDULE_SPEED) -> FloatArray:
    """Where each joint moves slowly: s(t) = 1 / (1 + (v(t) / speed)²), in (0, 1], shape (T, n).

    v(t) is the measured joint speed (rad/sample), the central difference of ``y`` low-passed
    at :data:`SCHEDULE_SMOOTHING` (zero phase). s is 1 where a joint stands or reverses and
    falls towards 0 above ``speed``: there a smooth Coulomb friction fc tanh(v / v_c) with a small
    v_c is steep (its slope fc / v_c acts as a large damping on a small input change) and flat
    above it, so the response of the output to a small input change is not the same along the
    trajectory (docs/laws.md, "noilc", "The scheduled model").

    Parameters
    ----------
    y : array_like, shape (T, n), rad, the outputs of one iteration (T >= 2).
    speed : float, > 0, rad/sample.
    """
    velocity = _smoothed_speed(y, speed)
    schedule: FloatArray = 1.0 / (1.0 + (velocity / speed) ** 2)
    return schedule


@dataclass(frozen=True)
class ScheduledResponse:
    """Per-joint response whose Markov parameters depend on a known schedule s(t).

    Δy(t+1) = Σ_i (g[i] + s(t+1) f[i]) Δu(t-i): a linear time-varying FIR,
    :func:`identify_scheduled`.

    Attributes
    ----------
    markov : ndarray, shape (n_taps, n), rad/rad, g: the response where s = 0.
    scheduled : ndarray, shape (n_taps, n), rad/rad, f: what s = 1 adds to it.
    residual : ndarray, shape (n,), the fit's normalised residual (0 perfect, 1 nothing).
    excitation : ndarray, shape (n,), as :attr:`ImpulseResponse.excitation`.
    """

    markov: FloatArray
    scheduled: FloatArray
    residual: FloatArray
    excitation: FloatArray


def scheduled_output_change(
    markov: FloatArray, scheduled: FloatArray, schedule: FloatArray, du: FloatArray
) -> FloatArray:
    """Output change of a :class:`ScheduledResponse`, as measured: out[0] = 0,
    out[t] = Σ_i (markov[i] + schedule[t] scheduled[i]) du[t - 1 - i], shape (T, n)."""
    out: FloatArray = output_change(markov, du) + schedule * output_change(scheduled, du)
    return out


def identify_scheduled(
    du: ArrayLike,
    dy: ArrayLike,
    schedule: ArrayLike,
    n_taps: int = DEFAULT_TAPS,
    drift_terms: int = DEFAULT_DRIFT_TERMS,
) -> ScheduledResponse:
    """Identify each joint's scheduled response (:class:`ScheduledResponse`) from Δu, Δy.

    The two FIRs g and f of a joint are fitted together by the TC-regularised least squares of
    :func:`identify_response` (one TC prior per FIR, the same λ and scale, chosen by marginal
    likelihood), after the drift cosines are projected out; one band.

    Parameters
    ----------
    du, dy : array_like, shape (T, n), rad, input and output changes, as in
        :func:`identify_response`.
    schedule : array_like, shape (T, n), the schedule s(t) at each output sample (e.g.
        :func:`friction_schedule` of the iterations the changes lie between).
    n_taps, drift_terms : as in :func:`identify_response`.

    Raises
    ------
    IdentificationError
        As :func:`identify_response`, and if ``schedule`` has another shape or is not finite.
    """
    plain = identify_response(du, dy, n_taps, drift_terms)  # checks the arguments
    inputs = np.asarray(du, dtype=np.float64)
    outputs = np.asarray(dy, dtype=np.float64)
    weights = _finite_like("schedule", schedule, inputs)
    n_fit = inputs.shape[0] - 1
    drift = _drift_basis(n_fit, drift_terms)
    drift_q = linalg.qr(drift, mode="economic")[0] if drift_terms else np.zeros((n_fit, 0))

    def without_drift(values: FloatArray) -> FloatArray:
        out: FloatArray = values - drift_q @ (drift_q.T @ values)
        return out

    markov, scheduled = (np.zeros((n_taps, inputs.shape[1])) for _ in range(2))
    residual = np.zeros(inputs.shape[1])
    for j in range(inputs.shape[1]):
        lagged = _lagged(inputs[:-1, j], n_taps)  # row t: Δy(t+1)
        x = without_drift(np.hstack((lagged, weights[1:, j, None] * lagged)))
        y = without_drift(outputs[1:, j])
        g, _ = _tc_fit(x, y, blocks=2)
        markov[:, j], scheduled[:, j] = g[:n_taps], g[n_taps:]
        residual[j] = np.linalg.norm(y - x @ g) / max(float(np.linalg.norm(y)), 1e-300)
    return ScheduledResponse(markov, scheduled, residual, plain.excitation)


def friction_signal(y: ArrayLike, speed: float) -> FloatArray:
    """The shape of a smooth Coulomb friction torque along a path: tanh(v(t) / speed), (T, n).

    v(t) is each joint's measured speed (rad/sample), the central difference of ``y``
    low-passed at :data:`SCHEDULE_SMOOTHING` (zero phase), as in :func:`friction_schedule`.

    Parameters
    ----------
    y : array_like, shape (T, n), rad, the outputs (or desired outputs) of one iteration, T >= 2.
    speed : float, > 0, rad/sample.
    """
    shape: FloatArray = np.tanh(_smoothed_speed(y, speed) / speed)
    return shape


def _finite_like(name: str, values: ArrayLike, like: FloatArray) -> FloatArray:
    """``values`` as a float array of ``like``'s shape, all finite, else IdentificationError."""
    out = np.asarray(values, dtype=np.float64)
    if out.shape != like.shape or not np.isfinite(out).all():
        raise IdentificationError(
            f"{name}: expected finite values of shape {like.shape}, got {out.shape}"
        )
    return out


def _smoothed_speed(y: ArrayLike, speed: float) -> FloatArray:
    """Each joint's speed (rad/sample), the central difference of ``y`` (T >= 2, n) low-passed
    at :data:`SCHEDULE_SMOOTHING` (zero phase), shape (T, n); checks ``y`` and ``speed`` > 0."""
    outputs = np.asarray(y, dtype=np.float64)
    if outputs.ndim != 2 or outputs.shape[0] < 2 or not np.isfinite(outputs).all():
        raise IdentificationError(
            f"y: expected finite values of shape (T >= 2, n), got {outputs.shape}"
        )
    if not speed > 0.0:
        raise IdentificationError(f"speed: expected a value > 0, got {speed!r}")
    velocity = np.gradient(outputs, axis=0)
    sos = signal.butter(2, SCHEDULE_SMOOTHING, output="sos")
    if outputs.shape[0] > 3 * (2 * sos.shape[0] + 1):
        velocity = signal.sosfiltfilt(sos, velocity, axis=0)
    return np.asarray(velocity, dtype=np.float64)


def identify_with_friction(
    du: ArrayLike, dy: ArrayLike, friction: ArrayLike, n_taps: int = DEFAULT_TAPS
) -> tuple[FloatArray, FloatArray]:
    """Each joint's response to its input and to a friction-shaped second input, together.

    Δy(t+1) = Σ_i g[i] Δu(t-i) + Σ_i c[i] z(t-i) + a constant, over the whole band, by the
    TC-regularised least squares of :func:`identify_response` (one TC prior per FIR, the same λ
    and scale): z is e.g. :func:`friction_signal` of the iteration's path, so that c is the
    response to the friction torque's shape and the output change a later change of the path's
    friction makes by itself can be predicted.

    Parameters
    ----------
    du, dy : array_like, shape (T, n), rad: one iteration against the posture it starts at.
    friction : array_like, shape (T, n), the friction shape z at each input sample.
    n_taps : Markov parameters of each FIR.

    Returns
    -------
    (g, c) : ndarrays of shape (n_taps, n), rad/rad and rad per unit of z.

    Raises
    ------
    IdentificationError
        As :func:`identify_response`, and if ``friction`` has another shape or is not finite.
    """
    identify_response(du, dy, n_taps, 1)  # checks the arguments
    inputs = np.asarray(du, dtype=np.float64)
    outputs = np.asarray(dy, dtype=np.float64)
    shapes = _finite_like("friction", friction, inputs)
    constant = np.full((inputs.shape[0] - 1, 1), 1.0 / np.sqrt(inputs.shape[0] - 1))
    markov, response = (np.zeros((n_taps, inputs.shape[1])) for _ in range(2))
    for j in range(inputs.shape[1]):
        x = np.hstack((_lagged(inputs[:-1, j], n_taps), _lagged(shapes[:-1, j], n_taps)))
        x = x - constant @ (constant.T @ x)
        y = outputs[1:, j] - constant[:, 0] * float(constant[:, 0] @ outputs[1:, j])
        g, _ = _tc_fit(x, y, blocks=2)
        markov[:, j], response[:, j] = g[:n_taps], g[n_taps:]
    return markov, response
