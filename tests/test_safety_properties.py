"""Property tests of the input guard: whatever the learned input, what is streamed is safe.

Inputs are drawn as arbitrary finite float64 numbers (up to 1.8e308 rad) or as random walks from
the start position with steps of any size; limits are drawn from the iiwa datasheet with random
margins, velocity fractions and periods. Hypothesis runs derandomised: every run checks the same
cases.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from controller.safety import GuardPolicy, SafetyLimits, SafetyViolation, TargetGuard, guard_input
from kstpy.models import load_model

MODEL = load_model("iiwa7_r800")
DOF = 7
PROPERTY = settings(derandomize=True, max_examples=300, deadline=None)


@st.composite
def limits_strategy(draw: st.DrawFn) -> SafetyLimits:
    return SafetyLimits.from_model(
        MODEL,
        position_margin=draw(st.floats(0.0, 1.0)),
        velocity_fraction=draw(st.floats(1e-3, 1.0)),
        period=draw(st.floats(1e-3, 0.1)),
        tracking_error_max=0.2,
    )


@st.composite
def start_strategy(draw: st.DrawFn, limits: SafetyLimits) -> np.ndarray:
    fraction = draw(hnp.arrays(np.float64, DOF, elements=st.floats(0.0, 1.0)))
    start = limits.position_min + fraction * (limits.position_max - limits.position_min)
    return np.clip(start, limits.position_min, limits.position_max)


@st.composite
def input_strategy(draw: st.DrawFn, start: np.ndarray) -> np.ndarray:
    samples = draw(st.integers(1, 40))
    if draw(st.booleans()):
        return draw(
            hnp.arrays(
                np.float64,
                (samples, DOF),
                elements=st.floats(allow_nan=False, allow_infinity=False),
            )
        )
    scale = draw(st.sampled_from([1e-4, 1e-2, 0.05, 1.0, 100.0]))
    steps = draw(hnp.arrays(np.float64, (samples, DOF), elements=st.floats(-1.0, 1.0)))
    return start + np.cumsum(steps * scale, axis=0)


@st.composite
def cases(draw: st.DrawFn) -> tuple[SafetyLimits, np.ndarray, np.ndarray]:
    limits = draw(limits_strategy())
    start = draw(start_strategy(limits))
    return limits, start, draw(input_strategy(start))


def breaks_a_limit(u: np.ndarray, start: np.ndarray, limits: SafetyLimits) -> bool:
    steps = np.abs(np.diff(np.vstack([start, u]), axis=0))
    outside = (u < limits.position_min) | (u > limits.position_max)
    return bool(outside.any() or (steps > limits.max_step).any())


@PROPERTY
@given(cases())
def test_saturated_input_is_inside_the_position_limits(
    case: tuple[SafetyLimits, np.ndarray, np.ndarray],
) -> None:
    limits, start, u = case
    out, _ = guard_input(u, start, limits, GuardPolicy.SATURATE)
    assert np.all(np.isfinite(out))
    assert np.all(out >= limits.position_min)
    assert np.all(out <= limits.position_max)


@PROPERTY
@given(cases())
def test_saturated_input_steps_at_most_max_step_from_the_start_on(
    case: tuple[SafetyLimits, np.ndarray, np.ndarray],
) -> None:
    limits, start, u = case
    out, _ = guard_input(u, start, limits, GuardPolicy.SATURATE)
    steps = np.abs(np.diff(np.vstack([start, out]), axis=0))
    assert np.all(steps <= limits.max_step)


@PROPERTY
@given(cases())
def test_target_guard_accepts_every_saturated_sample(
    case: tuple[SafetyLimits, np.ndarray, np.ndarray],
) -> None:
    limits, start, u = case
    out, _ = guard_input(u, start, limits, GuardPolicy.SATURATE)
    guard = TargetGuard(limits, start)
    for target in out:
        guard.check(target)


@PROPERTY
@given(cases())
def test_saturate_changes_nothing_in_an_input_within_limits_and_counts_what_it_changes(
    case: tuple[SafetyLimits, np.ndarray, np.ndarray],
) -> None:
    limits, start, u = case
    out, report = guard_input(u, start, limits, GuardPolicy.SATURATE)
    changed = out != u
    assert report.samples_saturated == int(changed.any(axis=1).sum())
    assert report.per_joint_saturated.tolist() == changed.sum(axis=0).tolist()
    if not breaks_a_limit(u, start, limits):
        np.testing.assert_array_equal(out, u)
        assert report.first is None


@PROPERTY
@given(cases())
def test_refuse_raises_exactly_when_a_limit_is_broken(
    case: tuple[SafetyLimits, np.ndarray, np.ndarray],
) -> None:
    limits, start, u = case
    if breaks_a_limit(u, start, limits):
        with pytest.raises(SafetyViolation) as info:
            guard_input(u, start, limits, GuardPolicy.REFUSE)
        assert info.value.joint in limits.joint_names
        assert info.value.kind in ("position", "step")
    else:
        out, report = guard_input(u, start, limits, GuardPolicy.REFUSE)
        np.testing.assert_array_equal(out, u)
        assert report.samples_saturated == 0


@PROPERTY
@given(
    cases(),
    st.sampled_from(list(GuardPolicy)),
    st.sampled_from([math.nan, math.inf, -math.inf]),
    st.data(),
)
def test_non_finite_anywhere_is_refused_under_every_policy(
    case: tuple[SafetyLimits, np.ndarray, np.ndarray],
    policy: GuardPolicy,
    bad: float,
    data: st.DataObject,
) -> None:
    limits, start, u = case
    sample = data.draw(st.integers(0, u.shape[0] - 1))
    joint = data.draw(st.integers(0, DOF - 1))
    u[sample, joint] = bad
    with pytest.raises(SafetyViolation) as info:
        guard_input(u, start, limits, policy)
    assert info.value.kind == "non_finite"
    assert info.value.sample == sample


def test_saturate_handles_the_largest_opposite_floats() -> None:
    limits = SafetyLimits.from_model(
        MODEL, position_margin=0.1, velocity_fraction=0.5, period=1 / 30, tracking_error_max=0.2
    )
    u = np.array([[1.7e308] * DOF, [-1.7e308] * DOF])
    out, report = guard_input(u, np.zeros(DOF), limits, GuardPolicy.SATURATE)
    np.testing.assert_allclose(out[0], limits.max_step, rtol=1e-12)
    np.testing.assert_allclose(out[1], 0.0, atol=1e-12)
    assert report.samples_saturated == 2
