"""The convergence check of a learning run: identify the plant once, predict the law's growth.

:class:`StabilityMonitor` is what :class:`controller.session.LearningSession` asks, around each
iteration, so that the daemon and the experiments identify and predict the same way:

1. :meth:`StabilityMonitor.dither` — the first iteration whose input moves (iteration 1 with
   u_1 = y_d; 2 after the paper's constant u_1, because at rest Coulomb friction holds the joints
   and the response identified there is another one) carries a seeded ±``dither_rad`` binary
   dither (:func:`controller.laws.identification.binary_dither`) on top of the law's input.
2. :meth:`StabilityMonitor.learning_data` — after it, the response is identified from that
   iteration alone (:func:`~controller.laws.identification.identify_iteration`); the law is told
   the input without the dither and learns from the outputs without the dither's identified
   response, and its state carries the identified Markov parameters (``LawState.with_model``)
   for laws that use them (UCHAILC with ``innovation="model"``).
3. :meth:`StabilityMonitor.evaluate` — after every update (the law's gains change), the frozen
   law's growth per joint on the identified response, in two figures:

   * the **predicted growth** (what the daemon reports and stops on): what a measurement over
     the iterations k + 11 .. k + 24 will see, the frozen law's map run forward in the time
     domain from the error just measured, through the engine's guard (``limits``, the
     ``saturate`` policy), with a fresh error of the identification's residual size in every
     iteration, on the per-joint response (with ``speed_scheduled``, on the speed-scheduled
     one of the same iteration, :func:`controller.laws.scheduled.identify_speed_scheduled`, its
     schedule following the projected outputs)
     (:func:`controller.laws.predictor.projected_growth`);
   * the **asymptotic growth**: max over ω of the spectral radius of the map
     (:func:`controller.laws.predictor.predict_stability`), what an error component is
     multiplied by once the law's memory has settled, without the guard.

   For NOILC both are its own prediction (:func:`controller.laws.noilc.predicted_growth`, its
   lifted map over iterations 10-20 where the frequency form flags a joint).

A law that adds its own identification dither (NOILC) gets none from here; its iteration is
identified as it ran. The measured accuracy of the prediction is in docs/laws.md
("Identification and the convergence predictor").
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.engine import IterationData
from controller.laws import LawState, LearningLaw, Mfailc, Uchailc
from controller.laws.identification import (
    IdentificationError,
    ImpulseResponse,
    binary_dither,
    identify_iteration,
)
from controller.laws.noilc import Noilc, predicted_growth
from controller.laws.predictor import predict_stability, projected_growth
from controller.laws.scheduled import SpeedScheduledResponse, identify_speed_scheduled
from controller.log import get_logger
from controller.safety import GuardPolicy, SafetyLimits, guard_input

__all__ = ["MOVING_RAD", "Stability", "StabilityMonitor", "unit_warnings"]

log = get_logger(__name__)

MOVING_RAD = 0.01
"""An input moves when some joint's range over the iteration exceeds this, rad."""
FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Stability:
    """What the daemon reports as ``stability`` and records with each iteration.

    Attributes
    ----------
    predicted_growth : float or None
        The frozen law's per-iteration growth of the error on its worst joint as a measurement
        over the next iterations will see it (the projection through the guard, see the module
        docstring); None until identified (or for a law the predictor does not know).
    worst_joint : int or None
        1-based joint number (A1..A7) of ``predicted_growth``.
    identified_at : int or None
        The iteration the response was identified from.
    per_joint : tuple of float
        The predicted growth of every joint (empty until identified).
    asymptotic_growth : float or None
        The frozen law's asymptotic growth (spectral radius) on its worst joint; None where it
        is not known.
    asymptotic_per_joint : tuple of float
        The asymptotic growth of every joint.
    """

    predicted_growth: float | None = None
    worst_joint: int | None = None
    identified_at: int | None = None
    per_joint: tuple[float, ...] = ()
    asymptotic_growth: float | None = None
    asymptotic_per_joint: tuple[float, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """``{"predicted_growth", "worst_joint", "identified_at"}`` plus ``per_joint`` and the
        asymptotic figures."""
        return {
            "predicted_growth": self.predicted_growth,
            "worst_joint": self.worst_joint,
            "identified_at": self.identified_at,
            "per_joint": list(self.per_joint),
            "asymptotic_growth": self.asymptotic_growth,
            "asymptotic_per_joint": list(self.asymptotic_per_joint),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> Stability:
        """Back from :meth:`to_dict` (as stored with an iteration); None gives the unknown."""
        if not data:
            return cls()
        growth, joint, at, asymptotic = (
            data.get("predicted_growth"),
            data.get("worst_joint"),
            data.get("identified_at"),
            data.get("asymptotic_growth"),
        )
        return cls(
            predicted_growth=None if growth is None else float(growth),
            worst_joint=None if joint is None else int(joint),
            identified_at=None if at is None else int(at),
            per_joint=tuple(float(g) for g in data.get("per_joint", ())),
            asymptotic_growth=None if asymptotic is None else float(asymptotic),
            asymptotic_per_joint=tuple(float(g) for g in data.get("asymptotic_per_joint", ())),
        )

    def divergence(self, margin: float) -> str | None:
        """The fault reason when either figure says the law grows by more than 1 + ``margin``.

        The predicted growth (the projection) is what the next iterations will measure; the
        asymptotic growth is what the law does once its growing mode dominates, which a window
        that ends too early, or a guard that saturates the growing input, can hide from the
        projection. A law that grows until the guard holds it is not a law to run on a patient,
        so either figure above the bound stops the run: ``predicted divergence (growth 1.21 on
        A5)``, or ``predicted divergence (asymptotic growth 1.32 on A3)`` where only the
        asymptotic figure is above it.
        """
        bound = 1.0 + margin
        projected, worst = self.predicted_growth, self.worst_joint
        if projected is not None and worst is not None and projected > bound:
            return f"predicted divergence (growth {projected:.2f} on A{worst})"
        if not self.asymptotic_per_joint:
            return None
        asymptotic, joint = _worst(np.array(self.asymptotic_per_joint))
        if asymptotic is not None and joint is not None and asymptotic > bound:
            return f"predicted divergence (asymptotic growth {asymptotic:.2f} on A{joint})"
        return None


class StabilityMonitor:
    """Identification and prediction for one learning run (see the module docstring).

    Parameters
    ----------
    dither_rad : float, rad, >= 0
        Amplitude of the identification dither; 0 switches identification (and the prediction)
        off.
    seed : int
        Seed of the dither.
    limits : SafetyLimits, optional
        The limits the engine's guard saturates every input to (``safety.guard_policy:
        saturate``); the predicted growth runs the projection through the same guard. None: no
        guard in the projection (a ``refuse`` policy refuses the input instead).
    speed_scheduled : bool
        Project on the speed-scheduled response of the identification iteration
        (:func:`controller.laws.scheduled.identify_speed_scheduled`) instead of the per-joint one.
        Off by default: on the recorded runs it predicts better, on other dither draws worse
        (docs/laws.md, "What the per-joint model misses").
    """

    def __init__(
        self,
        dither_rad: float,
        seed: int = 0,
        limits: SafetyLimits | None = None,
        speed_scheduled: bool = False,
    ) -> None:
        if not np.isfinite(dither_rad) or dither_rad < 0.0:
            raise ValueError(f"dither_rad: expected a finite value >= 0, got {dither_rad!r}")
        self.dither_rad = dither_rad
        self.seed = seed
        self.limits = limits
        self.speed_scheduled = speed_scheduled
        self.response: ImpulseResponse | None = None
        self.scheduled: SpeedScheduledResponse | None = None
        self.identified_at: int | None = None
        self.last = Stability()
        self._learned: tuple[LawState, FloatArray] | None = None

    def _identifying(self, state: LawState) -> bool:
        moving = float(np.ptp(np.asarray(state.u), axis=0).max()) > MOVING_RAD
        return self.dither_rad > 0.0 and self.response is None and moving

    def dither(self, law: LearningLaw, state: LawState) -> FloatArray | None:
        """The dither to add to ``state.u`` in iteration ``state.k``, shape (T, n) rad, or None."""
        if not self._identifying(state) or isinstance(law, Noilc):
            return None
        n_samples, n_joints = state.u.shape
        return binary_dither(n_samples, n_joints, self.dither_rad, seed=self.seed)

    def learning_data(
        self, law: LearningLaw, state: LawState, data: IterationData, dither: FloatArray | None
    ) -> tuple[LawState, FloatArray]:
        """The state (told the input the law meant) and the outputs the law learns from.

        Identifies the response when this iteration was the identification iteration.
        """
        told = np.asarray(data.u_sent) - (0.0 if dither is None else dither)
        learned_state, y = state.with_input(told), np.asarray(data.y)
        self._learned = (learned_state, y)
        if not self._identifying(state):
            return learned_state, y
        try:
            response = identify_iteration(data.u_sent, data.y)
        except IdentificationError as exc:
            log.warning("stability.unidentified", k=state.k, error=str(exc))
            return learned_state, y
        self.response, self.identified_at = response, state.k
        if self.speed_scheduled:
            try:
                self.scheduled = identify_speed_scheduled(data.u_sent, data.y, response)
            except IdentificationError as exc:
                log.warning("stability.unscheduled", k=state.k, error=str(exc))
        log.info(
            "stability.identified",
            k=state.k,
            residual=np.round(response.residual, 3).tolist(),
            gain=np.round(response.dc_gain, 3).tolist(),
            reliable=response.reliable,
            held_out=None
            if self.scheduled is None
            else np.round(self.scheduled.held_out_plain, 3).tolist(),
            held_out_scheduled=None
            if self.scheduled is None
            else np.round(self.scheduled.held_out, 3).tolist(),
        )
        if dither is not None:
            y = y - response.output_change(dither)
        if not isinstance(law, Noilc):
            learned_state = learned_state.with_model(response.markov, response.noise_std)
        self._learned = (learned_state, y)
        return learned_state, y

    def guard_for(self, y: FloatArray) -> Callable[[FloatArray], FloatArray] | None:
        """The engine's guard for an iteration starting where ``y`` (T, n) did, or None."""
        limits = self.limits
        if limits is None:
            return None
        start = np.asarray(y[0], dtype=np.float64)

        def guard(u: FloatArray) -> FloatArray:
            return guard_input(u, start, limits, GuardPolicy.SATURATE)[0]

        return guard

    def evaluate(self, law: LearningLaw, state: LawState) -> Stability:
        """The prediction for the law's next updates from ``state`` (None fields until known).

        ``state`` is the law's state after its update from the iteration :meth:`learning_data`
        last prepared; the predicted growth is projected from that iteration's error (module
        docstring). Without such an iteration (``evaluate`` called on its own) the predicted
        growth is the asymptotic one.
        """
        if isinstance(law, Uchailc) and state.k == 3:
            for message in unit_warnings(law, state):
                log.warning("law.units", k=state.k, message=message)
        response = self.response
        if response is None:
            self.last = Stability()
            return self.last
        if isinstance(law, Mfailc | Uchailc):
            asymptotic = predict_stability(law, state, response).per_joint
            per_joint = asymptotic
            learned = self._learned
            if learned is not None and learned[0].k + 1 == state.k:
                before, y = learned
                per_joint = projected_growth(
                    law,
                    before,
                    y,
                    response,
                    guard=self.guard_for(y),
                    noise=response.noise_std,
                    plant=self.scheduled,
                )
        elif isinstance(law, Noilc) and state.k >= 2:
            per_joint = predicted_growth(law, state, response)[0]
            asymptotic = per_joint
        else:
            self.last = Stability(identified_at=self.identified_at)
            return self.last
        growth, worst = _worst(per_joint)
        self.last = Stability(
            predicted_growth=growth,
            worst_joint=worst,
            identified_at=self.identified_at,
            per_joint=tuple(float(g) for g in per_joint),
            asymptotic_growth=_worst(asymptotic)[0],
            asymptotic_per_joint=tuple(float(g) for g in asymptotic),
        )
        return self.last


def _worst(per_joint: FloatArray) -> tuple[float | None, int | None]:
    """The largest finite value of ``per_joint`` (n,) and its 1-based joint, or (None, None)."""
    finite = np.where(np.isfinite(per_joint), per_joint, -np.inf)
    worst = int(np.argmax(finite))
    if not np.isfinite(per_joint[worst]):
        return None, None
    return float(per_joint[worst]), worst + 1


HELD_OFF_WEIGHT = 0.9
"""Weight of the newest iteration above which UCHAILC's repetitive compensation counts as off
(its average is then at most 0.1 of the past, docs/laws.md "UCHAILC with its compensation on")."""


def unit_warnings(law: Uchailc, state: LawState) -> list[str]:
    """Where UCHAILC's weights are far from the size of the signals they weigh, per the paper's
    units (its simulation's outputs are O(1); a robot's input changes are mrad).

    Checked on the last input change Δu = u_k - u_{k-1} and the current Δd̂ of ``state``:
    Δu² below δ2/100 (φ̂ cannot adapt: (15)/(25) move it by at most Δu²/δ2 of the way), and 2d̄
    above 100 times the largest |Δd̂| (reset (19) never fires). The second is not checked while
    the repetitive compensation's Kalman weight (``model_error``) still holds it off (every
    joint's weight of the next update above ``HELD_OFF_WEIGHT``): Δd̂ is then near 0 by design.
    """
    messages = []
    if state.past_inputs:
        du = np.asarray(state.u) - np.asarray(state.past_inputs[0])
        typical = float(np.sqrt(np.mean(du * du)))
        delta2 = float(np.min(np.asarray(law.params.delta2))) * law.params.delta_unit**2
        if typical * typical < delta2 / 100.0:
            messages.append(
                f"delta2 = {delta2:g} is {delta2 / max(typical * typical, 1e-300):.0f}x the "
                f"typical Δu² ({typical:.2g} rad RMS): φ̂ will hardly adapt"
            )
    largest = float(np.abs(np.asarray(state.dd)).max())
    d_bar = float(np.min(law.d_bar(state, np.asarray(law.params.d_bar, dtype=np.float64))))
    held_off = (
        law.params.disturbance == "repetitive"
        and state.average_weight is not None
        and float(np.min(law.average_weight(state))) > HELD_OFF_WEIGHT
    )
    if law.params.compensation and not held_off and largest > 0.0 and 2.0 * d_bar > 100.0 * largest:
        messages.append(
            f"2 d_bar = {2 * d_bar:g} is {2 * d_bar / largest:.0f}x the largest |Δd̂| "
            f"({largest:.2g}): reset (19) will not fire"
        )
    return messages
