"""controller.safety: limits from the datasheet, the input guard, the target gate, tracking bound.

Numbers are for the iiwa 7 R800 with margin 0.1 rad, velocity fraction 0.5 and a 1/30 s period:
A4 range +-120 deg -> +-(2.094395 - 0.1) rad, A4 130 deg/s -> 0.5 * 2.268928 / 30 rad per period.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.safety import (
    GuardPolicy,
    SafetyLimits,
    SafetyLimitsError,
    SafetyViolation,
    TargetGuard,
    check_tracking,
    guard_input,
)
from kstpy.models import load_model

MODEL = load_model("iiwa7_r800")
HOME = np.asarray(MODEL.homes["rehab"])  # [0, 0.64, 0, -1.04, 0, 1.46, 0]
A4 = 3


@pytest.fixture
def limits() -> SafetyLimits:
    return SafetyLimits.from_model(
        MODEL, position_margin=0.1, velocity_fraction=0.5, period=1 / 30, tracking_error_max=0.2
    )


def hold(samples: int) -> np.ndarray:
    return np.tile(HOME, (samples, 1))


def test_from_model_shrinks_the_range_by_the_margin(limits: SafetyLimits) -> None:
    assert limits.position_max[A4] == pytest.approx(math.radians(120) - 0.1)
    assert limits.position_min[A4] == pytest.approx(-math.radians(120) + 0.1)


def test_from_model_max_step_is_fraction_times_velocity_times_period(limits: SafetyLimits) -> None:
    assert limits.max_step[A4] == pytest.approx(0.5 * math.radians(130) / 30)
    assert limits.max_step[0] == pytest.approx(0.5 * math.radians(98) / 30)


def test_from_model_accepts_per_joint_tracking_bounds() -> None:
    bounds = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7]
    limits = SafetyLimits.from_model(
        MODEL, position_margin=0, velocity_fraction=1, period=0.01, tracking_error_max=bounds
    )
    assert limits.tracking_error_max.tolist() == bounds
    assert limits.joint_names == ("A1", "A2", "A3", "A4", "A5", "A6", "A7")


@pytest.mark.parametrize(
    ("field", "kwargs"),
    [
        ("position_margin", {"position_margin": -0.01}),
        ("position_margin", {"position_margin": 2.1}),  # A2, A4, A6 range is +-2.094 rad
        ("velocity_fraction", {"velocity_fraction": 0.0}),
        ("velocity_fraction", {"velocity_fraction": 1.5}),
        ("period", {"period": 0.0}),
        ("period", {"period": math.nan}),
        ("tracking_error_max", {"tracking_error_max": 0.0}),
        ("tracking_error_max", {"tracking_error_max": [0.1] * 6}),
    ],
)
def test_from_model_names_the_field_out_of_range(field: str, kwargs: dict[str, object]) -> None:
    settings: dict[str, object] = {
        "position_margin": 0.1,
        "velocity_fraction": 0.5,
        "period": 1 / 30,
        "tracking_error_max": 0.2,
    }
    settings.update(kwargs)
    with pytest.raises(SafetyLimitsError) as info:
        SafetyLimits.from_model(MODEL, **settings)  # type: ignore[arg-type]
    assert info.value.field == field
    assert str(info.value).startswith(f"{field}:")


def test_limits_arrays_are_read_only(limits: SafetyLimits) -> None:
    with pytest.raises(ValueError, match="read-only"):
        limits.max_step[0] = 1.0


def test_direct_construction_rejects_an_empty_range() -> None:
    with pytest.raises(SafetyLimitsError, match="A1: empty range"):
        SafetyLimits(
            position_min=np.array([0.0]),
            position_max=np.array([0.0]),
            max_step=np.array([0.1]),
            tracking_error_max=np.array([0.1]),
            joint_names=("A1",),
        )


# --- guard_input -------------------------------------------------------------------------------


def test_guard_input_passes_an_input_within_limits_unchanged(limits: SafetyLimits) -> None:
    u = hold(10)
    u[:, A4] += np.linspace(0, 0.3, 10)  # 0.0333 rad per sample < 0.0378
    out, report = guard_input(u, HOME, limits, GuardPolicy.REFUSE)
    np.testing.assert_array_equal(out, u)
    assert out is not u
    assert report.samples_saturated == 0
    assert report.per_joint_saturated.tolist() == [0] * 7
    assert report.first is None


def test_guard_input_saturate_clips_position_and_rate_limits(limits: SafetyLimits) -> None:
    u = hold(4)
    u[1:, A4] = 3.0  # far above 1.994 rad
    out, report = guard_input(u, HOME, limits, GuardPolicy.SATURATE)
    step = limits.max_step[A4]
    np.testing.assert_allclose(
        out[:, A4], [-1.04, -1.04 + step, -1.04 + 2 * step, -1.04 + 3 * step]
    )
    assert report.samples_saturated == 3
    assert report.per_joint_saturated.tolist() == [0, 0, 0, 3, 0, 0, 0]
    assert report.first is not None
    assert report.first.startswith("sample 1: A4 position 3.0000 rad")
    assert report.max_adjustment[A4] == pytest.approx(3.0 + 1.04 - step)


def test_guard_input_checks_the_step_from_q_start(limits: SafetyLimits) -> None:
    start = HOME.copy()
    start[0] = 0.5
    out, report = guard_input(hold(1), start, limits, GuardPolicy.SATURATE)
    assert out[0, 0] == pytest.approx(0.5 - limits.max_step[0])
    assert report.first is not None
    assert "A1 step" in report.first


def test_guard_input_refuse_names_sample_joint_value_and_limit(limits: SafetyLimits) -> None:
    u = hold(5)
    u[3, A4] = -2.05
    with pytest.raises(SafetyViolation) as info:
        guard_input(u, HOME, limits, GuardPolicy.REFUSE)
    violation = info.value
    assert (violation.joint, violation.kind, violation.sample) == ("A4", "position", 3)
    assert violation.value == -2.05
    assert violation.limit == pytest.approx(-(math.radians(120) - 0.1))
    assert "A4 position -2.0500 rad" in str(violation)
    assert "below position_min -1.9944 rad" in str(violation)


def test_guard_input_refuse_reports_a_step_breach(limits: SafetyLimits) -> None:
    u = hold(3)
    u[2, 5] += 0.06  # A6 may move 0.5 * pi / 30 = 0.0524 rad per period
    with pytest.raises(SafetyViolation) as info:
        guard_input(u, HOME, limits, GuardPolicy.REFUSE)
    assert (info.value.joint, info.value.kind, info.value.sample) == ("A6", "step", 2)
    assert info.value.value == pytest.approx(0.06)
    assert info.value.limit == pytest.approx(0.5 * math.pi / 30)


@pytest.mark.parametrize("policy", list(GuardPolicy))
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_guard_input_refuses_non_finite_whatever_the_policy(
    limits: SafetyLimits, policy: GuardPolicy, bad: float
) -> None:
    u = hold(6)
    u[4, 2] = bad
    with pytest.raises(SafetyViolation) as info:
        guard_input(u, HOME, limits, policy)
    assert (info.value.joint, info.value.kind, info.value.sample) == ("A3", "non_finite", 4)


def test_guard_input_refuses_a_start_outside_the_limits(limits: SafetyLimits) -> None:
    start = HOME.copy()
    start[1] = 2.05  # inside the datasheet (2.094) but not the margin (1.994)
    with pytest.raises(SafetyViolation) as info:
        guard_input(hold(2), start, limits, GuardPolicy.SATURATE)
    assert info.value.joint == "A2"


def test_guard_input_rejects_a_wrong_shape(limits: SafetyLimits) -> None:
    with pytest.raises(ValueError, match=r"expected shape \(T, 7\)"):
        guard_input(np.zeros((5, 6)), HOME, limits, GuardPolicy.SATURATE)


def test_guard_report_to_dict_is_plain(limits: SafetyLimits) -> None:
    u = hold(2)
    u[1, 0] = 5.0
    _, report = guard_input(u, HOME, limits, GuardPolicy.SATURATE)
    data = report.to_dict()
    assert data["samples_saturated"] == 1
    assert data["per_joint_saturated"] == [1, 0, 0, 0, 0, 0, 0]
    assert isinstance(data["max_adjustment_rad"][0], float)


# --- TargetGuard -------------------------------------------------------------------------------


def test_target_guard_passes_targets_within_limits_unchanged(limits: SafetyLimits) -> None:
    guard = TargetGuard(limits, HOME)
    target = HOME.copy()
    for _ in range(5):
        target[A4] += 0.99 * limits.max_step[A4]
        np.testing.assert_array_equal(guard.check(target), target)
    np.testing.assert_array_equal(guard.previous, target)


def test_target_guard_refuses_a_step_from_the_previous_target(limits: SafetyLimits) -> None:
    guard = TargetGuard(limits, HOME)
    target = HOME.copy()
    target[A4] += 0.03
    guard.check(target)
    target[A4] += 0.04  # 0.04 > 0.0378 rad per period
    with pytest.raises(SafetyViolation) as info:
        guard.check(target)
    assert (info.value.joint, info.value.kind, info.value.sample) == ("A4", "step", 1)
    assert "A4 step 0.0400 rad" in str(info.value)


def test_target_guard_refuses_a_position_outside_the_limits() -> None:
    limits = SafetyLimits.from_model(
        MODEL, position_margin=0.1, velocity_fraction=1.0, period=1.0, tracking_error_max=0.2
    )
    start = HOME.copy()
    start[A4] = -1.99
    with pytest.raises(SafetyViolation) as info:
        TargetGuard(limits, start).check(start - np.eye(7)[A4] * 0.01)
    assert (info.value.joint, info.value.kind) == ("A4", "position")


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_target_guard_refuses_non_finite(limits: SafetyLimits, bad: float) -> None:
    target = HOME.copy()
    target[6] = bad
    with pytest.raises(SafetyViolation) as info:
        TargetGuard(limits, HOME).check(target)
    assert (info.value.joint, info.value.kind) == ("A7", "non_finite")


def test_target_guard_stays_tripped_after_a_breach(limits: SafetyLimits) -> None:
    guard = TargetGuard(limits, HOME)
    with pytest.raises(SafetyViolation):
        guard.check(HOME + 1.0)
    assert guard.tripped is not None
    with pytest.raises(SafetyViolation) as info:
        guard.check(HOME)
    assert info.value.kind == "tripped"


def test_target_guard_never_modifies_the_callers_array(limits: SafetyLimits) -> None:
    guard = TargetGuard(limits, HOME)
    target = HOME.copy()
    out = guard.check(target)
    out[0] = 1.0
    assert target[0] == 0.0
    assert guard.previous[0] == 0.0


# --- check_tracking ----------------------------------------------------------------------------


def test_check_tracking_passes_within_the_bound(limits: SafetyLimits) -> None:
    check_tracking(HOME + 0.19, HOME, limits)


def test_check_tracking_names_the_worst_joint(limits: SafetyLimits) -> None:
    measured = HOME.copy()
    measured[1] += 0.25
    measured[A4] -= 0.3
    with pytest.raises(SafetyViolation) as info:
        check_tracking(measured, HOME, limits)
    assert (info.value.joint, info.value.kind) == ("A4", "tracking")
    assert info.value.value == pytest.approx(0.3)
    assert info.value.limit == pytest.approx(0.2)
    assert "1 other joint(s)" in str(info.value)


def test_check_tracking_refuses_a_nan_measurement(limits: SafetyLimits) -> None:
    measured = HOME.copy()
    measured[2] = math.nan
    with pytest.raises(SafetyViolation) as info:
        check_tracking(measured, HOME, limits)
    assert (info.value.joint, info.value.kind) == ("A3", "non_finite")
