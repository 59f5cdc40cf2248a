"""The coupled identification against scripted plants with and without coupling between joints.

Plant: the lagging servo of ``test_laws_identification.true_markov`` per joint (one-step response
0.17-0.5 of the gain, settling in about 15 samples), and in the coupled plant joint j also
responds to joint j+1's input with 0.3 of that joint's own response (cyclic), plus 1e-5 rad of
seeded white noise on every measurement. Iteration 1 carries the ±2 mrad binary dither, as the
daemon's does; the paper's UCHAILC then runs on the plant through its real update.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.laws import Uchailc, UchailcParams
from controller.laws.coupled import CoupledResponse, identify_coupled
from controller.laws.identification import (
    IdentificationError,
    ImpulseResponse,
    binary_dither,
    identify_iteration,
)
from controller.laws.predictor import measured_growth, projected_growth
from controller.laws.state import LawState
from tests.test_laws_identification import true_markov

T, N_JOINTS, NOISE, COUPLING = 600, 7, 1e-5, 0.3


def plant(coupling: float) -> np.ndarray:
    """Markov parameters (n_taps, n, n): markov[i, j, l] is y_j's response to u_l.

    The cross response is ``coupling`` times the change of joint l's own response per sample,
    zero at rest (a servo holds its joint against the others' reaction torques; they show while
    the others accelerate)."""
    own = true_markov()
    markov = np.zeros((own.shape[0], N_JOINTS, N_JOINTS))
    for j in range(N_JOINTS):
        markov[:, j, j] = own[:, j]
        markov[:, j, (j + 1) % N_JOINTS] = coupling * np.diff(
            own[:, (j + 1) % N_JOINTS], prepend=0.0
        )
    return markov


def measure(markov: np.ndarray, u: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """y(t+1) = y(0) + Σ_l Σ_i markov[i, j, l] (u_l(t-i) - y_l(0)), plus the noise."""
    start = u[:1]
    y = np.repeat(start, T, axis=0)
    y[1:] += CoupledResponse(markov, *(np.zeros(N_JOINTS) for _ in range(4))).output_change(
        u - start
    )[1:]
    return y + NOISE * rng.standard_normal(y.shape)


def reference() -> np.ndarray:
    t = np.arange(T)[:, None]
    return 0.2 * np.sin(2 * np.pi * t / T + np.arange(N_JOINTS)) + 0.1


Identified = tuple[
    ImpulseResponse, CoupledResponse, tuple[LawState, np.ndarray], list[np.ndarray], Uchailc
]


def identified(markov: np.ndarray, iterations: int) -> Identified:
    """Run the paper's UCHAILC with the dither on iteration 1; the identifications from it, the
    law's state and outputs of iteration 1 as the law learns from them, the RMS errors."""
    rng = np.random.default_rng(0)
    y_d = reference()
    law = Uchailc(UchailcParams(), N_JOINTS)
    state = law.initial_state(y_d, y_d)
    dither = binary_dither(T, N_JOINTS, 2e-3, seed=0)
    norms: list[np.ndarray] = []
    first: tuple[LawState, np.ndarray] | None = None
    own = coupled = None
    for k in range(iterations):
        sent = np.asarray(state.u) + (dither if k == 0 else 0.0)
        y = measure(markov, sent, rng)
        norms.append(np.sqrt(np.mean((y_d - y)[1:] ** 2, axis=0)))
        if k == 0:
            own = identify_iteration(sent, y)
            coupled = identify_coupled(sent, y, own)
            first = (state.with_input(sent - dither), y - own.output_change(dither))
            state = law.update(*first)
        else:
            state = law.update(state.with_input(sent), y)
    assert own is not None
    assert coupled is not None
    assert first is not None
    return own, coupled, first, norms, law


def test_a_known_coupling_is_found_out_of_sample_and_predicts_the_growth() -> None:
    """With the cross responses the held-out residual drops from 0.18-0.59 (per joint) to
    0.02-0.08, and the cross taps come out within 0.013 of the true ones (peaks 0.035-0.098).
    The law grows at 1.30-1.37 over k = 12-25: the per-joint response predicts 1.24-1.25 (the
    coupling's part of the growth is missing), the coupled one within 0.02 per joint."""
    own, coupled, first, norms, law = identified(plant(COUPLING), 25)
    assert np.all(coupled.held_out < coupled.held_out_own - 0.1)
    assert np.all(coupled.cross_scale > 0.0)
    true = plant(COUPLING)
    for j in range(N_JOINTS):
        cross = (j + 1) % N_JOINTS
        error = np.abs(coupled.markov[:10, j, cross] - true[:10, j, cross]).max()
        assert error < 0.02
    measured = measured_growth(norms, 11, 24)
    per_joint = projected_growth(law, *first, own, noise=own.noise_std)
    with_coupling = projected_growth(law, *first, own, noise=coupled.noise_std, plant=coupled)
    assert np.all(measured > 1.28)
    assert np.all(per_joint < measured - 0.04)
    assert (measured - per_joint).max() > 0.1
    assert with_coupling == pytest.approx(measured, abs=0.03)


def test_without_coupling_the_held_out_fit_keeps_the_per_joint_model() -> None:
    """No cross response: held out, the coupled model fits as the per-joint one (0.01-0.03), its
    cross taps sum to at most 0.005 in absolute value, its own gains match the per-joint fit's
    within 0.011."""
    own, coupled, _, _, _ = identified(plant(0.0), 1)
    assert coupled.held_out == pytest.approx(coupled.held_out_own, abs=0.005)
    off_diagonal = coupled.markov * (1.0 - np.eye(N_JOINTS))[None]
    assert np.abs(off_diagonal).sum(axis=0).max() < 0.01
    diagonal = np.einsum("ijj->ij", coupled.markov)
    assert diagonal.sum(axis=0) == pytest.approx(own.dc_gain, abs=0.02)


def test_bad_shapes_and_taps_are_refused() -> None:
    own, _, _, _, _ = identified(plant(0.0), 1)
    u = np.zeros((T, N_JOINTS))
    with pytest.raises(IdentificationError, match="expected two arrays of shape"):
        identify_coupled(u[:, :3], u[:, :3], own)
    with pytest.raises(IdentificationError, match="cross_taps"):
        identify_coupled(u, u, own, cross_taps=0)
