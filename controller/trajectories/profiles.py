"""Minimum-jerk time scaling, the smooth start and stop used by every trajectory here.

``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` goes from 0 to 1 on [0, 1] with zero first and second
derivatives at both ends (Flash and Hogan's model of human point-to-point movements).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["hold_ends", "minimum_jerk"]


def minimum_jerk(tau: ArrayLike) -> NDArray[np.float64]:
    """Minimum-jerk progress on [0, 1], clipped to 0 before and 1 after.

    Parameters
    ----------
    tau : array_like
        Normalised time.

    Returns
    -------
    ndarray
        ``10 tau^3 - 15 tau^4 + 6 tau^5``, same shape as ``tau``.
    """
    s = np.clip(np.asarray(tau, dtype=np.float64), 0.0, 1.0)
    return np.asarray(s**3 * (10.0 + s * (-15.0 + 6.0 * s)), dtype=np.float64)


def hold_ends(t: ArrayLike, values: ArrayLike, blend: float) -> NDArray[np.float64]:
    """Blend a sampled curve into its end values, so that it starts and ends at rest.

    Over the first ``blend`` seconds the curve is ``v(0) + s(t / blend) (v(t) - v(0))`` and
    symmetrically over the last, with ``s`` the minimum-jerk progress: the result keeps ``v(0)``
    and ``v(T)`` and has zero velocity and acceleration there; between the windows it is
    unchanged.

    Parameters
    ----------
    t : array_like, shape (T,), s
        Sample times, increasing.
    values : array_like, shape (T, D)
        The curve.
    blend : float, s
        Window length at each end; at most half the curve's duration.

    Returns
    -------
    ndarray, shape (T, D)
    """
    times = np.asarray(t, dtype=np.float64)
    curve = np.asarray(values, dtype=np.float64)
    span = float(times[-1] - times[0])
    if not 0.0 < blend <= span / 2.0:
        raise ValueError(f"blend must be in (0, {span / 2.0}] s, got {blend}")
    rise = minimum_jerk((times - times[0]) / blend)[:, None]
    fall = minimum_jerk((times[-1] - times) / blend)[:, None]
    held = curve[0] + rise * (curve - curve[0])
    return np.asarray(curve[-1] + fall * (held - curve[-1]), dtype=np.float64)
