"""Cartesian poses in the KUKA convention: position in mm, orientation as A, B, C in rad.

KST puts every Cartesian pose on the wire as six numbers ``x_y_z_A_B_C_``: the
TCP position in mm and the KUKA angles in rad, where the rotation matrix is

    R = Rz(A) @ Ry(B) @ Rx(C)

(A about Z, B about the new Y, C about the newest X; equivalently X, Y, Z fixed
angles C, B, A). This module holds the :class:`Pose` value type, the conversions
between A, B, C and rotation matrices, and the geometry of arcs, which the KST
clients compute on the PC and send to the robot as circle motions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "FLANGE",
    "Pose",
    "abc_from_matrix",
    "arc_via_points",
    "matrix_from_abc",
]

_GIMBAL_EPS = 1e-12


def matrix_from_abc(a: float, b: float, c: float) -> NDArray[np.float64]:
    """Rotation matrix of KUKA angles: ``R = Rz(a) @ Ry(b) @ Rx(c)``.

    Parameters
    ----------
    a, b, c : float, rad
        Rotation about Z, then about the new Y, then about the newest X.

    Returns
    -------
    ndarray, shape (3, 3)
        The rotation matrix (columns are the rotated frame's axes in the base frame).
    """
    ca, sa = math.cos(a), math.sin(a)
    cb, sb = math.cos(b), math.sin(b)
    cc, sc = math.cos(c), math.sin(c)
    return np.array(
        [
            [ca * cb, ca * sb * sc - sa * cc, ca * sb * cc + sa * sc],
            [sa * cb, sa * sb * sc + ca * cc, sa * sb * cc - ca * sc],
            [-sb, cb * sc, cb * cc],
        ]
    )


def abc_from_matrix(rotation: ArrayLike) -> tuple[float, float, float]:
    """KUKA angles of a rotation matrix, the inverse of :func:`matrix_from_abc`.

    Parameters
    ----------
    rotation : array_like, shape (3, 3)
        A rotation matrix.

    Returns
    -------
    (a, b, c) : tuple of float, rad
        ``a`` and ``c`` in (-pi, pi], ``b`` in [-pi/2, pi/2]. At the singularity
        ``|b| = pi/2`` only ``a -/+ c`` is defined; then ``c = 0``.

    Raises
    ------
    ValueError
        If ``rotation`` is not of shape (3, 3).
    """
    r = np.asarray(rotation, dtype=float)
    if r.shape != (3, 3):
        raise ValueError(f"rotation must have shape (3, 3), got {r.shape}")
    cos_b = math.hypot(r[0, 0], r[1, 0])
    b = math.atan2(-r[2, 0], cos_b)
    if cos_b > _GIMBAL_EPS:
        return math.atan2(r[1, 0], r[0, 0]), b, math.atan2(r[2, 1], r[2, 2])
    return math.atan2(-r[0, 1], r[1, 1]), b, 0.0


@dataclass(frozen=True)
class Pose:
    """A TCP pose as KST sends it: position in mm, KUKA orientation in rad.

    Attributes
    ----------
    x, y, z : float, mm
        Position in the robot's base (world) frame.
    a, b, c : float, rad
        KUKA orientation angles, ``R = Rz(a) @ Ry(b) @ Rx(c)``.
    """

    x: float
    y: float
    z: float
    a: float
    b: float
    c: float

    @classmethod
    def from_values(cls, values: ArrayLike) -> Pose:
        """Build a pose from six numbers ``(x, y, z, a, b, c)`` in mm and rad.

        Raises
        ------
        ValueError
            If ``values`` does not hold exactly six numbers.
        """
        v = np.asarray(values, dtype=float).reshape(-1)
        if v.shape != (6,):
            raise ValueError(f"a pose has 6 values (x, y, z, a, b, c), got {v.shape[0]}")
        return cls(float(v[0]), float(v[1]), float(v[2]), float(v[3]), float(v[4]), float(v[5]))

    @classmethod
    def from_matrix(cls, transform: ArrayLike) -> Pose:
        """Build a pose from a homogeneous transform whose translation is in mm.

        Parameters
        ----------
        transform : array_like, shape (4, 4)
            ``[[R, p], [0, 1]]`` with ``p`` in mm.

        Raises
        ------
        ValueError
            If ``transform`` is not of shape (4, 4).
        """
        t = np.asarray(transform, dtype=float)
        if t.shape != (4, 4):
            raise ValueError(f"transform must have shape (4, 4), got {t.shape}")
        a, b, c = abc_from_matrix(t[:3, :3])
        return cls(float(t[0, 3]), float(t[1, 3]), float(t[2, 3]), a, b, c)

    @property
    def position(self) -> NDArray[np.float64]:
        """ndarray, shape (3,), mm: ``(x, y, z)``."""
        return np.array([self.x, self.y, self.z])

    @property
    def abc(self) -> NDArray[np.float64]:
        """ndarray, shape (3,), rad: ``(a, b, c)``."""
        return np.array([self.a, self.b, self.c])

    def values(self) -> tuple[float, float, float, float, float, float]:
        """The six wire values ``(x, y, z, a, b, c)``, mm and rad."""
        return (self.x, self.y, self.z, self.a, self.b, self.c)

    def rotation(self) -> NDArray[np.float64]:
        """ndarray, shape (3, 3): the orientation as a rotation matrix."""
        return matrix_from_abc(self.a, self.b, self.c)

    def matrix(self) -> NDArray[np.float64]:
        """ndarray, shape (4, 4): the homogeneous transform, translation in mm."""
        t = np.eye(4)
        t[:3, :3] = self.rotation()
        t[:3, 3] = self.position
        return t


FLANGE = Pose(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
"""The identity tool: TCP at the flange (what the server uses without ``TFtrans``)."""


def _rotate_about_axis(
    point: NDArray[np.float64], centre: NDArray[np.float64], axis: NDArray[np.float64], angle: float
) -> NDArray[np.float64]:
    """Rodrigues' rotation of ``point`` about the line through ``centre`` along unit ``axis``."""
    v = point - centre
    cos_t, sin_t = math.cos(angle), math.sin(angle)
    rotated = v * cos_t + np.cross(axis, v) * sin_t + axis * float(axis @ v) * (1.0 - cos_t)
    return np.asarray(centre + rotated, dtype=float)


def arc_via_points(
    start: Pose, centre: Sequence[float] | NDArray[np.float64], axis: ArrayLike, angle: float
) -> tuple[Pose, Pose]:
    """The auxiliary and end points of an arc, for a ``circ`` motion.

    The TCP position is rotated by ``angle`` about the line through ``centre``
    along ``axis`` (right-hand rule); the orientation stays that of ``start``.
    The auxiliary point is the arc's midpoint. Unlike the KST clients, which
    rotate ``start - centre`` as if it were perpendicular to ``axis``, the
    rotation here is exact for any centre on the axis line.

    Parameters
    ----------
    start : Pose
        Current TCP pose (mm, rad).
    centre : array_like, shape (3,), mm
        Any point on the rotation axis.
    axis : array_like, shape (3,)
        Direction of the rotation axis (need not be unit length).
    angle : float, rad
        Arc angle, ``0 < |angle| < 2 pi``.

    Returns
    -------
    (auxiliary, end) : tuple of Pose

    Raises
    ------
    ValueError
        For a zero axis, an angle outside ``0 < |angle| < 2 pi``, or a start
        point on the axis (radius zero).
    """
    c = np.asarray(centre, dtype=float).reshape(3)
    k = np.asarray(axis, dtype=float).reshape(3)
    norm_k = float(np.linalg.norm(k))
    if norm_k == 0.0:
        raise ValueError("arc axis must not be zero")
    if not 0.0 < abs(angle) < 2.0 * math.pi:
        raise ValueError(f"arc angle must satisfy 0 < |angle| < 2 pi, got {angle}")
    k = k / norm_k
    p = start.position
    radial = (p - c) - k * float(k @ (p - c))
    if float(np.linalg.norm(radial)) < 1e-9:
        raise ValueError("the start point lies on the arc axis (radius zero)")
    aux = _rotate_about_axis(p, c, k, angle / 2.0)
    end = _rotate_about_axis(p, c, k, angle)
    abc = (start.a, start.b, start.c)
    return (
        Pose(float(aux[0]), float(aux[1]), float(aux[2]), *abc),
        Pose(float(end[0]), float(end[1]), float(end[2]), *abc),
    )
