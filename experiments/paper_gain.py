"""The learning gain the paper's Table I implies, and the MFAILC φ̂1 that gives it.

Table I (:data:`experiments.paper_tables.TABLE_I`) decays geometrically: on the circle, a
least-squares line through log r_k over k = 5..40 has a slope of 0.905-0.920 per iteration on every
joint (median 0.918). A fixed linear ILC u_{k+1} = u_k + L e_k on a plant of gain G contracts the
error by 1 - L G per iteration; a position servo has G = 1 at low frequency, so the paper's runs
learned with L of about 0.08. MFAILC's gain is L = ρ φ̂ / (λ + φ̂²) (its input update); with φ̂
frozen at φ̂1 (its estimate hardly moves when μ is large against Δu²), the φ̂1 that gives
1 - L = c is the larger root of (1 - c) φ̂² - ρ φ̂ + (1 - c) λ = 0.

The line through all five r_k has a free intercept. The quantity the calibration compares is the
decay r_k / r_5, whose line passes through 1 at k = 5: :func:`decay_contraction` fits that line
(least squares on log(r_k / r_5) over k = 10..40, through the origin at k = 5). On Table I's
circle it gives 0.904-0.920 per joint, median 0.914 (φ̂1 7.01 instead of 7.35): r_5 sits 2-22 %
above the free line on every joint, so the anchored fit is faster.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from experiments.paper_tables import TABLE_I

__all__ = [
    "contraction",
    "decay_contraction",
    "implied_phi1",
    "learning_gain",
    "paper_contraction",
    "paper_decay_contraction",
]


def contraction(rates: Mapping[int, float]) -> float:
    """Per-iteration factor of a geometric decay fitted to r_k (least squares on log r_k).

    Parameters
    ----------
    rates : mapping of iteration k -> r_k > 0, at least two entries.
    """
    k = np.array(sorted(rates), dtype=np.float64)
    log_r = np.log([rates[int(i)] for i in k])
    slope = float(np.polyfit(k, log_r, 1)[0])
    return float(np.exp(slope))


def decay_contraction(rates: Mapping[int, float]) -> float:
    """Per-iteration factor c of the decay r_k / r_1st = c^(k - 1st) through the first entry.

    Least squares on log(r_k / r_1st) against k - 1st with no intercept, 1st the smallest k.

    Parameters
    ----------
    rates : mapping of iteration k -> r_k > 0, at least two entries.
    """
    k = np.array(sorted(rates), dtype=np.float64)
    steps = k[1:] - k[0]
    log_decay = np.log([rates[int(i)] / rates[int(k[0])] for i in k[1:]])
    return float(np.exp(steps @ log_decay / (steps @ steps)))


def paper_decay_contraction(task: str = "circle") -> float:
    """Median over joints of the per-joint :func:`decay_contraction` of the paper's Table I."""
    return float(np.median([decay_contraction(rates) for rates in TABLE_I[task].values()]))


def paper_contraction(task: str = "circle") -> float:
    """Median over joints of the per-joint :func:`contraction` of the paper's Table I."""
    return float(np.median([contraction(rates) for rates in TABLE_I[task].values()]))


def learning_gain(phi: float, rho: float, lam: float) -> float:
    """MFAILC's gain L = ρ φ̂ / (λ + φ̂²) at a frozen φ̂."""
    return rho * phi / (lam + phi**2)


def implied_phi1(contraction_factor: float, rho: float, lam: float) -> float:
    """The φ̂1 at which MFAILC (ρ, λ) contracts by ``contraction_factor`` on a unit-gain plant.

    Raises
    ------
    ValueError
        If no φ̂ gives that contraction (1 - c must be in (0, ρ / (2 √λ)]).
    """
    gain = 1.0 - contraction_factor
    discriminant = rho**2 - 4.0 * gain**2 * lam
    if gain <= 0.0 or discriminant < 0.0:
        raise ValueError(
            f"contraction {contraction_factor:g}: MFAILC with rho {rho:g}, lam {lam:g} cannot "
            f"reach a gain of {gain:g}"
        )
    return float((rho + np.sqrt(discriminant)) / (2.0 * gain))
