"""A per-joint response that depends on the joint's speed, identified from one dithered iteration.

The per-joint response of :mod:`controller.laws.identification` is the same everywhere along the
trajectory and at every amplitude. On the simulated arm it is not: where a joint moves slowly a
Coulomb friction's steep slope acts as a large damping on a small input change, where it moves
fast it does not, and a growing error changes the speed (docs/laws.md, "What the per-joint model
misses").
The speed-scheduled response adds that dependence, per joint j:

    Δy_j(t+1) = Σ_i (g_j[i] + s_j(t+1) f_j[i]) Δu_j(t-i),

s_j(t) the friction schedule of the outputs
(:func:`controller.laws.identification.friction_schedule`: 1 where the joint stands or reverses,
towards 0 above 0.08 rad/s). It is fitted on the same data and bands as the per-joint response
(:class:`controller.laws.coupled.IterationFit`: iteration 1 with its dither, u and y relative to
the start posture, the low band weighted), both FIRs under the TC prior of the per-joint fit's
decay, the ridge ratio chosen by held-out error (4 interleaved folds of 30-sample blocks);
``held_out`` and ``held_out_plain`` are that error with and without f.

The schedule is a property of the outputs: :meth:`SpeedScheduledResponse.at` gives the response
for another iteration's outputs, which is how the predictor's projection lets it follow the
projected error (:func:`controller.laws.predictor.project_errors`).

Measured (docs/laws.md, "What the per-joint model misses"): held out it fits the simulated arm
better than the per-joint model on every joint of every recorded run, and the projection on it
predicts those runs better, but its prediction moves with the dither's draw (A3 0.06-0.09 high
on two other draws), so the daemon projects on the per-joint response unless told otherwise
(:class:`controller.stability.StabilityMonitor` ``speed_scheduled``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike

from controller.laws.coupled import IterationFit, lagged, prior_factor
from controller.laws.identification import (
    IdentificationError,
    ImpulseResponse,
    friction_schedule,
    scheduled_output_change,
)
from controller.laws.state import FloatArray


@dataclass(frozen=True, eq=False)
class SpeedScheduledResponse:
    """Per-joint responses g + s(t) f at the schedule of one iteration's outputs.

    Attributes
    ----------
    markov : ndarray, shape (n_taps, n), rad/rad, g: the response where s = 0 (fast).
    scheduled : ndarray, shape (n_taps, n), rad/rad, f: what s = 1 (at rest) adds to it.
    schedule : ndarray, shape (T, n), s(t) of the outputs the response is taken at.
    held_out : ndarray, shape (n,), normalised held-out residual of the fit (high band).
    held_out_plain : ndarray, shape (n,), the same without f (the per-joint model, same folds).
    noise_std : ndarray, shape (n,), rad, std of the fit's high-band residual.
    """

    markov: FloatArray
    scheduled: FloatArray
    schedule: FloatArray
    held_out: FloatArray
    held_out_plain: FloatArray
    noise_std: FloatArray

    def at(self, y: ArrayLike) -> SpeedScheduledResponse:
        """The same response at the schedule of the outputs ``y`` (T, n) rad."""
        outputs = np.asarray(y, dtype=np.float64)
        if outputs.shape != self.schedule.shape:
            raise ValueError(f"y: expected shape {self.schedule.shape}, got {outputs.shape}")
        return replace(self, schedule=friction_schedule(outputs))

    def output_change(self, du: ArrayLike) -> FloatArray:
        """Predicted output change as measured, out[0] = 0, out[t] = Δy(t), shape (T, n)."""
        inputs = np.asarray(du, dtype=np.float64)
        if inputs.shape != self.schedule.shape:
            raise ValueError(f"du: expected shape {self.schedule.shape}, got {inputs.shape}")
        return scheduled_output_change(self.markov, self.scheduled, self.schedule, inputs)


def identify_speed_scheduled(
    u: ArrayLike, y: ArrayLike, own: ImpulseResponse
) -> SpeedScheduledResponse:
    """Identify g and f per joint from one dithered iteration (see the module docstring).

    Parameters
    ----------
    u : array_like, shape (T, n), rad, the inputs sent (with the dither), as sent.
    y : array_like, shape (T, n), rad, the outputs measured; y[0] is the start posture.
    own : ImpulseResponse, the per-joint fit of the same iteration (its taps and decays).

    Raises
    ------
    IdentificationError
        For arrays of other shapes than (T, own.n_joints), or too short for the taps.
    """
    inputs, outputs = np.asarray(u, dtype=np.float64), np.asarray(y, dtype=np.float64)
    n, taps = own.n_joints, own.n_taps
    if inputs.ndim != 2 or inputs.shape[1] != n or outputs.shape != inputs.shape:
        raise IdentificationError(
            f"u, y: expected two arrays of shape (T, {n}), got {inputs.shape} and {outputs.shape}"
        )
    if inputs.shape[0] - 1 < 2 * taps:
        raise IdentificationError(f"u: T = {inputs.shape[0]} is too short for 2 x {taps} taps")
    start = outputs[:1]
    du, dy = inputs - start, outputs - start
    schedule = friction_schedule(outputs)
    fit = IterationFit(du.shape[0] - 1)
    markov, scheduled = np.zeros((taps, n)), np.zeros((taps, n))
    held_out, held_out_plain, noise_std = (np.zeros(n) for _ in range(3))
    for j in range(n):
        factor = prior_factor(float(own.decay[j]), taps)
        regressors = lagged(du[:-1, j], taps)
        plain = fit.bands(regressors) @ factor
        both = np.hstack([plain, fit.bands(schedule[1:, j : j + 1] * regressors) @ factor])
        target = fit.bands(dy[1:, j])
        held_out_plain[j], _ = fit.held_out(plain, target)
        held_out[j], ratio = fit.held_out(both, target)
        theta, noise_std[j] = fit.solve(both, target, ratio)
        markov[:, j], scheduled[:, j] = factor @ theta[:taps], factor @ theta[taps:]
    return SpeedScheduledResponse(
        markov=markov,
        scheduled=scheduled,
        schedule=schedule,
        held_out=held_out,
        held_out_plain=held_out_plain,
        noise_std=noise_std,
    )
