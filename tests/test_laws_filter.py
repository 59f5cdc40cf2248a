"""The zero-phase low-pass filter on the learned update."""

from __future__ import annotations

import numpy as np

from controller.laws import Uchailc, UchailcParams, ZeroPhaseLowpass


def test_slow_signals_pass_without_phase_shift() -> None:
    t = np.arange(400)
    slow = np.sin(2 * np.pi * t / 200)[:, None]
    filtered = ZeroPhaseLowpass(cutoff=0.2, order=2)(slow)
    np.testing.assert_allclose(filtered[50:350], slow[50:350], atol=2e-3)


def test_alternating_samples_are_removed() -> None:
    fast = ((-1.0) ** np.arange(400))[:, None]
    filtered = ZeroPhaseLowpass(cutoff=0.2, order=2)(fast)
    assert np.abs(filtered[50:350]).max() < 1e-3


def test_the_law_filters_only_the_update() -> None:
    # u_1 carries an alternating pattern, which the filter must leave in u_2.
    T = 100
    pattern = 0.01 * (-1.0) ** np.arange(T)[:, None]
    plain = Uchailc(UchailcParams(), 1)
    filtered = Uchailc(UchailcParams(filter_cutoff=0.1), 1)
    y_d = np.sin(np.linspace(0.0, np.pi, T))[:, None]
    y = np.zeros((T, 1))
    raw = plain.update(plain.initial_state(pattern, y_d), y)
    smooth = filtered.update(filtered.initial_state(pattern, y_d), y)
    np.testing.assert_allclose(
        smooth.u - pattern, ZeroPhaseLowpass(0.1, 2)(raw.u - pattern), atol=1e-15
    )


def test_the_filter_is_off_by_default() -> None:
    assert UchailcParams().filter_cutoff is None
