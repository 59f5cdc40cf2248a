"""Predict whether a learning law will make the error grow, from the identified plant response.

A law at *frozen* gains (its current φ̂_k(t), ψ̂_k(t), and its step sizes) is a linear map from one
iteration's error and memory to the next's. Where the plant between iterations is the identified
lifted response G (:mod:`controller.laws.identification`), Δy_k = G Δu_k, the map is:

* MFAILC: Δu_{k+1} = Q L e_k, e_{k+1} = e_k - G Δu_{k+1}, with L = ρφ̂/(λ + φ̂²) and Q the update
  filter (1 without one); so e_{k+1} = (1 - G Q L) e_k.
* UCHAILC, with a = β1ψ̂²/(δ1 + ψ̂²), c = β1ψ̂/(δ1 + ψ̂²), L = β4φ̂/(δ4 + φ̂²),
  h = δ4/(δ4 + φ̂²), σ = ±1 the sign of ψ̂Δd̂ in ω (10):

      Δd̂_{k+1} = (1 - σa) Δd̂_k + c (G - φ̂) Δu_k                         (12) with Δy_k = G Δu_k
      Δu_{k+1} = Q [ L (e_k - ψ̂ Δd̂_{k+1}) - h Σ_{i>=0} (Σ_{j>=i+2} μ_j) Δu_{k-i} ]   (23)/(27)
      e_{k+1}  = e_k - G Δu_{k+1}

  1 - σa is Δd̂'s memory and a its absorption: the share of the unexplained part of Δy that (12)
  copies into Δd̂, which (23)/(27) then feed back as -Lψ̂Δd̂. The sum over μ is (27)'s pull
  towards past inputs, u_{k+1} - u_k ⊃ h (Σ μ_j u_{k+1-j} - u_k), written in input changes.
  With compensation off, Δd̂ is not a state. With ``innovation="model"``, φ̂ in (12) becomes the
  law's model Ĝ (``LawState.model``): c (G - Ĝ) Δu_k, zero when the law's model is the response
  the prediction uses, so that the memory decouples from the learning loop.
  With ``disturbance="repetitive"`` the memory is 1 - λ and the estimator -(1 - λ)/ψ̂ (λ the
  weight of the newest iteration in the average, ``Uchailc.average_weight`` at the next update):
  ψ̂Δd̂_{k+1} = (1 - λ)(ψ̂Δd̂_k - (G - Ĝ)Δu_k). With ``learning="model"`` the error term is
  L F (e_k - ψ̂Δd̂_{k+1}), F the law's learning filter (:meth:`Uchailc.inverse`; in frequency
  s Ĝ*/(|Ĝ|² + r + w|1 - e^{-jω}|²), s its scale).

Time alignment as the laws have it (:mod:`controller.laws.alignment`): the law reads outputs
``lead = 1 + shift`` samples ahead, so the response it sees is G(e^{jω}) e^{jω·shift}.

Two predictions come from that map, both per joint:

* :func:`predict_stability`: the **asymptotic growth**, max over ω in [0, π] of the spectral
  radius of the map's matrix M(ω) at G(e^{jω}) (the frozen law's iteration-domain characteristic
  equation det(zI - M(ω)) = 0). It is what an error component at ω is multiplied by per
  iteration, once the law's memory has settled; > 1 means the law diverges at that frequency,
  whatever the error is now, because the patient's fresh disturbance excites every frequency in
  every iteration. Gains that vary along t are evaluated at their 5 %, 50 % and 95 % quantiles
  per joint (frozen coefficients), and the largest radius is kept.
* :func:`project_errors`: the error norms the map predicts for the next iterations from the
  current error and memory, in the time domain with the lifted G and the gains per sample (no
  frequency approximation), optionally through the engine's guard (a saturated input is what the
  law learns from) and with a fresh white error in every iteration. :func:`projected_growth`
  measures that projection over k + 11 .. k + 24 (:data:`PROJECTION_WINDOW`) as the runs are
  measured: the **predicted growth** the daemon reports and stops on
  (:mod:`controller.stability`). Where the guard saturates (the drinking task from k = 8) the
  asymptotic growth is an upper bound well above it.

The lifted map itself (lower-triangular Toeplitz in t) has all its eigenvalues at the one-step
response g[0], so its spectral radius says nothing about the transient over any practical
number of iterations; its norm and the frequency condition do. This is the classic caveat of
lifted ILC analysis, and it is why the frequency form is used here.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike
from scipy import signal

from controller.laws.alignment import advance
from controller.laws.filters import update_filter
from controller.laws.identification import ImpulseResponse, output_change
from controller.laws.mfailc import Mfailc
from controller.laws.parameters import MfailcParams, UchailcParams, per_joint
from controller.laws.state import FloatArray, LawState
from controller.laws.uchailc import Uchailc, inverse_scale

N_OMEGA = 512
"""Frequencies evaluated in [0, π] rad/sample."""
GAIN_QUANTILES = (0.05, 0.5, 0.95)
"""Quantiles of time-varying gains at which the frozen map is evaluated."""
SAMPLE_RATE_HZ = 30.0
"""Only for reporting ω in Hz; the map itself is in rad/sample."""

Signal = FloatArray
"""A signal of the map: (T, n) real in the time domain or (n_ω, n) complex in frequency."""
Operator = Callable[[Signal], Signal]


class Plant(Protocol):
    """The outputs' response to input changes, as measured (``ImpulseResponse.output_change``)."""

    def output_change(self, du: ArrayLike) -> FloatArray:
        """Δy(t) for the input changes ``du`` (T, n) rad, out[0] = 0, shape (T, n) rad."""
        ...


@dataclass(frozen=True)
class FrozenGains:
    """A law's gains frozen at one iteration, per joint (shape (n,)) or per sample ((T, n)).

    Attributes
    ----------
    learning : L, the control law's gain on the error (ρφ̂/(λ+φ̂²) or β4φ̂/(δ4+φ̂²)).
    phi : φ̂, the PPD estimate.
    psi : ψ̂ (UCHAILC with compensation), else None.
    absorption : a = β1ψ̂²/(δ1+ψ̂²) times σ, or None.
    estimator : c = β1ψ̂/(δ1+ψ̂²), or None.
    pull : h = δ4/(δ4+φ̂²) for the high-order control law (27), or None.
    pull_weights : Σ_{j>=i+2} μ_j for i = 0..n-2, the weights of Δu_{k-i} in (27)'s pull.
    lead : 1 + shift, samples.
    model : the Markov parameters (n_taps, n) that (12) explains Δy by (``innovation="model"``),
        or None for the paper's φ̂Δu.
    inverse : the Markov parameters (n_taps, n) and the weights (r, w) of the learning filter F
        of ``learning="model"`` (:meth:`Uchailc.inverse`), or None for F = 1.
    """

    learning: FloatArray
    phi: FloatArray
    psi: FloatArray | None
    absorption: FloatArray | None
    estimator: FloatArray | None
    pull: FloatArray | None
    pull_weights: tuple[float, ...]
    lead: int
    model: FloatArray | None = None
    inverse: tuple[FloatArray, float, float] | None = None

    @property
    def state_size(self) -> int:
        """Components of the map's state: e, Δd̂ (with compensation), Δu history."""
        memory = 1 if self.estimator is not None else 0
        history = len(self.pull_weights) if self.pull is not None else 0
        history = max(history, 1 if self.estimator is not None else 0)
        return 1 + memory + history

    def quantile(self, q: float) -> FrozenGains:
        """The same gains with every per-sample array replaced by its per-joint quantile q."""

        def reduce(x: FloatArray | None) -> FloatArray | None:
            if x is None or x.ndim == 1:
                return x
            return np.quantile(x, q, axis=0)

        learning, phi = reduce(self.learning), reduce(self.phi)
        assert learning is not None
        assert phi is not None
        return FrozenGains(
            learning=learning,
            phi=phi,
            psi=reduce(self.psi),
            absorption=reduce(self.absorption),
            estimator=reduce(self.estimator),
            pull=reduce(self.pull),
            pull_weights=self.pull_weights,
            lead=self.lead,
            model=self.model,
            inverse=self.inverse,
        )


def frozen_gains(law: Mfailc | Uchailc, state: LawState) -> FrozenGains:
    """The gains of ``law`` frozen at ``state`` (φ̂_k, ψ̂_k per sample; steps per joint).

    The high-order pull of (27) is included when the law's next update uses it
    (state.k + 1 > n); a law at k = 1 is analysed as it will be once it is.
    """
    n = law.n_joints
    if isinstance(law, Mfailc):
        p: MfailcParams | UchailcParams = law.params
        assert isinstance(p, MfailcParams)
        phi = np.asarray(state.phi[0])
        rho, lam = per_joint(p.rho, n, "rho"), per_joint(p.lam, n, "lam")
        return FrozenGains(
            learning=rho * phi / (lam + phi * phi),
            phi=phi,
            psi=None,
            absorption=None,
            estimator=None,
            pull=None,
            pull_weights=(),
            lead=1 + p.shift,
        )
    up = law.params
    phi, psi = np.asarray(state.phi[0]), np.asarray(state.psi)
    beta1, beta4 = per_joint(up.beta1, n, "beta1"), per_joint(up.beta4, n, "beta4")
    delta1, delta4 = per_joint(up.delta1, n, "delta1"), per_joint(up.delta4, n, "delta4")
    sign = 1.0 if up.omega_sign == "plus" else -1.0
    mu = np.asarray(up.mu, dtype=np.float64)
    weights = tuple(float(mu[i + 1 :].sum()) for i in range(len(mu) - 1))
    high_order = len(mu) > 1
    compensated = up.compensation
    absorption = sign * beta1 * psi * psi / (delta1 + psi * psi)
    estimator = beta1 * psi / (delta1 + psi * psi)
    if up.disturbance == "repetitive":
        # ψ̂Δd̂_{k+1} = (1 - λ)(ψ̂Δd̂_k - (G - Ĝ)Δu_k): memory 1 - λ, estimator -(1 - λ)/ψ̂,
        # at the weights the next update uses (per joint)
        weight = np.broadcast_to(law.average_weight(state), psi.shape)
        absorption = np.array(weight)
        estimator = -(1.0 - weight) / psi
    inverse = None
    if up.learning == "model" and state.model is not None:
        inverse = (
            np.asarray(state.model)[up.shift :],
            up.inverse_weight,
            up.inverse_smoothing,
        )
    return FrozenGains(
        learning=beta4 * phi / (delta4 + phi * phi),
        phi=phi,
        psi=psi if compensated else None,
        absorption=absorption if compensated else None,
        estimator=estimator if compensated else None,
        pull=delta4 / (delta4 + phi * phi) if high_order else None,
        pull_weights=weights,
        lead=1 + up.shift,
        model=state.model if up.innovation == "model" else None,
        inverse=inverse,
    )


def _step(
    x: list[Signal],
    gains: FrozenGains,
    apply_g: Operator,
    apply_q: Operator,
    apply_model: Operator | None = None,
    apply_f: Operator | None = None,
    apply_guard: Operator | None = None,
) -> list[Signal]:
    """One iteration of the frozen map: x = [e_k, (Δd̂_k,) Δu_k, Δu_{k-1}, ...] -> x at k+1.

    ``apply_f`` is the learning filter F of ``learning="model"`` (None: F = 1); ``apply_guard``
    maps the law's input change to the one the guard lets through (None: all of it)."""
    e = x[0]
    estimator, absorption, psi = gains.estimator, gains.absorption, gains.psi
    history = x[2:] if estimator is not None else x[1:]
    learned = e
    dd_next = None
    if estimator is not None and absorption is not None and psi is not None:
        dd, du = x[1], history[0]
        dd_next = (1.0 - absorption) * dd + estimator * (
            apply_g(du) - (gains.phi * du if apply_model is None else apply_model(du))
        )  # eq. (12), Δy_k = G Δu_k
        learned = e - psi * dd_next  # eqs. (23)/(27)
    correction = gains.learning * (learned if apply_f is None else apply_f(learned))
    if gains.pull is not None:
        for weight, du_past in zip(gains.pull_weights, history, strict=False):
            correction = correction - gains.pull * weight * du_past  # eq. (27)
    du_next = apply_q(correction)
    if apply_guard is not None:
        du_next = apply_guard(du_next)
    e_next = e - apply_g(du_next)
    keep = max(len(history), 1) if history else 0
    new_history = [du_next, *history][:keep] if keep else []
    return [e_next, *([dd_next] if dd_next is not None else []), *new_history]


@dataclass(frozen=True)
class StabilityPrediction:
    """Asymptotic per-iteration growth of a frozen law's error on the identified plant.

    Attributes
    ----------
    growth : float, the largest per_joint value.
    worst_joint : int, 0-based joint index of ``growth``.
    per_joint : ndarray, shape (n,), max over ω of the spectral radius of M(ω).
    frequency_hz : ndarray, shape (n,), Hz at 30 Hz sampling, where each joint's max is.
    """

    growth: float
    worst_joint: int
    per_joint: FloatArray
    frequency_hz: FloatArray

    def to_dict(self) -> dict[str, object]:
        """Plain types for JSON; the joint is 0-based."""
        return {
            "growth": self.growth,
            "worst_joint": self.worst_joint,
            "per_joint": self.per_joint.tolist(),
            "frequency_hz": self.frequency_hz.tolist(),
        }


def _filter_response(law: Mfailc | Uchailc, omega: FloatArray) -> FloatArray:
    """|H(e^{jω})|² of the law's zero-phase update filter (ones without a filter), (n_ω,)."""
    lowpass = update_filter(law.params.filter_cutoff, law.params.filter_order)
    if lowpass is None:
        return np.ones_like(omega)
    _, response = signal.sosfreqz(lowpass._sos, worN=omega)
    magnitude: FloatArray = np.abs(response) ** 2
    return magnitude


def iteration_matrices(
    law: Mfailc | Uchailc, gains: FrozenGains, response: ImpulseResponse, omega: FloatArray
) -> FloatArray:
    """M(ω) of the frozen map per joint, shape (n_ω, n, s, s), complex; gains per joint (n,)."""
    lead = np.exp(1j * np.outer(omega, gains.lead - 1))
    g_omega = response.frequency_response(omega) * lead
    q_omega = _filter_response(law, omega)[:, None]
    model_omega = None
    if gains.model is not None:
        phases = np.exp(-1j * np.outer(omega, np.arange(gains.model.shape[0])))
        model_omega = (phases @ gains.model) * lead
    f_omega = None
    if gains.inverse is not None:
        markov, weight, smoothing = gains.inverse
        taps = np.exp(-1j * np.outer(omega, np.arange(markov.shape[0])))
        inverse_model = taps @ markov  # markov from g[s] on: already in the law's frame
        difference = (2.0 - 2.0 * np.cos(omega))[:, None]
        f_omega = (
            inverse_scale(markov, weight)
            * np.conj(inverse_model)
            / (np.abs(inverse_model) ** 2 + weight + smoothing * difference)
        )
    size = gains.state_size
    columns = []
    for i in range(size):
        basis: list[Signal] = [
            np.full(g_omega.shape, 1.0 + 0j if c == i else 0j) for c in range(size)
        ]
        apply_model = None if model_omega is None else (lambda v: model_omega * v)
        apply_f = None if f_omega is None else (lambda v: f_omega * v)
        step = _step(
            basis, gains, lambda v: g_omega * v, lambda v: q_omega * v, apply_model, apply_f
        )
        columns.append(np.stack(step, axis=-1))
    matrices: FloatArray = np.stack(columns, axis=-1)  # (n_ω, n, s rows, s columns)
    return matrices


def predict_stability(
    law: Mfailc | Uchailc, state: LawState, response: ImpulseResponse, n_omega: int = N_OMEGA
) -> StabilityPrediction:
    """The frozen law's asymptotic growth per joint (see the module docstring).

    Parameters
    ----------
    law : the law (MFAILC or UCHAILC) whose next updates are predicted.
    state : its current state (gains frozen at state.phi[0], state.psi).
    response : the identified plant, with as many joints as the law.
    n_omega : frequencies in [0, π].
    """
    if response.n_joints != law.n_joints:
        raise ValueError(f"response: expected {law.n_joints} joints, got {response.n_joints}")
    omega = np.linspace(0.0, np.pi, n_omega)
    gains = frozen_gains(law, state)
    radius = np.zeros((n_omega, law.n_joints))
    for q in GAIN_QUANTILES:
        matrices = iteration_matrices(law, gains.quantile(q), response, omega)
        radius = np.maximum(radius, np.abs(np.linalg.eigvals(matrices)).max(axis=-1))
    per_joint_growth = radius.max(axis=0)
    worst = int(np.argmax(per_joint_growth))
    return StabilityPrediction(
        growth=float(per_joint_growth[worst]),
        worst_joint=worst,
        per_joint=per_joint_growth,
        frequency_hz=omega[np.argmax(radius, axis=0)] * SAMPLE_RATE_HZ / (2.0 * np.pi),
    )


def project_errors(
    law: Mfailc | Uchailc,
    state: LawState,
    y: ArrayLike,
    response: ImpulseResponse,
    iterations: int,
    noise: ArrayLike | None = None,
    seed: int = 0,
    guard: Operator | None = None,
    plant: Plant | None = None,
) -> FloatArray:
    """Predicted RMS error per joint for iterations k .. k + iterations, shape (iterations+1, n).

    Row 0 is the measured error of iteration k (read ``lead`` samples ahead, as the law does);
    row i the map's prediction for iteration k + i, with the lifted G and the gains per sample.
    ``state`` is the law's state holding u_k (before its update with ``y``).

    Parameters
    ----------
    y : array_like, shape (T, n), rad, the outputs measured in iteration k.
    noise : array_like, shape (n,), rad, optional
        Standard deviation per joint of a fresh white error in every predicted iteration's
        output (the part no input repeats, e.g. ``response.noise_std``): the law learns from it,
        so it seeds every mode of the map, as the patient does on the robot. None: noise-free.
    seed : int, the noise generator's seed.
    guard : callable, optional
        The guard the engine applies to every input before it is streamed: u (T, n) rad ->
        u_sent (T, n) rad (:func:`controller.safety.guard_input` under ``saturate``). The law
        learns from the input sent, so a saturated input change is what the next iteration's
        error and memory see. None: no guard.
    plant : Plant, optional
        The response of the outputs to the input changes the projection runs on (for example a
        coupled model, :class:`controller.laws.coupled.CoupledResponse`); None: ``response``.
        ``response`` stays the law's own model where the law has one.
    """
    gains = frozen_gains(law, state)
    outputs = np.asarray(y, dtype=np.float64)
    e = advance(state.y_d - outputs, gains.lead)
    lowpass = update_filter(law.params.filter_cutoff, law.params.filter_order)

    def lifted(markov: FloatArray) -> Operator:
        def apply(v: Signal) -> Signal:
            return advance(output_change(markov, v), gains.lead)

        return apply

    actual = response if plant is None else plant

    def apply_g(v: Signal) -> Signal:
        return advance(actual.output_change(v), gains.lead)

    apply_model = None if gains.model is None else lifted(gains.model)
    apply_f: Operator | None = None
    if gains.inverse is not None and isinstance(law, Uchailc):
        markov = gains.inverse[0]

        def apply_f(v: Signal) -> Signal:
            return law.inverse(markov, v)

    def apply_q(v: Signal) -> Signal:
        return v if lowpass is None else lowpass(v)

    inputs = [np.asarray(state.u), *(np.asarray(u) for u in state.past_inputs)]
    changes = [a - b for a, b in itertools.pairwise(inputs)]
    size = gains.state_size
    history_size = size - 1 - (1 if gains.estimator is not None else 0)
    history = (changes + [np.zeros_like(e)] * history_size)[:history_size]
    x: list[Signal] = [e, *([np.asarray(state.dd)] if gains.estimator is not None else [])]
    x += history
    norms = [np.sqrt(np.mean(e * e, axis=0))]
    rng = np.random.default_rng(seed)
    fresh = None if noise is None else np.asarray(noise, dtype=np.float64)
    drawn: Signal | None = None
    sent = [np.asarray(state.u, dtype=np.float64)]

    def apply_guard(du: Signal) -> Signal:
        assert guard is not None
        u_next = guard(sent[0] + du)
        change: Signal = u_next - sent[0]
        sent[0] = u_next
        return change

    for _ in range(iterations):
        x = _step(
            x, gains, apply_g, apply_q, apply_model, apply_f, None if guard is None else apply_guard
        )
        if fresh is not None:
            # the error carries this iteration's fresh part, not the one before (it does not
            # repeat; the law's response to it does); row 0's own is unknown and stays in
            previous = 0.0 if drawn is None else drawn
            drawn = fresh * rng.standard_normal(e.shape)
            x[0] = x[0] - previous + drawn
        norms.append(np.sqrt(np.mean(x[0] * x[0], axis=0)))
    projected: FloatArray = np.array(norms)
    return projected


PROJECTION_WINDOW = (11, 24)
"""Iterations after the current one over which :func:`projected_growth` measures the projection:
k + 11 .. k + 24, i.e. 12-25 after the identification iteration k = 1 (the window the growth of
the runs is measured over, docs/results.md). Over a shorter or earlier window a diverging law's
growing band has not yet swamped the error it learns away; over this one it has, and a
converging law is at its floor."""


def projected_growth(
    law: Mfailc | Uchailc,
    state: LawState,
    y: ArrayLike,
    response: ImpulseResponse,
    *,
    guard: Operator | None = None,
    noise: ArrayLike | None = None,
    window: tuple[int, int] = PROJECTION_WINDOW,
    plant: Plant | None = None,
    seed: int = 0,
) -> FloatArray:
    """The growth per joint a measurement over ``window`` will see, shape (n,).

    :func:`project_errors` from the measured iteration k (``state`` holds u_k, before the law's
    update with ``y``) through iteration k + ``window[1]``, with the guard and the fresh noise,
    measured as the runs are (:func:`measured_growth` over rows ``window``). This is the daemon's
    predicted growth (docs/laws.md "Identification and the convergence predictor");
    :func:`predict_stability` is the asymptotic figure next to it.

    Parameters
    ----------
    law, state, y, response, guard, noise, plant, seed : as :func:`project_errors`.
    window : (first, last), iterations after k, 1 <= first < last.
    """
    first, last = window
    if not 1 <= first < last:
        raise ValueError(f"window: expected 1 <= first < last, got {window!r}")
    norms = project_errors(
        law, state, y, response, last, noise=noise, seed=seed, guard=guard, plant=plant
    )
    return measured_growth(norms, first, last)


def measured_growth(norms: ArrayLike, first: int, last: int) -> FloatArray:
    """Per-iteration growth per joint from error norms, fitted over iterations first..last.

    exp of the least-squares slope of log(norm) against k, over rows ``first``..``last``
    (0-based, inclusive) of ``norms`` (K, n). This is the figure the predictions are compared with.
    """
    values = np.log(np.asarray(norms, dtype=np.float64)[first : last + 1])
    k = np.arange(values.shape[0], dtype=np.float64)
    k -= k.mean()
    slope = (k @ (values - values.mean(axis=0))) / (k @ k)
    growth: FloatArray = np.exp(slope)
    return growth
