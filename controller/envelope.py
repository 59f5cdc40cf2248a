"""The patient-safety envelope: plausible feedback, interaction limits and the workspace.

Pure checks on numpy arrays, called by the engine at every tick (DESIGN section 5, points 3-4;
docs/safety-case.md lists the hazards each one answers). Each raises
:class:`~controller.safety.SafetyViolation` with a ``kind`` the daemon reports:

* :class:`FeedbackCheck` (``kind="implausible"``): a measured position that moved more than the
  arm can (datasheet speed x time since the previous measurement + a margin), or that stays
  frozen while the commands move, is not believed and never used as a target.
* :func:`check_start_posture` (``kind="start_posture"``): the arm must be at the trajectory's
  start, within a tolerance per joint, before an iteration streams.
* :class:`InteractionMonitor` (``kind="interaction"`` or ``"spasm"``): the external joint
  torques, and the flange force estimated from them, against per-patient thresholds, and their
  rate of rise against a spasm rule.
* :class:`Workspace` (``kind="workspace"`` or ``"range_of_motion"``): every target's flange
  position inside a Cartesian box and every joint inside the patient's range of motion, checked
  before the target is sent.

Units: rad, rad/s, N m, N, m, s.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.safety import SafetyViolation, first_outside

__all__ = [
    "FeedbackCheck",
    "InteractionLimits",
    "InteractionMonitor",
    "Workspace",
    "check_start_posture",
    "flange_force",
]

FloatArray = NDArray[np.float64]
FlangePosition = Callable[[FloatArray], FloatArray]
"""q (7,) rad -> flange position (3,) m in the robot's base frame."""

JACOBIAN_STEP = 1e-6
"""rad, finite-difference step of the flange Jacobian in :func:`flange_force`."""


def _deg(rad: float) -> str:
    return f"{math.degrees(rad):.2f} deg"


def check_start_posture(
    measured: ArrayLike, start: ArrayLike, tolerance: float, joint_names: Sequence[str]
) -> None:
    """Refuse to stream unless every joint is within ``tolerance`` rad of the start posture.

    Raises
    ------
    SafetyViolation
        ``kind="start_posture"``, naming every joint outside the tolerance with its offset.
    """
    q = np.asarray(measured, dtype=np.float64)
    offset = q - np.asarray(start, dtype=np.float64)
    bad = ~(np.abs(offset) <= tolerance)  # NaN counts as off
    if not bad.any():
        return
    offsets = ", ".join(
        f"{joint_names[int(j)]} {_deg(float(offset[j]))}" for j in np.flatnonzero(bad)
    )
    worst = int(np.nanargmax(np.abs(offset))) if np.isfinite(offset).any() else 0
    raise SafetyViolation(
        f"start posture: {offsets} off y_d[0] (tolerance {_deg(tolerance)})",
        joint=joint_names[worst],
        kind="start_posture",
        value=float(np.abs(offset[worst])),
        limit=tolerance,
    )


class FeedbackCheck:
    """Believe a measurement only if the arm could have got there.

    Parameters
    ----------
    velocity : ndarray, shape (7,), rad/s
        The fastest the arm can move (the datasheet joint speeds).
    margin : float, rad
        Allowance for sensor noise and timing jitter, added to velocity x elapsed.
    frozen_ticks : int
        This many consecutive bit-identical measurements while the commands moved by more than
        ``frozen_motion`` make the feedback frozen.
    frozen_motion : float, rad
        Largest commanded motion (any joint, over the frozen window) a frozen reading may hide.
    joint_names : sequence of str
    """

    def __init__(
        self,
        velocity: ArrayLike,
        *,
        margin: float,
        frozen_ticks: int,
        frozen_motion: float,
        joint_names: Sequence[str],
    ) -> None:
        self._velocity = np.asarray(velocity, dtype=np.float64)
        self._margin = margin
        self._frozen_ticks = frozen_ticks
        self._frozen_motion = frozen_motion
        self._names = tuple(joint_names)
        self._previous: FloatArray | None = None
        self._same = 0
        self._commanded: list[FloatArray] = []

    def start(self, measured: ArrayLike) -> None:
        """Begin a stream from the measurement ``measured`` (7,) rad (the start posture)."""
        self._previous = np.array(measured, dtype=np.float64)
        self._same = 0
        self._commanded = []

    def check(self, measured: FloatArray, commanded: FloatArray, elapsed: float) -> None:
        """Check one measurement against the previous one.

        Parameters
        ----------
        measured : ndarray, shape (7,), rad
            This tick's measurement.
        commanded : ndarray, shape (7,), rad
            The target sent with this tick.
        elapsed : float, s
            Time since the previous measurement (the robot's time: one period per sample on a
            lockstep simulator).

        Raises
        ------
        SafetyViolation
            ``kind="implausible"``: non-finite, too fast, or frozen.
        """
        assert self._previous is not None, "start() first"
        if not np.all(np.isfinite(measured)):
            j = int(np.flatnonzero(~np.isfinite(measured))[0])
            raise self._violation(f"{self._names[j]} is {measured[j]}", j, float("nan"), 0.0)
        moved = np.abs(measured - self._previous)
        reach = self._velocity * elapsed + self._margin
        ratio = moved / reach
        j = int(np.argmax(ratio))
        if ratio[j] > 1.0:
            raise self._violation(
                f"{self._names[j]} moved {_deg(float(moved[j]))} in {elapsed * 1e3:.1f} ms, "
                f"more than the arm can ({_deg(float(reach[j]))})",
                j,
                float(moved[j]),
                float(reach[j]),
            )
        self._same = self._same + 1 if np.array_equal(measured, self._previous) else 0
        self._commanded = [*self._commanded[-self._frozen_ticks :], commanded.copy()]
        if self._same >= self._frozen_ticks:
            window = np.array(self._commanded)
            motion = np.max(window, axis=0) - np.min(window, axis=0)
            k = int(np.argmax(motion))
            if motion[k] > self._frozen_motion:
                raise self._violation(
                    f"frozen: {self._same + 1} identical readings while {self._names[k]} was "
                    f"commanded through {_deg(float(motion[k]))}",
                    k,
                    float(motion[k]),
                    self._frozen_motion,
                )
        self._previous = measured.copy()

    def _violation(self, detail: str, j: int, value: float, limit: float) -> SafetyViolation:
        return SafetyViolation(
            f"implausible feedback: {detail}",
            joint=self._names[j],
            kind="implausible",
            value=value,
            limit=limit,
        )


@dataclass(frozen=True)
class InteractionLimits:
    """Per-patient thresholds on the forces between the arm and the person.

    Attributes
    ----------
    joint_torque_max : ndarray, shape (7,), N m
        Largest |external torque| per joint.
    flange_force_max : float, N, or None
        Largest |force| at the flange (estimated from the torques); None: not checked.
    spasm_rate : ndarray, shape (7,), N m/s, or None
        A rise of |external torque| faster than this, sustained over two ticks, is a spasm.
    spasm_floor : float, N m
        The spasm rule applies only above this |torque| (so noise on a quiet joint is no spasm).
    """

    joint_torque_max: FloatArray
    flange_force_max: float | None
    spasm_rate: FloatArray | None
    spasm_floor: float


def flange_force(torques: FloatArray, q: FloatArray, flange_position: FlangePosition) -> FloatArray:
    """The force at the flange (3,) N that best explains the external joint torques (7,) N m.

    Solves tau = J_v(q)^T F in the least-squares sense, J_v (3, 7) the flange's translational
    Jacobian (finite differences of ``flange_position``): the estimate the robot's own
    force monitoring makes, without the moment part.
    """
    base = flange_position(q)
    jacobian = np.empty((3, q.size))
    for j in range(q.size):
        shifted = q.copy()
        shifted[j] += JACOBIAN_STEP
        jacobian[:, j] = (flange_position(shifted) - base) / JACOBIAN_STEP
    force, *_ = np.linalg.lstsq(jacobian.T, torques, rcond=None)
    return np.asarray(force, dtype=np.float64)


class InteractionMonitor:
    """Ends the iteration when the patient pushes too hard or a spasm starts.

    Parameters
    ----------
    limits : InteractionLimits
    joint_names : sequence of str
    flange_position : callable, optional
        Needed when ``limits.flange_force_max`` is set.
    """

    def __init__(
        self,
        limits: InteractionLimits,
        joint_names: Sequence[str],
        flange_position: FlangePosition | None = None,
    ) -> None:
        if limits.flange_force_max is not None and flange_position is None:
            raise ValueError("flange_position: needed for the flange force limit")
        self.limits = limits
        self._names = tuple(joint_names)
        self._flange_position = flange_position
        self._history: list[FloatArray] = []
        self.peak_torque = np.zeros(len(self._names))
        """|external torque| per joint, the largest of the stream so far, N m."""
        self.peak_force = 0.0
        """|flange force|, the largest of the stream so far, N."""

    def start(self) -> None:
        """Begin a stream: forget the previous one's torques."""
        self._history = []
        self.peak_torque = np.zeros(len(self._names))
        self.peak_force = 0.0

    def check(self, torques: FloatArray, q: FloatArray, elapsed: float) -> None:
        """Check one tick's external torques (7,) N m at the measured joints q (7,) rad.

        Raises
        ------
        SafetyViolation
            ``kind="interaction"`` over a threshold, ``kind="spasm"`` for a spasm-like rise.
        """
        limits = self.limits
        size = np.abs(torques)
        if not np.all(np.isfinite(torques)):
            raise SafetyViolation(
                f"interaction: external torques not finite: {torques.tolist()}",
                kind="interaction",
            )
        self.peak_torque = np.maximum(self.peak_torque, size)
        torque_max = limits.joint_torque_max
        self._raise_over(
            "interaction",
            size / torque_max,
            size,
            torque_max,
            lambda j: (
                f"interaction: {self._names[j]} external torque {size[j]:.1f} N m over the "
                f"patient's limit {torque_max[j]:.1f} N m"
            ),
        )
        if limits.flange_force_max is not None and self._flange_position is not None:
            force = float(np.linalg.norm(flange_force(torques, q, self._flange_position)))
            self.peak_force = max(self.peak_force, force)
            if force > limits.flange_force_max:
                raise SafetyViolation(
                    f"interaction: flange force {force:.1f} N over the patient's limit "
                    f"{limits.flange_force_max:.1f} N",
                    kind="interaction",
                    value=force,
                    limit=limits.flange_force_max,
                )
        self._history = [*self._history[-2:], size]
        if limits.spasm_rate is None or len(self._history) < 3 or elapsed <= 0:
            return
        oldest, middle, newest = self._history
        rate = (newest - oldest) / (2 * elapsed)
        rising = (newest > middle) & (middle > oldest) & (newest > limits.spasm_floor)
        spasm_rate = limits.spasm_rate
        self._raise_over(
            "spasm",
            np.where(rising, rate / spasm_rate, 0.0),
            rate,
            spasm_rate,
            lambda j: (
                f"spasm: {self._names[j]} external torque rising at {rate[j]:.0f} N m/s "
                f"(limit {spasm_rate[j]:.0f} N m/s), now {newest[j]:.1f} N m"
            ),
        )

    def _raise_over(
        self,
        kind: str,
        ratio: FloatArray,
        value: FloatArray,
        limit: FloatArray,
        message: Callable[[int], str],
    ) -> None:
        """Raise ``SafetyViolation(kind)`` for the joint furthest over its limit, if any.

        ``ratio`` (7,) is each joint's value over its limit (> 1: over); ``value`` and ``limit``
        (7,) are what the violation reports, in the check's unit.
        """
        j = int(np.argmax(ratio))
        if ratio[j] > 1.0:
            raise SafetyViolation(
                message(j),
                joint=self._names[j],
                kind=kind,
                value=float(value[j]),
                limit=float(limit[j]),
            )


class Workspace:
    """Where the flange and the joints may go with this patient.

    Parameters
    ----------
    joint_min, joint_max : ndarray, shape (7,), rad, or None
        The patient's range of motion per joint (inside the guarded robot limits).
    box_min, box_max : ndarray, shape (3,), m, or None
        The flange's allowed box in the robot's base frame.
    flange_position : callable, optional
        Needed with a box.
    joint_names : sequence of str
    """

    def __init__(
        self,
        *,
        joint_min: FloatArray | None,
        joint_max: FloatArray | None,
        box_min: FloatArray | None,
        box_max: FloatArray | None,
        flange_position: FlangePosition | None,
        joint_names: Sequence[str],
    ) -> None:
        if box_min is not None and flange_position is None:
            raise ValueError("flange_position: needed for the workspace box")
        self._joint_min, self._joint_max = joint_min, joint_max
        self._box_min, self._box_max = box_min, box_max
        self._flange_position = flange_position
        self._names = tuple(joint_names)

    @property
    def active(self) -> bool:
        """Whether any check is configured."""
        return self._joint_min is not None or self._box_min is not None

    def check(self, q: FloatArray, *, what: str = "target") -> None:
        """Pass a target (7,) rad or raise before it is sent.

        Raises
        ------
        SafetyViolation
            ``kind="range_of_motion"`` or ``kind="workspace"``.
        """
        if self._joint_min is not None and self._joint_max is not None:
            breach = first_outside(q, self._joint_min, self._joint_max)
            if breach is not None:
                j, limit = breach
                raise SafetyViolation(
                    f"range of motion: {what} {self._names[j]} {_deg(float(q[j]))} outside the "
                    f"patient's range {_deg(float(self._joint_min[j]))} .. "
                    f"{_deg(float(self._joint_max[j]))}",
                    joint=self._names[j],
                    kind="range_of_motion",
                    value=float(q[j]),
                    limit=limit,
                )
        if self._box_min is not None and self._box_max is not None:
            assert self._flange_position is not None
            p = self._flange_position(q)
            outside = (p < self._box_min) | (p > self._box_max)
            if outside.any():
                axis = int(np.flatnonzero(outside)[0])
                name = "xyz"[axis]
                below = bool(p[axis] < self._box_min[axis])
                bound = self._box_min[axis] if below else self._box_max[axis]
                raise SafetyViolation(
                    f"workspace: {what} puts the flange at {name} = {p[axis] * 1e3:.0f} mm, "
                    f"outside {self._box_min[axis] * 1e3:.0f} .. {self._box_max[axis] * 1e3:.0f}"
                    " mm",
                    kind="workspace",
                    value=float(p[axis]),
                    limit=float(bound),
                )
