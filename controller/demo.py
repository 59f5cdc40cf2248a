"""``kst-demo``: the main job on the embedded default, with no robot and no set-up.

Starts the simulator (``kst-fake-robot``, lockstep clock, patient model on) and
the daemon (``kst-controller`` with the shipped ``sim.yaml``), homes, runs a learning
session through the daemon's control socket as ``kst-ctl`` would, prints a table
per iteration, and writes into ``--out``:

* ``summary.json``: ``law``, ``params`` (the law's parameters as run, e.g. ``"compensation"``
  for UCHAILC), ``trajectory``, ``stopped_reason`` (null, or the fault that ended the run, e.g.
  ``"predicted divergence (growth 1.21 on A5)"``), ``iterations``: a list of
  ``{"k", "max_error_rate": [7], "max_abs_error_rad": [7], "rms_error_rad": [7], "movement",
  "predicted_growth": float | null}`` (``movement``: the clinical movement metrics of
  docs/data-and-reports.md, null for NaN);
* ``session.rrd``: the Rerun recording of the session;
* ``convergence.png``: max |error| per joint over the iterations;
* ``<run_id>-report.html`` (with its ``-convergence.png`` and ``-joints.csv``): the
  clinician's report of the run (:mod:`controller.report`);
* ``state/``: the daemon's run store (every iteration's inputs, outputs, law state);

then stops both processes.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from controller import atomic, cli
from controller.errors import ControllerError
from controller.laws import LAWS, law_parameters
from controller.resources import SIM_CONFIG
from controller.simulator import SimulatorProcess, SimulatorStartError, start_simulator
from controller.states import DaemonState

STARTUP_TIMEOUT_S = 60.0
SIMULATOR_STARTUP_TIMEOUT_S = 180.0
"""s: the first start after an install compiles the simulator's Numba kernels (about 20 s of
CPU, measured at about 60 s on a loaded two-core machine); later starts load them in seconds."""


class DemoError(ControllerError, RuntimeError):
    """A part of the demo did not start or the session failed."""


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="kst-demo", description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--trajectory", default="circle", choices=("circle", "drinking"))
    parser.add_argument("--law", default="uchailc", choices=tuple(LAWS))
    parser.add_argument("--seed", type=int, default=0, help="seed of the patient model")
    parser.add_argument("--patient", default="stroke-mild")
    parser.add_argument("--out", type=Path, default=Path("out/demo"))
    parser.add_argument(
        "--config", type=Path, default=SIM_CONFIG, help="daemon config to start from"
    )
    return parser.parse_args(argv)


def write_daemon_config(args: argparse.Namespace, port: int, out: Path) -> Path:
    """The sim config with this session's port, socket, state folder and recording."""
    config = yaml.safe_load(args.config.read_text(encoding="utf-8")) or {}
    config.setdefault("robot", {}).update({"host": "127.0.0.1", "port": port})
    config.setdefault("service", {}).update(
        {
            "socket": str((out / "control.sock").resolve()),
            "state_dir": str((out / "state").resolve()),
        }
    )
    config["telemetry"] = {"mode": "save", "path": str((out / "session.rrd").resolve())}
    config.setdefault("session", {}).update({"trajectory": args.trajectory, "law": args.law})
    trajectories_dir = config.get("trajectories_dir")
    if trajectories_dir is not None and not Path(trajectories_dir).is_absolute():
        config["trajectories_dir"] = str(
            (args.config.resolve().parent / trajectories_dir).resolve()
        )
    path = out / "controller.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False), encoding="utf-8")
    return path


def start_daemon(config_path: Path, socket_path: Path, log_file: Any) -> subprocess.Popen[bytes]:
    """Start ``kst-controller`` and wait until its control socket answers."""
    process = subprocess.Popen(
        [sys.executable, "-m", "controller.service", "--config", str(config_path)],
        stdout=log_file,
        stderr=log_file,
    )
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise DemoError(f"the daemon exited with {process.returncode} (see {log_file.name})")
        try:
            cli.status(socket_path)
            return process
        except cli.DaemonUnreachableError:
            time.sleep(0.1)
    process.kill()
    raise DemoError("the daemon did not open its control socket in time")


def run_session(args: argparse.Namespace, socket_path: Path) -> dict[str, Any]:
    """Home, run the iterations, print one row per iteration; return the final status."""
    cli.request(socket_path, {"cmd": "home"})
    status = cli.wait_while(socket_path, {DaemonState.HOMING}, timeout=STARTUP_TIMEOUT_S)
    if status["state"] != DaemonState.IDLE:
        raise DemoError(f"homing failed: {status.get('fault')}")
    cli.request(
        socket_path,
        {
            "cmd": "run",
            "iterations": args.iterations,
            "trajectory": args.trajectory,
            "law": args.law,
            "new": True,
        },
    )
    print(f"{args.law} on {args.trajectory}, patient {args.patient} (seed {args.seed})")
    print(" k   max|e| per joint [deg]" + " " * 36 + "max rate (46)  predicted growth")
    shown = 0
    while True:
        status = cli.status(socket_path)
        iteration = int(status["iteration"])
        if iteration > shown and status["last_metrics"]:
            metrics = status["last_metrics"]
            degrees = " ".join(f"{v * 57.29578:6.3f}" for v in metrics["max_abs_error_rad"])
            growth = (status.get("stability") or {}).get("predicted_growth")
            predicted = "" if growth is None else f"   {growth:.3f}"
            print(
                f"{iteration:2d}  {degrees}   {max(metrics['max_error_rate']):.4f}{predicted}",
                flush=True,
            )
            shown = iteration
        if status["state"] not in cli.ACTIVE_STATES:
            return status
        time.sleep(0.1)


def write_summary(
    args: argparse.Namespace, out: Path, stopped_reason: str | None = None
) -> list[dict[str, Any]]:
    """``summary.json``, ``convergence.png`` and the report from the daemon's run files."""
    from controller.report import write_report
    from controller.store import RunStore

    run = RunStore(out / "state").latest_run()
    if run is None:
        raise DemoError("the daemon wrote no run")
    rows = []
    for k in run.completed_iterations():
        record = run.read_iteration(k)
        movement = None
        if record.movement is not None:
            movement = {
                key: None if isinstance(value, float) and value != value else value
                for key, value in record.movement.to_dict().items()
            }
        growth = (record.stability or {}).get("predicted_growth")
        rows.append(
            {"k": k, **record.metrics.to_dict(), "movement": movement, "predicted_growth": growth}
        )
    configured = (run.config().get("laws") or {}).get(args.law) or {}
    summary = {
        "law": args.law,
        "params": law_parameters(args.law, configured),
        "trajectory": args.trajectory,
        "run_id": run.run_id,
        "stopped_reason": stopped_reason,
        "iterations": rows,
    }
    atomic.write_bytes(out / "summary.json", json.dumps(summary, indent=2).encode())
    plot_convergence(rows, out / "convergence.png", title=f"{args.law}, {args.trajectory}")
    write_report(run, out)
    return rows


def plot_convergence(rows: list[dict[str, Any]], path: Path, *, title: str) -> None:
    """Max |error| per joint and iteration, log scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    ks = [row["k"] for row in rows]
    for joint in range(7):
        ax.semilogy(
            ks, [row["max_abs_error_rad"][joint] for row in rows], marker="o", label=f"A{joint + 1}"
        )
    ax.set_xlabel("iteration k")
    ax.set_ylabel("max |e| [rad]")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(ncol=4, fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def stop_process(process: subprocess.Popen[Any], *, timeout: float = 20.0) -> int:
    """SIGTERM, wait, SIGKILL if it does not end."""
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    return process.returncode


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("summary.json", "session.rrd", "convergence.png"):
        (out / stale).unlink(missing_ok=True)
    socket_path = (out / "control.sock").resolve()
    os.environ.setdefault("RERUN_TELEMETRY_ENABLED", "false")
    simulator: SimulatorProcess | None = None
    daemon = None
    with open(out / "controller.log", "w") as ctl_log:
        try:
            simulator = start_simulator(
                "--host", "127.0.0.1", "--clock", "lockstep", "--arm", "dynamic",
                "--patient", args.patient, "--seed", str(args.seed),
                log_path=out / "simulator.log", startup_timeout=SIMULATOR_STARTUP_TIMEOUT_S,
            )  # fmt: skip
            config_path = write_daemon_config(args, simulator.port, out)
            daemon = start_daemon(config_path, socket_path, ctl_log)
            final = run_session(args, socket_path)
        except (
            DemoError,
            SimulatorStartError,
            cli.DaemonRefusedError,
            cli.DaemonUnreachableError,
        ) as exc:
            print(f"kst-demo: {exc}", file=sys.stderr)
            return 1
        finally:
            if daemon is not None:
                stop_process(daemon)
            if simulator is not None:
                simulator.stop()
    fault = final.get("fault") if final["state"] != DaemonState.IDLE else None
    if fault is not None:
        print(f"kst-demo: the session ended in {final['state']}: {fault}", file=sys.stderr)
    try:
        rows = write_summary(args, out, fault)
    except DemoError as exc:
        print(f"kst-demo: {exc}", file=sys.stderr)
        return 1
    print(
        f"wrote {out / 'summary.json'}, {out / 'session.rrd'}, {out / 'convergence.png'}, "
        f"{out}/*-report.html"
    )
    if rows:
        print(f"{len(rows)} iterations; last max |e| {max(rows[-1]['max_abs_error_rad']):.5f} rad")
    # a stop by the convergence check is the safety system doing its job, reported, not a failure
    return 0 if fault is None or fault.startswith("predicted divergence") else 1


if __name__ == "__main__":
    raise SystemExit(main())
