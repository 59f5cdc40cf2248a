"""How a law reads an iteration: the input at sample t pairs with the output 1 + s samples later.

The laws assume that u(t) acts on y(t+1) (eq. (9)); on a plant whose input-output delay is D
samples, u(t) first shows in y(t+1+D), so the law reads its outputs ``lead = 1 + s`` samples ahead
with the shift s = D. The last ``lead`` inputs have no measured effect inside the iteration; they
pair with the last measured sample, y(T-1), which is held. On a trajectory that ends at rest this
makes the tail of the input learn the final position error, as the samples before it do.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from controller.laws.filters import ZeroPhaseLowpass
from controller.laws.state import FloatArray, LawState


def checked_signal(name: str, values: ArrayLike, n_joints: int, min_samples: int) -> FloatArray:
    """``values`` as a float64 array of shape (T, n_joints) with T >= min_samples, all finite.

    Raises
    ------
    ValueError
        Naming ``name``, if the shape is wrong or a value is not finite.
    """
    out = np.asarray(values, dtype=np.float64)
    if out.ndim != 2 or out.shape[1] != n_joints or out.shape[0] < min_samples:
        raise ValueError(
            f"{name}: expected shape (T, {n_joints}) with T >= {min_samples}, got {out.shape}"
        )
    if not np.isfinite(out).all():
        raise ValueError(f"{name}: contains non-finite values")
    return out


def advance(x: FloatArray, lead: int) -> FloatArray:
    """The signal ``lead`` samples ahead, holding its last sample: out[t] = x[min(t + lead, T-1)].

    Parameters
    ----------
    x : ndarray, shape (T, ...), a signal over time on axis 0.
    lead : int, >= 1, samples to look ahead (1 + s).

    Returns
    -------
    ndarray, shape (T, ...)
    """
    n_samples = x.shape[0]
    out = np.empty_like(x)
    inside = max(n_samples - lead, 0)
    out[:inside] = x[lead:]
    out[inside:] = x[-1]
    return out


@dataclass(frozen=True)
class IterationSignals:
    """What a law learns from after iteration k, all of shape (T, n).

    Attributes
    ----------
    y : the measured outputs y_k, validated, float64.
    e : the tracking error e_k(t+1+s) = y_d(t+1+s) - y_k(t+1+s), eq. (21).
    du : Δu_k(t) = u_k(t) - u_{k-1}(t), zero at k = 1.
    dy : Δy_k(t+1+s) = y_k(t+1+s) - y_{k-1}(t+1+s), zero at k = 1.
    """

    y: FloatArray
    e: FloatArray
    du: FloatArray
    dy: FloatArray


class IterationReader:
    """Checks a law's signals and pairs inputs with outputs ``1 + shift`` samples ahead.

    Parameters
    ----------
    law : name of the law whose states it reads.
    n_joints : number of columns n.
    shift : the shift s, samples.
    update_filter : the law's filter on the learned update, which needs a minimum length; or None.
    """

    def __init__(
        self, law: str, n_joints: int, shift: int, update_filter: ZeroPhaseLowpass | None
    ) -> None:
        self.law = law
        self.n_joints = n_joints
        self.lead = 1 + shift
        self.min_samples = self.lead + 1
        if update_filter is not None:
            self.min_samples = max(self.min_samples, update_filter.min_samples)

    def start(self, u1: ArrayLike, y_d: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """u_1 and y_d checked: shape (T, n), T >= ``min_samples``, finite, the same shape."""
        u = checked_signal("u1", u1, self.n_joints, self.min_samples)
        desired = checked_signal("y_d", y_d, self.n_joints, self.min_samples)
        if desired.shape != u.shape:
            raise ValueError(f"y_d: expected shape {u.shape}, got {desired.shape}")
        return u, desired

    def read(self, state: LawState, y: ArrayLike) -> IterationSignals:
        """The error and the differences of iteration k, from the state holding u_k and y_k."""
        if state.law != self.law:
            raise ValueError(f"state: made by {state.law!r}, not {self.law!r}")
        y_k = checked_signal("y", y, self.n_joints, self.min_samples)
        if y_k.shape != state.u.shape:
            raise ValueError(f"y: expected shape {state.u.shape}, got {y_k.shape}")
        e = advance(state.y_d - y_k, self.lead)  # eq. (21), read at t + 1 + s
        if state.y_prev is None:
            du = np.zeros_like(state.u)
            dy = np.zeros_like(state.u)
        else:
            du = state.u - state.past_inputs[0]
            dy = advance(y_k - state.y_prev, self.lead)
        return IterationSignals(y=y_k, e=e, du=du, dy=dy)
