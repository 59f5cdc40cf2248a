"""How a law pairs the input at sample t with the output 1 + s samples later.

The laws assume that u(t) acts on y(t+1) (eq. (9)); on a plant whose input-output delay is D
samples, u(t) first shows in y(t+1+D), so the law reads its outputs ``lead = 1 + s`` samples ahead
with the shift s = D. The last ``lead`` inputs have no measured effect inside the iteration; they
pair with the last measured sample, y(T-1), which is held. On a trajectory that ends at rest this
makes the tail of the input learn the final position error, as the samples before it do.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def advance(x: NDArray[np.float64], lead: int) -> NDArray[np.float64]:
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
