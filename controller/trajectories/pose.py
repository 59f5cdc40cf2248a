"""Hand and flange poses: the Euler angles of the paper's eq. (1) and homogeneous transforms.

A pose vector is ``xi = (alpha, beta, gamma, px, py, pz)`` as in eq. (2): orientation angles in
rad, position in m. The rotation is ``R = Rz(gamma) Ry(beta) Rx(alpha)`` (eq. (1): its first
column is ``(c_gamma c_beta, s_gamma c_beta, -s_beta)``). The angles are singular at
``beta = +-pi/2``; the hand frames used here keep ``beta`` near 0.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "euler_from_rotation",
    "pose_from_transform",
    "rotation_from_euler",
    "transform",
    "transform_from_pose",
]


def rotation_from_euler(angles: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrices from (alpha, beta, gamma), eq. (1).

    Parameters
    ----------
    angles : array_like, shape (..., 3), rad
        ``(alpha, beta, gamma)``: rotations about x, y and z, applied in that order.

    Returns
    -------
    ndarray, shape (..., 3, 3)
        ``Rz(gamma) Ry(beta) Rx(alpha)``.
    """
    a = np.asarray(angles, dtype=np.float64)
    ca, cb, cg = np.cos(a[..., 0]), np.cos(a[..., 1]), np.cos(a[..., 2])
    sa, sb, sg = np.sin(a[..., 0]), np.sin(a[..., 1]), np.sin(a[..., 2])
    rotation = np.empty((*a.shape[:-1], 3, 3))
    rotation[..., 0, 0] = cg * cb  # eq. (1)
    rotation[..., 0, 1] = cg * sb * sa - sg * ca
    rotation[..., 0, 2] = cg * sb * ca + sg * sa
    rotation[..., 1, 0] = sg * cb
    rotation[..., 1, 1] = sg * sb * sa + cg * ca
    rotation[..., 1, 2] = sg * sb * ca - cg * sa
    rotation[..., 2, 0] = -sb
    rotation[..., 2, 1] = cb * sa
    rotation[..., 2, 2] = cb * ca
    return rotation


def euler_from_rotation(rotation: ArrayLike) -> NDArray[np.float64]:
    """(alpha, beta, gamma) of rotation matrices, the inverse of :func:`rotation_from_euler`.

    Parameters
    ----------
    rotation : array_like, shape (..., 3, 3)
        Rotation matrices.

    Returns
    -------
    ndarray, shape (..., 3), rad
        ``alpha`` and ``gamma`` in (-pi, pi], ``beta`` in [-pi/2, pi/2].
    """
    r = np.asarray(rotation, dtype=np.float64)
    alpha = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    beta = np.arctan2(-r[..., 2, 0], np.hypot(r[..., 0, 0], r[..., 1, 0]))
    gamma = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    return np.stack([alpha, beta, gamma], axis=-1)


def transform(rotation: ArrayLike, translation: ArrayLike) -> NDArray[np.float64]:
    """Homogeneous transforms from rotations and translations.

    Parameters
    ----------
    rotation : array_like, shape (..., 3, 3)
    translation : array_like, shape (..., 3), m

    Returns
    -------
    ndarray, shape (..., 4, 4)
    """
    r = np.asarray(rotation, dtype=np.float64)
    p = np.asarray(translation, dtype=np.float64)
    shape = np.broadcast_shapes(r.shape[:-2], p.shape[:-1])
    result = np.zeros((*shape, 4, 4))
    result[..., :3, :3] = r
    result[..., :3, 3] = p
    result[..., 3, 3] = 1.0
    return result


def transform_from_pose(pose: ArrayLike) -> NDArray[np.float64]:
    """Homogeneous transforms from pose vectors, eq. (1).

    Parameters
    ----------
    pose : array_like, shape (..., 6)
        ``(alpha, beta, gamma, px, py, pz)`` in rad and m, eq. (2).

    Returns
    -------
    ndarray, shape (..., 4, 4)
    """
    xi = np.asarray(pose, dtype=np.float64)
    return transform(rotation_from_euler(xi[..., :3]), xi[..., 3:])


def pose_from_transform(matrix: ArrayLike) -> NDArray[np.float64]:
    """Pose vectors of homogeneous transforms, the inverse of :func:`transform_from_pose`.

    Parameters
    ----------
    matrix : array_like, shape (..., 4, 4)

    Returns
    -------
    ndarray, shape (..., 6)
        ``(alpha, beta, gamma, px, py, pz)`` in rad and m.
    """
    m = np.asarray(matrix, dtype=np.float64)
    return np.concatenate([euler_from_rotation(m[..., :3, :3]), m[..., :3, 3]], axis=-1)
