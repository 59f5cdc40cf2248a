"""UCHAILC, one update at a time, against values computed by hand from eqs. (10)-(29).

Every case uses T = 2 samples, one joint and shift 0, so sample t = 0 pairs u(0) with y(1). Unit
weights δ1 = δ2 = δ3 = δ4 = 1 and steps β = 0.5 keep the arithmetic short. The base case, written
out once:

    u_k = 1, u_{k-1} = 0        -> Δu = 1
    y_k(1) = 3, y_{k-1}(1) = 0  -> Δy = 3;  y_d(1) = 4 -> e = 1
    φ̂_k = 2, ψ̂_k = 1, Δd̂_k = 0.5
    ω = φ̂Δu + ψ̂Δd̂ = 2.5 (10), innovation Δy - ω = 0.5
    Δd̂_{k+1} = 0.5 + 0.5·1·0.5 / (1 + 1)    = 0.625  (12)
    φ̂_{k+1}  = 2   + 0.5·1·0.5 / (1 + 1)    = 2.125  (15)
    ψ̂_{k+1}  = 1   + 0.5·0.5·0.5 / (1 + 0.25) = 1.1  (16)
    u_{k+1}  = 1 + 0.5·2.125·(1 - 1.1·0.625) / (1 + 2.125²) = 1 + 0.33203125 / 5.515625
             = 1.0601983002832861  (23)
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controller.laws import LawState, Uchailc, UchailcParams

HAND = UchailcParams(
    beta1=0.5,
    beta2=0.5,
    beta3=0.5,
    beta4=0.5,
    delta1=1.0,
    delta2=1.0,
    delta3=1.0,
    delta4=1.0,
    phi1=2.0,
    psi1=1.0,
    d_bar=10.0,
)


def column(*values: float) -> np.ndarray:
    return np.array(values, dtype=float)[:, None]


def base_state(k: int = 2, phis: tuple[float, ...] = (2.0,), past: tuple[float, ...] = (0.0,)):
    """A state holding u_k = 1 with the base case's estimates; phis and past most recent first."""
    return LawState(
        law="uchailc",
        k=k,
        u=column(1.0, 1.0),
        y_d=column(0.0, 4.0),
        past_inputs=tuple(column(p, p) for p in past),
        y_prev=column(0.0, 0.0),
        phi=tuple(column(p, p) for p in phis),
        psi=column(1.0, 1.0),
        dd=column(0.5, 0.5),
    )


Y_K = column(0.0, 3.0)


def test_uncertainty_estimate_follows_eq_12() -> None:
    new = Uchailc(HAND, 1).update(base_state(), Y_K)
    assert new.dd[0, 0] == pytest.approx(0.625, abs=1e-15)


def test_phi_estimate_follows_eq_15_below_the_high_order() -> None:
    new = Uchailc(HAND, 1).update(base_state(), Y_K)
    assert new.phi[0][0, 0] == pytest.approx(2.125, abs=1e-15)


def test_psi_estimate_follows_eq_16() -> None:
    new = Uchailc(HAND, 1).update(base_state(), Y_K)
    assert new.psi[0, 0] == pytest.approx(1.1, abs=1e-15)


def test_control_law_follows_eq_23_below_the_high_order() -> None:
    new = Uchailc(HAND, 1).update(base_state(), Y_K)
    assert new.k == 3
    assert new.u[0, 0] == pytest.approx(1.0601983002832861, abs=1e-15)


def test_printed_sign_of_omega_is_an_option() -> None:
    # ω = 2 - 0.5 = 1.5, innovation 1.5: Δd̂ = 0.5 + 0.5·1.5/2, φ̂ = 2 + 0.5·1.5/2,
    # ψ̂ = 1 + 0.5·0.5·1.5/1.25
    new = Uchailc(replace(HAND, omega_sign="minus"), 1).update(base_state(), Y_K)
    assert new.dd[0, 0] == pytest.approx(0.875, abs=1e-15)
    assert new.phi[0][0, 0] == pytest.approx(2.375, abs=1e-15)
    assert new.psi[0, 0] == pytest.approx(1.3, abs=1e-15)


HIGH_ORDER_STATE = {"k": 3, "phis": (2.0, 4.0, 6.0), "past": (0.0, -1.0)}
"""φ̂_3, φ̂_2, φ̂_1 = 2, 4, 6 -> φ̄ = 0.5·2 + 0.3·4 + 0.2·6 = 3.4; u_3, u_2, u_1 = 1, 0, -1."""


def test_high_order_phi_estimate_is_the_projection_form_of_eq_25() -> None:
    # φ̂_4 = 3.4 + 0.5·1·(3 - 3.4·1 - 1·0.5) / (1 + 1) = 3.4 - 0.225
    new = Uchailc(HAND, 1).update(base_state(**HIGH_ORDER_STATE), Y_K)
    assert new.phi[0][0, 0] == pytest.approx(3.175, abs=1e-15)


def test_printed_eq_25_is_an_option() -> None:
    # φ̂_4 = (0.5·1·(3 - 1·0.5) + 1·3.4) / (1 + 1) = (1.25 + 3.4) / 2
    params = replace(HAND, phi_high_order_form="printed")
    new = Uchailc(params, 1).update(base_state(**HIGH_ORDER_STATE), Y_K)
    assert new.phi[0][0, 0] == pytest.approx(2.325, abs=1e-15)


def test_high_order_control_law_follows_eq_27() -> None:
    # ū = 0.5·1 + 0.3·0 + 0.2·(-1) = 0.3; φ̂_4 = 3.175, φ̂² = 10.080625; ψ̂_4 = 1.1, Δd̂_4 = 0.625
    # u_4 = (10.080625·1 + 1·0.3) / 11.080625 + 0.5·3.175·(1 - 0.6875) / 11.080625
    #     = (10.380625 + 0.49609375) / 11.080625 = 10.87671875 / 11.080625
    new = Uchailc(HAND, 1).update(base_state(**HIGH_ORDER_STATE), Y_K)
    assert new.u[0, 0] == pytest.approx(10.87671875 / 11.080625, abs=1e-15)


def test_high_order_terms_start_at_iteration_m_plus_one() -> None:
    law = Uchailc(HAND, 1)
    third = law.update(base_state(k=2, phis=(2.0, 4.0), past=(0.0,)), Y_K)
    fourth = law.update(base_state(**HIGH_ORDER_STATE), Y_K)
    assert third.phi[0][0, 0] == pytest.approx(2.125, abs=1e-15)  # (15) at k = 3 = m
    assert fourth.phi[0][0, 0] == pytest.approx(3.175, abs=1e-15)  # (25) at k = 4 = m + 1


def test_first_update_resets_and_applies_the_plain_gain() -> None:
    # k = 1: Δu = Δy = 0, so φ̂_2 = φ1 (17), ψ̂_2 = ψ1 (18), Δd̂_2 = 0 (12);
    # u_2 = 0 + 0.5·2·(4 - 3) / (1 + 4) = 0.2 at t = 0
    law = Uchailc(HAND, 1)
    state = law.initial_state(column(0.0, 0.0), column(0.0, 4.0))
    new = law.update(state, Y_K)
    assert new.phi[0][0, 0] == 2.0
    assert new.psi[0, 0] == 1.0
    assert new.dd[0, 0] == 0.0
    assert new.u[0, 0] == pytest.approx(0.2, abs=1e-15)


def test_phi_resets_where_the_input_did_not_change() -> None:
    # Δu = 0 at both samples: (17) returns φ̂ to φ1 = 2 from φ̂_k = 5
    state = replace(base_state(phis=(5.0,)), past_inputs=(column(1.0, 1.0),))
    new = Uchailc(HAND, 1).update(state, Y_K)
    assert new.phi[0][0, 0] == 2.0


def test_phi_resets_where_the_estimate_falls_below_eps1() -> None:
    # Δy = 0.5: φ̂ = 2 + 0.5·1·(0.5 - 2.5) / 2 = 1.5 <= eps1 = 1.5
    new = Uchailc(replace(HAND, eps1=1.5), 1).update(base_state(), column(0.0, 0.5))
    assert new.phi[0][0, 0] == 2.0


def test_phi_resets_where_its_sign_flips() -> None:
    # Δy = -10: φ̂ = 2 + 0.5·1·(-10 - 2.5) / 2 = -1.125
    y = column(0.0, -10.0)
    flipped = Uchailc(replace(HAND, sign_reset=False), 1).update(base_state(), y)
    reset = Uchailc(HAND, 1).update(base_state(), y)
    assert flipped.phi[0][0, 0] == pytest.approx(-1.125, abs=1e-15)
    assert reset.phi[0][0, 0] == 2.0


def test_psi_resets_where_the_uncertainty_estimate_was_zero() -> None:
    # Δd̂_k = 0 (the regressor of (16)): (18) returns ψ̂ to ψ1 = 1 from ψ̂_k = 3
    state = replace(base_state(), psi=column(3.0, 3.0), dd=column(0.0, 0.0))
    new = Uchailc(HAND, 1).update(state, Y_K)
    assert new.psi[0, 0] == 1.0


def test_psi_resets_where_the_estimate_falls_below_eps2() -> None:
    # ψ̂_{k+1} = 1.1 <= eps2 = 1.1 (base case with ψ1 = 2, ψ̂_k = 1)
    new = Uchailc(replace(HAND, psi1=2.0, eps2=1.1), 1).update(base_state(), Y_K)
    assert new.psi[0, 0] == 2.0


def test_uncertainty_estimate_clears_beyond_twice_the_disturbance_bound() -> None:
    # Δd̂_{k+1} = 0.625 > 2·0.3: (19) clears it, and (23) then has no compensation:
    # u = 1 + 0.5·2.125·1 / 5.515625
    new = Uchailc(replace(HAND, d_bar=0.3), 1).update(base_state(), Y_K)
    assert new.dd[0, 0] == 0.0
    assert new.u[0, 0] == pytest.approx(1.0 + 1.0625 / 5.515625, abs=1e-15)


def test_without_compensation_the_uncertainty_terms_stay_off() -> None:
    law = Uchailc(replace(HAND, compensation=False), 1)
    state = law.initial_state(column(0.0, 0.0), column(0.0, 4.0))
    for y in (Y_K, column(0.0, 1.0), column(0.0, 2.5)):
        state = law.update(state, y)
    assert np.all(state.dd == 0.0)
    assert np.all(state.psi == 1.0)


def test_tail_samples_learn_from_the_last_measured_sample() -> None:
    # shift 1 on T = 4: u(t) learns from e(min(t + 2, 3)); gain 0.5·2 / (1 + 4) = 0.2
    law = Uchailc(replace(HAND, shift=1), 1)
    state = law.initial_state(np.zeros((4, 1)), column(0.0, 0.0, 0.0, 8.0))
    new = law.update(state, np.zeros((4, 1)))
    np.testing.assert_allclose(new.u[:, 0], [0.0, 1.6, 1.6, 1.6], atol=1e-15)


def test_estimator_pairs_the_input_with_the_shifted_output() -> None:
    # shift 1: Δu(0) = 1 pairs with Δy(2) = 3, not Δy(1) = 5 -> φ̂ = 2 + 0.5·1·(3 - 2.5)/2
    law = Uchailc(replace(HAND, shift=1), 1)
    state = LawState(
        law="uchailc",
        k=2,
        u=column(1.0, 0.0, 0.0, 0.0),
        y_d=np.zeros((4, 1)),
        past_inputs=(np.zeros((4, 1)),),
        y_prev=np.zeros((4, 1)),
        phi=(np.full((4, 1), 2.0),),
        psi=np.ones((4, 1)),
        dd=np.full((4, 1), 0.5),
    )
    new = law.update(state, column(0.0, 5.0, 3.0, 0.0))
    assert new.phi[0][0, 0] == pytest.approx(2.125, abs=1e-15)


def test_per_joint_gains_act_on_their_own_column() -> None:
    # joint 0 has β4 = 0.5 (gain 0.2 on e = 4), joint 1 β4 = 0.25 (gain 0.1)
    law = Uchailc(replace(HAND, beta4=(0.5, 0.25)), 2)
    state = law.initial_state(np.zeros((2, 2)), np.array([[0.0, 0.0], [4.0, 4.0]]))
    new = law.update(state, np.zeros((2, 2)))
    np.testing.assert_allclose(new.u[0], [0.8, 0.4], atol=1e-15)


def test_state_keeps_m_phi_estimates_and_n_minus_one_past_inputs() -> None:
    law = Uchailc(HAND, 1)
    state = law.initial_state(column(0.0, 0.0), column(0.0, 4.0))
    for _ in range(6):
        state = law.update(state, Y_K)
    assert len(state.phi) == 3
    assert len(state.past_inputs) == 2
