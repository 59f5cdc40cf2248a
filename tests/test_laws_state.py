"""The law state: it survives a .npz file, resumes exactly, and refuses what does not fit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controller.laws import LawState, LearningLaw, Mfailc, MfailcParams, Uchailc, UchailcParams

T, N = 50, 7


def plant(u: np.ndarray, k: int) -> np.ndarray:
    """A static gain of 0.8 plus a disturbance that depends on the iteration."""
    rng = np.random.default_rng(k)
    y = np.zeros_like(u)
    y[1:] = 0.8 * u[:-1] + 0.01 * rng.random((u.shape[0] - 1, u.shape[1]))
    return y


def run(law: LearningLaw, state: LawState, first_k: int, iterations: int) -> LawState:
    for k in range(first_k, first_k + iterations):
        state = law.update(state, plant(np.asarray(state.u), k))
    return state


def y_d() -> np.ndarray:
    return np.tile(np.sin(np.linspace(0.0, np.pi, T))[:, None], (1, N))


@pytest.mark.parametrize(
    "law", [Uchailc(UchailcParams(), N), Mfailc(MfailcParams(), N)], ids=["uchailc", "mfailc"]
)
def test_state_resumed_from_an_npz_file_continues_exactly(law: LearningLaw, tmp_path: Path) -> None:
    start = law.initial_state(np.zeros((T, N)), y_d())
    middle = run(law, start, 1, 5)
    np.savez(tmp_path / "state.npz", **middle.to_dict())
    with np.load(tmp_path / "state.npz") as stored:
        resumed = LawState.from_dict(stored)
    straight = run(law, middle, 6, 5)
    again = run(law, resumed, 6, 5)
    assert resumed.k == middle.k == 6
    assert resumed.law == law.name
    assert np.array_equal(straight.u, again.u)
    assert np.array_equal(straight.phi, again.phi)


def test_first_state_serialises_without_previous_outputs(tmp_path: Path) -> None:
    state = Uchailc(UchailcParams(), N).initial_state(np.zeros((T, N)), y_d())
    np.savez(tmp_path / "state.npz", **state.to_dict())
    with np.load(tmp_path / "state.npz") as stored:
        resumed = LawState.from_dict(stored)
    assert "y_prev" not in state.to_dict()
    assert resumed.y_prev is None
    assert resumed.k == 1


def test_state_arrays_are_read_only() -> None:
    law = Uchailc(UchailcParams(), N)
    state = law.update(law.initial_state(np.zeros((T, N)), y_d()), np.zeros((T, N)))
    with pytest.raises(ValueError, match="read-only"):
        state.u[0, 0] = 1.0


def test_update_leaves_the_callers_arrays_alone() -> None:
    law = Uchailc(UchailcParams(), N)
    u1, desired, y = np.zeros((T, N)), y_d(), np.ones((T, N))
    state = law.update(law.initial_state(u1, desired), y)
    y[:] = 5.0
    assert np.all(state.y_prev == 1.0)
    assert u1.flags.writeable


def test_with_input_learns_from_the_input_actually_applied() -> None:
    # MFAILC hand case: the applied input 0.5 (not the learned 1.0) gives Δu = 0.5
    law = Mfailc(MfailcParams(eta=0.5, mu=1.0, rho=0.5, lam=1.0, phi1=2.0), 1)
    state = law.initial_state(np.zeros((2, 1)), np.array([[0.0], [4.0]]))
    state = law.update(state, np.zeros((2, 1)))  # u_2 = 0.2·4 = 0.8 learned
    applied = state.with_input(np.full((2, 1), 0.5))
    new = law.update(applied, np.array([[0.0], [2.0]]))
    # φ̂_3 = 2 + 0.5·0.5·(2 - 2·0.5) / (1 + 0.25) = 2.2 (with Δu = 0.8 it would be 2.0976)
    assert np.all(new.past_inputs[0] == 0.5)
    assert new.phi[0][0, 0] == pytest.approx(2.2, abs=1e-15)


def test_with_input_refuses_another_shape() -> None:
    state = Uchailc(UchailcParams(), N).initial_state(np.zeros((T, N)), y_d())
    with pytest.raises(ValueError, match=r"^u_applied:"):
        state.with_input(np.zeros((T, N - 1)))


def test_from_dict_names_a_missing_key() -> None:
    data = Uchailc(UchailcParams(), N).initial_state(np.zeros((T, N)), y_d()).to_dict()
    del data["phi"]
    with pytest.raises(ValueError, match="missing phi"):
        LawState.from_dict(data)


def test_from_dict_refuses_arrays_of_another_shape() -> None:
    data = Uchailc(UchailcParams(), N).initial_state(np.zeros((T, N)), y_d()).to_dict()
    data["psi"] = np.zeros((T, N + 1))
    with pytest.raises(ValueError, match=r"^psi:"):
        LawState.from_dict(data)


def test_update_refuses_outputs_of_another_shape() -> None:
    law = Uchailc(UchailcParams(), N)
    state = law.initial_state(np.zeros((T, N)), y_d())
    with pytest.raises(ValueError, match=r"^y:"):
        law.update(state, np.zeros((T + 1, N)))


def test_update_refuses_non_finite_outputs() -> None:
    law = Mfailc(MfailcParams(), N)
    state = law.initial_state(np.zeros((T, N)), y_d())
    y = np.zeros((T, N))
    y[3, 2] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        law.update(state, y)


def test_update_refuses_a_state_of_the_other_law() -> None:
    state = Mfailc(MfailcParams(), N).initial_state(np.zeros((T, N)), y_d())
    with pytest.raises(ValueError, match="mfailc"):
        Uchailc(UchailcParams(), N).update(state, np.zeros((T, N)))


def test_initial_state_refuses_a_reference_of_another_shape() -> None:
    with pytest.raises(ValueError, match=r"^y_d:"):
        Uchailc(UchailcParams(), N).initial_state(np.zeros((T, N)), np.zeros((T - 1, N)))


def test_initial_state_refuses_fewer_samples_than_the_shift_needs() -> None:
    with pytest.raises(ValueError, match=r"^u1:"):
        Uchailc(UchailcParams(shift=3), N).initial_state(np.zeros((4, N)), np.zeros((4, N)))
