"""KST Cartesian values <-> homogeneous transforms, and the wrench at the tool centre point.

On the wire a Cartesian pose is six numbers ``x, y, z`` (mm) and KUKA ``A, B, C`` (rad,
``R = Rz(A) Ry(B) Rx(C)``, :mod:`kstpy.kinematics_frames`); the arm and the kinematics work with
4x4 transforms in metres. ``TFtrans`` gives the tool (TCP) as the same six numbers, relative to the
flange.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kstpy.kinematics_frames import abc_from_matrix, matrix_from_abc

__all__ = ["kuka_from_transform", "transform_from_kuka", "wrench_in_tcp_frame"]

MM_PER_M = 1000.0


def transform_from_kuka(values: ArrayLike) -> NDArray[np.float64]:
    """Transform of six KST values ``(x, y, z, a, b, c)``.

    Parameters
    ----------
    values : array_like, shape (6,)
        Position in mm, then KUKA A, B, C in rad.

    Returns
    -------
    ndarray, shape (4, 4)
        Homogeneous transform, translation in metres.
    """
    v = np.asarray(values, dtype=np.float64).reshape(6)
    transform = np.eye(4)
    transform[:3, :3] = matrix_from_abc(float(v[3]), float(v[4]), float(v[5]))
    transform[:3, 3] = v[:3] / MM_PER_M
    return transform


def kuka_from_transform(transform: NDArray[np.float64]) -> NDArray[np.float64]:
    """The six KST values ``(x, y, z, a, b, c)`` of a transform (see :func:`transform_from_kuka`).

    Parameters
    ----------
    transform : ndarray, shape (4, 4)
        Homogeneous transform, translation in metres.

    Returns
    -------
    ndarray, shape (6,)
        Position in mm, then KUKA A, B, C in rad.
    """
    a, b, c = abc_from_matrix(transform[:3, :3])
    values = np.empty(6)
    values[:3] = transform[:3, 3] * MM_PER_M
    values[3:] = (a, b, c)
    return values


def wrench_in_tcp_frame(
    wrench_at_flange: NDArray[np.float64],
    flange: NDArray[np.float64],
    tcp: NDArray[np.float64],
) -> NDArray[np.float64]:
    """The external wrench moved to the TCP and expressed in the TCP frame.

    Sunrise's ``getExternalForceTorque(tcpFrame)`` measures at the TCP and, with one argument,
    uses the TCP frame's orientation too; KST's ``Eef_force``, ``Eef_moment`` and
    ``...EEfFrelEEF_`` replies carry it.

    Parameters
    ----------
    wrench_at_flange : ndarray, shape (6,)
        Force (N) then moment (N m) at the flange origin, base-frame components.
    flange, tcp : ndarray, shape (4, 4)
        Flange and TCP poses in the base frame, metres.

    Returns
    -------
    ndarray, shape (6,)
        Force (N) then moment (N m) at the TCP origin, TCP-frame components.
    """
    force = wrench_at_flange[:3]
    moment_at_tcp = wrench_at_flange[3:] + np.cross(flange[:3, 3] - tcp[:3, 3], force)
    rotation_t = tcp[:3, :3].T
    return np.concatenate([rotation_t @ force, rotation_t @ moment_at_tcp])
