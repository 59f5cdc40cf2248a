"""The daemon's convergence check, end to end: the dynamic simulated arm with a stroke patient.

The first iteration carries the identification dither; after it the daemon reports the law's
predicted growth in ``status --json`` and in the iteration record, and stops a law predicted to
diverge before its next iteration (docs/laws.md "Identification and the convergence predictor").
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import SimulatorProcess, start_simulator_process
from daemon_harness import DaemonProcess, kst_ctl, start_daemon, write_config

from controller.store import RunStore

SIM_ARGS = ("--clock", "lockstep", "--arm", "dynamic", "--patient", "stroke-mild", "--seed", "0")


@pytest.fixture
def simulator(tmp_path: Path) -> Iterator[SimulatorProcess]:
    sim = start_simulator_process(
        *SIM_ARGS, stderr_path=tmp_path / "simulator.log", startup_timeout=120.0
    )
    yield sim
    sim.stop()


def daemon_for(tmp_path: Path, port: int, **safety: object) -> DaemonProcess:
    config = write_config(tmp_path, port, safety={"allow_predicted_divergence": False, **safety})
    return start_daemon(config, tmp_path / "controller.log", timeout=120.0)


def run(daemon: DaemonProcess, law: str, iterations: int) -> dict[str, object]:
    assert kst_ctl(daemon.socket, "home", timeout=600).returncode == 0
    result = kst_ctl(
        daemon.socket, "--json", "run", "--law", law, "--iterations", str(iterations), "--new",
        "--follow", timeout=1200,
    )  # fmt: skip
    status: dict[str, object] = json.loads(result.stdout.splitlines()[-1])
    return status


def test_the_papers_uchailc_is_stopped_before_its_second_iteration(
    tmp_path: Path, simulator: SimulatorProcess
) -> None:
    daemon = daemon_for(tmp_path, simulator.port)
    try:
        status = run(daemon, "uchailc-paper", 4)
    finally:
        daemon.stop()
    assert status["state"] == "fault"
    assert status["iteration"] == 1
    fault = str(status["fault"])
    match = re.fullmatch(r"predicted divergence \(growth (\d\.\d\d) on A(\d)\)", fault)
    assert match is not None, fault
    stability = status["stability"]
    assert isinstance(stability, dict)
    assert stability["identified_at"] == 1
    assert 1.1 < stability["predicted_growth"] < 1.3
    # the asymptotic figure, without the guard and the window, is above the projection
    assert stability["asymptotic_growth"] > stability["predicted_growth"]
    assert float(match.group(1)) == pytest.approx(stability["predicted_growth"], abs=0.005)
    assert int(match.group(2)) == stability["worst_joint"]
    record = RunStore(tmp_path / "state").open_run(str(status["run_id"])).read_iteration(1)
    assert record.stability is not None
    assert record.stability["predicted_growth"] == stability["predicted_growth"]
    assert any(e.get("event") == "stability.divergence" for e in daemon.log_events())


def test_uchailc_with_compensation_is_predicted_to_converge_and_runs_on(
    tmp_path: Path, simulator: SimulatorProcess
) -> None:
    daemon = daemon_for(tmp_path, simulator.port)
    try:
        status = run(daemon, "uchailc", 2)
    finally:
        daemon.stop()
    assert status["state"] == "idle", status.get("fault")
    assert status["iteration"] == 2
    stability = status["stability"]
    assert isinstance(stability, dict)
    assert stability["identified_at"] == 1
    # converged to its floor over the window k = 12-25: flat, not growing
    assert 0.95 < stability["predicted_growth"] < 1.02
    assert stability["asymptotic_growth"] < 1.0


def test_allow_predicted_divergence_runs_the_papers_law_on(
    tmp_path: Path, simulator: SimulatorProcess
) -> None:
    daemon = daemon_for(tmp_path, simulator.port, allow_predicted_divergence=True)
    try:
        status = run(daemon, "uchailc-paper", 2)
    finally:
        daemon.stop()
    assert status["state"] == "idle", status.get("fault")
    assert status["iteration"] == 2
    stability = status["stability"]
    assert isinstance(stability, dict)
    assert stability["predicted_growth"] > 1.1
