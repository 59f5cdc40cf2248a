"""MFAILC, one update by hand, and UCHAILC reduced to MFAILC bit for bit.

Hand case (T = 2, one joint, shift 0, η = 0.5, μ = 1, ρ = 0.5, λ = 1, φ1 = 2):

    u_2 = 1, u_1 = 0 -> Δu = 1;  y_2(1) = 3, y_1(1) = 0 -> Δy = 3;  y_d(1) = 4 -> e = 1
    φ̂_3 = 2 + 0.5·1·(3 - 2·1) / (1 + 1) = 2.25
    u_3 = 1 + 0.5·2.25·1 / (1 + 2.25²) = 1 + 1.125 / 6.0625
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controller.laws import LawState, Mfailc, MfailcParams, Uchailc, UchailcParams

HAND = MfailcParams(eta=0.5, mu=1.0, rho=0.5, lam=1.0, phi1=2.0)


def column(*values: float) -> np.ndarray:
    return np.array(values, dtype=float)[:, None]


def hand_state() -> LawState:
    return LawState(
        law="mfailc",
        k=2,
        u=column(1.0, 1.0),
        y_d=column(0.0, 4.0),
        past_inputs=(column(0.0, 0.0),),
        y_prev=column(0.0, 0.0),
        phi=(column(2.0, 2.0),),
        psi=np.zeros((2, 1)),
        dd=np.zeros((2, 1)),
    )


def test_phi_estimate_by_hand() -> None:
    new = Mfailc(HAND, 1).update(hand_state(), column(0.0, 3.0))
    assert new.phi[0][0, 0] == pytest.approx(2.25, abs=1e-15)


def test_control_law_by_hand() -> None:
    new = Mfailc(HAND, 1).update(hand_state(), column(0.0, 3.0))
    assert new.u[0, 0] == pytest.approx(1.0 + 1.125 / 6.0625, abs=1e-15)


def test_phi_resets_where_the_input_did_not_change() -> None:
    state = replace(hand_state(), past_inputs=(column(1.0, 1.0),))
    new = Mfailc(HAND, 1).update(state, column(0.0, 3.0))
    assert np.all(new.phi[0] == 2.0)


def test_phi_resets_where_its_sign_flips() -> None:
    # Δy = -10: φ̂ = 2 + 0.5·(-12)/2 = -1
    flipped = Mfailc(replace(HAND, sign_reset=False), 1).update(hand_state(), column(0.0, -10.0))
    reset = Mfailc(HAND, 1).update(hand_state(), column(0.0, -10.0))
    assert flipped.phi[0][0, 0] == pytest.approx(-1.0, abs=1e-15)
    assert reset.phi[0][0, 0] == 2.0


def test_shift_pairs_the_input_with_a_later_error() -> None:
    # shift 1 on T = 4: u(t) learns from e(min(t + 2, 3)); gain 0.5·2 / (1 + 4) = 0.2
    law = Mfailc(replace(HAND, shift=1), 1)
    state = law.initial_state(np.zeros((4, 1)), column(0.0, 0.0, 0.0, 8.0))
    new = law.update(state, np.zeros((4, 1)))
    np.testing.assert_allclose(new.u[:, 0], [0.0, 1.6, 1.6, 1.6], atol=1e-15)


def cubic_plant(u: np.ndarray, d: np.ndarray) -> np.ndarray:
    """y(t+1) = y(t) / (1 + y(t)²) + (u(t) + d(t))³, y(0) = 0.5: the first branch of (44)."""
    y = np.empty_like(u)
    y[0] = 0.5
    for t in range(u.shape[0] - 1):
        y[t + 1] = y[t] / (1.0 + y[t] ** 2) + (u[t] + d[t]) ** 3
    return y


@pytest.mark.parametrize(("shift", "cutoff"), [(0, None), (2, None), (1, 0.3)])
def test_uchailc_without_compensation_and_high_order_is_mfailc_bit_for_bit(
    shift: int, cutoff: float | None
) -> None:
    mfailc = Mfailc(
        MfailcParams(
            eta=0.6, mu=0.02, rho=0.9, lam=0.01, phi1=10.0, shift=shift, filter_cutoff=cutoff
        ),
        3,
    )
    uchailc = Uchailc(
        UchailcParams(
            beta2=0.6,
            delta2=0.02,
            beta4=0.9,
            delta4=0.01,
            phi1=10.0,
            alpha=(1.0,),
            mu=(1.0,),
            compensation=False,
            shift=shift,
            filter_cutoff=cutoff,
        ),
        3,
    )
    rng = np.random.default_rng(7)
    t = np.arange(60)
    y_d = np.column_stack([0.5 * np.sin(2 * np.pi * t / 60 + j) for j in range(3)])
    a = mfailc.initial_state(np.zeros((60, 3)), y_d)
    b = uchailc.initial_state(np.zeros((60, 3)), y_d)
    for _ in range(25):
        y = cubic_plant(a.u, 0.1 * rng.random((60, 3)))
        a, b = mfailc.update(a, y), uchailc.update(b, y)
        assert np.array_equal(a.u, b.u)
        assert np.array_equal(a.phi[0], b.phi[0])
