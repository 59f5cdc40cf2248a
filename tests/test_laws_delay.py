"""Delay identification on a noisy joint-servo plant.

Plant: y(t+1) = (1 - c) y(t) + c u(t - D) per joint, c = 0.6, measured with white noise of
1 mrad; input: a smooth 30-second joint trajectory (900 samples at 30 Hz) with a +-10 mrad
pseudo-random dither held for 5 samples, as an identification iteration would send.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from controller.laws import identify_delay

T, N_JOINTS, LAG, NOISE = 900, 7, 0.6, 1e-3


def trajectory(rng: np.random.Generator) -> np.ndarray:
    t = np.arange(T)
    smooth = np.column_stack(
        [0.3 * (1 - np.cos(2 * np.pi * t / T)) * np.sin(2 * np.pi * t / 300 + j) for j in range(7)]
    )
    dither = 0.01 * np.sign(rng.standard_normal((T // 5, N_JOINTS))).repeat(5, axis=0)
    return smooth + dither


def measured_servo(u: np.ndarray, delay: int, rng: np.random.Generator) -> np.ndarray:
    source = np.concatenate((np.zeros((delay, N_JOINTS)), u[: T - delay]))
    y = signal.lfilter([0.0, LAG], [1.0, LAG - 1.0], source, axis=0)
    return y + NOISE * rng.standard_normal(y.shape)


@pytest.mark.parametrize("delay", [0, 1, 2, 3])
def test_recovers_the_delay_of_a_noisy_servo(delay: int) -> None:
    rng = np.random.default_rng(delay)
    u = trajectory(rng)
    estimate = identify_delay(u, measured_servo(u, delay, rng), max_delay=5)
    assert estimate.delay == delay
    assert estimate.confidence > 0.99
    assert estimate.scores.shape == (6,)
    assert estimate.scores[delay] == 1.0
    assert np.all(np.delete(estimate.scores, delay) < 0.9)


def test_a_single_joint_as_a_vector_works() -> None:
    rng = np.random.default_rng(11)
    u = trajectory(rng)
    y = measured_servo(u, 2, rng)
    assert identify_delay(u[:, 3], y[:, 3], max_delay=4).delay == 2


def test_an_input_that_does_not_move_gives_no_confidence() -> None:
    rng = np.random.default_rng(3)
    u = np.full((T, 2), 0.4)
    y = 0.4 + NOISE * rng.standard_normal((T, 2))
    estimate = identify_delay(u, y, max_delay=3)
    assert estimate.confidence == pytest.approx(0.25, abs=1e-6)


def test_mismatched_shapes_are_refused() -> None:
    with pytest.raises(ValueError, match=r"^y:"):
        identify_delay(np.zeros((100, 2)), np.zeros((100, 3)), max_delay=2)


def test_a_negative_maximum_delay_is_refused() -> None:
    with pytest.raises(ValueError, match=r"^max_delay:"):
        identify_delay(np.zeros(100), np.zeros(100), max_delay=-1)


def test_a_recording_too_short_for_the_fit_is_refused() -> None:
    with pytest.raises(ValueError, match="too short"):
        identify_delay(np.zeros(20), np.zeros(20), max_delay=5)
