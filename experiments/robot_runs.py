"""One learning run on the simulated robot through the real stack, recorded to a ``.npz`` file.

A run is one law variant on one trajectory with one patient seed. It starts ``python -m
fake_robot --port 0 --clock lockstep --arm dynamic --patient NAME --seed S`` as a subprocess
(:func:`controller.simulator.start_simulator`), connects with :func:`kstpy.connect` over TCP on
loopback, and runs its iterations through the daemon's own learning step,
:class:`controller.session.LearningSession` (engine iteration with the input guard and the
target gate, metrics, law update), made from a :class:`~controller.config.Config` of the shipped
``sim.yaml`` (``pace: asap``) as the daemon makes it. Nothing here simulates anything: the plant
is the simulator's Pinocchio arm with its patient, reached through the KST protocol.

Common random numbers. The patient draws a new variation at every servo start, from its seed, in
order. Every run starts a fresh simulator with the run's seed, so iteration k of every variant
meets the same patient session k: differences between variants at one seed are the laws', not
the draws'.

Convergence prediction. The session identifies the plant from its first moving iteration (which
carries the session's identification dither) and predicts the law's growth after every update,
as the daemon does (:mod:`controller.stability`); the record keeps that prediction per
iteration. A run does not stop on it: the runs are the reproduction experiments that
``safety.allow_predicted_divergence`` is for, and the tables say where the daemon would have
stopped.

Replay (``replay_iterations``). After the learning iterations, the input the law holds is sent
that many more times without learning, each time meeting a new patient session. The spread of
those outputs is what no fixed input can remove: the noise floor set by the patient's fresh
disturbance in every iteration.
"""

from __future__ import annotations

import asyncio
import json
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

import kstpy
from controller import atomic
from controller.config import Config, load_config
from controller.engine import IterationAborted
from controller.laws import law_parameters
from controller.resources import SIM_CONFIG
from controller.safety import SafetyViolation
from controller.session import LearningSession
from controller.simulator import start_simulator
from controller.stability import Stability
from controller.trajectories import initial_input, load_trajectory
from experiments.variants import Variant
from kstpy.errors import KstError
from kstpy.models import load_model

__all__ = [
    "SIM_CONFIG",
    "RunRecord",
    "RunSpec",
    "lockstep_config",
    "run",
]

FloatArray = NDArray[np.float64]

STARTUP_TIMEOUT_S = 300.0
"""Longest wait for the simulator's listening line [s]; its start takes over a minute on a loaded
machine."""
REPLY_TIMEOUT_PERIODS = 600
"""Servo reply timeout of the runs [periods] (20 s). Lockstep periods are not wall time: a late
reply here means a loaded machine, not a fault, and must not end a run. The configuration caps the
key at 30 periods for a robot (the shipped ``sim.yaml`` has 15, a robot config 3), so the runs set
it on the loaded configuration (:func:`lockstep_config`), never in a file the daemon reads."""
RECORD_FORMAT = "robot-run/3"
"""Format of a record file; ``robot-run/2`` (no law parameters) and ``robot-run/1`` (no
prediction either) still load."""
_OLD_FORMATS = ("robot-run/2", "robot-run/1")


@dataclass(frozen=True)
class RunSpec:
    """What one run does and where it writes its record.

    Attributes
    ----------
    variant : Variant
    trajectory : str
        ``circle`` or ``drinking`` (a name :func:`controller.trajectories.load_trajectory` knows).
    seed : int
        The patient model's seed.
    iterations : int
        Learning iterations.
    out_dir : Path
        Folder of the record file.
    patient : str
        Patient preset of the simulator.
    samples : int or None
        Use only the first ``samples`` samples of the trajectory (short test runs); None: all.
    replay_iterations : int
        Iterations of the last input without learning, after the learning iterations.
    config_path : Path
        Daemon configuration the engine and the limits come from.
    simulator_args : tuple of str
        Extra ``kst-fake-robot`` arguments (``--realism ideal``, ``--config FILE``), for
        ablations; empty: the simulator's defaults.
    """

    variant: Variant
    trajectory: str
    seed: int
    iterations: int
    out_dir: Path
    patient: str = "stroke-mild"
    samples: int | None = None
    replay_iterations: int = 0
    config_path: Path = SIM_CONFIG
    simulator_args: tuple[str, ...] = ()

    @property
    def path(self) -> Path:
        """The record file of this run."""
        return self.out_dir / f"{self.trajectory}-{self.variant.name}-seed{self.seed}.npz"


@dataclass(frozen=True, eq=False)
class RunRecord:
    """Everything one run measured.

    Attributes
    ----------
    variant, trajectory : str
    seed : int
    y_d : ndarray, shape (T, 7), rad
        Desired joint trajectory.
    u : ndarray, shape (K, T, 7), rad
        Inputs that reached the wire in the K completed learning iterations.
    y : ndarray, shape (K, T, 7), rad
        Joints measured in those iterations.
    replay_y : ndarray, shape (R, T, 7), rad
        Joints measured while the input ``replay_u`` was replayed without learning (R may be 0).
    replay_u : ndarray, shape (T, 7), rad
        The replayed input (the input the law held after the last learning iteration).
    shift : int
        Learning shift the law used, samples.
    saturated : ndarray, shape (K,), int
        Samples of each input that the guard changed.
    predicted_growth : ndarray, shape (K, 7)
        Per learning iteration k, the daemon's convergence prediction after its update
        (:attr:`controller.stability.Stability.per_joint`: the frozen law's projected growth of
        the error per iteration over the next k + 11 .. k + 24, per joint; the records of
        2026-12-17 hold the asymptotic growth); NaN before the plant is identified.
    identified_at : int or None
        The iteration the plant's response was identified from (None: not identified).
    iterations_planned : int
    aborted : str
        Why the run ended early ("" when it did not).
    wall_time_s : float
    law : str or None
        The law of the registry the run ran (None: not recorded, a record older than
        ``robot-run/3``).
    params : dict or None
        Every parameter the law ran with, by configuration key, defaults included: what the
        daemon's ``summary.json`` reports as ``params``
        (:func:`controller.laws.law_parameters`). None: not recorded.
    """

    variant: str
    trajectory: str
    seed: int
    y_d: FloatArray
    u: FloatArray
    y: FloatArray
    replay_y: FloatArray
    replay_u: FloatArray
    shift: int
    saturated: NDArray[np.int64]
    predicted_growth: FloatArray
    identified_at: int | None
    iterations_planned: int
    aborted: str = ""
    wall_time_s: float = 0.0
    law: str | None = None
    params: dict[str, Any] | None = None

    @property
    def completed(self) -> int:
        """Learning iterations completed."""
        return int(self.y.shape[0])

    def save(self, path: Path) -> None:
        """Write the record as one ``.npz``, atomically (:mod:`controller.atomic`)."""
        path.parent.mkdir(parents=True, exist_ok=True)

        def write(temporary: Path) -> None:
            # a file object, not a name: numpy would append ".npz" to the temporary name
            with temporary.open("wb") as handle:
                np.savez_compressed(
                    handle,
                    format=np.array(RECORD_FORMAT),
                    variant=np.array(self.variant),
                    trajectory=np.array(self.trajectory),
                    seed=np.array(self.seed),
                    y_d=self.y_d,
                    u=self.u,
                    y=self.y,
                    replay_y=self.replay_y,
                    replay_u=self.replay_u,
                    shift=np.array(self.shift),
                    saturated=self.saturated,
                    predicted_growth=self.predicted_growth,
                    identified_at=np.array(
                        -1 if self.identified_at is None else self.identified_at
                    ),
                    iterations_planned=np.array(self.iterations_planned),
                    aborted=np.array(self.aborted),
                    wall_time_s=np.array(self.wall_time_s),
                    law=np.array("" if self.law is None else self.law),
                    params=np.array("" if self.params is None else json.dumps(self.params)),
                )

        atomic.write_with(path, write)

    @classmethod
    def load(cls, path: Path) -> RunRecord:
        """Read a record written by :meth:`save`.

        Raises
        ------
        ValueError
            If the file is not a run record.
        """
        with np.load(path, allow_pickle=False) as data:
            if "format" not in data or str(data["format"]) not in (RECORD_FORMAT, *_OLD_FORMATS):
                raise ValueError(f"{path}: not a {RECORD_FORMAT} record")
            completed, joints = data["y"].shape[0], data["y_d"].shape[1]
            predicted = (
                data["predicted_growth"]
                if "predicted_growth" in data
                else np.full((completed, joints), np.nan)
            )
            identified_at = int(data["identified_at"]) if "identified_at" in data else -1
            law = str(data["law"]) if "law" in data else ""
            params = str(data["params"]) if "params" in data else ""
            return cls(
                variant=str(data["variant"]),
                trajectory=str(data["trajectory"]),
                seed=int(data["seed"]),
                y_d=data["y_d"],
                u=data["u"],
                y=data["y"],
                replay_y=data["replay_y"],
                replay_u=data["replay_u"],
                shift=int(data["shift"]),
                saturated=data["saturated"],
                predicted_growth=predicted,
                identified_at=None if identified_at < 0 else identified_at,
                iterations_planned=int(data["iterations_planned"]),
                aborted=str(data["aborted"]),
                wall_time_s=float(data["wall_time_s"]),
                law=law or None,
                params=json.loads(params) if params else None,
            )


def lockstep_config(config: Config) -> Config:
    """``config`` with the servo reply timeout of :data:`REPLY_TIMEOUT_PERIODS`, for a lockstep
    simulator on loopback only (the value is above what :func:`load_config` accepts for a robot).
    """
    control = config.control.model_copy(update={"reply_timeout_periods": REPLY_TIMEOUT_PERIODS})
    return config.model_copy(update={"control": control})


def run(spec: RunSpec) -> RunRecord:
    """Do one run on its own simulator subprocess; save and return its record.

    A run that the engine aborts (safety, timeout) is recorded up to its last completed
    iteration, with the reason in ``aborted``.
    """
    started = time.monotonic()
    simulator = start_simulator(
        "--host",
        "127.0.0.1",
        "--clock",
        "lockstep",
        "--arm",
        "dynamic",
        "--patient",
        spec.patient,
        "--seed",
        str(spec.seed),
        *spec.simulator_args,
        log_path=spec.path.with_suffix(".simulator.log"),
        startup_timeout=STARTUP_TIMEOUT_S,
    )
    try:
        config = lockstep_config(
            load_config(
                spec.config_path, {"robot.host": simulator.host, "robot.port": simulator.port}
            )
        )
        record = asyncio.run(_run_async(spec, config))
    finally:
        simulator.stop()
    record = replace(record, wall_time_s=time.monotonic() - started)
    record.save(spec.path)
    return record


async def _run_async(spec: RunSpec, config: Config) -> RunRecord:
    variant = spec.variant
    trajectory = load_trajectory(spec.trajectory, config.trajectories_dir)
    samples = trajectory.q.shape[0] if spec.samples is None else spec.samples
    y_d = np.array(trajectory.q[:samples])
    u1 = np.array(initial_input(trajectory, variant.initial_input)[:samples])
    params = dict(variant.params)
    session = LearningSession.from_config(
        config, variant.law, y_d, model=load_model(config.robot.model), params=params
    )
    state = session.initial_state(u1)
    stop = asyncio.Event()
    inputs: list[FloatArray] = []
    outputs: list[FloatArray] = []
    saturated: list[int] = []
    predicted: list[FloatArray] = []
    replay: list[FloatArray] = []
    aborted = ""
    identified_at: int | None = None
    robot = await kstpy.connect(
        config.robot.host,
        port=config.robot.port,
        timeout=config.robot.reply_timeout,
        motion_timeout=config.robot.motion_timeout,
        settle_time=0.0,
    )
    try:
        for _ in range(spec.iterations):
            step = await session.step(robot, state, stop=stop)
            inputs.append(step.data.u_sent)
            outputs.append(step.data.y)
            saturated.append(step.data.guard.samples_saturated)
            predicted.append(_per_joint(step.stability, y_d.shape[1]))
            identified_at = step.stability.identified_at
            state = step.state
        for _ in range(spec.replay_iterations):
            step = await session.step(robot, state, stop=stop, learn=False)
            replay.append(step.data.y)
    except (IterationAborted, SafetyViolation, KstError) as exc:
        aborted = f"iteration {len(outputs) + len(replay) + 1}: {exc}"
    finally:
        await robot.close()
    shape = (0, *y_d.shape)
    return RunRecord(
        variant=variant.name,
        trajectory=spec.trajectory,
        seed=spec.seed,
        y_d=y_d,
        u=np.array(inputs) if inputs else np.zeros(shape),
        y=np.array(outputs) if outputs else np.zeros(shape),
        replay_y=np.array(replay) if replay else np.zeros(shape),
        replay_u=np.array(state.u),
        shift=int(params.get("shift", 0)),
        saturated=np.array(saturated, dtype=np.int64),
        predicted_growth=np.array(predicted) if predicted else np.zeros((0, y_d.shape[1])),
        identified_at=identified_at,
        iterations_planned=spec.iterations,
        aborted=aborted,
        law=variant.law,
        params=law_parameters(variant.law, params),
    )


def _per_joint(stability: Stability, joints: int) -> FloatArray:
    """The prediction's growth per joint, shape (joints,); NaN where it is not known."""
    if len(stability.per_joint) != joints:
        return np.full(joints, np.nan)
    return np.array(stability.per_joint, dtype=np.float64)
