"""One learning step, written once: engine iteration -> metrics -> law update -> record.

The daemon (:class:`controller.service.Daemon`) and the experiments both run their iterations
through :class:`LearningSession`, so the two cannot drift apart: the same guard, the same
pairing of the input that reached the wire with the outputs measured, the same metrics.

Use::

    session = LearningSession.from_config(config, "uchailc", y_d, model=model)
    state = session.initial_state(u1)                      # or LawState.from_dict(saved)
    async with await kstpy.connect(host, port) as robot:
        for _ in range(10):
            step = await session.step(robot, state, stop=asyncio.Event())
            state = step.state                              # holds u_{k+1}
            print(step.k, step.metrics.max_abs_error_rad)

A step raises what :meth:`controller.engine.IterationEngine.run_iteration` raises
(:class:`~controller.engine.IterationStopped`, :class:`~controller.engine.IterationAborted`,
:class:`~controller.safety.SafetyViolation`, :class:`kstpy.errors.KstError`); the arm is then
held and nothing is learned or recorded from the unfinished iteration.
"""

from __future__ import annotations

import asyncio
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.config import N_JOINTS, Config
from controller.engine import IterationData, IterationEngine, TickCallback
from controller.laws import LawState, LearningLaw, law_from_config
from controller.laws.banded import single_blas_thread
from controller.metrics import IterationMetrics, iteration_metrics
from controller.movement_metrics import MovementMetrics, measure_movement
from controller.robot import Robot
from controller.safety import SafetyLimits
from controller.stability import Stability, StabilityMonitor
from controller.store import IterationRecord, Run
from kstpy.models import RobotModel

__all__ = ["LearningSession", "LearningStep"]


@dataclass(frozen=True, eq=False)
class LearningStep:
    """What one completed learning step produced.

    Attributes
    ----------
    k : int
        The iteration number (``state.k`` of the state the step ran).
    data : IterationData
        The inputs that reached the wire ``u_sent`` (T, 7) rad, the outputs ``y`` (T, 7) rad,
        the guard's report and the timing.
    metrics : IterationMetrics
        Eq. (46) rates and error norms of ``data.y`` against ``y_d``.
    state : LawState
        The state holding u_{k+1} (the input state unchanged when the step did not learn).
    record : IterationRecord
        What was (or, without a run, would be) written to the run store.
    stability : Stability
        The convergence prediction for the law's next updates (:mod:`controller.stability`);
        its fields are None until the plant is identified.
    """

    k: int
    data: IterationData
    metrics: IterationMetrics
    state: LawState
    record: IterationRecord
    stability: Stability = field(default_factory=Stability)


class LearningSession:
    """Runs learning steps of one law on one desired trajectory.

    Parameters
    ----------
    engine : IterationEngine
        Goes to the start posture, guards and streams one iteration.
    law : LearningLaw
        The law; a public attribute, so a caller may replace it between steps (the experiments
        do after identifying the delay on iteration 1).
    y_d : array_like, shape (T, 7), rad
        The desired joint trajectory; ``y_d[0]`` is the start posture.
    rate_floor : float, rad, > 0
        Floor of |y_d| in the eq. (46) error rate (``safety.rate_floor_rad``).
    run : Run, optional
        Where each completed step is recorded (atomically, off the event loop); None records
        nothing (experiments keep their own files).
    monitor : StabilityMonitor, optional
        Identification and convergence prediction (:mod:`controller.stability`); None: neither.
    model : RobotModel, optional
        With it, each step also measures the clinical movement metrics of ``y``
        (:func:`controller.movement_metrics.measure_movement`, about 30 ms for 720 samples,
        off the event loop) into ``record.movement``; without it they are None.
    period : float, s
        Sample period of ``y_d`` (for the movement metrics).
    """

    def __init__(
        self,
        engine: IterationEngine,
        law: LearningLaw,
        y_d: ArrayLike,
        *,
        rate_floor: float,
        run: Run | None = None,
        monitor: StabilityMonitor | None = None,
        model: RobotModel | None = None,
        period: float = 1.0 / 30.0,
    ) -> None:
        self.engine = engine
        self.law = law
        self.y_d: NDArray[np.float64] = np.array(y_d, dtype=np.float64)
        self.rate_floor = rate_floor
        self.run = run
        self.monitor = monitor
        self.model = model
        self.period = period

    @classmethod
    def from_config(
        cls,
        config: Config,
        law: str,
        y_d: ArrayLike,
        *,
        model: RobotModel,
        params: Mapping[str, Any] | None = None,
        run: Run | None = None,
        engine: IterationEngine | None = None,
    ) -> LearningSession:
        """A session exactly as the daemon makes it from its configuration.

        Parameters
        ----------
        config : Config
            Limits (``safety``, ``control``), timing and ``safety.rate_floor_rad``.
        law : str
            A name of :data:`controller.laws.LAWS`.
        y_d : array_like, shape (T, 7), rad
        model : RobotModel
            The robot ``config.robot.model`` names (its datasheet gives the limits).
        params : mapping, optional
            The law's parameters; None takes ``config.laws[law]`` (or the defaults).
        run : Run, optional
            As in the constructor.
        engine : IterationEngine, optional
            An engine to share (the daemon keeps one); None makes one from ``config``.

        Raises
        ------
        ValueError
            For an unknown law or bad parameters (the message starts with the key).
        """
        chosen = config.laws.get(law, {}) if params is None else params
        limits = SafetyLimits.from_config(config, model)
        if engine is None:
            engine = IterationEngine(config, limits, model)
        return cls(
            engine,
            law_from_config(law, chosen, n_joints=N_JOINTS),
            y_d,
            rate_floor=config.safety.rate_floor_rad,
            run=run,
            monitor=StabilityMonitor(
                config.session.identification_dither_rad,
                config.session.identification_seed,
                # the prediction runs through the guard the engine saturates every input with
                limits=limits if config.safety.guard_policy == "saturate" else None,
            ),
            model=model,
            period=config.control.period,
        )

    def _movement(self, y: NDArray[np.float64]) -> MovementMetrics | None:
        return None if self.model is None else measure_movement(self.model, y, self.period)

    def initial_state(self, u1: ArrayLike) -> LawState:
        """The law's state before iteration 1, holding the first input ``u1`` (T, 7) rad."""
        return self.law.initial_state(u1, self.y_d)

    def update(self, state: LawState, data: IterationData) -> LawState:
        """The law's update from one iteration: it learns from the input that reached the wire
        (``data.u_sent``, which the guard may have saturated), not from ``state.u``."""
        with single_blas_thread():
            return self.law.update(state.with_input(data.u_sent), data.y)

    def _learn(
        self,
        monitor: StabilityMonitor,
        state: LawState,
        data: IterationData,
        dither: NDArray[np.float64] | None,
    ) -> tuple[LawState, Stability]:
        """The law's update through the monitor's identification, and the new prediction.

        On one BLAS thread, as the laws' own band solvers run: the matrices are a few hundred
        columns wide, and threads only contend with the daemon and the other jobs on the PC.
        """
        with single_blas_thread():
            told, y = monitor.learning_data(self.law, state, data, dither)
            next_state = self.law.update(told, y)
            return next_state, monitor.evaluate(self.law, next_state)

    async def step(
        self,
        robot: Robot,
        state: LawState,
        *,
        stop: asyncio.Event,
        on_tick: TickCallback | None = None,
        learn: bool = True,
    ) -> LearningStep:
        """Run iteration ``state.k`` with ``state.u``; measure, learn and record it.

        Parameters
        ----------
        robot : Robot
            A connected robot.
        state : LawState
            The state holding the input u_k to stream.
        stop : asyncio.Event
            Set to end the iteration, held, within one period.
        on_tick : callable, optional
            Called after every tick with (t, target (7,) rad, measured (7,) rad).
        learn : bool
            False replays ``state.u`` without a law update (the returned state is ``state``).

        Raises
        ------
        IterationStopped, IterationAborted, SafetyViolation, KstError
            As :meth:`IterationEngine.run_iteration`; nothing is recorded.
        StoreError
            If the run cannot write the record.
        """
        monitor = self.monitor
        dither = monitor.dither(self.law, state) if monitor is not None and learn else None
        sent = np.asarray(state.u) if dither is None else np.asarray(state.u) + dither
        data = await self.engine.run_iteration(robot, sent, self.y_d, stop=stop, on_tick=on_tick)
        metrics = iteration_metrics(data.y, self.y_d, rate_floor=self.rate_floor)
        stability = Stability() if monitor is None else monitor.last
        # the identification, the update and the prediction take from a millisecond to seconds
        # (NOILC's first update identifies; its lifted check of a flagged joint is O(T³), 4 s of
        # CPU at T = 1800): off the event loop, so the socket and the watchdog stay live
        if not learn:
            next_state = state
        elif monitor is None:
            next_state = await asyncio.to_thread(self.update, state, data)
        else:
            next_state, stability = await asyncio.to_thread(
                self._learn, monitor, state, data, dither
            )
        # forward kinematics of every sample and the fsync take tens of ms: off the event loop,
        # so the socket and the watchdog stay live
        movement = await asyncio.to_thread(self._movement, data.y)
        record = IterationRecord(
            k=state.k,
            u=data.u_sent,
            y=data.y,
            y_d=self.y_d,
            law_state=next_state.to_dict(),
            metrics=metrics,
            timing=data.timing,
            guard=data.guard.to_dict(),
            stability=stability.to_dict(),
            tau_ext=data.tau_ext,
            movement=movement,
        )
        if self.run is not None:
            await asyncio.to_thread(self.run.write_iteration, record)
        return LearningStep(
            k=state.k,
            data=data,
            metrics=metrics,
            state=next_state,
            record=record,
            stability=stability,
        )
