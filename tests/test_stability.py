"""The daemon's convergence check, its pure parts: the fault reason, the record round trip, and
the unit warnings of UCHAILC's weights (the end-to-end check is tests/test_daemon_stability.py)."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from controller.laws import LawState, Uchailc, law_from_config
from controller.laws.predictor import projected_growth
from controller.safety import GuardPolicy, SafetyLimits, guard_input
from controller.stability import Stability, StabilityMonitor, unit_warnings
from tests.test_laws_predictor import reference, servo


def test_divergence_names_the_growth_and_the_joint_only_above_the_margin() -> None:
    stability = Stability(predicted_growth=1.2149, worst_joint=5, identified_at=1)
    assert stability.divergence(0.05) == "predicted divergence (growth 1.21 on A5)"
    assert stability.divergence(0.25) is None
    assert Stability().divergence(0.0) is None


def test_divergence_stops_on_an_asymptotic_growth_that_the_projection_does_not_see() -> None:
    # a growing input held by the guard: the projection reads bounded, the map itself grows
    held = Stability(
        predicted_growth=1.02,
        worst_joint=2,
        identified_at=1,
        per_joint=(1.0, 1.02, 1.01),
        asymptotic_growth=1.318,
        asymptotic_per_joint=(1.0, 1.1, 1.318),
    )
    assert held.divergence(0.05) == "predicted divergence (asymptotic growth 1.32 on A3)"
    assert held.divergence(0.35) is None
    # where both are above the bound, the projection's figure is the one named
    both = replace(held, predicted_growth=1.2149, worst_joint=2)
    assert both.divergence(0.05) == "predicted divergence (growth 1.21 on A2)"
    # a converging law: neither figure above the bound
    converging = replace(
        held,
        predicted_growth=1.004,
        asymptotic_growth=0.999,
        asymptotic_per_joint=(0.99, 0.999, 0.98),
    )
    assert converging.divergence(0.05) is None


def test_stability_comes_back_from_its_dict() -> None:
    stability = Stability(1.1, 3, 1, (0.9, 1.0, 1.1))
    assert Stability.from_dict(stability.to_dict()) == stability
    assert Stability.from_dict(None) == Stability()


def mrad_state(params: dict[str, object]) -> tuple[Uchailc, LawState]:
    law = law_from_config("uchailc-paper", params, 7)
    assert isinstance(law, Uchailc)
    y_d = np.zeros((100, 7))
    state = law.initial_state(y_d, y_d)
    state = law.update(state, y_d + 1e-3)
    return law, law.update(state, y_d + 5e-4)


def test_the_papers_weights_on_mrad_signals_are_warned_about() -> None:
    law, state = mrad_state({})
    messages = unit_warnings(law, state)
    assert len(messages) == 2
    assert messages[0].startswith("delta2 = 0.02 is ")
    assert "φ̂ will hardly adapt" in messages[0]
    assert "reset (19) will not fire" in messages[1]


def test_weights_scaled_to_the_signals_are_not_warned_about() -> None:
    law, state = mrad_state({"delta2": 1e-7, "d_bar": 1e-3})
    assert unit_warnings(law, state) == []


def test_no_reset_warning_while_the_kalman_weight_holds_the_compensation_off() -> None:
    """uchailc on a one-step plant y(t+1) = u(t) + d_k(t) with a 1e-4 rad floor: |Δd̂| is far
    under (19)'s bound 2 d̄ = 6e-4. While the next update's weight is above 0.9 (the
    compensation held off by design) that is not warned about; below, it is."""
    t = np.arange(100)[:, None] * np.ones(7)
    y_d = 3e-3 * t / 100
    markov = np.zeros((10, 7))
    markov[0] = 1.0
    rng = np.random.default_rng(0)
    law = law_from_config("uchailc", {}, 7)
    assert isinstance(law, Uchailc)
    state = law.initial_state(np.zeros_like(y_d), y_d).with_model(markov, np.full(7, 1e-4))
    for _ in range(2):
        y = np.zeros_like(y_d)
        y[1:] = np.asarray(state.u)[:-1]
        state = law.update(state, y + 2e-6 * rng.standard_normal(y.shape))
    held = replace(state, average_weight=np.full(7, 0.95))
    averaging = replace(state, average_weight=np.full(7, 0.5))
    assert not any("reset (19)" in m for m in unit_warnings(law, held))
    assert any("reset (19)" in m for m in unit_warnings(law, averaging))


def test_the_asymptotic_figures_come_back_from_the_dict_too() -> None:
    stability = Stability(1.12, 7, 1, (1.1,) * 6 + (1.12,), 1.35, (1.3,) * 6 + (1.35,))
    data = stability.to_dict()
    assert data["asymptotic_growth"] == 1.35
    assert Stability.from_dict(data) == stability
    older = {"predicted_growth": 1.2, "worst_joint": 2}  # a record from before the field
    assert Stability.from_dict(older).asymptotic_growth is None


def test_the_monitor_predicts_through_the_engines_guard() -> None:
    """The paper's UCHAILC identified from a dithered iteration of the lagging servo: with the
    guard's limits the monitor's predicted growth is the projection through that guard, below the
    one without a guard; the asymptotic growth is the same for both and above either."""
    y_d = reference()
    step = np.abs(np.diff(y_d, axis=0)).max(axis=0)
    limits = SafetyLimits(
        position_min=np.full(7, -3.0), position_max=np.full(7, 3.0), max_step=step / 0.6,
        tracking_error_max=np.full(7, 1.0), joint_names=tuple(f"A{j + 1}" for j in range(7)),
    )  # fmt: skip
    results = []
    for guarded in (limits, None):
        law = law_from_config("uchailc-paper", {}, 7)
        assert isinstance(law, Uchailc)
        monitor = StabilityMonitor(5e-4, seed=0, limits=guarded)
        state = law.initial_state(y_d, y_d)
        dither = monitor.dither(law, state)
        assert dither is not None
        sent = guard_input(np.asarray(state.u) + dither, y_d[0], limits, GuardPolicy.SATURATE)[0]
        data = SimpleNamespace(u_sent=sent, y=servo(sent, np.random.default_rng(0)))
        told, y = monitor.learning_data(law, state, data, dither)  # type: ignore[arg-type]
        results.append((monitor.evaluate(law, law.update(told, y)), monitor, law, told, y))
    (with_guard, monitor, law, told, y), (without, *_) = results
    response = monitor.response
    assert response is not None
    assert monitor.scheduled is None  # off by default: the per-joint response
    expected = projected_growth(
        law, told, y, response, guard=monitor.guard_for(y), noise=response.noise_std
    )
    assert with_guard.per_joint == pytest.approx(tuple(expected), abs=1e-12)
    assert with_guard.predicted_growth is not None
    assert without.predicted_growth is not None
    assert with_guard.predicted_growth < without.predicted_growth - 0.05
    assert with_guard.asymptotic_growth == without.asymptotic_growth
    assert without.asymptotic_growth is not None
    assert without.asymptotic_growth > without.predicted_growth


def test_the_monitor_can_project_on_the_speed_scheduled_response() -> None:
    y_d = reference()
    law = law_from_config("uchailc-paper", {}, 7)
    assert isinstance(law, Uchailc)
    monitor = StabilityMonitor(2e-3, seed=0, speed_scheduled=True)
    state = law.initial_state(y_d, y_d)
    dither = monitor.dither(law, state)
    assert dither is not None
    sent = np.asarray(state.u) + dither
    data = SimpleNamespace(u_sent=sent, y=servo(sent, np.random.default_rng(0)))
    told, y = monitor.learning_data(law, state, data, dither)  # type: ignore[arg-type]
    stability = monitor.evaluate(law, law.update(told, y))
    assert monitor.response is not None
    assert monitor.scheduled is not None
    expected = projected_growth(
        law, told, y, monitor.response, noise=monitor.response.noise_std, plant=monitor.scheduled
    )
    assert stability.per_joint == pytest.approx(tuple(expected), abs=1e-12)
