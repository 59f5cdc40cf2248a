"""The command guard: the joint limits every commanded position must respect (DESIGN section 5).

A patient holds the flange, so nothing reaches the wire that breaks a limit. Three checks, each a
pure function or a small class on numpy arrays:

* :func:`guard_input` checks the whole learned input of an iteration *before* streaming starts.
  Non-finite values are always refused; positions outside the limits and steps larger than the
  per-period step are either saturated (:attr:`GuardPolicy.SATURATE`: clip the position, then
  rate-limit forward from the start position, and report what changed) or refused
  (:attr:`GuardPolicy.REFUSE`). Its output provably respects both limits.
* :class:`TargetGuard` is the last gate before the wire, one target at a time. It never changes a
  target: it passes it through or raises :class:`SafetyViolation`, and once tripped it stays
  tripped.
* :func:`check_tracking` bounds the tracking error while streaming.

:class:`SafetyLimits` holds the limits in rad and rad per period; :meth:`SafetyLimits.from_model`
derives them from the datasheet of a :class:`kstpy.models.RobotModel` and validates the
configuration numbers, naming the field at fault. Every breach names the joint, the value and the
limit, with units.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.errors import ControllerError
from kstpy.models import RobotModel

if TYPE_CHECKING:
    from controller.config import Config

__all__ = [
    "GuardPolicy",
    "GuardReport",
    "SafetyLimits",
    "SafetyLimitsError",
    "SafetyViolation",
    "TargetGuard",
    "check_tracking",
    "first_outside",
    "guard_input",
]


class SafetyViolation(ControllerError, RuntimeError):
    """A commanded or measured position breaks a safety limit.

    Parameters
    ----------
    reason : str
        The whole message: joint, value and limit with units.
    joint : str or None
        Name of the joint at fault (``"A1"`` ... ``"A7"``), or None when no single joint is.
    kind : str
        ``"non_finite"``, ``"position"``, ``"step"``, ``"tracking"`` or ``"tripped"`` (a
        :class:`TargetGuard` asked again after a breach).
    value, limit : float or None
        The offending number and the limit it broke, in rad (rad per period for ``"step"``).
    sample : int or None
        Index of the sample in the input (:func:`guard_input`) or of the target in the stream
        (:class:`TargetGuard`), when known.
    """

    def __init__(
        self,
        reason: str,
        *,
        joint: str | None = None,
        kind: str = "position",
        value: float | None = None,
        limit: float | None = None,
        sample: int | None = None,
    ) -> None:
        super().__init__(reason)
        self.reason = reason
        self.joint = joint
        self.kind = kind
        self.value = value
        self.limit = limit
        self.sample = sample


class SafetyLimitsError(ControllerError, ValueError):
    """A safety configuration number is out of range; ``field`` names it."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(f"{field_name}: {message}")
        self.field = field_name


def _rad(value: float) -> str:
    return f"{value:.4f} rad ({math.degrees(value):.2f} deg)"


def _readonly(values: ArrayLike, name: str, size: int) -> NDArray[np.float64]:
    array = np.array(values, dtype=np.float64)
    if array.shape != (size,):
        raise SafetyLimitsError(name, f"expected shape ({size},), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise SafetyLimitsError(name, f"must be finite, got {array.tolist()}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class SafetyLimits:
    """The limits every commanded joint position must respect. Arrays are read-only.

    Attributes
    ----------
    position_min, position_max : ndarray, shape (7,), [rad]
        Allowed joint range, already shrunk by the position margin from the datasheet range.
    max_step : ndarray, shape (7,), [rad per control period]
        Largest change between two consecutive targets: velocity fraction x datasheet velocity
        [rad/s] x control period [s].
    tracking_error_max : ndarray, shape (7,), [rad]
        Bound on ``|q_measured - q_reference|`` while streaming.
    joint_names : tuple of str
        ``("A1", ..., "A7")``, used in every message.
    """

    position_min: NDArray[np.float64]
    position_max: NDArray[np.float64]
    max_step: NDArray[np.float64]
    tracking_error_max: NDArray[np.float64]
    joint_names: tuple[str, ...]

    def __post_init__(self) -> None:
        names = tuple(self.joint_names)
        size = len(names)
        if size == 0:
            raise SafetyLimitsError("joint_names", "at least one joint is needed")
        object.__setattr__(self, "joint_names", names)
        for name in ("position_min", "position_max", "max_step", "tracking_error_max"):
            object.__setattr__(self, name, _readonly(getattr(self, name), name, size))
        for j, joint in enumerate(names):
            low, high = self.position_min[j], self.position_max[j]
            if not low < high:
                raise SafetyLimitsError(
                    "position_min",
                    f"{joint}: empty range, min {_rad(low)} is not below max {_rad(high)}",
                )
            if not self.max_step[j] > 0:
                raise SafetyLimitsError("max_step", f"{joint}: must be > 0 rad per period")
            if not self.tracking_error_max[j] > 0:
                raise SafetyLimitsError("tracking_error_max", f"{joint}: must be > 0 rad")

    @property
    def dof(self) -> int:
        """Number of joints."""
        return len(self.joint_names)

    @classmethod
    def from_model(
        cls,
        model: RobotModel,
        *,
        position_margin: float,
        velocity_fraction: float,
        period: float,
        tracking_error_max: float | Sequence[float],
    ) -> SafetyLimits:
        """Derive the limits from a robot's datasheet.

        Parameters
        ----------
        model : kstpy.models.RobotModel
            The robot; its ``position_min``, ``position_max`` [rad] and ``velocity_max`` [rad/s].
        position_margin : float, [rad], >= 0
            Distance kept from each end of the datasheet range.
        velocity_fraction : float, in (0, 1]
            Fraction of the datasheet velocity a target step may use.
        period : float, [s], > 0
            Control period (1/30 s for KST at 30 Hz).
        tracking_error_max : float or sequence of 7 floats, [rad], > 0
            Tracking-error bound, one for all joints or one per joint.

        Returns
        -------
        SafetyLimits

        Raises
        ------
        SafetyLimitsError
            (a ValueError) naming the field that is out of range.
        """
        if not (math.isfinite(position_margin) and position_margin >= 0):
            raise SafetyLimitsError("position_margin", f"must be >= 0 rad, got {position_margin}")
        if not (math.isfinite(velocity_fraction) and 0 < velocity_fraction <= 1):
            raise SafetyLimitsError(
                "velocity_fraction", f"must be in (0, 1], got {velocity_fraction}"
            )
        if not (math.isfinite(period) and period > 0):
            raise SafetyLimitsError("period", f"must be > 0 s, got {period}")
        size = len(model.joint_names)
        tracking = np.asarray(tracking_error_max, dtype=np.float64)
        if tracking.shape not in ((), (size,)):
            raise SafetyLimitsError(
                "tracking_error_max", f"expected one value or {size}, got shape {tracking.shape}"
            )
        tracking = np.broadcast_to(tracking, (size,))
        if not np.all(np.isfinite(tracking) & (tracking > 0)):
            raise SafetyLimitsError(
                "tracking_error_max", f"must be > 0 rad, got {np.asarray(tracking).tolist()}"
            )
        low = np.asarray(model.position_min) + position_margin
        high = np.asarray(model.position_max) - position_margin
        for j, joint in enumerate(model.joint_names):
            if not low[j] < high[j]:
                raise SafetyLimitsError(
                    "position_margin",
                    f"{_rad(position_margin)} leaves no range for {joint} (datasheet "
                    f"{model.position_min[j]:.4f} .. {model.position_max[j]:.4f} rad)",
                )
        return cls(
            position_min=low,
            position_max=high,
            max_step=velocity_fraction * np.asarray(model.velocity_max) * period,
            tracking_error_max=tracking.copy(),
            joint_names=tuple(model.joint_names),
        )

    @classmethod
    def from_config(cls, config: Config, model: RobotModel) -> SafetyLimits:
        """The limits of a daemon configuration (``safety`` and ``control.period``) on ``model``.

        The one mapping from configuration keys to limits: the daemon, the experiments and the
        tests all derive their limits here.

        Parameters
        ----------
        config : controller.config.Config
            ``safety.position_margin_deg`` [deg], ``safety.velocity_fraction``,
            ``safety.tracking_error_max_rad`` [rad] and ``control.period`` [s].
        model : kstpy.models.RobotModel
            The robot ``config.robot.model`` names.

        Raises
        ------
        SafetyLimitsError
            As :meth:`from_model`.
        """
        return cls.from_model(
            model,
            position_margin=math.radians(config.safety.position_margin_deg),
            velocity_fraction=config.safety.velocity_fraction,
            period=config.control.period,
            tracking_error_max=config.safety.tracking_error_max_rad,
        )

    def to_dict(self) -> dict[str, Any]:
        """The limits as plain lists, for logs and ``status``."""
        return {
            "joint_names": list(self.joint_names),
            "position_min_rad": self.position_min.tolist(),
            "position_max_rad": self.position_max.tolist(),
            "max_step_rad": self.max_step.tolist(),
            "tracking_error_max_rad": self.tracking_error_max.tolist(),
        }


class GuardPolicy(Enum):
    """What :func:`guard_input` does with a learned input that breaks a limit."""

    SATURATE = "saturate"
    """Clip the positions, rate-limit the steps, stream the result and report what changed."""
    REFUSE = "refuse"
    """Raise :class:`SafetyViolation`; the iteration is not streamed."""


@dataclass(frozen=True, eq=False)
class GuardReport:
    """What :func:`guard_input` changed in a learned input.

    Attributes
    ----------
    samples_saturated : int
        Number of samples (rows) in which at least one joint was changed.
    per_joint_saturated : ndarray of int, shape (7,)
        Number of changed samples, per joint.
    first : str or None
        The first breach of the input as given (sample, joint, value, limit), None if none.
    max_adjustment : ndarray, shape (7,), [rad]
        Largest ``|output - input|`` per joint.
    """

    samples_saturated: int
    per_joint_saturated: NDArray[np.int64]
    first: str | None
    max_adjustment: NDArray[np.float64]

    def to_dict(self) -> dict[str, Any]:
        """Plain types, for the iteration file, logs and ``status``."""
        return {
            "samples_saturated": int(self.samples_saturated),
            "per_joint_saturated": [int(n) for n in self.per_joint_saturated],
            "first": self.first,
            "max_adjustment_rad": [float(x) for x in self.max_adjustment],
        }


@dataclass(frozen=True)
class _Breach:
    sample: int
    joint: int
    kind: str
    value: float
    limit: float

    def describe(self, limits: SafetyLimits) -> str:
        name = limits.joint_names[self.joint]
        if self.kind == "step":
            return (
                f"sample {self.sample}: {name} step {_rad(self.value)} exceeds max_step "
                f"{_rad(self.limit)} per period"
            )
        side = "below position_min" if self.value < self.limit else "above position_max"
        return f"sample {self.sample}: {name} position {_rad(self.value)} {side} {_rad(self.limit)}"

    def violation(self, limits: SafetyLimits, prefix: str) -> SafetyViolation:
        return SafetyViolation(
            f"{prefix}{self.describe(limits)}",
            joint=limits.joint_names[self.joint],
            kind=self.kind,
            value=self.value,
            limit=self.limit,
            sample=self.sample,
        )


def _joint_vector(values: ArrayLike, name: str, limits: SafetyLimits) -> NDArray[np.float64]:
    array = np.array(values, dtype=np.float64)
    if array.shape != (limits.dof,):
        raise ValueError(f"{name}: expected shape ({limits.dof},), got {array.shape}")
    return array


def _require_finite(values: NDArray[np.float64], what: str, limits: SafetyLimits) -> None:
    bad = ~np.isfinite(values)
    if not bad.any():
        return
    index = np.argwhere(bad)[0]
    joint = int(index[-1])
    sample = int(index[0]) if values.ndim == 2 else None
    where = f"sample {sample}: " if sample is not None else ""
    raise SafetyViolation(
        f"{what}: {where}{limits.joint_names[joint]} is {values[tuple(index)]}, not a finite "
        "position in rad",
        joint=limits.joint_names[joint],
        kind="non_finite",
        value=float(values[tuple(index)]),
        sample=sample,
    )


def first_outside(
    q: NDArray[np.float64], low: NDArray[np.float64], high: NDArray[np.float64]
) -> tuple[int, float] | None:
    """The first joint of q (7,) outside [low, high] (7,), and the bound it is past; or None.

    Units are the caller's (rad).
    """
    below = q < low
    bad = np.flatnonzero(below | (q > high))
    if bad.size == 0:
        return None
    j = int(bad[0])
    return j, float(low[j] if below[j] else high[j])


def _require_start_inside(q_start: NDArray[np.float64], limits: SafetyLimits, what: str) -> None:
    _require_finite(q_start, f"{what}: q_start", limits)
    breach = first_outside(q_start, limits.position_min, limits.position_max)
    if breach is not None:
        j, limit = breach
        raise SafetyViolation(
            f"{what}: start position {limits.joint_names[j]} = {_rad(q_start[j])} is outside the "
            f"guarded range (limit {_rad(limit)}); move the robot inside the limits first",
            joint=limits.joint_names[j],
            kind="position",
            value=float(q_start[j]),
            limit=limit,
        )


def _first_breach(
    u: NDArray[np.float64],
    q_start: NDArray[np.float64],
    limits: SafetyLimits,
    max_step: NDArray[np.float64] | None = None,
) -> _Breach | None:
    max_step = limits.max_step if max_step is None else max_step
    low = u < limits.position_min
    high = u > limits.position_max
    previous = np.vstack([q_start, u[:-1]])
    with np.errstate(over="ignore"):  # a step of two huge opposite values is inf: a breach
        step = np.abs(u - previous)
    too_fast = step > max_step
    rows = np.flatnonzero((low | high | too_fast).any(axis=1))
    if rows.size == 0:
        return None
    t = int(rows[0])
    position_bad = np.flatnonzero(low[t] | high[t])
    if position_bad.size:
        j = int(position_bad[0])
        limit = limits.position_min[j] if low[t, j] else limits.position_max[j]
        return _Breach(t, j, "position", float(u[t, j]), float(limit))
    j = int(np.flatnonzero(too_fast[t])[0])
    return _Breach(t, j, "step", float(step[t, j]), float(max_step[j]))


def _saturate(
    u: NDArray[np.float64], q_start: NDArray[np.float64], limits: SafetyLimits
) -> NDArray[np.float64]:
    """Clip to the range, then rate-limit forward from ``q_start``.

    Each rate-limited sample lies between the previous output and the clipped target, both inside
    the range, so it is inside the range too. A limited step is made a few ulps shorter than
    ``max_step`` so that the step recomputed in floating point (``|q[t] - q[t-1]|``, exactly as
    :class:`TargetGuard` does) never exceeds ``max_step`` through rounding.
    """
    low, high, max_step = limits.position_min, limits.position_max, limits.max_step
    clipped = np.clip(u, low, high)
    ulp = np.spacing(np.maximum(np.abs(low), np.abs(high)))
    shortened = np.maximum(max_step - 4 * ulp, 0.0)
    out = np.empty_like(clipped)
    previous = q_start
    for t in range(clipped.shape[0]):
        delta = clipped[t] - previous
        limited = np.clip(previous + np.sign(delta) * shortened, low, high)
        previous = np.where(np.abs(delta) > max_step, limited, clipped[t])
        out[t] = previous
    return out


def guard_input(
    u: ArrayLike, q_start: ArrayLike, limits: SafetyLimits, policy: GuardPolicy
) -> tuple[NDArray[np.float64], GuardReport]:
    """Check the learned input of a whole iteration before it is streamed.

    Parameters
    ----------
    u : array_like, shape (T, 7), [rad]
        Joint targets, one per control period.
    q_start : array_like, shape (7,), [rad]
        Measured position the stream starts from; the step to ``u[0]`` is checked too. It must
        itself be inside the limits.
    limits : SafetyLimits
    policy : GuardPolicy
        What to do with positions outside the range or steps above ``max_step``.

    Returns
    -------
    u_safe : ndarray, shape (T, 7), [rad]
        A new array: equal to ``u`` where nothing breaks a limit; under SATURATE every sample is
        inside ``[position_min, position_max]`` and every step, from ``q_start`` on, is at most
        ``max_step``.
    report : GuardReport
        Counts of changed samples (zero when ``u`` was within the limits).

    Raises
    ------
    SafetyViolation
        For a NaN or infinite value anywhere or a start position outside the limits, whatever the
        policy; for the first breach under REFUSE.
    ValueError
        If the shapes are wrong.
    """
    targets = np.array(u, dtype=np.float64)
    if targets.ndim != 2 or targets.shape[1] != limits.dof or targets.shape[0] == 0:
        raise ValueError(f"u: expected shape (T, {limits.dof}) with T >= 1, got {targets.shape}")
    start = _joint_vector(q_start, "q_start", limits)
    _require_finite(targets, "learned input", limits)
    _require_start_inside(start, limits, "learned input")
    breach = _first_breach(targets, start, limits)
    if breach is None:
        return targets, GuardReport(
            0, np.zeros(limits.dof, dtype=np.int64), None, np.zeros(limits.dof)
        )
    if policy is GuardPolicy.REFUSE:
        raise breach.violation(limits, "learned input refused: ")
    safe = _saturate(targets, start, limits)
    changed = safe != targets
    report = GuardReport(
        samples_saturated=int(changed.any(axis=1).sum()),
        per_joint_saturated=changed.sum(axis=0).astype(np.int64),
        first=breach.describe(limits),
        max_adjustment=np.abs(safe - targets).max(axis=0),
    )
    return safe, report


class TargetGuard:
    """The last gate before the wire: checks one target per control period.

    A target passes if it is finite, inside ``[position_min, position_max]`` and within one step
    of the previously passed target (the first one: of ``q_start``), where a step is what the
    velocity limit allows in the time since that target was sent: ``max_step`` x
    ``min(1, elapsed / period)`` (DESIGN section 5.3; two targets 0.1 period apart may differ by
    0.1 ``max_step``, never more). The guard never changes a target. After a breach it stays
    tripped: every later call raises too, so a caller cannot stream on past a fault by accident;
    a new iteration needs a new guard. :meth:`hold` gives the one target still allowed after a
    trip: the hold, within a step of the previous target.

    Parameters
    ----------
    limits : SafetyLimits
    q_start : array_like, shape (7,), [rad]
        Measured position when streaming starts; must be inside the limits.

    Raises
    ------
    SafetyViolation
        If ``q_start`` is not finite or outside the limits.
    """

    def __init__(self, limits: SafetyLimits, q_start: ArrayLike) -> None:
        self._limits = limits
        start = _joint_vector(q_start, "q_start", limits)
        _require_start_inside(start, limits, "target guard")
        self._previous = start
        self._count = 0
        self._tripped: SafetyViolation | None = None

    @property
    def previous(self) -> NDArray[np.float64]:
        """The last target passed (or ``q_start``), shape (7,), [rad]; a copy."""
        return self._previous.copy()

    @property
    def tripped(self) -> SafetyViolation | None:
        """The breach that tripped the guard, or None."""
        return self._tripped

    def check(self, q_target: ArrayLike, *, fraction: float = 1.0) -> NDArray[np.float64]:
        """Pass a target or raise.

        Parameters
        ----------
        q_target : array_like, shape (7,), [rad]
        fraction : float
            Time since the previous target was sent, in control periods; the allowed step is
            ``max_step`` x ``min(1, fraction)``.

        Returns
        -------
        ndarray, shape (7,), [rad]
            The target, unchanged (as a new float64 array).

        Raises
        ------
        SafetyViolation
            On a non-finite value, a position outside the limits, a step above ``max_step``, or
            when the guard has tripped before.
        ValueError
            If the shape is wrong.
        """
        if self._tripped is not None:
            raise SafetyViolation(
                f"target guard tripped earlier: {self._tripped.reason}",
                joint=self._tripped.joint,
                kind="tripped",
            )
        target = _joint_vector(q_target, "q_target", self._limits)
        max_step = self._limits.max_step * min(1.0, max(fraction, 0.0))
        try:
            _require_finite(target, f"target {self._count}", self._limits)
            breach = _first_breach(target[np.newaxis, :], self._previous, self._limits, max_step)
            if breach is not None:
                raise _Breach(
                    self._count, breach.joint, breach.kind, breach.value, breach.limit
                ).violation(self._limits, "target refused: ")
        except SafetyViolation as violation:
            self._tripped = violation
            raise
        self._previous = target
        self._count += 1
        return target.copy()

    def hold(self, toward: ArrayLike | None, *, fraction: float = 1.0) -> NDArray[np.float64]:
        """The hold target: a step from the previous target toward ``toward``, never further.

        Allowed after a trip (holding is what a trip asks for). The result is within
        ``max_step`` x ``min(1, fraction)`` of the previous target on every joint and inside
        the position limits, whatever ``toward`` is: a wrong, frozen or non-finite measurement
        can never make the hold jump.

        Parameters
        ----------
        toward : array_like, shape (7,), [rad], or None
            Where the arm was last measured (believed); None or non-finite: hold the previous
            target itself.
        fraction : float
            Time since the previous target was sent, in control periods.

        Returns
        -------
        ndarray, shape (7,), [rad]
        """
        previous = self._previous
        if toward is None:
            return previous.copy()
        goal = np.asarray(toward, dtype=np.float64)
        if goal.shape != previous.shape or not np.all(np.isfinite(goal)):
            return previous.copy()
        # a few ulps short, as in _saturate: |target - previous| recomputed in floating point
        # (exactly as check() and a reader of the wire do) then never exceeds max_step
        limits = self._limits
        ulp = np.spacing(np.maximum(np.abs(limits.position_min), np.abs(limits.position_max)))
        reach = np.maximum(limits.max_step * min(1.0, max(fraction, 0.0)) - 4 * ulp, 0.0)
        target = previous + np.clip(goal - previous, -reach, reach)
        target = np.clip(target, self._limits.position_min, self._limits.position_max)
        self._previous = target
        return target.copy()


def check_tracking(q_measured: ArrayLike, q_reference: ArrayLike, limits: SafetyLimits) -> None:
    """Bound the tracking error while streaming.

    Parameters
    ----------
    q_measured : array_like, shape (7,), [rad]
        Position the robot reports.
    q_reference : array_like, shape (7,), [rad]
        Position it should be near (the commanded reference for this sample).
    limits : SafetyLimits
        ``tracking_error_max`` [rad] per joint.

    Raises
    ------
    SafetyViolation
        Naming the joint whose error is largest relative to its bound, when any
        ``|q_measured - q_reference| > tracking_error_max``, or when either is not finite.
    """
    measured = _joint_vector(q_measured, "q_measured", limits)
    reference = _joint_vector(q_reference, "q_reference", limits)
    _require_finite(measured, "measured position", limits)
    _require_finite(reference, "reference position", limits)
    error = np.abs(measured - reference)
    ratio = error / limits.tracking_error_max
    j = int(np.argmax(ratio))
    if ratio[j] <= 1:
        return
    others = int(np.count_nonzero(ratio > 1)) - 1
    also = f"; {others} other joint(s) also over their bound" if others else ""
    name = limits.joint_names[j]
    raise SafetyViolation(
        f"{name}: tracking error {_rad(error[j])} exceeds tracking_error_max "
        f"{_rad(limits.tracking_error_max[j])} (measured {measured[j]:.4f} rad, reference "
        f"{reference[j]:.4f} rad){also}",
        joint=name,
        kind="tracking",
        value=float(error[j]),
        limit=float(limits.tracking_error_max[j]),
    )
