"""Tracking metrics of one iteration: max tracking error rate (eq. (46)) and errors in rad.

All functions are pure, on arrays of shape (T, n) (n = 7 joints), in rad.

Eq. (46) divides the tracking error by ``|y_d(t)|``. Several joints of the paper's postures sit at
0 rad (A1, A3, A5, A7 of the start posture ``[0, 0.64, 0, -1.04, 0, 1.46, 0]``), so the raw ratio
is unbounded there: a 1 mrad error at ``y_d = 1e-6`` rad would read as a rate of 1000. The
denominator is therefore ``max(|y_d(t)|, rate_floor)``: where the desired angle is at least
``rate_floor`` the value is exactly the paper's; below it the error is measured against
``rate_floor`` instead. With the default of 0.05 rad (2.9 deg) a joint that stays near zero reads
as its error in units of 0.05 rad. Compare rates only between runs with the same floor.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "DEFAULT_RATE_FLOOR",
    "IterationMetrics",
    "converged",
    "iteration_metrics",
    "max_tracking_error_rate",
]

DEFAULT_RATE_FLOOR = 0.05
"""Default floor [rad] of the eq. (46) denominator."""

_FIELDS = ("max_error_rate", "max_abs_error_rad", "rms_error_rad")


def _frozen(values: ArrayLike, name: str) -> NDArray[np.float64]:
    array = np.array(values, dtype=np.float64)
    if array.ndim != 1:
        raise ValueError(f"{name}: expected one value per joint, got shape {array.shape}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class IterationMetrics:
    """Per-joint tracking metrics of one iteration. Arrays are read-only.

    Attributes
    ----------
    max_error_rate : ndarray, shape (7,), dimensionless
        Max tracking error rate of eq. (46), with the denominator floor (see
        :func:`max_tracking_error_rate`).
    max_abs_error_rad : ndarray, shape (7,), [rad]
        ``max_t |y(t) - y_d(t)|``.
    rms_error_rad : ndarray, shape (7,), [rad]
        ``sqrt(mean_t (y(t) - y_d(t))**2)``.
    """

    max_error_rate: NDArray[np.float64]
    max_abs_error_rad: NDArray[np.float64]
    rms_error_rad: NDArray[np.float64]

    def __post_init__(self) -> None:
        for name in _FIELDS:
            object.__setattr__(self, name, _frozen(getattr(self, name), name))
        shapes = {getattr(self, name).shape for name in _FIELDS}
        if len(shapes) != 1:
            raise ValueError(f"metrics arrays differ in shape: {sorted(shapes)}")

    def to_dict(self) -> dict[str, list[float]]:
        """The metrics as lists of floats (JSON-ready), keyed by field name."""
        return {name: [float(x) for x in getattr(self, name)] for name in _FIELDS}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> IterationMetrics:
        """Inverse of :meth:`to_dict`.

        Raises
        ------
        ValueError
            If a field is missing or the lists differ in length.
        """
        missing = [name for name in _FIELDS if name not in data]
        if missing:
            raise ValueError(f"metrics: missing field(s) {', '.join(missing)}")
        return cls(*(data[name] for name in _FIELDS))


def _errors(y: ArrayLike, y_d: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    actual = np.asarray(y, dtype=np.float64)
    desired = np.asarray(y_d, dtype=np.float64)
    if actual.ndim != 2 or actual.shape != desired.shape or actual.shape[0] == 0:
        raise ValueError(
            f"y and y_d: expected equal shapes (T, n) with T >= 1, got {actual.shape} and "
            f"{desired.shape}"
        )
    return actual - desired, desired


def max_tracking_error_rate(
    y: ArrayLike, y_d: ArrayLike, rate_floor: float = DEFAULT_RATE_FLOOR
) -> NDArray[np.float64]:
    """Max tracking error rate per joint, eq. (46), with a floor under the denominator.

    ``r_j = max_t |y(t, j) - y_d(t, j)| / max(|y_d(t, j)|, rate_floor)``

    The paper divides by ``|y_d(t)|`` alone. Joints whose desired angle passes through or sits at
    0 rad (several joints of the paper's postures do) make that ratio unbounded, so the
    denominator is floored at ``rate_floor``: wherever ``|y_d| >= rate_floor`` the value is
    exactly eq. (46).

    Parameters
    ----------
    y : array_like, shape (T, n), [rad]
        Measured joint angles of iteration k.
    y_d : array_like, shape (T, n), [rad]
        Desired joint angles.
    rate_floor : float, [rad], > 0
        Smallest denominator.

    Returns
    -------
    ndarray, shape (n,), dimensionless
        NaN for a joint whose ``y`` or ``y_d`` contains NaN.

    Raises
    ------
    ValueError
        On mismatched shapes or a floor that is not a positive finite number.
    """
    if not (math.isfinite(rate_floor) and rate_floor > 0):
        raise ValueError(f"rate_floor: must be > 0 rad, got {rate_floor}")
    error, desired = _errors(y, y_d)
    rate = np.abs(error) / np.maximum(np.abs(desired), rate_floor)  # eq. (46)
    result: NDArray[np.float64] = rate.max(axis=0)
    return result


def iteration_metrics(
    y: ArrayLike, y_d: ArrayLike, *, rate_floor: float = DEFAULT_RATE_FLOOR
) -> IterationMetrics:
    """All metrics of one iteration.

    Parameters
    ----------
    y : array_like, shape (T, n), [rad]
        Measured joint angles.
    y_d : array_like, shape (T, n), [rad]
        Desired joint angles.
    rate_floor : float, [rad], > 0
        Floor of the eq. (46) denominator, see :func:`max_tracking_error_rate`.

    Returns
    -------
    IterationMetrics
    """
    error, _ = _errors(y, y_d)
    return IterationMetrics(
        max_error_rate=max_tracking_error_rate(y, y_d, rate_floor),
        max_abs_error_rad=np.abs(error).max(axis=0),
        rms_error_rad=np.sqrt(np.mean(error**2, axis=0)),
    )


def _below(values: NDArray[np.float64], threshold: float | Sequence[float], name: str) -> bool:
    bound = np.asarray(threshold, dtype=np.float64)
    if bound.shape not in ((), values.shape):
        raise ValueError(f"{name}: expected one value or {values.size}, got shape {bound.shape}")
    bound = np.broadcast_to(bound, values.shape)
    if not np.all(np.isfinite(bound) & (bound >= 0)):
        raise ValueError(f"{name}: thresholds must be finite and >= 0, got {bound.tolist()}")
    return bool(np.all(values <= bound))


def converged(
    metrics: IterationMetrics,
    *,
    max_error_rate: float | Sequence[float] | None = None,
    max_abs_error_rad: float | Sequence[float] | None = None,
) -> bool:
    """Whether every joint is at or below every threshold given.

    Parameters
    ----------
    metrics : IterationMetrics
    max_error_rate : float or sequence of n floats, optional
        Bound on the eq. (46) rate, one for all joints or one per joint.
    max_abs_error_rad : float or sequence of n floats, [rad], optional
        Bound on the max absolute error.

    Returns
    -------
    bool
        False if any joint is above a threshold or its metric is NaN.

    Raises
    ------
    ValueError
        If no threshold is given (there would be nothing to test) or a threshold is negative.
    """
    if max_error_rate is None and max_abs_error_rad is None:
        raise ValueError("converged: give max_error_rate, max_abs_error_rad or both")
    result = True
    if max_error_rate is not None:
        result &= _below(metrics.max_error_rate, max_error_rate, "max_error_rate")
    if max_abs_error_rad is not None:
        result &= _below(metrics.max_abs_error_rad, max_abs_error_rad, "max_abs_error_rad")
    return result
