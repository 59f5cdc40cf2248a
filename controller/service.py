"""The controller daemon: state machine, learning runs, control socket, sd_notify.

``kst-controller --config FILE`` runs in the foreground (systemd runs it, see
``configs/systemd/kst-controller.service``). It owns one KST connection, the
run store and the live telemetry, and obeys ``kst-ctl`` over a Unix socket.

States: ``idle`` -> ``homing`` -> ``idle`` -> ``running`` -> ``stopping`` ->
``idle``; any fault -> ``fault``. The daemon starts disarmed (``idle``) after a
restart and never resumes an interrupted iteration by itself; ``run`` continues
the latest run from its last completed iteration (DESIGN section 5.4). ``run`` is
refused in ``fault``: ``home`` clears a fault once the robot answers again.

Control protocol (JSON lines over the Unix socket, one request per line, one
reply per request, at most :data:`MAX_REQUEST_BYTES` per line):

=================================================  ======================================
request                                            reply
=================================================  ======================================
``{"cmd": "status"}``                              ``{"ok": true, "status": {...}}``
``{"cmd": "home"}``                                ``{"ok": true, "state": "homing"}``
``{"cmd": "run", "iterations": N, "trajectory":``  ``{"ok": true, "run_id": ..., "from_iteration":
``"circle", "law": "uchailc", "new": false}``      k, "iterations_planned": K}``
``{"cmd": "stop"}``                                ``{"ok": true, "state": "stopping"}``
``{"cmd": "probe"}``                               ``{"ok": true, "probe": {...}}`` (doctor)
anything else                                      ``{"ok": false, "error": "..."}``
=================================================  ======================================

``home`` and ``run`` return once accepted; ``status`` shows their progress. ``probe`` connects
if there is no session, times one getter and tells the KST version (:mod:`controller.robot_link`);
it is the one request that waits for the robot.

The daemon is Linux-only: a Unix control socket, sd_notify, ``SCHED_FIFO``
(:mod:`controller.realtime`); kstpy and the simulator run anywhere Python does.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import fcntl
import grp
import hashlib
import json
import math
import os
import signal
import socket
import struct
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

import kstpy
from controller.config import Config, ConfigError, config_warnings, home_posture, load_config
from controller.engine import IterationAborted, IterationEngine, IterationStopped
from controller.errors import ControllerError
from controller.laws import LAWS, LawState, check_theorems
from controller.log import configure_logging, get_logger
from controller.metrics import IterationMetrics, converged
from controller.movement_metrics import MovementMetrics
from controller.notify import SystemdNotifier
from controller.report import ConvergencePlotter
from controller.robot import Robot
from controller.robot_link import RobotLink
from controller.safety import SafetyLimits, SafetyViolation
from controller.session import LearningSession
from controller.stability import Stability
from controller.states import BUSY, DaemonState
from controller.store import Run, RunStore, StoreError
from controller.subject import SubjectIdError, check_note, check_subject_id
from controller.telemetry import Telemetry, TelemetryConfig
from controller.trajectories import JointTrajectory, initial_input, load_trajectory
from kstpy.errors import KstError
from kstpy.models import RobotModel, load_model

__all__ = ["MAX_REQUEST_BYTES", "Daemon", "DaemonLock", "DaemonLockedError", "main"]

MAX_REQUEST_BYTES = 65536
log = get_logger("controller.service")


@dataclass
class _Progress:
    k: int
    tick: int
    ticks: int
    started: float


class Daemon:
    """The daemon's core: one robot connection, one active run, a small state machine.

    Parameters
    ----------
    config : Config
        Validated configuration.
    notifier : SystemdNotifier, optional
        sd_notify channel (a no-op outside systemd).
    """

    def __init__(
        self,
        config: Config,
        notifier: SystemdNotifier | None = None,
        *,
        config_path: Path | None = None,
    ) -> None:
        self.config = config
        self.config_path = config_path
        """The file the config came from (``status`` shows it; ``kst-ctl doctor`` reads it)."""
        self.model: RobotModel = load_model(config.robot.model)
        self.limits = SafetyLimits.from_config(config, self.model)
        self.engine = IterationEngine(config, self.limits, self.model)
        self.store = RunStore(config.service.state_dir)
        self.notifier = notifier or SystemdNotifier()
        self.telemetry = Telemetry(
            TelemetryConfig.from_section(config.telemetry),
            model=self.model,
            recording_id=f"kst-controller-{int(time.time())}",
        )
        self.state = DaemonState.IDLE
        self.fault: str | None = None
        self.run: Run | None = None
        self.last_metrics: IterationMetrics | None = None
        self.last_movement: MovementMetrics | None = None
        self.last_guard: dict[str, Any] | None = None
        self.stability = Stability()
        self.last_timing: dict[str, float] | None = None
        self.progress: _Progress | None = None
        self.store_problem: str | None = None
        """Every damaged run found at start-up, and what to do (a new run is still possible)."""
        self.damaged_newest: str | None = None
        """The id of the newest run when it could not be read: it blocks any resume."""
        self.link = RobotLink(config.robot, on_change=self._link_changed, check=self._check_model)
        """The one KST session (``robot.connect``: at-start or on-demand)."""
        self.plots = ConvergencePlotter()
        """Each run's ``convergence.png``, redrawn after every iteration off the control path."""
        self._probing = False
        self._stop = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self._last_watchdog = 0.0
        self._session_ticks = 0
        """Ticks streamed since the daemon started: the telemetry's session time, in periods."""

    # --- lifecycle -------------------------------------------------------------

    def recover(self) -> None:
        """Load what the store knows (after a start or restart): disarmed, nothing moves.

        Every run is opened; each damaged one is logged and named in ``store_problem``. Only
        the newest run (by its id, which starts with its creation time) may be resumed, and
        only if it is intact: a damaged newest run leaves no current run, and ``run`` without
        ``--new`` is refused with its name, so an older run (another patient's, maybe) is
        never picked up in its place.
        """
        problems: list[str] = []
        newest: Run | None = None
        try:
            run_ids = self.store.all_run_ids()
        except StoreError as exc:
            self.store_problem = f"store unreadable: {exc}"
            log.error("store.unreadable", error=str(exc))
            return
        for run_id in run_ids:
            try:
                run = self.store.open_run(run_id)
            except StoreError as exc:
                problems.append(f"run {run_id}: {exc}")
                log.error("store.unreadable", run_id=run_id, error=str(exc))
                if run_id == run_ids[-1]:
                    self.damaged_newest = run_id
                continue
            if run_id == run_ids[-1]:
                newest = run
        if self.damaged_newest is not None:
            problems.insert(
                0,
                f"latest run unreadable: {self.damaged_newest} is left as found; `kst-ctl run "
                "--new` starts a new run (no older run is resumed in its place)",
            )
        self.store_problem = "; ".join(problems) or None
        self.run = newest
        if self.run is None:
            return
        record = self.run.last_record()
        if record is not None:
            self.last_metrics = record.metrics
            self.stability = Stability.from_dict(record.stability)
            self.last_movement = record.movement
        for path in self.run.quarantined():
            log.warning("store.quarantined", path=str(path))
        log.info(
            "service.recovered",
            run_id=self.run.run_id,
            completed=self.run.completed_iterations(),
        )

    async def shutdown(self) -> None:
        """Stop safely: end the running iteration held, close the robot, flush telemetry."""
        self.notifier.stopping()
        if self._task is not None and not self._task.done():
            self.stop()  # a run ends held within a period; a homing is abandoned, not awaited
            with contextlib.suppress(Exception):
                await self._task
        await self.link.close()
        await asyncio.to_thread(self.plots.close)  # the plot being drawn is finished
        self.telemetry.close()
        log.info("service.stopped")

    # --- commands --------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """The status object of ``kst-ctl status --json``."""
        completed = self.run.completed_iterations() if self.run is not None else []
        metrics = self.last_metrics.to_dict() if self.last_metrics is not None else None
        progress = None
        if self.progress is not None:
            p = self.progress
            remaining_ticks = (self._planned() - p.k) * p.ticks + (p.ticks - p.tick)
            progress = {
                "iteration": p.k,
                "tick": p.tick,
                "ticks": p.ticks,
                "eta_s": self._eta(remaining_ticks),
            }
        manifest = self.run.manifest if self.run is not None else {}
        return {
            "state": self.state,
            "fault": self.fault,
            "run_id": self.run.run_id if self.run is not None else None,
            "law": manifest.get("law"),
            "trajectory": manifest.get("trajectory"),
            "iteration": completed[-1] if completed else 0,
            "iterations_planned": self._planned(),
            "last_metrics": metrics,
            "progress": progress,
            "guard": self.last_guard,
            "stability": self.stability.to_dict(),
            "timing": self.last_timing,
            "robot": self.link.address,
            "connected": self.link.robot is not None,
            "connection": self.link.status(),
            "config": str(self.config_path) if self.config_path is not None else None,
            "state_dir": str(self.config.service.state_dir),
            "pace": self.config.control.pace,
            "store_problem": self.store_problem,
            "subject": manifest.get("subject"),
            "notes": manifest.get("notes"),
            "last_movement": _json_numbers(self.last_movement.to_dict())
            if self.last_movement is not None
            else None,
            "telemetry": {
                "mode": self.config.telemetry.mode,
                "viewer_url": self.telemetry.viewer_url,
                "recording": str(path) if (path := self.telemetry.recording_path) else None,
            },
        }

    def home(self) -> dict[str, Any]:
        """Start homing: connect (again) and PTP to the home posture; clears a fault."""
        if self.state in BUSY or self._probing:
            raise CommandError(f"busy: {'doctor probe' if self._probing else self.state}")
        self.state = DaemonState.HOMING
        self._stop.clear()
        self._task = asyncio.create_task(self._home())
        self._task.add_done_callback(self._task_ended)
        return {"state": self.state}

    def start_run(
        self,
        iterations: int,
        *,
        trajectory: str | None = None,
        law: str | None = None,
        new: bool = False,
        subject: str | None = None,
        note: str | None = None,
    ) -> dict[str, Any]:
        """Accept ``iterations`` more iterations of the current run, or of a new one.

        ``subject`` (a pseudonymous id) and ``note`` are recorded with a new run only.
        """
        if self.state is DaemonState.FAULT:
            raise CommandError(f"fault: {self.fault}; {self._fault_advice()}")
        if self.state is not DaemonState.IDLE or self._probing:
            raise CommandError(f"busy: {'doctor probe' if self._probing else self.state}")
        if not 1 <= iterations <= 1000:
            raise CommandError("iterations: must be 1 to 1000")
        manifest = self.run.manifest if self.run is not None else {}
        if not new and self.run is not None:
            self._refuse_a_changed_run(manifest, trajectory=trajectory, law=law)
        trajectory_name = trajectory or manifest.get("trajectory") or self.config.session.trajectory
        law_name = law or manifest.get("law") or self.config.session.law
        if law_name not in LAWS:
            raise CommandError(f"law: unknown {law_name!r}; known: {', '.join(LAWS)}")
        if not new and self.run is None and self.damaged_newest is not None:
            raise CommandError(
                f"the newest run {self.damaged_newest} is damaged and is not resumed (nor any "
                "older one): `kst-ctl run --new` starts a new run"
            )
        fresh = new or self.run is None
        if not fresh and (subject is not None or note is not None):
            raise CommandError(
                f"subject and note belong to a new run; run {manifest.get('run_id')} continues "
                "as it was created (add --new to start one)"
            )
        try:
            subject = None if subject is None else check_subject_id(subject)
            note = check_note(note or "")
        except SubjectIdError as exc:
            raise CommandError(str(exc)) from exc
        try:
            traj = self._trajectory(trajectory_name)
        except (ValueError, OSError) as exc:
            raise CommandError(f"trajectory: {exc}") from exc
        if not fresh:
            assert self.run is not None
            self._check_resumable(self.run, traj, law_name)
        if fresh:
            self.run = self.store.create_run(
                law=law_name,
                trajectory_name=trajectory_name,
                trajectory_t=traj.t,
                trajectory_q=traj.q,
                config=self.config.model_dump(mode="json"),
                iterations_planned=iterations,
                subject=subject,
                notes=note,
            )
            self.run.update_manifest(
                config_digest=resume_digest(self.config.model_dump(mode="json"), law_name)
            )
            self.last_metrics = None
            self.stability = Stability()
            self.last_movement = None
        assert self.run is not None
        done = self.run.completed_iterations()
        planned = (done[-1] if done else 0) + iterations
        self.run.update_manifest(iterations_planned=planned)
        self.state = DaemonState.RUNNING
        self.fault = None
        self._stop.clear()
        self._task = asyncio.create_task(self._run(self.run, traj, law_name, planned))
        self._task.add_done_callback(self._task_ended)
        log.info(
            "run.accepted", run_id=self.run.run_id, from_iteration=len(done) + 1, planned=planned
        )
        return {
            "run_id": self.run.run_id,
            "from_iteration": (done[-1] if done else 0) + 1,
            "iterations_planned": planned,
        }

    def _refuse_a_changed_run(
        self, manifest: Mapping[str, Any], *, trajectory: str | None, law: str | None
    ) -> None:
        """``run`` without ``new`` continues the current run, so it must not name another
        trajectory or law: that would be a new run (learning from scratch), said plainly."""
        assert self.run is not None
        for key, asked in (("trajectory", trajectory), ("law", law)):
            if asked is not None and asked != manifest.get(key):
                raise CommandError(
                    f"run {self.run.run_id} uses {key} {manifest.get(key)!r}, not {asked!r}: "
                    f"add --new to start a new run with {key} {asked!r} (it learns from scratch), "
                    f"or leave out --{key} to continue this one"
                )

    def _fault_advice(self) -> str:
        """What clears the fault: ``kst-ctl home``, after the smartPAD step if the session is
        gone."""
        if self.link.robot is None and self.link.advice:
            return f"{self.link.advice}; then clear it with `kst-ctl home`"
        return "clear it with `kst-ctl home`"

    async def probe(self) -> dict[str, Any]:
        """``kst-ctl doctor``'s KST checks: connect if needed, one getter, the KST version.

        While the daemon moves the arm its session is in use; the probe then only says so."""
        if self.state in BUSY or self._probing:
            return {"busy": "probing" if self._probing else str(self.state)}
        self._probing = True
        try:
            return await self.link.probe()
        finally:
            self._probing = False

    def stop(self) -> dict[str, Any]:
        """Ask the running iteration to end, held, within one period; abandon a homing."""
        if self.state in (DaemonState.RUNNING, DaemonState.HOMING):
            self._stop.set()
            if self.state is DaemonState.RUNNING:
                self.state = DaemonState.STOPPING
                if self.progress is not None and self.progress.tick == 0 and self._task:
                    # still on the PTP to the start posture: abandon it, as a homing
                    self._task.cancel()
            elif self._task is not None:
                # KST cannot interrupt a PTP motion; cancelling it fails the connection (kstpy
                # sends ``end``), and a server that honours ``end`` holds the arm where it is.
                self._task.cancel()
        return {"state": self.state}

    # --- background work -------------------------------------------------------

    async def _home(self) -> None:
        try:
            robot = await self.link.connect()
            # a trajectory's first load takes seconds (IK): off the loop, so `stop` gets through
            q_home = await asyncio.to_thread(self._home_posture)
            await asyncio.wait_for(
                self.engine.go_to(robot, q_home), self.config.robot.motion_timeout
            )
        except asyncio.CancelledError:
            task = asyncio.current_task()
            if not self._stop.is_set() or task is None:
                raise
            task.uncancel()  # cancelled by stop(): end disarmed, with the reason
            await self._enter_fault("homing: stopped by request; the motion was abandoned")
            return
        except (KstError, OSError, TimeoutError, SafetyViolation, ValueError) as exc:
            await self._enter_fault(f"homing: {exc}")
            return
        except Exception as exc:
            log.exception("homing.crashed")
            await self._enter_fault(f"homing: internal error: {type(exc).__name__}: {exc}")
            return
        self.fault = None
        self.state = DaemonState.IDLE
        log.info("homing.finished", q=np.round(q_home, 4).tolist())

    async def _run(self, run: Run, traj: JointTrajectory, law_name: str, planned: int) -> None:
        try:  # everything, from the first read on: any exception ends in `fault`, never stuck
            session = LearningSession.from_config(
                self.config, law_name, traj.q, model=self.model, run=run, engine=self.engine
            )
            record = run.last_record()
            if record is not None:
                state = LawState.from_dict(record.law_state)
            else:
                u1 = initial_input(traj, self.config.session.initial_input)
                state = session.initial_state(u1)
            self.telemetry.begin_run(run.run_id, run.manifest.get("subject"))
            robot = await self.link.connect()
            while state.k <= planned:
                if self._stop.is_set():
                    break
                reason = self.stability.divergence(self.config.safety.predicted_growth_margin)
                if reason is not None and not self.config.safety.allow_predicted_divergence:
                    log.error(
                        "stability.divergence",
                        run_id=run.run_id,
                        k=state.k,
                        **self.stability.to_dict(),
                    )
                    await self._enter_fault(reason)
                    return
                state = await self._iteration(run, robot, session, state, traj)
                if self._converged():
                    log.info("run.converged", run_id=run.run_id, iteration=state.k - 1)
                    break
        except IterationStopped as exc:
            log.info("iteration.stopped", run_id=run.run_id, tick=exc.tick)
        except asyncio.CancelledError:
            task = asyncio.current_task()
            if not self._stop.is_set() or task is None:
                raise
            task.uncancel()  # cancelled by stop() during the approach motion
            await self._enter_fault(
                "stopped by request during the motion to the start posture; the motion was "
                "abandoned (a real LTS server finishes a PTP)"
            )
            return
        except StoreError as exc:
            await self._enter_fault(f"store: {exc}")
            return
        except (IterationAborted, SafetyViolation, KstError, OSError) as exc:
            await self._enter_fault(str(exc))
            return
        except Exception as exc:  # a bug must still end held and disarmed, never "running"
            log.exception("run.crashed", run_id=run.run_id)
            await self._enter_fault(f"internal error: {type(exc).__name__}: {exc}")
            return
        finally:
            self.progress = None
        self.state = DaemonState.IDLE
        self._notify_status()
        log.info("run.finished", run_id=run.run_id, completed=run.completed_iterations()[-1:])

    async def _iteration(
        self,
        run: Run,
        robot: Robot,
        session: LearningSession,
        state: LawState,
        traj: JointTrajectory,
    ) -> LawState:
        k = state.k
        ticks = traj.q.shape[0]
        period = self.config.control.period
        self.progress = _Progress(k=k, tick=0, ticks=ticks, started=time.monotonic())
        log.info("iteration.started", run_id=run.run_id, k=k)

        def on_tick(t: int, target: NDArray[np.float64], measured: NDArray[np.float64]) -> None:
            assert self.progress is not None
            self.progress.tick = t + 1
            self.telemetry.tick(k, t, traj.q[t], measured, self._session_ticks * period)
            self._session_ticks += 1
            self._watchdog()

        step = await session.step(robot, state, stop=self._stop, on_tick=on_tick)
        data, metrics, guard = step.data, step.metrics, step.record.guard
        self.last_metrics = metrics
        self.last_movement = step.record.movement
        self.last_guard = guard
        self.stability = step.stability
        if step.stability.predicted_growth is not None:
            log.info("stability.predicted", run_id=run.run_id, k=k, **step.stability.to_dict())
        self.last_timing = data.timing
        movement = step.record.movement.to_dict() if step.record.movement is not None else None
        self.telemetry.iteration(
            k,
            metrics.to_dict(),
            movement=movement,
            predicted_growth=step.stability.predicted_growth,
        )
        if data.guard.samples_saturated:
            log.warning("safety.saturated", k=k, **guard)
        log.info(
            "iteration.finished",
            run_id=run.run_id,
            k=k,
            max_abs_error_rad=np.round(metrics.max_abs_error_rad, 5).tolist(),
            max_error_rate=np.round(metrics.max_error_rate, 5).tolist(),
            lateness_p99_ms=round(data.timing["lateness_p99"] * 1e3, 3),
            overruns=int(data.timing["overruns"]),
        )
        self._notify_status()
        self.plots.request(run, step.record)  # made off the control path: no waiting
        return step.state

    # --- helpers ---------------------------------------------------------------

    def _link_changed(self) -> None:
        link = self.link
        level = log.warning if link.state == "lost" else log.info
        level("robot.connection", state=link.state, robot=link.address, error=link.error,
              advice=link.advice)  # fmt: skip
        self._notify_status()

    async def _check_model(self, robot: kstpy.Robot) -> None:
        """KST does not say which robot it drives; the joints it reports must at least lie in
        the datasheet range of ``robot.model``, or the configured model is wrong."""
        q = await robot.get_joint_positions()
        model = self.model
        outside = ~((q >= model.position_min - 1e-3) & (q <= model.position_max + 1e-3))
        if outside.any():
            j = int(np.flatnonzero(outside)[0])
            raise SafetyViolation(
                f"robot: {model.joint_names[j]} reports {np.degrees(q[j]):.1f} deg, outside the "
                f"{self.config.robot.model} datasheet range; is robot.model right?",
                joint=model.joint_names[j],
                kind="model",
            )

    def _check_resumable(self, run: Run, traj: JointTrajectory, law_name: str) -> None:
        """Refuse to resume a run whose trajectory or configuration has changed since."""
        t, q = run.trajectory()
        if (
            t.shape != traj.t.shape
            or q.shape != traj.q.shape
            or not (np.array_equal(t, traj.t) and np.array_equal(q, traj.q))
        ):
            name = run.manifest.get("trajectory")
            raise CommandError(
                f"run {run.run_id}: its trajectory.npz differs from {name!r} as it loads now; "
                "its learned input belongs to the old path: `kst-ctl run --new` starts over"
            )
        stored = run.manifest.get("config_digest") or resume_digest(run.config(), law_name)
        if stored != resume_digest(self.config.model_dump(mode="json"), law_name):
            raise CommandError(
                f"run {run.run_id}: the configuration changed since it started (law parameters, "
                "safety, period, model or initial input): `kst-ctl run --new` starts over"
            )

    async def _enter_fault(self, reason: str) -> None:
        """Disarm: record the reason. A session that is still open is kept (the server holds
        the arm; the KST server serves one session per start, docs/kst-server-session.md); a
        broken one is dropped by the link."""
        self.fault = reason
        self.state = DaemonState.FAULT
        self.progress = None
        log.error("safety.abort", reason=reason)
        self.telemetry.event("safety.abort", level="error", reason=reason)
        self.link.robot  # noqa: B018 - notice a session the fault broke
        self._notify_status()

    def _converged(self) -> bool:
        s = self.config.session
        if self.last_metrics is None or (
            s.converge_max_error_rate is None and s.converge_max_abs_error_rad is None
        ):
            return False
        return converged(
            self.last_metrics,
            max_error_rate=s.converge_max_error_rate,
            max_abs_error_rad=s.converge_max_abs_error_rad,
        )

    def _trajectory(self, name: str) -> JointTrajectory:
        return load_trajectory(name, self.config.trajectories_dir)

    def _home_posture(self) -> NDArray[np.float64]:
        manifest = self.run.manifest if self.run is not None else {}
        return home_posture(self.config, manifest.get("trajectory"))

    def _planned(self) -> int:
        if self.run is None:
            return 0
        return int(self.run.manifest.get("iterations_planned", 0))

    def _eta(self, remaining_ticks: int) -> float:
        assert self.progress is not None
        elapsed = time.monotonic() - self.progress.started
        done = max(self.progress.tick, 1)
        per_tick = (
            elapsed / done if self.config.control.pace == "asap" else self.config.control.period
        )
        return round(remaining_ticks * per_tick, 1)

    def _task_ended(self, task: asyncio.Task[None]) -> None:
        """A safety net under the run and homing tasks: a task that ended while the state
        still says it works (an exception that escaped) ends in ``fault``, with its reason."""
        if task is not self._task or self.state not in BUSY:
            return
        reason = "ended without a result"
        if task.cancelled():
            reason = "was cancelled"
        elif task.exception() is not None:
            exc = task.exception()
            reason = f"failed: {type(exc).__name__}: {exc}"
        log.error("service.task_lost", state=str(self.state), reason=reason)
        self.fault = f"internal error: the {self.state} task {reason}"
        self.state = DaemonState.FAULT
        self.progress = None
        asyncio.get_running_loop().create_task(self.link.drop("the daemon lost its task"))
        self._notify_status()

    def healthy(self) -> bool:
        """Whether the daemon works as its state says: a busy state has a live task."""
        if self.state in BUSY:
            return self._task is not None and not self._task.done()
        return True

    def _watchdog(self) -> None:
        if not self.healthy():
            return  # systemd restarts a daemon whose work is stuck
        now = time.monotonic()
        interval = self.notifier.watchdog_interval()
        if interval is not None and now - self._last_watchdog >= interval / 2:
            self._last_watchdog = now
            self.notifier.watchdog()

    def _notify_status(self) -> None:
        text = f"{self.state}"
        if self.run is not None:
            done = self.run.completed_iterations()
            text += (
                f", run {self.run.run_id}, iteration {done[-1] if done else 0}/{self._planned()}"
            )
        if self.last_metrics is not None:
            text += f", max |e| {float(np.max(self.last_metrics.max_abs_error_rad)):.4f} rad"
        if self.fault:
            text += f", fault: {self.fault}"
        self.notifier.status(text)

    async def warm_up(self) -> None:
        """Load the session's trajectory once (in a thread; the library caches it), so that
        ``home`` and ``run`` do not block the event loop for the seconds a first build takes."""
        try:
            await asyncio.to_thread(self._trajectory, self.config.session.trajectory)
        except (ValueError, OSError) as exc:
            log.warning(
                "trajectory.unloadable", name=self.config.session.trajectory, error=str(exc)
            )

    async def idle_watchdog(self) -> None:
        """Ping the systemd watchdog from the event loop while nothing else does."""
        interval = self.notifier.watchdog_interval()
        if interval is None:
            return
        while True:
            self._watchdog()
            await asyncio.sleep(interval / 4)


class CommandError(ControllerError, ValueError):
    """A control request that is refused; the reply carries the message."""


# --- control socket ----------------------------------------------------------


OPERATOR_COMMANDS = frozenset({"home", "run"})
"""Commands that move the arm: operators only. ``status`` and ``stop`` are open to every peer
that can open the socket: a stop is always safe, and must never be refused."""


def handle_request(
    daemon: Daemon, line: bytes, *, operator: bool = True, peer: Peer | None = None
) -> dict[str, Any]:
    """Answer one JSON-lines request; never raises, never changes state on bad input.

    ``operator`` false (a read-only peer) refuses :data:`OPERATOR_COMMANDS`; ``peer`` is
    logged with the command.
    """
    try:
        request = json.loads(line)
    except (ValueError, UnicodeDecodeError):
        return {"ok": False, "error": "not a JSON object"}
    if not isinstance(request, dict) or not isinstance(request.get("cmd"), str):
        return {"ok": False, "error": 'expected an object with a "cmd" string'}
    cmd = request["cmd"]
    if peer is not None and cmd != "status":
        log.info("control.command", cmd=cmd[:40], uid=peer.uid, pid=peer.pid, operator=operator)
    if cmd in OPERATOR_COMMANDS and not operator:
        uid = peer.uid if peer is not None else "?"
        return {
            "ok": False,
            "error": f"access: {cmd} needs an operator (uid {uid} has read-only access: status, "
            "follow and stop)",
        }
    try:
        if cmd == "status":
            return {"ok": True, "status": daemon.status()}
        if cmd == "home":
            return {"ok": True, **daemon.home()}
        if cmd == "stop":
            return {"ok": True, **daemon.stop()}
        if cmd == "run":
            return {"ok": True, **daemon.start_run(**_run_arguments(request))}
    except CommandError as exc:
        return {"ok": False, "error": str(exc)}
    except (StoreError, OSError) as exc:
        return {"ok": False, "error": f"store: {exc}"}
    return {"ok": False, "error": f"unknown command {cmd[:40]!r}"}


def _is_probe(line: bytes) -> bool:
    try:
        request = json.loads(line)
    except (ValueError, UnicodeDecodeError):
        return False
    return isinstance(request, dict) and request.get("cmd") == "probe"


async def _probe(daemon: Daemon) -> dict[str, Any]:
    """``{"cmd": "probe"}``: the one request that waits for the robot (at most a few s)."""
    return {"ok": True, "probe": await daemon.probe()}


def _json_numbers(values: Mapping[str, Any]) -> dict[str, Any]:
    """``values`` with NaN floats as None, so ``status --json`` stays strict JSON."""
    return {
        key: None if isinstance(value, float) and math.isnan(value) else value
        for key, value in values.items()
    }


def _run_arguments(request: Mapping[str, Any]) -> dict[str, Any]:
    allowed = {"cmd", "iterations", "trajectory", "law", "new", "subject", "note"}
    extra = sorted(set(request) - allowed)
    if extra:
        raise CommandError(f"run: unknown field {extra[0]!r}")
    iterations = request.get("iterations", 1)
    if not isinstance(iterations, int) or isinstance(iterations, bool):
        raise CommandError("iterations: must be an integer")
    for key in ("trajectory", "law", "subject", "note"):
        if request.get(key) is not None and not isinstance(request[key], str):
            raise CommandError(f"{key}: must be a string")
    new = request.get("new", False)
    if not isinstance(new, bool):
        raise CommandError("new: must be true or false")
    return {
        "iterations": iterations,
        "trajectory": request.get("trajectory"),
        "law": request.get("law"),
        "new": new,
        "subject": request.get("subject"),
        "note": request.get("note"),
    }


@dataclass(frozen=True)
class Peer:
    """The process at the other end of a control connection (``SO_PEERCRED``)."""

    pid: int
    uid: int
    gid: int

    @classmethod
    def of(cls, writer: asyncio.StreamWriter) -> Peer | None:
        sock = writer.get_extra_info("socket")
        if sock is None or not hasattr(socket, "SO_PEERCRED"):
            return None
        raw = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
        pid, uid, gid = struct.unpack("3i", raw)
        return cls(pid, uid, gid)

    def groups(self) -> set[int]:
        """The peer's primary and supplementary groups (from /proc; its gid if unreadable)."""
        found = {self.gid}
        with contextlib.suppress(OSError, ValueError):
            for line in Path(f"/proc/{self.pid}/status").read_text().splitlines():
                if line.startswith("Groups:"):
                    found.update(int(g) for g in line.split()[1:])
        return found


def is_operator(peer: Peer | None, operator_gid: int | None) -> bool:
    """Root, the daemon's own user and members of the operator group are operators; without
    an operator group, everyone who can open the socket is."""
    if operator_gid is None or peer is None:
        return True
    return peer.uid in (0, os.getuid()) or operator_gid in peer.groups()


async def serve_control(daemon: Daemon, path: Path, mode: int) -> asyncio.AbstractServer:
    """Listen on the Unix control socket with permissions ``mode`` (at most 0660).

    Each connection's peer is read with ``SO_PEERCRED`` and logged with every command but
    ``status``; at most ``service.max_connections`` are open (one more closes the one idle
    longest) and a connection silent for ``service.idle_timeout_s`` is closed, so a ``stop``
    always gets through.
    """
    _prepare_socket_path(path)
    service = daemon.config.service
    operator_gid = _group_id(service.operator_group)
    active: dict[asyncio.StreamWriter, float] = {}

    def make_room() -> None:
        while len(active) >= service.max_connections:
            idlest = min(active, key=active.__getitem__)
            del active[idlest]
            log.warning(
                "control.evicted", idle_s=round(time.monotonic() - active.get(idlest, 0), 1)
            )
            idlest.close()

    async def client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        make_room()
        active[writer] = time.monotonic()
        peer = Peer.of(writer)
        operator = is_operator(peer, operator_gid)
        try:
            while True:
                try:
                    line = await asyncio.wait_for(reader.readuntil(b"\n"), service.idle_timeout_s)
                except (asyncio.IncompleteReadError, TimeoutError):
                    break
                except asyncio.LimitOverrunError:
                    writer.write(b'{"ok": false, "error": "request too long"}\n')
                    break
                active[writer] = time.monotonic()
                if not line.strip():
                    continue
                reply = (
                    await _probe(daemon)
                    if _is_probe(line)
                    else handle_request(daemon, line, operator=operator, peer=peer)
                )
                writer.write(json.dumps(reply).encode() + b"\n")
                await writer.drain()
        except (ConnectionError, OSError):
            pass
        finally:
            active.pop(writer, None)
            writer.close()
            with contextlib.suppress(Exception):
                await writer.wait_closed()

    old_umask = os.umask(0o177)
    try:
        server = await asyncio.start_unix_server(
            client, path=str(path), limit=MAX_REQUEST_BYTES, backlog=service.max_connections * 4
        )
    finally:
        os.umask(old_umask)
    os.chmod(path, mode)
    if service.operator_group is not None:
        with contextlib.suppress(OSError):
            os.chown(path, -1, operator_gid if operator_gid is not None else -1)
    return server


def _group_id(name: str | None) -> int | None:
    if name is None:
        return None
    try:
        return grp.getgrnam(name).gr_gid
    except KeyError:
        raise ConfigError(f"service.operator_group: no group {name!r} on this machine") from None


def _prepare_socket_path(path: Path) -> None:
    """Create the socket's folder (no access for others) and remove a stale socket left by a
    killed daemon; the caller holds the socket's lock, so no live daemon owns it."""
    path.parent.mkdir(mode=0o750, parents=True, exist_ok=True)
    with contextlib.suppress(FileNotFoundError):
        path.unlink()


class DaemonLockedError(ControllerError, RuntimeError):
    """Another daemon holds the state directory or the control socket."""


class DaemonLock:
    """An exclusive ``flock`` on a lock file holding the owner's PID, for this process's life.

    Parameters
    ----------
    path : Path
        The lock file (created with mode 0640).
    what : str
        What it guards, for the message (``state directory /var/lib/kst-controller``).
    """

    def __init__(self, path: Path, what: str) -> None:
        self.path = path
        self.what = what
        self._fd: int | None = None

    def acquire(self) -> None:
        """Take the lock or raise :class:`DaemonLockedError` naming the holder's PID."""
        try:
            self.path.parent.mkdir(mode=0o750, parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o640)
        except OSError as exc:  # a read-only or missing store: the store's one-line error
            raise StoreError(
                f"cannot take the daemon lock: {exc.strerror}", self.path, exc.errno or 5
            ) from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "unknown"
            os.close(fd)
            raise DaemonLockedError(
                f"another kst-controller (PID {holder}) uses the {self.what}; stop it first "
                "or give this one its own --state-dir and --socket"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd

    def release(self) -> None:
        """Drop the lock (the file stays: removing it would race a starting daemon)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


# --- entry point -------------------------------------------------------------


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="kst-controller", description="The iterative learning control daemon."
    )
    parser.add_argument("--config", type=Path, required=True, help="YAML configuration file")
    parser.add_argument("--socket", type=Path, help="control socket (overrides service.socket)")
    parser.add_argument("--state-dir", type=Path, help="run store (overrides service.state_dir)")
    parser.add_argument("--robot", metavar="HOST:PORT", help="KST server (overrides robot.*)")
    return parser.parse_args(argv)


def overrides_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The command-line options as dotted config keys."""
    overrides: dict[str, Any] = {}
    if args.socket is not None:
        overrides["service.socket"] = str(args.socket.resolve())
    if args.state_dir is not None:
        overrides["service.state_dir"] = str(args.state_dir.resolve())
    if args.robot is not None:
        host, sep, port = args.robot.rpartition(":")
        if not sep or not host or not port.isdigit():
            raise ConfigError(f"--robot: expected HOST:PORT, got {args.robot!r}")
        overrides["robot.host"] = host.strip("[]")
        overrides["robot.port"] = int(port)
    return overrides


async def run_daemon(config: Config, config_path: Path | None = None) -> None:
    """Run until SIGTERM or SIGINT, then stop safely.

    Raises
    ------
    DaemonLockedError
        If another daemon holds the state directory or the socket (nothing is touched).
    """
    locks = [
        DaemonLock(
            config.service.state_dir / "daemon.lock", f"state directory {config.service.state_dir}"
        ),
        DaemonLock(
            config.service.socket.with_name(config.service.socket.name + ".lock"),
            f"control socket {config.service.socket}",
        ),
    ]
    taken: list[DaemonLock] = []
    try:
        for lock in locks:
            lock.acquire()
            taken.append(lock)
        await _serve(config, config_path)
    finally:
        for lock in taken:
            lock.release()


async def _serve(config: Config, config_path: Path | None) -> None:
    daemon = Daemon(config, config_path=config_path)
    daemon.recover()
    daemon.telemetry.start()
    await daemon.warm_up()  # before the socket opens: then every command answers at once
    server = await serve_control(daemon, config.service.socket, config.service.socket_mode)
    created = os.stat(config.service.socket)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    watchdog = asyncio.create_task(daemon.idle_watchdog())
    daemon.notifier.ready()
    daemon.link.start()
    daemon._notify_status()
    log.info("service.ready", socket=str(config.service.socket), robot=daemon.status()["robot"])
    try:
        await stop.wait()
    finally:
        log.info("service.stopping")
        server.close()
        watchdog.cancel()
        await daemon.shutdown()
        _unlink_if_ours(config.service.socket, created)


def _unlink_if_ours(path: Path, created: os.stat_result) -> None:
    """Remove the socket only if it is still the one this process created."""
    with contextlib.suppress(FileNotFoundError):
        now = os.stat(path)
        if (now.st_dev, now.st_ino) == (created.st_dev, created.st_ino):
            path.unlink()


def main(argv: Sequence[str] | None = None) -> int:
    """``kst-controller``: exit 0 after a clean stop, 1 if the store cannot be opened, 2 for a
    bad configuration."""
    args = parse_args(argv)
    try:
        config = load_config(args.config, overrides_from_args(args))
    except ConfigError as exc:
        print(f"kst-controller: {exc}", file=sys.stderr)
        return 2
    configure_logging(config.logging.level, json=config.logging.json_lines)
    os.umask(0o027)  # outside systemd (UMask=) too: no run file or folder open to others
    for warning in config_warnings(config):
        log.warning("config.unwise", detail=warning)
    report_theorems(config)
    try:
        with asyncio.Runner(loop_factory=_loop_factory()) as runner:
            runner.run(run_daemon(config, args.config.resolve()))
    except StoreError as exc:  # the state directory cannot be created or cleaned up
        print(f"kst-controller: store: {exc}", file=sys.stderr)
        return 1
    except DaemonLockedError as exc:
        print(f"kst-controller: {exc}", file=sys.stderr)
        return 1
    return 0


def _loop_factory() -> Callable[[], asyncio.AbstractEventLoop] | None:
    """uvloop where it is installed: its servo round trips match a blocking socket's
    (docs/kstpy.md); the pacer keeps its own clock, so uvloop's 1 ms timer resolution is fine."""
    try:
        import uvloop
    except ImportError:
        return None
    return uvloop.new_event_loop


def resume_digest(config: Mapping[str, Any], law: str) -> str:
    """SHA-256 of what a run's learned input depends on: the law's parameters, the safety
    section, the control period, the robot model and the initial input (not addresses, paths,
    telemetry or logging, which may change between sessions)."""

    def get(section: str, key: str | None = None) -> Any:
        value = config.get(section, {})
        return value.get(key) if key is not None and isinstance(value, Mapping) else value

    relevant = {
        "law": law,
        "params": (get("laws") or {}).get(law, {}),
        "safety": get("safety"),
        "period": get("control", "period"),
        "model": get("robot", "model"),
        "initial_input": get("session", "initial_input"),
    }
    return hashlib.sha256(json.dumps(relevant, sort_keys=True).encode()).hexdigest()


def report_theorems(config: Config) -> None:
    """Log which conditions of the paper's Theorems 1 and 2 the session's law meets."""
    law = config.session.law
    for condition in check_theorems(config.laws.get(law, {}), law=law, warn=False).conditions:
        level = log.info if condition.holds else log.warning
        level(
            "config.theorem",
            law=law,
            name=condition.name,
            holds=condition.holds,
            detail=condition.detail,
        )


if __name__ == "__main__":
    raise SystemExit(main())
