"""``kst-fake-robot``: serve the KST protocol on a simulated iiwa 7 R800 until stopped.

Usage::

    kst-fake-robot [--host 127.0.0.1] [--port 30001] [--clock realtime|lockstep]
                   [--period 0.0333] [--patient NAME] [--seed N] [--config FILE]
                   [--arm kinematic|dynamic] [--realism ideal|lab|clinic]
                   [--servo shaped|raw] [--faithful] [--exit-with-parent]

When it is ready it prints exactly one line to stdout, ``kst-fake-robot listening on HOST:PORT``
(flushed; with ``--port 0`` the port is the one the OS picked), so that scripts can start it as a
subprocess and read the port. Logs go to stderr (structlog: readable on a terminal, JSON lines
otherwise). SIGTERM and SIGINT stop it cleanly (exit status 0); a faithful server also exits 0
when it terminates on its own (after ``end``, a lost client or the 60 s accept timeout). A
configuration or argument error prints one line to stderr and exits with status 2. With
``--exit-with-parent`` it also stops (status 0) when its stdin closes: a parent that started it
with stdin on a pipe has exited, however it ended.

``--realism`` (default ``lab``) picks how hard the simulated robot is (:mod:`fake_robot.realism`;
every term in docs/fake-robot-physics.md, "Realism"); ``clinic`` also makes the patient stronger.

``--config FILE`` is YAML with up to four mappings, each optional::

    arm:       # PhysicsConfig fields of the dynamic arm (fake_robot.physics_config), with
               # the PTP settle criterion: ptp_settle_position_rad, ptp_settle_speed_rad_s,
               # ptp_settle_limit_s (any of them 0: a PTP ends with its path)
    patient:   # PatientConfig fields that override the --patient preset (fake_robot.patient)
    realism:   # Realism fields that override the --realism level's terms (fake_robot.realism)
    server:
      initial_posture: rehab      # a posture name of the robot model, or 7 joint angles [rad]
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import gc
import logging
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import structlog
import yaml
from numpy.typing import NDArray

from fake_robot.arm import Arm, KinematicArm
from fake_robot.clock import DEFAULT_PERIOD_S
from fake_robot.patient import Patient, patient_preset
from fake_robot.physics_config import PhysicsConfig
from fake_robot.realism import REALISM_LEVELS, Realism, realism_level
from fake_robot.server import FakeRobotServer
from kstpy.models import RobotModel, load_model
from kstpy.protocol import DEFAULT_PORT

__all__ = ["ConfigError", "build_arm", "load_config", "main"]

DEFAULT_POSTURE = "rehab"
"""Posture the arm starts in (a name of ``RobotModel.homes``)."""
CONFIG_SECTIONS = ("arm", "patient", "realism", "server")


class ConfigError(ValueError):
    """The configuration file or the arguments cannot be used."""


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Parse the command line (argparse exits with status 2 on a usage error)."""
    parser = argparse.ArgumentParser(
        prog="kst-fake-robot",
        description="KUKA Sunrise Toolbox (KST 1.7) server on a simulated LBR iiwa 7 R800.",
    )
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback)")
    parser.add_argument(
        "--port", type=int, default=DEFAULT_PORT, help="TCP port; 0 picks a free one"
    )
    parser.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    parser.add_argument(
        "--period",
        type=float,
        default=DEFAULT_PERIOD_S,
        help="lockstep: simulated seconds per servo sample (default 1/30)",
    )
    parser.add_argument("--patient", default="none", help="patient preset (dynamic arm)")
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of the patient and the realism terms"
    )
    parser.add_argument(
        "--realism",
        choices=tuple(REALISM_LEVELS),
        default="lab",
        help="ideal: no transport delay, sensor or joint terms; lab (default): the robot's own; "
        "clinic: lab and the stronger patient",
    )
    parser.add_argument("--config", type=Path, help="YAML file: arm, patient, server sections")
    parser.add_argument(
        "--arm",
        choices=("kinematic", "dynamic"),
        default="dynamic",
        help="dynamic: Pinocchio dynamics with the patient (default); kinematic: ideal arm",
    )
    parser.add_argument(
        "--servo",
        choices=("shaped", "raw"),
        default="shaped",
        help="joint DirectServo: KST's step shaping (default) or the raw displacement",
    )
    parser.add_argument(
        "--faithful",
        action="store_true",
        help="behave like the one-shot Java server, known bugs included",
    )
    parser.add_argument(
        "--exit-with-parent",
        action="store_true",
        help="stop when stdin closes: a parent that holds our stdin as a pipe has exited",
    )
    return parser.parse_args(argv)


def load_config(path: Path | None) -> dict[str, dict[str, Any]]:
    """Read the YAML configuration; an absent path gives empty sections.

    Raises
    ------
    ConfigError
        If the file cannot be read or parsed, or is not a mapping of the known sections.
    """
    sections: dict[str, dict[str, Any]] = {name: {} for name in CONFIG_SECTIONS}
    if path is None:
        return sections
    try:
        document = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"cannot read config {path}: {reason}") from exc
    if document is None:
        return sections
    if not isinstance(document, dict):
        raise ConfigError(f"config {path}: expected a mapping of {', '.join(CONFIG_SECTIONS)}")
    unknown = sorted(set(map(str, document)) - set(CONFIG_SECTIONS))
    if unknown:
        raise ConfigError(f"config {path}: unknown section(s) {', '.join(unknown)}")
    for name, value in document.items():
        if value is None:
            continue
        if not isinstance(value, dict):
            raise ConfigError(f"config {path}: section {name!r} must be a mapping")
        sections[name] = value
    return sections


def initial_posture(model: RobotModel, server_section: dict[str, Any]) -> NDArray[np.float64]:
    """The posture the arm starts in, from ``server.initial_posture`` (name or 7 angles).

    Raises
    ------
    ConfigError
        For an unknown name, a wrong length, or an angle outside the joint range.
    """
    unknown = sorted(set(server_section) - {"initial_posture"})
    if unknown:
        raise ConfigError(f"server section: unknown key(s) {', '.join(unknown)}")
    value = server_section.get("initial_posture", DEFAULT_POSTURE)
    if isinstance(value, str):
        if value not in model.homes:
            known = ", ".join(model.homes)
            raise ConfigError(f"server.initial_posture: unknown posture {value!r}; known: {known}")
        return np.array(model.homes[value])
    try:
        q = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"server.initial_posture: not 7 numbers: {value!r}") from exc
    if q.shape != (model.dof,) or not np.all(np.isfinite(q)):
        raise ConfigError(f"server.initial_posture: expected {model.dof} finite angles [rad]")
    if np.any(q < model.position_min) or np.any(q > model.position_max):
        raise ConfigError("server.initial_posture: outside the joint range")
    return q


def build_arm(
    kind: str,
    model: RobotModel,
    patient_name: str,
    seed: int,
    config: dict[str, dict[str, Any]],
    realism_name: str = "ideal",
) -> Arm:
    """Build the simulated arm the CLI asked for.

    Parameters
    ----------
    kind : {"kinematic", "dynamic"}
        :class:`fake_robot.arm.KinematicArm` or :class:`fake_robot.dynamics.PinocchioArm`.
    model : RobotModel
        The robot.
    patient_name : str
        Patient preset (:data:`fake_robot.patient.PATIENT_PRESETS`). The kinematic arm reports
        its wrench without being moved by it.
    seed : int
        Seed of the patient model.
    config : dict
        Sections from :func:`load_config`.
    realism_name : str
        Realism level (:data:`fake_robot.realism.REALISM_LEVELS`), with the config's
        ``realism`` section on top.

    Raises
    ------
    ConfigError
        For an unknown preset or a bad parameter.
    """
    try:
        realism: Realism = realism_level(realism_name).with_overrides(config.get("realism", {}))
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"realism: {exc}") from exc
    try:
        preset = patient_preset(patient_name, realism.patient_strength)
        patient_config = dataclasses.replace(preset, **config["patient"])
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"patient: {exc}") from exc
    if kind == "kinematic":
        if config["arm"]:
            raise ConfigError("the arm section configures the dynamic arm; use --arm dynamic")
        patient = Patient(patient_config, seed=seed)
        return KinematicArm(model, patient=patient, realism=realism, seed=seed)
    try:
        physics = PhysicsConfig(**config["arm"])
        patient = Patient(patient_config, seed=seed, dt=physics.physics_dt)
        from fake_robot.dynamics import PinocchioArm

        arm: Arm = PinocchioArm(model, physics, patient, realism=realism, seed=seed)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"arm: {exc}") from exc
    return arm


def configure_logging() -> None:
    """Structured logs on stderr: readable on a terminal, JSON lines otherwise."""
    renderer: structlog.types.Processor = (
        structlog.dev.ConsoleRenderer()
        if sys.stderr.isatty()
        else structlog.processors.JSONRenderer()
    )
    structlog.configure(
        processors=[
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso"),
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(logging.INFO),
        logger_factory=structlog.PrintLoggerFactory(sys.stderr),
    )


class _Lifeline(asyncio.Protocol):
    """Sets ``closed`` when the read end of the parent's pipe sees EOF (``--exit-with-parent``).

    The kernel closes a process's pipe ends when it exits, however it exits (SIGKILL included), so
    a simulator started with its stdin on a pipe cannot outlive the process that started it.
    """

    def __init__(self, closed: asyncio.Event) -> None:
        self._closed = closed

    def connection_lost(self, exc: Exception | None) -> None:
        self._closed.set()


async def serve(args: argparse.Namespace, arm: Arm, model: RobotModel) -> int:
    """Run the server until a signal arrives or a faithful server terminates; exit status."""
    server = FakeRobotServer(
        arm,
        model=model,
        clock=args.clock,
        period_s=args.period,
        host=args.host,
        port=args.port,
        faithful=args.faithful,
        servo_shaped=args.servo == "shaped",
    )
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(signum, stop.set)
    if args.exit_with_parent:
        await loop.connect_read_pipe(lambda: _Lifeline(stop), sys.stdin)
    # Everything made so far (the model, Pinocchio's and Numba's objects, the compiled kernel's
    # type registries: about 150 000) lives as long as the process. Frozen, a full collection
    # no longer walks them: one took 45-55 ms, about once per 1800 servo samples (docs/speed.md,
    # "Third round").
    gc.collect()
    gc.freeze()
    try:
        await server.start()
    except OSError as exc:
        print(f"kst-fake-robot: cannot listen on {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 1
    print(f"kst-fake-robot listening on {args.host}:{server.port}", flush=True)
    stopped = loop.create_task(stop.wait())
    terminated = loop.create_task(server.wait_terminated())
    await asyncio.wait({stopped, terminated}, return_when=asyncio.FIRST_COMPLETED)
    stopped.cancel()
    terminated.cancel()
    await server.close()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``kst-fake-robot``; returns the exit status."""
    args = parse_args(argv)
    configure_logging()
    try:
        if not args.period > 0.0:
            raise ConfigError(f"--period must be positive, got {args.period}")
        model = load_model()
        config = load_config(args.config)
        q0 = initial_posture(model, config["server"])
        arm = build_arm(args.arm, model, args.patient, args.seed, config, args.realism)
        arm.reset(q0)
    except ConfigError as exc:
        print(f"kst-fake-robot: {exc}", file=sys.stderr)
        return 2
    try:
        import uvloop
    except ImportError:
        return asyncio.run(serve(args, arm, model))
    return uvloop.run(serve(args, arm, model))
