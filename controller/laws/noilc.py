"""NOILC: norm-optimal iterative learning control on an identified lifted model, per joint.

Each joint j is modelled by its sampled response to its own input, the FIR h_j[0..b] (Markov
parameters, ``n_taps`` = b + 1), identified from the iteration data; over an iteration its
lifted model is y = G_j u + d with G_j the (T, T) lower-triangular Toeplitz matrix of h_j and d
whatever repeats and does not depend on u (the start posture, gravity, the patient's mean). The
input of the next iteration minimises, per joint (Amann, Owens and Rogers' norm-optimal ILC),

    J(u_{k+1}) = q |e_{k+1}|² + r |u_{k+1} - u_k|² + s |u_{k+1} - y_d|² + w |D (u_{k+1} - u_k)|²,

with e_{k+1} = e_k - G (u_{k+1} - u_k) predicted by the model and D the first difference in time.
Its minimiser is the update

    Δu = (q GᵀG + r I + s I + w DᵀD)⁻¹ (q Gᵀ e_k - s (u_k - y_d)),    u_{k+1} = u_k + Δu,

solved per joint with the banded Cholesky of :mod:`controller.laws.banded` (the matrix is a band
of width b, factorised once per model and reused). r weighs the change of the input (the larger,
the smaller and safer each step), s optionally pulls the input towards the desired trajectory
(s = 0, the default, lets the error go to zero), w smooths the update in time.

Around the step:

* **Iteration 1 → 2.** The model is identified from iteration 1 itself: the response of the
  output's change y_1 - y_1(0) to the input's offset u_1 - y_1(0) from the posture y_1(0) the
  arm rests at when the iteration starts. A joint whose u_1 does not move (the paper's constant
  u_1) cannot be identified from it; it takes one conservative P-type step
  Δu(t) = ``first_step_gain`` e_1(t+1) and is identified from the iteration differences after
  iteration 2.
  By default the fit is made above the dither's high-pass (``first_highpass``), the band that
  predicts the later, smaller steps best; the trajectory's own response, below it, enters with a
  small weight.
  With ``first_friction`` the first step alone is made on a whole-band FIR fitted with the
  friction's shape as a second input, and on e_1 less what the friction's change from y_1's path
  to y_d's does by itself; the state keeps the high-passed FIR.
* **After iteration 2** (``second_model``, default "scheduled") each joint's model becomes the
  time-varying FIR G[t, c] = h[t - c] + s(t) f[t - c]: s(t) in (0, 1] is the friction schedule
  of the measured path (:func:`~controller.laws.identification.friction_schedule`, 1 where the
  joint stands or reverses, towards 0 above ``schedule_speed``), h and f are identified together
  from the differences u_2 - u_1, y_2 - y_1 (broadband: the dither left with them,
  :func:`~controller.laws.identification.identify_scheduled`). A smooth Coulomb friction makes
  the response to a small input change slower where the joint moves slowly than where it moves
  fast, which one FIR per joint cannot follow (docs/laws.md, "noilc", "The scheduled model").
  The update uses the schedule of iteration 2's path. The schedule acts below
  ``schedule_cutoff`` only: above it f is moved into h at the schedule's mean level. G is
  lower-triangular with the band of h,
  so GᵀG is a band again and the banded Cholesky is unchanged. On an iteration too short for
  the 2 n_taps parameters and the drift terms it falls back to "keep". "keep": iteration 1's
  model stays; "highpass" identifies iteration 1 again above the high-pass (after a whole-band
  first model), "refit" from the differences (one FIR).
* **Re-identification.** From iteration 3 on, the model predicts the change of the output,
  Δy_k = y_k - y_{k-1} ≈ G Δu_k. Where the measured prediction error is above
  ``reidentify_error`` times |Δy_k| and above ``reidentify_floor`` (RMS over the iteration), the
  joint's model is identified again from the latest data before the step: from Δu_k, Δy_k (in
  which the repeating d cancels), or where Δu_k does not excite, from u_k - y_k(0), y_k - y_k(0)
  as in iteration 1. The new model replaces the old one only where the identification calls it
  reliable (the data excite the response's fast part): a smooth Δu leaves it to the prior.
  A scheduled model is identified again the same way (as a scheduled model, its schedule
  renewed from iteration k); otherwise model and schedule stay, and so does the factorisation.
* **Limits.** With the guard's :class:`~controller.safety.SafetyLimits`, the step is the exact
  minimiser of J inside the joint position range (a box on u_{k+1}, primal-dual active set on the
  band); the optional Q-filter follows, then the guard's own saturation (position clip and
  per-sample step limit from the iteration's measured start) so that the input the law holds is
  the one the guard will stream unchanged.
* **Q-filter** (``filter_cutoff``, on by default at 0.3 of Nyquist): the zero-phase low-pass of
  :mod:`controller.laws.filters` on Δu, as in the other laws.

The model h (zero-padded to (T, n)) is the state's ``phi[0]``, so a saved state resumes with its
model; an all-zero column means "not identified". The identification itself is not here: the law
is given an :data:`Identify` function.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.laws.alignment import advance, checked_signal
from controller.laws.banded import (
    BandCholesky,
    add_weights,
    lifted_apply,
    lifted_transpose_apply,
    normal_band,
    single_blas_thread,
)
from controller.laws.filters import update_filter
from controller.laws.identification import (
    ITERATION_HIGHPASS,
    MAX_RESIDUAL,
    MIN_EXCITATION,
    MIN_FITTED_SAMPLES,
    SCHEDULE_SPEED,
    ImpulseResponse,
    binary_dither,
    friction_schedule,
    friction_signal,
    identify_response,
    identify_scheduled,
    identify_with_friction,
)
from controller.laws.parameters import (
    JointValue,
    _check_choice,
    _check_filter,
    _check_interval,
    _check_positive,
    _values,
    per_joint,
)
from controller.laws.state import FloatArray, LawState, frozen_array, readonly
from controller.safety import GuardPolicy, SafetyLimits, guard_input

Identify = Callable[
    [FloatArray, FloatArray, int, int, float | None], tuple[FloatArray, NDArray[np.bool_]]
]
"""Identification of each column's Markov parameters: ``identify(du, dy, n_taps, drift, highpass)``.

``du``, ``dy`` : (T, n) input and output changes (rad), sample t as sent and as measured;
``n_taps`` : number of Markov parameters; ``drift`` : cosines of a slow drift to fit and leave out;
``highpass`` : None, or the cut-off (fraction of Nyquist) above which the fit is made (the band
below enters with a small weight, :func:`controller.laws.identification.identify_response`).
Returns ``(g, reliable)``: ``g`` (n_taps, n) with ``dy[t + 1] ≈ sum_i g[i] du[t - i]`` (u(t)
first shows in y(t+1)), and ``reliable`` (n,) bool, whether the data determined each column (a
re-identification keeps the old model where they did not).
"""

DRIFT_TERMS = 12
"""Drift cosines fitted with iteration differences (the start posture's free response)."""


def identify_markov(
    du: FloatArray, dy: FloatArray, n_taps: int, drift: int, highpass: float | None = None
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """The default :data:`Identify`: TC-regularised least squares, :mod:`.identification`.

    A column is reliable where the input excites the response above a quarter of Nyquist
    (``excitation >= MIN_EXCITATION``) and the fit explains the output (``residual <=
    MAX_RESIDUAL``): a smooth Δu leaves the fast response to the estimator's prior.
    """
    response = identify_response(du, dy, n_taps, drift, highpass)
    reliable = (response.excitation >= MIN_EXCITATION) & (response.residual <= MAX_RESIDUAL)
    return response.markov, reliable


FirstUpdate = Literal["identify", "p-type"]
SecondModel = Literal["highpass", "keep", "refit", "scheduled"]

CACHE_PER_JOINT = 4
"""Factorisations, and lifted growths, kept per joint (the current model and a few earlier
ones)."""
CacheKey = TypeVar("CacheKey", bound=tuple[object, ...])
Cached = TypeVar("Cached")
EXACT_CHECK_ABOVE = 1.01
"""A joint whose frequency-domain growth (:func:`predicted_growth`) exceeds this is evaluated
again on the lifted map of the iteration's own length (:meth:`Noilc.lifted_growth`)."""
LIFTED_WINDOW = (10, 20)
"""Iterations (a, b) over which :meth:`Noilc.lifted_growth` measures the lifted map's growth."""
SCHEDULE_POINTS = 5
"""Values of the schedule s at which :func:`predicted_growth` evaluates a scheduled model frozen."""
POWER_ITERATIONS = 60
"""Power iterations of :func:`_spectral_norm`."""


def _spectral_norm(matrix: FloatArray) -> float:
    """|matrix|₂ by power iteration on matrixᵀ matrix from a seeded start (a lower bound that
    converges to it; the same start for every matrix)."""
    x = np.random.default_rng(0).standard_normal((matrix.shape[1],))
    for _ in range(POWER_ITERATIONS):
        z = matrix.T @ (matrix @ x)
        size = float(np.linalg.norm(z))
        if size == 0.0:
            return 0.0
        x = z / size
    return float(np.linalg.norm(matrix @ x))


def _check_nonnegative(name: str, value: object) -> None:
    for v in _values(name, value):
        if v < 0.0:
            raise ValueError(f"{name}: must be >= 0, got {v:g}")


def _check_count(name: str, value: object, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"{name}: expected an integer >= {low}, got {value!r}")


@dataclass(frozen=True)
class NoilcParams:
    """Parameters of norm-optimal ILC (:mod:`controller.laws.noilc`).

    Attributes
    ----------
    q : weight of the predicted error |e_{k+1}|², > 0 (1/rad²).
    r : weight of the input change |u_{k+1} - u_k|² in the update after iteration 1, > 0
        (1/rad²). Per frequency the predicted error contracts by r / (q |G|² + r): r = 0.01 q
        removes 99 % where the gain |G| is 1.
    r_growth : factor (>= 1) on r from one iteration to the next, up to ``r_max``; 1 (the
        default) keeps r. A growing r makes the later steps smaller, which averages what the model
        does not explain instead of chasing it; on the simulator it was slower (docs/laws.md).
    r_max : largest r, >= r.
    s : weight of |u_{k+1} - y_d|², >= 0; s > 0 leaves a small error for a smaller input.
    smoothing : weight w of the change of the update between samples, >= 0.
    n_taps : Markov parameters per joint (u(t) on y(t+1), ..., y(t+n_taps)), >= 1.
    dither : amplitude (rad, >= 0) of the seeded binary dither added to u_1, which makes
        u_2 - u_1 broadband so that iteration 2 identifies the response well; 0 for none.
    dither_seed : seed of that dither.
    first_update : "identify" (iteration 1 → 2 is a norm-optimal step on a model identified from
        iteration 1 itself) or "p-type" (a P-type step ``first_step_gain`` e_1(t+1)).
    first_step_gain : P-type gain of the step of a joint without a model, in (0, 1].
    first_highpass : the cut-off (fraction of Nyquist, in (0, 1)) of the high-pass above which
        iteration 1's model is fitted (the dither's band; the trajectory's own response, below,
        enters with a small weight), or None for the whole band.
    second_model : the model of the updates from iteration 2 on: "scheduled" (the default: the
        time-varying FIR h + s(t) f on the friction schedule s, identified from the differences
        u_2 - u_1, y_2 - y_1), "keep" (iteration 1's model stays), "highpass" (every joint
        identified again from iteration 1, above ``ITERATION_HIGHPASS``: for a whole-band first
        model) or "refit" (identified again from
        the differences u_2 - u_1, y_2 - y_1). From iteration 3 on, each is re-identified where
        its prediction degrades.
    min_excitation : RMS input change (rad) below which data do not identify a joint, > 0.
    reidentify_error : relative prediction error of Δy above which a joint is re-identified, > 0.
    reidentify_floor : RMS prediction error (rad) under which a joint is never re-identified
        (the patient's fresh disturbance), > 0.
    schedule_speed : the speed scale (rad per sample, > 0) of the friction schedule
        s = 1 / (1 + (v / schedule_speed)²) of the scheduled model; the default is 0.08 rad/s
        at 30 Hz (0.04 and 0.08 rad/s predicted the simulator's next Δy alike, 0.08 was faster
        on the drinking task, docs/laws.md).
    schedule_cutoff : the band (fraction of Nyquist, in (0, 1)) the schedule acts in, or None
        for the whole band. The scheduled part f is split at it: f_low, f through the zero-phase
        low-pass of the Q-filter's order at this cut-off (:func:`_lowpass_taps`), stays
        scheduled, and the rest goes into h at the schedule's mean level s̄ (h + s̄ (f - f_low)).
        The friction changes the response below about 1.5 Hz; f's high band, fitted where s is
        large (the reversals), made A6's input and error grow on the drinking task (1.027-1.060
        per iteration over k = 8-20). With the default 0.3 (4.5 Hz, the Q-filter's cut-off):
        every joint <= 1.018 on 7 seeds, and k = 3 lower (docs/laws.md, "noilc", "The
        scheduled part's band").
    first_friction : None (the default), or the speed scale v_f (rad per sample, > 0) of the
        friction correction of the first step: iteration 1 is identified over the whole band
        with a second input, the Coulomb-like shape tanh(v / v_f) of the measured path
        (:func:`~controller.laws.identification.identify_with_friction`), and the first step
        is made on that FIR and on e_1 less what the friction's change from y_1's path to y_d's
        does by itself. Only the first step: the state keeps iteration 1's high-passed FIR
        for the next updates (and the daemon's prediction), as without it; the whole-band FIR,
        repeated, diverged on the simulator's A5 (docs/laws.md, "noilc", "The first step's
        friction change").
    filter_cutoff, filter_order : the Q-filter on Δu, as in :class:`~controller.laws.parameters.
        MfailcParams`; None for none. The default 0.3 (4.5 Hz at 30 Hz) keeps the learning off
        the band where a re-identified model's phase can be wrong and the input then grows
        while the error does not show it (docs/laws.md, "noilc", "The Q-filter by default").
    """

    q: JointValue = 1.0
    r: JointValue = 0.01
    r_growth: float = 1.0
    r_max: JointValue = 1.0
    s: JointValue = 0.0
    smoothing: JointValue = 0.01
    n_taps: int = 40
    dither: float = 0.002
    dither_seed: int = 0
    first_update: FirstUpdate = "identify"
    first_step_gain: JointValue = 0.5
    first_highpass: float | None = ITERATION_HIGHPASS
    second_model: SecondModel = "scheduled"
    min_excitation: float = 1e-3
    reidentify_error: float = 0.5
    reidentify_floor: float = 2e-4
    schedule_speed: float = SCHEDULE_SPEED
    schedule_cutoff: float | None = 0.3
    first_friction: float | None = None
    filter_cutoff: float | None = 0.3
    filter_order: int = 2

    def __post_init__(self) -> None:
        for name in ("q", "r", "r_max", "min_excitation", "reidentify_error", "reidentify_floor"):
            _check_positive(name, getattr(self, name))
        if self.r_growth < 1.0:
            raise ValueError(f"r_growth: must be >= 1, got {self.r_growth:g}")
        if any(high < low for low, high in zip(*_pairs(self.r, self.r_max), strict=True)):
            raise ValueError(f"r_max: must be >= r, got {self.r_max!r} and r = {self.r!r}")
        for name in ("s", "smoothing"):
            _check_nonnegative(name, getattr(self, name))
        _check_interval("first_step_gain", self.first_step_gain, 0.0, 1.0, high_closed=True)
        _check_count("n_taps", self.n_taps, 1)
        _check_nonnegative("dither", self.dither)
        _check_count("dither_seed", self.dither_seed, 0)
        _check_choice("first_update", self.first_update, ("identify", "p-type"))
        _check_choice("second_model", self.second_model, ("highpass", "keep", "refit", "scheduled"))
        _check_positive("schedule_speed", self.schedule_speed)
        if self.schedule_cutoff is not None:
            _check_interval("schedule_cutoff", self.schedule_cutoff, 0.0, 1.0, high_closed=False)
        if self.first_friction is not None:
            _check_positive("first_friction", self.first_friction)
        if self.first_highpass is not None:
            _check_interval("first_highpass", self.first_highpass, 0.0, 1.0, high_closed=False)
        _check_filter(self.filter_cutoff, self.filter_order)


def _pairs(a: JointValue, b: JointValue) -> tuple[list[float], list[float]]:
    """Two shared-or-per-joint values as lists of equal length (for comparing them)."""
    first, second = _values("r", a), _values("r_max", b)
    size = max(len(first), len(second))
    return (first * size if len(first) == 1 else first), (
        second * size if len(second) == 1 else second
    )


def _rms(x: FloatArray) -> FloatArray:
    """RMS over time of each column, shape (n,); the start sample t = 0 left out."""
    rms: FloatArray = np.sqrt(np.mean(x[1:] ** 2, axis=0))
    return rms


class Noilc:
    """Norm-optimal ILC on signals of shape (T, n_joints).

    Parameters
    ----------
    params : the parameter set; weights and gains may be per joint.
    n_joints : number of columns n.
    identify : the identification of the joints' FIRs (:data:`Identify`); the scheduled
        model (``second_model: scheduled``) is identified by :func:`identify_scheduled`.
    limits : the guard's limits; with them every input the law returns is inside the position
        range and the step limit. None: no limits (the engine's guard still saturates).
    """

    name = "noilc"

    def __init__(
        self,
        params: NoilcParams,
        n_joints: int,
        identify: Identify = identify_markov,
        limits: SafetyLimits | None = None,
    ) -> None:
        if limits is not None and limits.dof != n_joints:
            raise ValueError(f"limits: expected {n_joints} joints, got {limits.dof}")
        self.params = params
        self.n_joints = n_joints
        self.identify = identify
        self.limits = limits
        self._weights = {
            name: per_joint(getattr(params, name), n_joints, name)
            for name in ("q", "r", "r_max", "s", "smoothing", "first_step_gain")
        }
        self._filter = update_filter(params.filter_cutoff, params.filter_order)
        self.min_samples = params.n_taps + 1
        if self._filter is not None:
            self.min_samples = max(self.min_samples, self._filter.min_samples)
        self._cache: dict[tuple[int, int, float, bytes], BandCholesky] = {}
        self.factorisations = 0
        """Number of banded Cholesky factorisations made so far (one per new model and joint)."""
        self.reidentified: list[tuple[int, int]] = []
        """(iteration k, joint) of every re-identification after iteration 2, in order."""
        self._lifted: dict[tuple[int, int, float, bytes, bytes], float] = {}

    def dither(self, n_samples: int) -> FloatArray:
        """The dither added to u_1, shape (n_samples, n), rad (zero with ``dither = 0``)."""
        if self.params.dither == 0.0:
            return np.zeros((n_samples, self.n_joints))
        return binary_dither(n_samples, self.n_joints, self.params.dither, self.params.dither_seed)

    def initial_state(self, u1: ArrayLike, y_d: ArrayLike) -> LawState:
        """The state holding u_1 plus the dither, with no model yet.

        Parameters
        ----------
        u1 : array_like, shape (T, n), rad.
        y_d : array_like, shape (T, n), rad, ``y_d[t]`` is the desired output at sample t.
        """
        u = checked_signal("u1", u1, self.n_joints, self.min_samples)
        desired = checked_signal("y_d", y_d, self.n_joints, self.min_samples)
        if desired.shape != u.shape:
            raise ValueError(f"y_d: expected shape {u.shape}, got {desired.shape}")
        zeros = frozen_array(np.zeros(u.shape))
        return LawState(
            law=self.name,
            k=1,
            u=frozen_array(u + self.dither(u.shape[0])),
            y_d=frozen_array(desired),
            past_inputs=(),
            y_prev=None,
            phi=(zeros,),
            psi=zeros,
            dd=zeros,
        )

    def model(self, state: LawState) -> FloatArray:
        """The lifted FIRs h held by ``state``, shape (n_taps + 1, n).

        y(t) = sum_i h[i] u(t - i): h[0] = 0 (u(t) first shows in y(t+1)) and h[1:] are the
        Markov parameters. An all-zero column is a joint not identified yet.
        """
        return np.array(state.phi[0][: self.params.n_taps + 1])

    def scheduled_model(self, state: LawState) -> tuple[FloatArray, FloatArray]:
        """The scheduled part of the model ``state`` holds: (f, s).

        With ``second_model: scheduled`` the lifted model of joint j is
        G[t, c] = h[t - c] + s(t) f[t - c] (0 <= t - c <= n_taps), h = :meth:`model`,
        f shape (n_taps + 1, n) with f[0] = 0, s shape (T, n) the friction schedule of the latest
        iteration (:func:`controller.laws.identification.friction_schedule`). Zeros where the
        model is the plain FIR (every joint of the other ``second_model`` choices).
        """
        if len(state.phi) < 3:
            return np.zeros((self.params.n_taps + 1, self.n_joints)), np.zeros(state.u.shape)
        return np.array(state.phi[1][: self.params.n_taps + 1]), np.array(state.phi[2])

    def update(self, state: LawState, y: ArrayLike) -> LawState:
        """The state holding u_{k+1}, from the outputs y_k of the iteration run with ``state.u``.

        Parameters
        ----------
        state : the state holding u_k, made by this law.
        y : array_like, shape (T, n), rad, outputs measured in iteration k.
        """
        if state.law != self.name:
            raise ValueError(f"state: made by {state.law!r}, not {self.name!r}")
        y_k = checked_signal("y", y, self.n_joints, self.min_samples)
        if y_k.shape != state.u.shape:
            raise ValueError(f"y: expected shape {state.u.shape}, got {y_k.shape}")
        y_d = state.y_d
        h, f, schedule = self._identified(state, y_k)
        # The dither leaves with u_1: the step starts from u_1 without it, and the error the
        # model must remove is e_1 plus the dither's response.
        dither = self.dither(y_k.shape[0]) if state.k == 1 else np.zeros(y_k.shape)
        u = state.u - dither
        # With first_friction the first step alone is made on iteration 1's model with its
        # friction input, and on e_1 less what the friction's change does by itself; the state
        # keeps h, the model of the next updates.
        step_model, friction_change = h, np.zeros(y_k.shape)
        if state.k == 1 and self.params.first_friction is not None:
            step_model, friction_change = self._first_with_friction(state, y_k, h)
        e = y_d - y_k + lifted_apply(step_model, dither) - friction_change

        identified = np.any(step_model != 0.0, axis=0)
        step = self._weights["first_step_gain"] * advance(e, 1)
        gt_e = lifted_transpose_apply(step_model, e)
        for j in np.flatnonzero(np.any(f != 0.0, axis=0)):
            gt_e[:, j] = _band_transpose_apply(
                _lifted_band(h[:, j], f[:, j], schedule[:, j]), e[:, j]
            )
        rhs = self._weights["q"] * gt_e - self._weights["s"] * (u - y_d)
        with single_blas_thread():
            for j in np.flatnonzero(identified):
                factor = self._factor(
                    step_model[:, j], int(j), u.shape[0], state.k, f[:, j], schedule[:, j]
                )
                if self.limits is None:
                    step[:, j] = factor.solve(rhs[:, j])
                else:
                    low = self.limits.position_min[j] - u[:, j]
                    high = self.limits.position_max[j] - u[:, j]
                    step[:, j], _ = factor.solve_in_box(rhs[:, j], low, high)
        if self._filter is not None:
            step = self._filter(step)
        u_next = u + step
        if self.limits is not None:
            u_next, _ = guard_input(u_next, y_k[0], self.limits, GuardPolicy.SATURATE)

        padded = np.zeros(u.shape)
        padded[: h.shape[0]] = h
        phi: tuple[FloatArray, ...] = (readonly(padded),)
        if self.params.second_model == "scheduled":
            padded_f = np.zeros(u.shape)
            padded_f[: f.shape[0]] = f
            phi = (readonly(padded), readonly(padded_f), readonly(schedule))
        return LawState(
            law=self.name,
            k=state.k + 1,
            u=readonly(u_next),
            y_d=y_d,
            past_inputs=(state.u,),
            y_prev=frozen_array(y_k),
            phi=phi,
            psi=state.psi,
            dd=state.dd,
        )

    def _identified(
        self, state: LawState, y_k: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The model (h, f, s) for this update (the module docstring says when it is identified).

        f and s are zero except with ``second_model: scheduled`` (:meth:`scheduled_model`).
        """
        p = self.params
        f, _ = self.scheduled_model(state)
        no_schedule = np.zeros(y_k.shape)
        long_enough = y_k.shape[0] - 1 >= 2 * p.n_taps + DRIFT_TERMS + MIN_FITTED_SAMPLES
        if state.y_prev is not None and p.second_model == "scheduled" and long_enough:
            return self._scheduled(state, y_k)
        return self._plain(state, y_k), f, no_schedule

    def _scheduled(
        self, state: LawState, y_k: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The scheduled model (h, f, s) after iteration k >= 2 (``second_model: scheduled``).

        After iteration 2 each joint whose input changed is identified from the differences
        Δu_2, Δy_2 (broadband: the dither of u_1 left with them) with the schedule of the two
        iterations' mean path (:func:`identify_scheduled`), and its update uses the schedule of
        iteration 2 itself, the path the next input change acts around. Later, as with the
        plain FIR, a joint is identified again from the latest differences only where its
        model's prediction of Δy_k degrades (``reidentify_error``, ``reidentify_floor``) and the
        identification calls the new fit reliable; its schedule is then renewed from iteration k.
        Model and schedule otherwise stay, so the factorisation is reused. A joint with no
        model whose input did not change is identified from iteration k alone, as in
        iteration 1.
        """
        p = self.params
        assert state.y_prev is not None
        h = self.model(state)
        f, schedule = self.scheduled_model(state)
        du, dy = np.asarray(state.u) - state.past_inputs[0], y_k - state.y_prev
        moved = _rms(du) > p.min_excitation
        if state.k == 2:
            schedule = np.zeros(y_k.shape)
            attempt = moved
        else:
            error = _rms(dy - lifted_apply(h, du) - schedule * lifted_apply(f, du))
            degraded = (error > p.reidentify_error * _rms(dy)) & (error > p.reidentify_floor)
            attempt = moved & (degraded | ~np.any(h != 0.0, axis=0))
        if attempt.any():
            mean_path = 0.5 * (y_k + state.y_prev)
            with single_blas_thread():  # 0.4 s of CPU at T = 1800 (threaded BLAS: 2.4 s)
                fit = identify_scheduled(
                    du[:, attempt],
                    dy[:, attempt],
                    friction_schedule(mean_path, p.schedule_speed)[:, attempt],
                    p.n_taps,
                    DRIFT_TERMS,
                )
            take = (fit.excitation >= MIN_EXCITATION) & (fit.residual <= MAX_RESIDUAL)
            if state.k == 2:
                take[:] = True
            columns = np.flatnonzero(attempt)[take]
            changed = columns[np.any(h[:, columns] != 0.0, axis=0)]
            h[0, columns], f[0, columns] = 0.0, 0.0
            h[1:, columns], f[1:, columns] = fit.markov[:, take], fit.scheduled[:, take]
            schedule[:, columns] = friction_schedule(y_k, p.schedule_speed)[:, columns]
            if p.schedule_cutoff is not None:
                level = np.mean(schedule[:, columns], axis=0)
                low = _lowpass_taps(f[:, columns], p.schedule_cutoff, p.filter_order)
                h[:, columns] += level * (f[:, columns] - low)
                f[:, columns] = low
            if state.k > 2:
                self.reidentified.extend((state.k, int(j)) for j in changed)
        rest_du, rest_dy = np.asarray(state.u) - y_k[0], y_k - y_k[0]
        missing = ~np.any(h != 0.0, axis=0) & (_rms(rest_du) > p.min_excitation)
        h = self._refit(h, rest_du, rest_dy, missing, 0, only_reliable=False)
        return h, f, schedule

    def _first_with_friction(
        self, state: LawState, y_k: FloatArray, h: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """The first step's model and friction change (``first_friction``).

        Each joint whose u_1 moved it is identified from iteration 1 over the whole band with a
        second input, the friction shape z = :func:`friction_signal` of y_1
        (:func:`identify_with_friction`: its FIR g and the friction's FIR c); the friction's
        change from y_1's path to y_d's alone changes the output by C (z(y_d) - z(y_1)).

        Returns
        -------
        (model, change) : the first step's FIRs, shape (n_taps + 1, n) (``h`` where a joint did
            not move), and that output change, shape (T, n), rad.
        """
        p = self.params
        assert p.first_friction is not None
        model = h.copy()
        du, dy = np.asarray(state.u) - y_k[0], y_k - y_k[0]
        moved = np.flatnonzero(_rms(du) > p.min_excitation)
        change = np.zeros(y_k.shape)
        if moved.size == 0:
            return model, change
        z_1 = friction_signal(y_k, p.first_friction)
        z_d = friction_signal(np.asarray(state.y_d), p.first_friction)
        with single_blas_thread():
            g, c = identify_with_friction(du[:, moved], dy[:, moved], z_1[:, moved], p.n_taps)
        model[0, moved], model[1:, moved] = 0.0, g
        friction_fir = np.zeros(h.shape)
        friction_fir[1:, moved] = c
        change[:, moved] = lifted_apply(friction_fir, z_d - z_1)[:, moved]
        return model, change

    def _plain(self, state: LawState, y_k: FloatArray) -> FloatArray:
        """The FIR model of the other ``second_model`` choices (the module docstring)."""
        p = self.params
        u = np.asarray(state.u)
        h = self.model(state)
        resting = u - y_k[0], y_k - y_k[0]  # one iteration against the posture it starts at
        if state.y_prev is None:
            if p.first_update == "p-type":
                return h
            du, dy = resting
            excited = _rms(du) > p.min_excitation
            return self._refit(h, du, dy, excited, 0, False, p.first_highpass)
        du, dy = u - state.past_inputs[0], y_k - state.y_prev
        weak = _rms(du) <= p.min_excitation  # such joints are fitted from the iteration itself
        rest_du, rest_dy = resting
        if state.k == 2 and p.second_model == "highpass":  # iteration 1 again, the dither's band
            before_du, before_dy = (
                state.past_inputs[0] - state.y_prev[0],
                state.y_prev - state.y_prev[0],
            )
            excited = _rms(before_du) > p.min_excitation
            h = self._refit(h, before_du, before_dy, excited, 0, False, ITERATION_HIGHPASS)
            return self._refit(h, du, dy, ~np.any(h != 0.0, axis=0) & ~weak, DRIFT_TERMS, False)
        if state.k == 2 and p.second_model == "refit":  # fit the differences, dithered
            refit = np.ones(self.n_joints, dtype=bool)
            h = self._refit(h, du, dy, refit & ~weak, DRIFT_TERMS, only_reliable=False)
            excited = weak & (_rms(rest_du) > p.min_excitation)
            return self._refit(h, rest_du, rest_dy, excited, 0, only_reliable=False)
        error = _rms(dy - lifted_apply(h, du))
        identified = np.any(h != 0.0, axis=0)
        degraded = (error > p.reidentify_error * _rms(dy)) & (error > p.reidentify_floor)
        refit = degraded | ~identified
        before = h
        h = self._refit(h, du, dy, refit & ~weak, DRIFT_TERMS, only_reliable=True)
        excited = refit & weak & (_rms(rest_du) > p.min_excitation)
        h = self._refit(h, rest_du, rest_dy, excited, 0, only_reliable=True)
        changed = identified & np.any(h != before, axis=0)
        self.reidentified.extend((state.k, int(j)) for j in np.flatnonzero(changed))
        return h

    def _refit(
        self,
        h: FloatArray,
        du: FloatArray,
        dy: FloatArray,
        joints: np.ndarray,
        drift: int,
        only_reliable: bool,
        highpass: float | None = None,
    ) -> FloatArray:
        """``h`` with the columns ``joints`` (bool, (n,)) identified from du, dy.

        With ``only_reliable``, a column the identification marks unreliable keeps its model.
        """
        if not joints.any():
            return h
        n_taps = self.params.n_taps
        fitted, reliable = self.identify(du[:, joints], dy[:, joints], n_taps, drift, highpass)
        markov = np.asarray(fitted, dtype=np.float64)
        if markov.shape != (n_taps, int(joints.sum())) or not np.isfinite(markov).all():
            raise ValueError(f"identify: expected finite Markov parameters of {n_taps} taps")
        take = np.ones(markov.shape[1], dtype=bool)
        if only_reliable:
            take = np.asarray(reliable, dtype=bool)
        columns = np.flatnonzero(joints)[take]
        out = h.copy()
        out[0, columns] = 0.0
        out[1:, columns] = markov[:, take]
        return out

    def learning_matrix(self, state: LawState, joint: int) -> FloatArray:
        """The lifted learning gain L of one joint in the next update: Δu = L e_k.

        L = (q GᵀG + (r + s) I + w DᵀD)⁻¹ q Gᵀ with the model and the weight r the state holds,
        as the update applies it inside the limits, without the Q-filter and with s = 0. For
        the convergence predictor: the error of the next iteration is (I - G_true L) e_k.

        Parameters
        ----------
        state : a state of this law with an identified model (k >= 2).
        joint : 0-based joint index.

        Returns
        -------
        ndarray, shape (T, T)

        Raises
        ------
        ValueError
            If the joint has no model yet.
        """
        h = self.model(state)[:, joint]
        if not np.any(h != 0.0):
            raise ValueError(f"joint: joint {joint} has no model yet")
        n_samples = state.u.shape[0]
        f, schedule = (part[:, joint] for part in self.scheduled_model(state))
        if np.any(f != 0.0):
            band = _lifted_band(h, f, schedule)
            gt = np.zeros((n_samples, n_samples))
            for lag in range(min(band.shape[0], n_samples)):
                columns = np.arange(n_samples - lag)
                gt[columns, columns + lag] = band[lag, : n_samples - lag]
        else:
            gt = lifted_transpose_apply(np.repeat(h[:, None], n_samples, axis=1), np.eye(n_samples))
        with single_blas_thread():
            factor = self._factor(h, joint, n_samples, state.k, f, schedule)
            gain: FloatArray = factor.solve(float(self._weights["q"][joint]) * gt)
        return gain

    def lifted_growth(self, state: LawState, response: ImpulseResponse, joint: int) -> float:
        """Growth per iteration of one joint's lifted error map over iterations 10-20.

        The frozen update Δu = Q L e_k (:meth:`learning_matrix`, then the Q-filter on each column)
        on the plant G of ``response`` (u(t) first in y(t+1)), over the iteration's own T samples,
        is the dense (T, T) map A = I - G Q L, e_{k+1} = A e_k (for a scheduled model G is the
        response plus diag(s - s̄) F, as in :func:`predicted_growth`). Its growth is
        (|A^b|₂ / |A^a|₂)^(1 / (b - a)) with (a, b) = :data:`LIFTED_WINDOW`: the most any error
        can grow per iteration over those iterations, once the first iterations' transient is
        over. Not A's eigenvalues: A is far from normal (G is causal, L is not), and for such maps
        the eigenvalues of the finite matrix say little about the growth over tens of iterations
        (a model error near Nyquist that grows ×1.15-1.24 per iteration over 10-20 iterations has
        eigenvalues of at most 1.03, ``tests/test_laws_noilc.py``). Unlike the frequency form of
        :func:`predicted_growth` it does not assume an iteration longer than every feature of the
        model's response. Dense products, O(T³): about 0.2 s of CPU at T = 271 on the project's
        2-core machine; cached per model, weight and plant.

        Parameters
        ----------
        state : a state of this law with an identified model for ``joint`` (k >= 2).
        response : the plant, e.g. the session's identification of iteration 1.
        joint : 0-based joint index.

        Raises
        ------
        ValueError
            If the joint has no model yet.
        """
        n_samples = state.u.shape[0]
        plant = np.zeros(response.n_taps + 1)
        plant[1:] = response.markov[:, joint]
        key = (
            joint,
            n_samples,
            float(self.input_weight(state.k)[joint]),
            self.model(state)[:, joint].tobytes()
            + b"".join(part[:, joint].tobytes() for part in self.scheduled_model(state)),
            plant.tobytes(),
        )
        cached = self._lifted.get(key)
        if cached is not None:
            return cached
        gain = self.learning_matrix(state, joint)
        if self._filter is not None:
            gain = self._filter(gain)  # Q L: the filter runs along t on each column
        eye = np.eye(n_samples)
        lifted_plant = lifted_apply(np.repeat(plant[:, None], n_samples, axis=1), eye)
        h = self.model(state)[:, joint]
        f, schedule = (part[:, joint] for part in self.scheduled_model(state))
        if np.any(f != 0.0):  # the plant with the law's scheduled part (see predicted_growth)
            level = _plant_level(h[:, None], f[:, None], schedule[:, None], response, joint)[0]
            lifted_plant += (schedule - level)[:, None] * lifted_apply(
                np.repeat(f[:, None], n_samples, axis=1), eye
            )
        first, last = LIFTED_WINDOW
        with single_blas_thread():
            error_map = eye - lifted_plant @ gain
            early = np.linalg.matrix_power(error_map, first)
            late = early @ np.linalg.matrix_power(error_map, last - first)
            growth = float((_spectral_norm(late) / _spectral_norm(early)) ** (1.0 / (last - first)))
        _remember(self._lifted, key, growth)
        return growth

    def input_weight(self, k: int) -> FloatArray:
        """The weight r of the update after iteration k, per joint, shape (n,)."""
        growth = self.params.r_growth ** (k - 1)
        weight: FloatArray = np.minimum(self._weights["r"] * growth, self._weights["r_max"])
        return weight

    def _factor(
        self,
        h: FloatArray,
        joint: int,
        n_samples: int,
        k: int,
        f: FloatArray | None = None,
        schedule: FloatArray | None = None,
    ) -> BandCholesky:
        """The factorised normal matrix of one joint's model, from the cache when it is there.

        With a nonzero scheduled part f and its schedule (:meth:`scheduled_model`) the model is
        the time-varying G[t, c] = h[t - c] + s(t) f[t - c]."""
        r = float(self.input_weight(k)[joint])
        varying = None
        if f is not None and schedule is not None and np.any(f != 0.0):
            varying = _lifted_band(h, f, schedule)
        key = (joint, n_samples, r, h.tobytes() if varying is None else varying.tobytes())
        factor = self._cache.get(key)
        if factor is None:
            w = {name: float(v[joint]) for name, v in self._weights.items()}
            if varying is None:
                band = normal_band(h, n_samples, w["q"], r + w["s"], w["smoothing"])
            else:
                band = _band_normal(varying, w["q"], r + w["s"], w["smoothing"])
            factor = BandCholesky(band)
            self.factorisations += 1
            _remember(self._cache, key, factor)
        return factor


def _lowpass_taps(f: FloatArray, cutoff: float, order: int) -> FloatArray:
    """The FIRs ``f`` (b + 1, n) (f[0] = 0) through the zero-phase low-pass of
    :mod:`controller.laws.filters` at ``cutoff`` (fraction of Nyquist), applied in frequency over
    the lags: F_low(ω) = |B(ω)|² F(ω), the part at negative lags and past b left out."""
    n_taps = f.shape[0]
    size = 8 * n_taps
    omega: FloatArray = np.asarray(2.0 * np.pi * np.fft.rfftfreq(size), dtype=np.float64)
    lowpass = update_filter(cutoff, order)
    assert lowpass is not None
    spectrum = np.fft.rfft(f, n=size, axis=0) * lowpass.gain(omega)[:, None]
    low: FloatArray = np.fft.irfft(spectrum, n=size, axis=0)[:n_taps]
    low[0] = 0.0
    return low


def _lifted_band(h: FloatArray, f: FloatArray, schedule: FloatArray) -> FloatArray:
    """The band of one joint's time-varying lifted model, gb[l, c] = G[c + l, c].

    G[t, c] = h[t - c] + schedule[t] f[t - c] for 0 <= t - c < len(h), 0 elsewhere; h, f shape
    (b + 1,), schedule shape (T,); gb shape (b + 1, T), zero past the end (c + l > T - 1).
    """
    n_taps, n_samples = h.size, schedule.size
    band = np.zeros((n_taps, n_samples))
    for lag in range(min(n_taps, n_samples)):
        band[lag, : n_samples - lag] = h[lag] + schedule[lag:] * f[lag]
    return band


def _band_apply(band: FloatArray, x: FloatArray) -> FloatArray:
    """G x for the band ``band`` of :func:`_lifted_band`, x shape (T,)."""
    n_samples = x.size
    out = np.zeros(n_samples)
    for lag in range(min(band.shape[0], n_samples)):
        out[lag:] += band[lag, : n_samples - lag] * x[: n_samples - lag]
    return out


def _band_transpose_apply(band: FloatArray, e: FloatArray) -> FloatArray:
    """Gᵀ e for the band ``band`` of :func:`_lifted_band`, e shape (T,)."""
    n_samples = e.size
    out = np.zeros(n_samples)
    for lag in range(min(band.shape[0], n_samples)):
        out[: n_samples - lag] += band[lag, : n_samples - lag] * e[lag:]
    return out


def _band_normal(band: FloatArray, q: float, r: float, smoothing: float) -> FloatArray:
    """The band of q GᵀG + r I + smoothing DᵀD for the band of :func:`_lifted_band`, in the
    upper form of :func:`controller.laws.banded.normal_band` (the same matrix where G is
    time-invariant)."""
    n_taps, n_samples = max(band.shape[0], 2), band.shape[1]
    b = n_taps - 1
    ab = np.zeros((n_taps, n_samples))
    # (GᵀG)[c - m, c] = sum_l G[c + l, c - m] G[c + l, c] = sum_l band[l + m, c - m] band[l, c].
    for m in range(min(band.shape[0], n_samples)):
        total = np.zeros(n_samples - m)
        for lag in range(band.shape[0] - m):
            total += band[lag + m, : n_samples - m] * band[lag, m:]
        ab[b - m, m:] = q * total
    add_weights(ab, r, smoothing)
    return ab


def _plant_level(
    h: FloatArray,
    f: FloatArray,
    schedule: FloatArray,
    response: ImpulseResponse,
    first_joint: int = 0,
) -> FloatArray:
    """Per joint, the schedule level s̄ at which a scheduled model h + s̄ f is closest to the
    plain FIR of ``response`` (least squares over the taps, s̄ within the range the schedule
    takes; 0 where f = 0), shape (n,).

    ``h``, ``f`` : (b + 1, n) as :meth:`Noilc.model`; ``schedule`` : (T, n); the columns are the
    response's joints ``first_joint``, ``first_joint + 1``, ...
    """
    plain = np.zeros(h.shape)
    markov = response.markov[:, first_joint : first_joint + h.shape[1]]
    taps = min(markov.shape[0], h.shape[0] - 1)
    plain[1 : 1 + taps] = markov[:taps]
    energy = np.sum(f * f, axis=0)
    level = np.sum(f * (plain - h), axis=0) / np.where(energy > 0.0, energy, 1.0)
    clipped: FloatArray = np.clip(level, schedule.min(axis=0), schedule.max(axis=0))
    return np.where(energy > 0.0, clipped, 0.0)


def _remember(cache: dict[CacheKey, Cached], key: CacheKey, value: Cached) -> None:
    """Store ``value`` under ``key``, whose first field is the joint; a joint keeps at most
    :data:`CACHE_PER_JOINT` entries, the oldest of its entries goes first."""
    joint = key[0]
    if sum(1 for cached in cache if cached[0] == joint) >= CACHE_PER_JOINT:
        del cache[next(cached for cached in cache if cached[0] == joint)]
    cache[key] = value


def predicted_growth(
    law: Noilc, state: LawState, response: ImpulseResponse, n_omega: int = 512
) -> tuple[FloatArray, FloatArray]:
    """Per-iteration growth of the error of the next updates on the plant ``response``, per joint.

    In the frequency domain (away from the ends of the iteration) the update of
    :mod:`controller.laws.noilc` is Δu = Q L e with L(ω) = q conj(Ĝ) / (q |Ĝ|² + r_k + s +
    w |1 - e^{-jω}|²), Ĝ the law's model and Q the Q-filter; on a plant G the error is multiplied
    by 1 - G Q L per iteration (s = 0; with s > 0 this is the growth of the error's change). The
    growth is max over ω in [0, π] of |1 - G Q L|: 1 where the law does not learn (high
    frequencies), below 1 where it does, above 1 where the model's phase or gain is so far off
    that the update makes the error grow.

    A scheduled model (``second_model: scheduled``, :meth:`Noilc.scheduled_model`) is evaluated
    frozen at :data:`SCHEDULE_POINTS` levels s over the range its schedule takes: the law's
    model h + s f against the plant G + (s - s̄) f. The plant's FIR G (``response``, one FIR per
    joint fitted over a whole iteration) is the response averaged along the path, s̄ the level
    at which the law's model is closest to it (:func:`_plant_level`), and how the response
    varies about it is the law's own f: a FIR alone cannot hold that variation, and against G
    alone the law read 1.7-2.3 on the simulator while its error fell by 0.85-0.97 per iteration
    (docs/laws.md, "noilc", "The scheduled model"). So a wrong h shows, a wrong f does not.

    That frequency form holds for an iteration much longer than every feature of the model's
    response. A joint where it exceeds :data:`EXACT_CHECK_ABOVE` is evaluated again on the
    lifted map of the iteration's own length (:meth:`Noilc.lifted_growth`), and that is its
    growth: on the simulator's 9-s drinking task a re-identified model with a notch about 0.1 Hz
    wide gave 1.10-1.53 in frequency and 0.995-1.000 on the lifted map, and the error did not
    grow (docs/laws.md, "noilc", "The predictor on a short iteration").

    Parameters
    ----------
    law : the law.
    state : its state holding u_k with an identified model (k >= 2).
    response : the plant, e.g. identified from the latest iterations'
        differences (:func:`controller.laws.identification.identify_response`).
    n_omega : frequencies in [0, π].

    Returns
    -------
    growth : ndarray, shape (n,), the growth per joint (NaN for a joint without a model).
    frequency : ndarray, shape (n,), rad/sample at which the frequency form peaks.
    """
    if response.n_joints != law.n_joints:
        raise ValueError(f"response: expected {law.n_joints} joints, got {response.n_joints}")
    omega = np.linspace(0.0, np.pi, n_omega)
    h = law.model(state)
    f, schedule = law.scheduled_model(state)
    phases = np.exp(-1j * np.outer(omega, np.arange(h.shape[0])))
    plant = np.exp(-1j * omega)[:, None] * response.frequency_response(omega)
    w = law._weights
    penalty = (
        law.input_weight(state.k) + w["s"] + w["smoothing"] * (2.0 - 2.0 * np.cos(omega))[:, None]
    )
    lowpass = update_filter(law.params.filter_cutoff, law.params.filter_order)
    radius = np.zeros(plant.shape)
    plant_level = _plant_level(h, f, schedule, response)
    # A scheduled model is evaluated frozen at SCHEDULE_POINTS values of s over the range its
    # schedule takes (the plain FIR: f = 0, once); the largest |1 - G Q L| of them counts.
    for fraction in np.linspace(0.0, 1.0, SCHEDULE_POINTS if np.any(f != 0.0) else 1):
        level = schedule.min(axis=0) + fraction * (schedule.max(axis=0) - schedule.min(axis=0))
        model = phases @ (h + level * f)
        gain = w["q"] * np.conj(model) / (w["q"] * np.abs(model) ** 2 + penalty)
        if lowpass is not None:
            gain = gain * lowpass.gain(omega)[:, None]
        plant_at_level = plant + phases @ ((level - plant_level) * f)
        radius = np.maximum(radius, np.abs(1.0 - plant_at_level * gain))
    growth: FloatArray = radius.max(axis=0)
    for j in np.flatnonzero(growth > EXACT_CHECK_ABOVE):
        growth[j] = law.lifted_growth(state, response, int(j))
    growth[~np.any(h != 0.0, axis=0)] = np.nan
    frequency: FloatArray = omega[np.argmax(radius, axis=0)]
    return growth, frequency
