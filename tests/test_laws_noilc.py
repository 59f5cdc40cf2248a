"""NOILC on synthetic lagging servos: the banded algebra, convergence, limits, re-identification.

The plant of every test is a joint position servo like the simulator's: a second-order lag
(2 Hz, damping 0.8) sampled at 30 Hz with zero-order hold, DC gain 1, whose one-step response is
only 0.07 of the DC gain and spreads over about 12 samples; the arm rests at y_d(0) before each
iteration, so y = y_d(0) + G (u - y_d(0)) (+ noise where stated). The law identifies it with the
project's identification (:mod:`controller.laws.identification`), from the dithered first
iteration and then from the iteration differences.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy import optimize, signal
from scipy.linalg import toeplitz

from controller.laws import LawState
from controller.laws.banded import (
    BandCholesky,
    band_matvec,
    lifted_apply,
    lifted_transpose_apply,
    normal_band,
)
from controller.laws.identification import (
    ImpulseResponse,
    friction_schedule,
    friction_signal,
    identify_iteration,
)
from controller.laws.noilc import (
    Noilc,
    NoilcParams,
    _band_apply,
    _band_normal,
    _band_transpose_apply,
    _lifted_band,
    _lowpass_taps,
    predicted_growth,
)
from controller.laws.predictor import measured_growth
from controller.laws.state import frozen_array
from controller.safety import GuardPolicy, SafetyLimits, guard_input

FloatArray = NDArray[np.float64]
T, N, TAPS = 300, 3, 30
FAST = NoilcParams(n_taps=TAPS, r_growth=1.0)
"""r = 0.01 in every update: the fastest contraction, for plants without noise."""
DEFAULT = NoilcParams(n_taps=TAPS)


def servo_fir(n_taps: int, bandwidth_hz: float = 2.0, zeta: float = 0.8) -> FloatArray:
    """Impulse response of the sampled second-order lag, h[0] = 0, sum 1 (to 1e-9)."""
    wn = 2.0 * np.pi * bandwidth_hz
    num, den, _ = signal.cont2discrete(([wn * wn], [1.0, 2.0 * zeta * wn, wn * wn]), 1 / 30.0)
    impulse = np.zeros(n_taps)
    impulse[0] = 1.0
    response: FloatArray = signal.lfilter(np.squeeze(num), den, impulse)
    return response


def plant_firs(gain: float = 1.0) -> FloatArray:
    """h (TAPS + 1, N): h[0] = 0 and TAPS Markov parameters, gains 0.8, 0.9, 1.0."""
    h = servo_fir(TAPS + 1)
    return np.column_stack([gain * (0.8 + 0.1 * j) * h for j in range(N)])


def reference() -> FloatArray:
    """Smooth, starting and ending at rest: 0.2 (1 - cos) sweeps at three rates, rad."""
    t = np.arange(T) / T
    return np.column_stack(
        [
            0.1 * j + 0.2 * (1 - np.cos(2 * np.pi * (j + 1) * t)) * np.sin(np.pi * t)
            for j in range(N)
        ]
    )


def run_plant(h: FloatArray, u: FloatArray, y_d: FloatArray) -> FloatArray:
    return y_d[0] + lifted_apply(h, u - y_d[0])


def worst_error(y: FloatArray, y_d: FloatArray) -> float:
    return float(np.abs(y_d - y).max())


def learn(law: Noilc, plants: list[FloatArray], u1: FloatArray) -> list[float]:
    """Worst |e| of each iteration, iteration k run on plants[k - 1]."""
    y_d = reference()
    state = law.initial_state(u1, y_d)
    errors = []
    for h in plants:
        y = run_plant(h, np.asarray(state.u), y_d)
        errors.append(worst_error(y, y_d))
        state = law.update(state, y)
    return errors


def dense(ab: FloatArray) -> FloatArray:
    b, n = ab.shape[0] - 1, ab.shape[1]
    out = np.zeros((n, n))
    for m in range(b + 1):
        idx = np.arange(m, n)
        out[idx - m, idx] = ab[b - m, idx]
        out[idx, idx - m] = ab[b - m, idx]
    return out


def test_band_is_the_dense_normal_matrix() -> None:
    h = servo_fir(8)
    g = np.tril(toeplitz(np.concatenate([h, np.zeros(T - 8)])))
    d = np.diff(np.eye(T), axis=0)
    expected = 2.0 * g.T @ g + 0.1 * np.eye(T) + 0.3 * d.T @ d
    band = normal_band(h, T, 2.0, 0.1, 0.3)
    x = np.random.default_rng(0).standard_normal(T)
    assert np.abs(dense(band) - expected).max() < 1e-15
    assert np.abs(band_matvec(band, x) - expected @ x).max() < 1e-14
    assert np.abs(lifted_apply(h[:, None], x[:, None])[:, 0] - g @ x).max() < 1e-15
    assert np.abs(lifted_transpose_apply(h[:, None], x[:, None])[:, 0] - g.T @ x).max() < 1e-15
    assert np.abs(BandCholesky(band).solve(x) - np.linalg.solve(expected, x)).max() < 1e-12


def test_box_solve_is_the_box_constrained_minimiser() -> None:
    band = normal_band(servo_fir(TAPS), T, 1.0, 0.01, 0.01)
    matrix = dense(band)
    rhs = np.cumsum(np.random.default_rng(1).standard_normal(T)) * 0.3
    low, high = np.full(T, -0.5), np.full(T, 0.5)
    x, held = BandCholesky(band).solve_in_box(rhs, low, high)
    reference_qp = optimize.minimize(
        lambda z: 0.5 * z @ matrix @ z - rhs @ z,
        np.zeros(T),
        jac=lambda z: matrix @ z - rhs,
        bounds=list(zip(low, high, strict=True)),
        method="L-BFGS-B",
        options={"ftol": 1e-16, "gtol": 1e-12, "maxiter": 50_000},
    )
    assert held > 100
    assert np.all((x >= low) & (x <= high))
    assert np.abs(x - reference_qp.x).max() < 1e-5
    assert 0.5 * x @ matrix @ x - rhs @ x <= reference_qp.fun + 1e-9


def test_converges_on_a_lagging_servo_in_three_iterations() -> None:
    errors = learn(Noilc(FAST, N), [plant_firs()] * 4, reference())
    assert errors[0] > 0.08  # u_1 = y_d: the lag alone leaves 0.085 rad
    assert errors[1] < 0.02 * errors[0]
    assert errors[2] < 2e-3 * errors[0]
    assert errors[3] < 0.7 * errors[2]


def test_first_update_p_type_is_a_p_type_step() -> None:
    y_d = reference()
    law = Noilc(
        replace(
            DEFAULT, first_update="p-type", first_step_gain=0.5, dither=0.0, filter_cutoff=None
        ),
        N,
    )
    state = law.initial_state(y_d, y_d)
    y = run_plant(plant_firs(), y_d, y_d)
    new = law.update(state, y)
    e_ahead = np.vstack([(y_d - y)[1:], (y_d - y)[-1:]])
    assert np.abs(new.u - (y_d + 0.5 * e_ahead)).max() < 1e-15
    assert np.all(law.model(new) == 0.0)
    assert law.factorisations == 0


def test_dither_is_in_u1_and_leaves_with_it() -> None:
    y_d = reference()
    law = Noilc(DEFAULT, N)
    state = law.initial_state(y_d, y_d)
    dither = np.asarray(state.u) - y_d
    assert set(np.unique(np.abs(dither)).round(12)) == {0.0, 0.002}
    new = law.update(state, run_plant(plant_firs(), np.asarray(state.u), y_d))
    step = np.asarray(new.u) - y_d
    # u_2 is y_d plus a smooth correction: no trace of the ±2 mrad sequence
    assert np.abs(np.diff(step, 2, axis=0)).max() < 0.1 * np.abs(np.diff(dither, 2, axis=0)).max()


def test_a_joint_that_does_not_move_in_u1_is_identified_after_iteration_two() -> None:
    y_d = reference()
    law = Noilc(replace(FAST, dither=0.0), N)
    u1 = np.broadcast_to(y_d[0], y_d.shape).copy()  # the paper's constant u_1: identifies nothing
    state = law.initial_state(u1, y_d)
    state = law.update(state, run_plant(plant_firs(), u1, y_d))
    assert np.all(law.model(state) == 0.0)
    errors = learn(Noilc(replace(FAST, dither=0.0), N), [plant_firs()] * 5, u1)
    assert errors[3] < 1e-3 * errors[0]


@pytest.mark.parametrize(
    ("second_model", "kept"), [("keep", True), ("refit", False), ("highpass", False)]
)
def test_the_second_model_is_kept_or_identified_again(second_model: str, kept: bool) -> None:
    y_d = reference()
    params = replace(FAST, first_highpass=None, second_model=second_model)  # type: ignore[arg-type]
    law = Noilc(params, N)
    start = law.initial_state(y_d, y_d)
    first = law.update(start, run_plant(plant_firs(), np.asarray(start.u), y_d))
    second = law.update(first, run_plant(plant_firs(), np.asarray(first.u), y_d))
    assert np.array_equal(law.model(second), law.model(first)) == kept
    # either way the model is the plant's response: gain at rest within 1 %
    assert np.abs(law.model(second).sum(axis=0) / plant_firs().sum(axis=0) - 1.0).max() < 0.01
    assert law.reidentified == []


def test_factorisations_are_made_once_per_model_and_weight_and_reused() -> None:
    law = Noilc(
        replace(DEFAULT, r_growth=10.0, second_model="keep"), N
    )  # r = 0.01, 0.1, then r_max = 1
    learn(law, [plant_firs()] * 3, reference())
    made = law.factorisations
    learn_more = learn(law, [plant_firs()] * 6, reference())
    # k = 1: first model, r; k = 2: model from the differences, 10 r; k = 3: r_max = 100 r.
    assert made == 3 * N
    assert law.factorisations == made  # the same plant again: every factorisation reused
    assert learn_more[-1] < learn_more[0]
    assert law.reidentified == []


def test_changed_plant_is_reidentified_where_the_data_determine_it() -> None:
    law = Noilc(replace(FAST, second_model="keep"), N)
    slow = np.column_stack([servo_fir(TAPS + 1, bandwidth_hz=1.0)] * N)
    errors = learn(law, [plant_firs()] * 3 + [slow] * 4, reference())
    # Joint 0's reference is one slow sweep: iteration 4 does not determine its new response
    # (excitation 0.5 < 1), so it keeps its model and learns on with it.
    assert law.reidentified == [(4, 1), (4, 2)]
    assert errors[3] > 10 * errors[2]  # the new plant, met with the old input
    assert errors[6] < 0.03 * errors[3]


def test_noise_alone_does_not_reidentify() -> None:
    rng = np.random.default_rng(3)
    y_d = reference()
    law = Noilc(DEFAULT, N)
    state = law.initial_state(y_d, y_d)
    for _ in range(6):
        y = run_plant(plant_firs(), np.asarray(state.u), y_d) + 1e-4 * rng.standard_normal((T, N))
        state = law.update(state, y)
    assert law.reidentified == []
    assert worst_error(y, y_d) < 1e-3


def limits(high: float, max_step: float) -> SafetyLimits:
    return SafetyLimits(
        position_min=np.full(N, -1.0),
        position_max=np.full(N, high),
        max_step=np.full(N, max_step),
        tracking_error_max=np.full(N, 0.25),
        joint_names=tuple(f"A{j + 1}" for j in range(N)),
    )


@pytest.mark.parametrize(("high", "max_step"), [(0.45, 1.0), (1.0, 0.01), (0.45, 0.012)])
def test_the_update_never_leaves_the_limits(high: float, max_step: float) -> None:
    y_d = reference()  # reaches 0.5 rad on joint 2 (above 0.45), steps up to 0.013 rad
    bounds = limits(high, max_step)
    law = Noilc(FAST, N, limits=bounds)
    state = law.initial_state(y_d, y_d)
    for _ in range(4):
        y = run_plant(plant_firs(), np.asarray(state.u), y_d)
        state = law.update(state, y)
        u = np.asarray(state.u)
        assert np.all((u >= bounds.position_min) & (u <= bounds.position_max))
        steps = np.abs(np.diff(np.vstack([y[:1], u]), axis=0))
        assert np.all(steps <= bounds.max_step)
        _, report = guard_input(u, y[0], bounds, GuardPolicy.SATURATE)
        assert report.samples_saturated == 0


def test_box_limited_input_reaches_the_limit_where_y_d_leaves_the_range() -> None:
    y_d = reference()
    errors = learn(Noilc(FAST, N, limits=limits(0.45, 1.0)), [plant_firs()] * 4, y_d)
    assert errors[-1] == pytest.approx(float(y_d.max()) - 0.45, rel=0.05)


def test_q_filter_smooths_the_update() -> None:
    y_d = reference()
    rough = 1e-3 * np.random.default_rng(4).standard_normal((T, N))
    y = run_plant(plant_firs(), y_d, y_d) + rough
    steps = []
    for cutoff in (None, 0.1):
        law = Noilc(replace(DEFAULT, smoothing=0.0, dither=0.0, filter_cutoff=cutoff), N)
        steps.append(np.asarray(law.update(law.initial_state(y_d, y_d), y).u) - y_d)
    roughness = [float(np.abs(np.diff(step, 2, axis=0)).max()) for step in steps]
    assert roughness[1] < 0.1 * roughness[0]


def test_saved_state_resumes_with_its_model_bit_for_bit() -> None:
    y_d = reference()
    law = Noilc(DEFAULT, N)
    state = law.initial_state(y_d, y_d)
    for _ in range(3):
        state = law.update(state, run_plant(plant_firs(), np.asarray(state.u), y_d))
    y = run_plant(plant_firs(), np.asarray(state.u), y_d)
    resumed = LawState.from_dict(state.to_dict())
    fresh = Noilc(DEFAULT, N)
    assert np.array_equal(fresh.update(resumed, y).u, law.update(state, y).u)
    assert fresh.factorisations == N


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("r", 0.0),
        ("q", -1.0),
        ("s", -0.1),
        ("n_taps", 0),
        ("first_step_gain", 1.5),
        ("r_growth", 0.5),
        ("r_max", 0.001),
        ("dither", -0.001),
        ("first_update", "model"),
        ("second_model", "pair"),
        ("first_highpass", 1.0),
        ("first_friction", 0.0),
    ],
)
def test_bad_parameter_names_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=f"^{field}: "):
        NoilcParams(**{field: value})  # type: ignore[arg-type]


def test_state_of_another_law_is_refused() -> None:
    y_d = reference()
    law = Noilc(DEFAULT, N)
    state = law.initial_state(y_d, y_d)
    other = LawState(**{**state.__dict__, "law": "mfailc"})
    with pytest.raises(ValueError, match=r"^state: made by 'mfailc'"):
        law.update(other, y_d)


def test_learning_matrix_is_the_update() -> None:
    """L of the update without its Q-filter (the filter is the predictor's separate factor)."""
    y_d = reference()
    law = Noilc(replace(DEFAULT, filter_cutoff=None), N)
    state = law.initial_state(y_d, y_d)
    for _ in range(2):
        state = law.update(state, run_plant(plant_firs(), np.asarray(state.u), y_d))
    y = run_plant(plant_firs(), np.asarray(state.u), y_d)
    step = np.asarray(law.update(state, y).u) - state.u
    for j in range(N):
        gain = law.learning_matrix(state, j)
        assert np.abs(gain @ (y_d - y)[:, j] - step[:, j]).max() < 1e-12
    with pytest.raises(ValueError, match=r"^joint: joint 0 has no model yet"):
        law.learning_matrix(law.initial_state(y_d, y_d), 0)


def plant(markov: np.ndarray) -> ImpulseResponse:
    """A noise-free plant response with the Markov parameters ``markov`` (taps, N)."""
    return ImpulseResponse(
        markov=markov,
        residual=np.zeros(N),
        excitation=np.ones(N),
        noise_std=np.zeros(N),
        decay=np.zeros(N),
        samples=T,
    )


def test_predicted_growth_is_below_one_on_the_model_and_above_on_a_wrong_one() -> None:
    y_d = reference()
    law = Noilc(FAST, N)
    state = law.initial_state(y_d, y_d)
    for _ in range(2):
        state = law.update(state, run_plant(plant_firs(), np.asarray(state.u), y_d))
    h = law.model(state)
    same = plant(h[1:])
    growth, _ = predicted_growth(law, state, same)
    assert np.all(growth <= 1.0 + 1e-12)
    delayed = plant(np.vstack([np.zeros((3, N)), h[1:-3]]))  # three samples later than the model
    growth, frequency = predicted_growth(law, state, delayed)
    assert np.all(growth > 1.05)
    assert np.all(frequency > 0.0)


def test_the_default_q_filter_keeps_a_high_frequency_model_error_from_growing() -> None:
    """The plant differs from the model only near Nyquist (the band a re-identified model gets
    wrong on the simulator): unfiltered, the law grows there; the default Q-filter does not learn
    there, so the growth stays at 1."""
    y_d = reference()
    default = Noilc(FAST, N)
    assert FAST.filter_cutoff == 0.3
    unfiltered = Noilc(replace(FAST, filter_cutoff=None), N)
    state = default.initial_state(y_d, y_d)
    for _ in range(2):
        state = default.update(state, run_plant(plant_firs(), np.asarray(state.u), y_d))
    h = default.model(state)[1:]
    alternating = (-1.0) ** np.arange(h.shape[0])[:, None] * np.exp(-np.arange(h.shape[0]) / 2.0)
    wrong = plant(h - 0.5 * alternating[:, :1] * np.abs(h).max(axis=0))
    grown, at = predicted_growth(unfiltered, state, wrong)
    assert np.all(grown > 1.05)
    assert np.all(at > 0.5 * np.pi)
    filtered, _ = predicted_growth(default, state, wrong)
    assert np.all(filtered <= 1.0 + 1e-6)


def test_on_a_short_iteration_the_growth_is_the_lifted_maps_as_the_law_shows_it() -> None:
    """A model with a narrow notch (at 1.75 Hz, half deep) on a 2-s iteration: the frequency form
    over-predicts the growth (it assumes an iteration longer than the notch's response); the
    prediction, from the lifted map of the iteration's own length, is what the frozen law does
    on the plant with fresh noise in every iteration, measured over iterations 10-25 (the
    frequency form 1.75-1.97, the lifted map 1.40-1.42, the run 1.38-1.39)."""
    n_samples = 60
    t = np.arange(n_samples) / n_samples
    y_d = np.column_stack(
        [0.1 * j + 0.2 * (1 - np.cos(2 * np.pi * t)) * np.sin(np.pi * t) for j in range(N)]
    )
    h = plant_firs()
    angle = 2 * np.pi * 1.75 / 30.0
    notch = np.array([1.0, -2 * 0.99 * np.cos(angle), 0.99**2])
    notch = 0.5 * notch / notch.sum() + np.array([0.5, 0.0, 0.0])
    model = np.zeros(y_d.shape)
    model[1 : TAPS + 1] = np.column_stack([np.convolve(h[1:, j], notch)[:TAPS] for j in range(N)])
    law = Noilc(replace(FAST, reidentify_error=1e6), N)  # the model stays as it is
    still = frozen_array(y_d)
    state = LawState(
        law="noilc", k=3, u=still, y_d=still, past_inputs=(still,), y_prev=still,
        phi=(frozen_array(model),), psi=frozen_array(np.zeros(y_d.shape)),
        dd=frozen_array(np.zeros(y_d.shape)),
    )  # fmt: skip
    predicted, _ = predicted_growth(law, state, plant(h[1:]))
    omega = np.linspace(0.0, np.pi, 512)
    model_omega = np.exp(-1j * np.outer(omega, np.arange(TAPS + 1))) @ model[: TAPS + 1]
    plant_omega = np.exp(-1j * np.outer(omega, np.arange(TAPS + 1))) @ h
    penalty = FAST.r + FAST.smoothing * (2.0 - 2.0 * np.cos(omega))[:, None]
    learning = np.conj(model_omega) / (np.abs(model_omega) ** 2 + penalty)
    learning *= law._filter.gain(omega)[:, None]
    frequency_form = np.abs(1.0 - plant_omega * learning).max(axis=0)
    rng = np.random.default_rng(0)
    norms = []
    for _ in range(25):
        y = run_plant(h, np.asarray(state.u), y_d) + 1e-4 * rng.standard_normal(y_d.shape)
        norms.append(np.sqrt(np.mean((y_d - y)[1:] ** 2, axis=0)))
        state = law.update(state, y)
    measured = measured_growth(np.array(norms), 9, 24)
    assert np.all(frequency_form > measured + 0.3)
    assert np.all(np.abs(predicted - measured) <= 0.05)  # the predictor's goal (issue 12)
    assert np.all(predicted >= measured)  # the worst direction: never below the run
    assert np.all(measured > 1.3)


def test_scheduled_band_is_the_dense_time_varying_matrix() -> None:
    h, f = servo_fir(8), 0.3 * servo_fir(8, bandwidth_hz=1.0)
    schedule = np.random.default_rng(4).uniform(0.0, 1.0, T)
    g = np.zeros((T, T))
    for t in range(T):
        for c in range(max(0, t - 7), t + 1):
            g[t, c] = h[t - c] + schedule[t] * f[t - c]
    d = np.diff(np.eye(T), axis=0)
    expected = 2.0 * g.T @ g + 0.1 * np.eye(T) + 0.3 * d.T @ d
    band = _lifted_band(h, f, schedule)
    x = np.random.default_rng(0).standard_normal(T)
    assert np.abs(dense(_band_normal(band, 2.0, 0.1, 0.3)) - expected).max() < 1e-14
    assert np.abs(_band_apply(band, x) - g @ x).max() < 1e-15
    assert np.abs(_band_transpose_apply(band, x) - g.T @ x).max() < 1e-15
    # without its scheduled part it is the time-invariant band, to the last bit
    plain = _band_normal(_lifted_band(h, np.zeros(8), schedule), 2.0, 0.1, 0.3)
    assert np.array_equal(plain, normal_band(h, T, 2.0, 0.1, 0.3))


PLANT_PASSES = 6


def run_varying_plant(h: FloatArray, f: FloatArray, u: FloatArray, y_d: FloatArray) -> FloatArray:
    """y = y_d(0) + G (u - y_d(0)) with G[t, c] = h[t - c] + s(t) f[t - c], s = the friction
    schedule of the path y itself (a fixed point, found by repeated substitution)."""
    x = u - y_d[0]
    y = y_d[0] + lifted_apply(h, x)
    for _ in range(PLANT_PASSES):
        y = y_d[0] + lifted_apply(h, x) + friction_schedule(y) * lifted_apply(f, x)
    return y


def test_on_a_friction_like_plant_the_scheduled_model_learns_faster_than_one_fir() -> None:
    # Where a joint stands or reverses (s = 1) it answers as a 1 Hz servo, elsewhere as 2 Hz, as
    # a steep Coulomb friction makes it (docs/laws.md, "noilc", "The scheduled model").
    h = plant_firs()
    slow = np.column_stack([servo_fir(TAPS + 1, bandwidth_hz=1.0)] * N)
    f = slow - np.column_stack([servo_fir(TAPS + 1)] * N)
    y_d = reference()
    worst: dict[str, list[float]] = {}
    predicted_change: dict[str, float] = {}
    growth: dict[str, float] = {}
    for second_model in ("scheduled", "keep"):
        law = Noilc(replace(FAST, second_model=second_model), N)  # type: ignore[arg-type]
        state = law.initial_state(y_d, y_d)
        worst[second_model], ys, states = [], [], [state]
        for _ in range(4):
            y = run_varying_plant(h, f, np.asarray(state.u), y_d)
            worst[second_model].append(worst_error(y, y_d))
            ys.append(y)
            state = law.update(state, y)
            states.append(state)
        # the model the update after iteration 2 used, against the change it made (Δy_3)
        model, (scheduled, schedule) = law.model(states[2]), law.scheduled_model(states[2])
        du = np.asarray(states[2].u) - states[1].u
        change = lifted_apply(model, du) + schedule * lifted_apply(scheduled, du)
        measured = ys[2] - ys[1]
        predicted_change[second_model] = float(
            np.linalg.norm(measured - change) / np.linalg.norm(measured)
        )
        # the daemon's check: one FIR per joint from the dithered iteration 1, as the session
        session_plant = identify_iteration(states[0].u, ys[0], n_taps=TAPS)
        growth[second_model] = float(predicted_growth(law, states[2], session_plant)[0].max())
    # The plant is not linear in u (its schedule follows its own path): neither model is exact.
    assert predicted_change["keep"] > 0.6  # one FIR: 0.75 of Δy_3 missed
    assert predicted_change["scheduled"] < 0.75 * predicted_change["keep"]  # 0.50
    assert worst["scheduled"][1] == worst["keep"][1]  # the same first step
    assert worst["scheduled"][2] < 0.7 * worst["keep"][2]  # 5.9 against 9.9 mrad
    assert worst["scheduled"][3] < 0.4 * worst["keep"][3]  # 4.3 against 15.4 mrad
    # the session's FIR is the plant averaged along the path; with the law's scheduled part
    # about that average the prediction stays at 1 (docs/laws.md, "The scheduled model")
    assert growth["scheduled"] < 1.01
    assert growth["keep"] < 1.01


def test_lowpass_taps_keep_the_low_band_and_remove_the_high_band() -> None:
    n_taps = TAPS + 1
    low_part = servo_fir(n_taps, bandwidth_hz=1.0)
    lag = np.arange(n_taps)
    high_part = 0.05 * np.cos(0.8 * np.pi * lag) * np.exp(-lag / 6.0)
    high_part[0] = 0.0
    out = _lowpass_taps(np.column_stack([low_part + high_part]), 0.3, 2)[:, 0]
    omega = np.linspace(0.0, np.pi, 200)
    phases = np.exp(-1j * np.outer(omega, lag))
    before, after, smooth = (np.abs(phases @ x) for x in (low_part + high_part, out, low_part))
    assert out[0] == 0.0
    # below 0.05 of Nyquist the FIR is what it was (1 - |B|^2 is under 1e-5 there); of the
    # 0.8-of-Nyquist part under a tenth is left (the FIR's ends, cut at lags 0 and b, leak)
    low, high = omega <= 0.05 * np.pi, omega >= 0.6 * np.pi
    assert np.abs(after - before)[low].max() < 0.01 * before[low].max()
    assert before[high].max() > 0.1
    assert after[high].max() < 0.1 * before[high].max()
    assert after[high].max() < smooth[high].max() + 0.011


def test_the_schedule_acts_in_the_low_band_only() -> None:
    # On the friction-like plant the law's model after iteration 2, with and without the
    # schedule's cut-off: above it the model varies with the schedule a third as much, below it
    # it is close to the whole-band scheduled model at the schedule's ends
    # (docs/laws.md, "noilc", "The scheduled part's band").
    # (a 1.5 Hz servo where the joint stands or reverses, 3 Hz elsewhere: both settle within
    # the law's 30 taps)
    fast = servo_fir(TAPS + 1, bandwidth_hz=3.0)
    h = np.column_stack([(0.8 + 0.1 * j) * fast for j in range(N)])
    f = np.column_stack([servo_fir(TAPS + 1, bandwidth_hz=1.5) - fast] * N)
    y_d = reference()
    noise = np.random.default_rng(2).standard_normal((2, T, N)) * 1e-4
    models = {}
    for cutoff in (None, 0.3):
        law = Noilc(replace(FAST, schedule_cutoff=cutoff), N)
        state = law.initial_state(y_d, y_d)
        for k in range(2):
            y = run_varying_plant(h, f, np.asarray(state.u), y_d) + noise[k]
            state = law.update(state, y)
        models[cutoff] = (law.model(state), *law.scheduled_model(state))
    omega = np.linspace(0.0, np.pi, 256)
    phases = np.exp(-1j * np.outer(omega, np.arange(TAPS + 1)))
    low, high = omega <= 0.05 * np.pi, omega >= 0.6 * np.pi
    (h_all, f_all, s_all), (h_cut, f_cut, s_cut) = models[None], models[0.3]
    assert np.array_equal(s_all, s_cut)
    assert np.abs(phases @ f_all)[high].max() > 0.02  # the whole-band fit's f has a high band
    # half of it is left (0.49: f is cut at lag 1, where the smoothed FIR spreads to lag <= 0,
    # _lowpass_taps)
    assert np.abs(phases @ f_cut)[high].max() < 0.6 * np.abs(phases @ f_all)[high].max()
    for level in (0.0, 1.0):
        whole = phases @ (h_all + level * f_all)
        cut = phases @ (h_cut + level * f_cut)
        # within 0.12 of the low band's peak (the FIRs' ends again: what the smoothing spreads to
        # lags <= 0 is left out)
        assert np.abs(cut - whole)[low].max() < 0.12 * np.abs(whole[low]).max()


def test_schedule_cutoff_is_checked() -> None:
    with pytest.raises(ValueError, match="schedule_cutoff"):
        NoilcParams(schedule_cutoff=1.5)


FRICTION_SPEED = 0.002
"""Speed scale (rad/sample) of the Coulomb-like torque of :func:`run_friction_plant`."""


def run_friction_plant(h: FloatArray, c: FloatArray, u: FloatArray, y_d: FloatArray) -> FloatArray:
    """y = y_d(0) + G (u - y_d(0)) + C z(y), z = tanh(v / FRICTION_SPEED) of the path's own
    speed v (a smooth Coulomb torque through its FIR c; a fixed point by repeated substitution)."""
    x = u - y_d[0]
    y = y_d[0] + lifted_apply(h, x)
    for _ in range(PLANT_PASSES + 2):
        y = y_d[0] + lifted_apply(h, x) + lifted_apply(c, friction_signal(y, FRICTION_SPEED))
    return y


def test_first_friction_corrects_the_first_step_for_the_frictions_change() -> None:
    # The first step is made on e_1 less what the friction's change from y_1's path to y_d's
    # does by itself (docs/laws.md, "noilc", "The first step's friction change"); the state
    # keeps iteration 1's high-passed FIR, so the next updates and the prediction are unchanged.
    h = plant_firs()
    c = -0.01 * np.column_stack([servo_fir(TAPS + 1, bandwidth_hz=1.0)] * N)
    y_d = reference()
    worst: dict[float | None, list[float]] = {}
    first_models: dict[float | None, FloatArray] = {}
    growth: dict[float | None, list[float]] = {}
    for first_friction in (None, FRICTION_SPEED):
        law = Noilc(replace(FAST, first_friction=first_friction), N)
        state = law.initial_state(y_d, y_d)
        worst[first_friction], states, ys = [], [state], []
        for _ in range(4):
            y = run_friction_plant(h, c, np.asarray(state.u), y_d)
            worst[first_friction].append(worst_error(y, y_d))
            ys.append(y)
            state = law.update(state, y)
            states.append(state)
        first_models[first_friction] = law.model(states[1])
        session_plant = identify_iteration(states[0].u, ys[0], n_taps=TAPS)
        growth[first_friction] = [
            float(predicted_growth(law, s, session_plant)[0].max()) for s in states[1:]
        ]
    plain, corrected = worst[None], worst[FRICTION_SPEED]
    assert corrected[0] == plain[0]  # the same iteration 1
    assert corrected[1] < 0.5 * plain[1]  # k = 2: 1.45 against 3.47 mrad
    assert corrected[2] < 0.2 * plain[2]  # k = 3: 0.10 against 1.49 mrad
    assert corrected[3] < 0.2 * plain[3]  # k = 4: 0.03 against 0.72 mrad
    assert np.array_equal(first_models[FRICTION_SPEED], first_models[None])
    assert max(growth[None] + growth[FRICTION_SPEED]) < 1.01
