"""The 3-circle task of Section IV-B: the flange goes round a circle several times.

The orientation of the flange is held constant. The angle travelled along the circle follows a
cruise at constant speed between a smooth start and a smooth stop: over each ramp the angular
speed rises (or falls) along a minimum-jerk profile, so speed and acceleration are zero at both
ends and continuous everywhere, and the loops in the middle are travelled at one constant speed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.trajectories.trajectory import sample_times

__all__ = ["Circle", "circle_positions", "circle_start_phase", "phase_profile"]


@dataclass(frozen=True)
class Circle:
    """A circle in the robot's base frame.

    Attributes
    ----------
    centre : ndarray, shape (3,), m
    radius : float, m
    normal : ndarray, shape (3,)
        Unit normal of the circle's plane; the motion turns counter-clockwise about it.
    """

    centre: NDArray[np.float64]
    radius: float
    normal: NDArray[np.float64]

    def __post_init__(self) -> None:
        centre = np.asarray(self.centre, dtype=np.float64)
        normal = np.asarray(self.normal, dtype=np.float64)
        if centre.shape != (3,) or normal.shape != (3,):
            raise ValueError("centre and normal must have shape (3,)")
        if not self.radius > 0.0:
            raise ValueError(f"radius must be positive, got {self.radius}")
        length = float(np.linalg.norm(normal))
        if length < 1e-9:
            raise ValueError("normal must not be zero")
        object.__setattr__(self, "centre", centre)
        object.__setattr__(self, "normal", normal / length)

    def point(self, phase: ArrayLike, start_phase: float = 0.0) -> NDArray[np.float64]:
        """Points on the circle.

        Parameters
        ----------
        phase : array_like, shape (T,), rad
            Angle travelled from the start point.
        start_phase : float, rad
            Angle of the start point in the plane's basis (see :meth:`basis`).

        Returns
        -------
        ndarray, shape (T, 3), m
        """
        u, v = self.basis()
        angle = np.asarray(phase, dtype=np.float64)[:, None] + start_phase
        return self.centre + self.radius * (np.cos(angle) * u + np.sin(angle) * v)

    def basis(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Orthonormal in-plane axes (u, v) with u x v = normal; u as close to base x as can be."""
        reference = np.array([1.0, 0.0, 0.0])
        if abs(float(self.normal @ reference)) > 0.9:
            reference = np.array([0.0, 1.0, 0.0])
        u = reference - (reference @ self.normal) * self.normal
        u /= np.linalg.norm(u)
        return u, np.cross(self.normal, u)


def phase_profile(
    t: ArrayLike, total_angle: float, duration: float, ramp: float
) -> NDArray[np.float64]:
    """Angle travelled at times t: minimum-jerk speed ramps around a constant-speed cruise.

    Parameters
    ----------
    t : array_like, shape (T,), s
        Times in [0, duration].
    total_angle : float, rad
        Angle at ``t = duration`` (2 pi times the number of loops).
    duration : float, s
        Length of the motion.
    ramp : float, s
        Length of the speed-up and of the slow-down, at most half the duration.

    Returns
    -------
    ndarray, shape (T,), rad
        From 0 to ``total_angle``, with zero speed and acceleration at both ends.
    """
    if not 0.0 < ramp <= duration / 2.0:
        raise ValueError(f"ramp must be in (0, duration/2], got {ramp} s for {duration} s")
    times = np.clip(np.asarray(t, dtype=np.float64), 0.0, duration)
    speed = total_angle / (duration - ramp)  # each ramp covers half of ramp * speed

    def ramp_angle(elapsed: NDArray[np.float64]) -> NDArray[np.float64]:
        # integral of the minimum-jerk speed-up 10 s^3 - 15 s^4 + 6 s^5 over [0, elapsed/ramp]
        s = np.clip(elapsed / ramp, 0.0, 1.0)
        return speed * ramp * s**4 * (2.5 + s * (-3.0 + s))

    cruise = speed * (np.clip(times, ramp, duration - ramp) - ramp)
    return (
        ramp_angle(times)
        + cruise
        + np.where(times > duration - ramp, speed * ramp / 2.0 - ramp_angle(duration - times), 0.0)
    )


def circle_start_phase(circle: Circle, point: ArrayLike) -> tuple[float, float]:
    """Angle of the circle point nearest a given point, and the distance between them.

    Parameters
    ----------
    circle : Circle
    point : array_like, shape (3,), m

    Returns
    -------
    phase : float, rad
        Angle in the plane's basis (:meth:`Circle.basis`).
    distance : float, m
        From ``point`` to the circle.
    """
    u, v = circle.basis()
    offset = np.asarray(point, dtype=np.float64) - circle.centre
    phase = float(np.arctan2(offset @ v, offset @ u))
    nearest = circle.point(np.zeros(1), phase)[0]
    return phase, float(np.linalg.norm(nearest - np.asarray(point, dtype=np.float64)))


def circle_positions(
    circle: Circle,
    loops: float,
    duration: float,
    ramp: float,
    rate: float,
    start_phase: float = 0.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Sampled positions of the circle task.

    Parameters
    ----------
    circle : Circle
    loops : float
        Number of turns (3 in the paper).
    duration : float, s
    ramp : float, s
        Speed-up and slow-down time (:func:`phase_profile`).
    rate : float, Hz
        Sampling rate; ``duration * rate`` must be a whole number.
    start_phase : float, rad
        Where on the circle to start (:func:`circle_start_phase`).

    Returns
    -------
    t : ndarray, shape (T,), s
        ``0, 1/rate, ..., duration``.
    positions : ndarray, shape (T, 3), m
    """
    t = sample_times(duration, rate)
    phase = phase_profile(t, 2.0 * np.pi * loops, duration, ramp)
    return t, circle.point(phase, start_phase)
