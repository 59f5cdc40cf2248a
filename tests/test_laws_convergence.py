"""The laws converge on a linear plant without noise, and only with the right shift on a delay.

Plant: a joint position servo with a first-order lag and a delay of D samples,
y(t+1) = (1 - c) y(t) + c u(t - D), y(0) = 0, at rest before t = 0; so u(t) first shows in
y(t+1+D). The reference rests at 0 for the first 8 samples, which no input can change when D > 0,
and then moves smoothly.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from controller.laws import (
    LearningLaw,
    Mfailc,
    MfailcParams,
    Uchailc,
    UchailcParams,
    identify_delay,
)

T, N_JOINTS, LAG = 200, 3, 0.5


def servo(u: np.ndarray, delay: int) -> np.ndarray:
    source = np.concatenate((np.zeros((delay, u.shape[1])), u[: u.shape[0] - delay]))
    return signal.lfilter([0.0, LAG], [1.0, LAG - 1.0], source, axis=0)


def reference() -> np.ndarray:
    phase = np.clip((np.arange(T) - 8) / (T - 16), 0.0, 1.0)
    return np.column_stack([(0.2 + 0.1 * j) * np.sin(np.pi * phase) ** 2 for j in range(N_JOINTS)])


def max_errors(law: LearningLaw, delay: int, iterations: int) -> np.ndarray:
    """max_t |e_k(t)| for k = 1..iterations, starting from u_1 = 0."""
    y_d = reference()
    state = law.initial_state(np.zeros_like(y_d), y_d)
    errors = []
    for _ in range(iterations):
        y = servo(np.asarray(state.u), delay)
        errors.append(np.abs(y_d - y).max())
        state = law.update(state, y)
    return np.array(errors)


@pytest.mark.parametrize(
    "law",
    [
        Uchailc(UchailcParams(), N_JOINTS),
        Uchailc(UchailcParams(compensation=False), N_JOINTS),
        Mfailc(MfailcParams(), N_JOINTS),
    ],
    ids=["uchailc", "uchailc-no-compensation", "mfailc"],
)
def test_linear_plant_without_noise_converges_below_1e_6(law: LearningLaw) -> None:
    errors = max_errors(law, delay=0, iterations=100)
    assert errors[0] > 0.05
    assert errors[-1] < 1e-6


@pytest.mark.parametrize("shift", [0, 1, 3])
def test_wrong_shift_on_a_delayed_plant_diverges(shift: int) -> None:
    errors = max_errors(Uchailc(UchailcParams(shift=shift), N_JOINTS), delay=2, iterations=60)
    assert errors[-1] > 10.0 * errors[0]


def test_identified_shift_on_a_delayed_plant_converges() -> None:
    y_d = reference()
    estimate = identify_delay(y_d, servo(y_d, delay=2), max_delay=5)
    errors = max_errors(Uchailc(UchailcParams(shift=estimate.delay), N_JOINTS), 2, 150)
    assert estimate.delay == 2
    assert errors[-1] < 1e-6


def test_mfailc_with_a_wrong_shift_diverges_too() -> None:
    errors = max_errors(Mfailc(MfailcParams(), N_JOINTS), delay=1, iterations=100)
    assert errors[-1] > 10.0 * errors[0]


def test_update_filter_keeps_a_too_long_shift_bounded() -> None:
    params = UchailcParams(shift=3, filter_cutoff=0.3)
    errors = max_errors(Uchailc(params, N_JOINTS), delay=2, iterations=150)
    assert errors[-1] < 1e-4


def test_update_filter_leaves_a_residual_error_at_the_right_shift() -> None:
    errors = max_errors(
        Uchailc(UchailcParams(filter_cutoff=0.3), N_JOINTS), delay=0, iterations=100
    )
    assert 1e-7 < errors[-1] < 1e-4
