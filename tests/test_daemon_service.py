"""The daemon as a service: sd_notify on a real datagram socket, SIGTERM, its Rerun recording,
and ``kst-demo``, the main job."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from conftest import SimulatorProcess, start_simulator_process
from daemon_harness import start_daemon, write_config

from controller.store import RunStore

SIM_ARGS = ("--clock", "lockstep", "--arm", "kinematic")


@pytest.fixture
def simulator(tmp_path: Path) -> Iterator[SimulatorProcess]:
    sim = start_simulator_process(*SIM_ARGS, stderr_path=tmp_path / "simulator.log")
    yield sim
    sim.stop()


@pytest.fixture(autouse=True)
def _private_rerun_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Keep Rerun's analytics opt-out file out of the user's home."""
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg-config"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg-data"))


def _datagrams(sock: socket.socket, until: str, timeout: float) -> list[str]:
    """Receive sd_notify datagrams until one contains ``until``."""
    messages: list[str] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        sock.settimeout(max(deadline - time.monotonic(), 0.01))
        try:
            message = sock.recv(4096).decode()
        except TimeoutError:
            break
        messages.append(message)
        if until in message:
            return messages
    raise AssertionError(f"no {until!r} within {timeout} s; got {messages}")


def test_sd_notify_ready_status_watchdog_and_stopping(
    tmp_path: Path, simulator: SimulatorProcess
) -> None:
    notify_path = tmp_path / "notify.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(str(notify_path))
        env = {"NOTIFY_SOCKET": str(notify_path), "WATCHDOG_USEC": "400000"}
        daemon = start_daemon(write_config(tmp_path, simulator.port), tmp_path / "c.log", env=env)
        try:
            ready = _datagrams(sock, "READY=1", 30)
            assert any(m.startswith("STATUS=idle") for m in ready) or "READY=1" in ready[-1]
            watchdog = _datagrams(sock, "WATCHDOG=1", 5)
            assert watchdog[-1] == "WATCHDOG=1"
            daemon.request({"cmd": "run", "iterations": 1, "new": True})
            statuses = _datagrams(sock, "iteration 1/1", 60)
            assert any("WATCHDOG=1" in m for m in statuses), "pinged from the control loop"
            assert "max |e|" in statuses[-1]
        finally:
            code = daemon.stop()
        assert code == 0
        assert "STOPPING=1" in _datagrams(sock, "STOPPING=1", 5)[-1]


def test_sigterm_during_a_run_stops_held_and_exits_cleanly(
    tmp_path: Path, simulator: SimulatorProcess
) -> None:
    daemon = start_daemon(write_config(tmp_path, simulator.port), tmp_path / "c.log")
    daemon.request({"cmd": "run", "iterations": 50, "new": True})
    daemon.wait_for(lambda s: bool(s["progress"]) and s["progress"]["tick"] > 50)
    assert daemon.stop() == 0
    events = [e["event"] for e in daemon.log_events()]
    assert "iteration.stopped" in events
    assert events[-1] == "service.stopped"
    run = RunStore(tmp_path / "state").latest_run()
    assert run is not None
    for k in run.completed_iterations():
        assert run.read_iteration(k).y.shape == (721, 7)


def test_saved_recording_holds_the_session(tmp_path: Path, simulator: SimulatorProcess) -> None:
    recording = tmp_path / "session.rrd"
    config = write_config(
        tmp_path, simulator.port, telemetry={"mode": "save", "path": str(recording)}
    )
    daemon = start_daemon(config, tmp_path / "c.log")
    daemon.request({"cmd": "run", "iterations": 2, "new": True})
    daemon.wait_for(lambda s: s["state"] == "idle" and s["iteration"] == 2)
    assert daemon.stop() == 0

    store = rr.chunk.RrdReader(recording).store()
    entities = {line.split()[0] for line in store.summary().splitlines()}
    for joint in ("A1", "A4", "A7"):
        assert {f"/joints/{joint}/desired", f"/joints/{joint}/measured"} <= entities
        assert f"/metrics/max_abs_error_rad/{joint}" in entities
    assert "/stability/predicted_growth" in entities
    ticks = [
        chunk.to_record_batch().num_rows
        for chunk in rr.chunk.RrdReader(recording).stream().to_chunks()
        if chunk.entity_path == "/joints/A4/measured" and not chunk.is_static
    ]
    assert sum(ticks) == 2 * 721


def test_kst_demo_writes_summary_recording_and_plot(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    result = subprocess.run(
        [sys.executable, "-m", "controller.demo", "--iterations", "2", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert result.returncode == 0, result.stderr + result.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["law"], summary["trajectory"]) == ("uchailc", "circle")
    assert summary["params"]["compensation"] is True
    assert summary["params"]["innovation"] == "model"
    assert summary["stopped_reason"] is None
    assert [row["k"] for row in summary["iterations"]] == [1, 2]
    # projected over k + 11 .. k + 24, at its floor: flat, not growing (docs/laws.md)
    assert all(row["predicted_growth"] < 1.02 for row in summary["iterations"])
    for row in summary["iterations"]:
        for key in ("max_error_rate", "max_abs_error_rad", "rms_error_rad"):
            assert len(row[key]) == 7
            assert np.all(np.isfinite(row[key]))
    first, second = summary["iterations"]
    assert max(second["max_abs_error_rad"]) < max(first["max_abs_error_rad"])
    assert (out / "session.rrd").stat().st_size > 10_000
    assert (out / "convergence.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert " 2 " in result.stdout.splitlines()[-4] or "2 iterations" in result.stdout
    assert first["movement"]["speed_peaks"] >= 1
    assert len(first["movement"]["range_of_motion_rad"]) == 7
    (report,) = out.glob("*-report.html")
    assert summary["run_id"] in report.read_text(encoding="utf-8")


def test_sigterm_during_homing_abandons_the_motion_and_exits(tmp_path: Path) -> None:
    sim = start_simulator_process(
        "--clock", "realtime", "--arm", "kinematic", stderr_path=tmp_path / "sim.log"
    )
    try:
        far = [2.5, 0.64, 0.0, -1.04, 0.0, 1.46, 0.0]  # about 27 s of PTP at 10 % speed
        config = write_config(
            tmp_path,
            sim.port,
            robot={"home": far, "ptp_rel_vel": 0.1},
            control={"pace": "realtime"},
        )
        daemon = start_daemon(config, tmp_path / "c.log")
        daemon.request({"cmd": "home"})
        daemon.wait_for(lambda s: s["state"] == "homing")
        time.sleep(0.5)
        daemon.process.terminate()
        assert daemon.process.wait(10) == 0, "SIGTERM must not wait for the whole motion"
        events = [e["event"] for e in daemon.log_events()]
        assert "safety.abort" in events
        assert "homing.finished" not in events
        assert events[-1] == "service.stopped"
    finally:
        sim.stop()


def test_stop_during_the_approach_motion_abandons_it(tmp_path: Path) -> None:
    far = [2.5, 0.64, 0.0, -1.04, 0.0, 1.46, 0.0]  # about 27 s of PTP to the circle's start
    sim_config = tmp_path / "sim.yaml"
    sim_config.write_text(f"server:\n  initial_posture: {far}\n", encoding="utf-8")
    sim = start_simulator_process(
        "--clock", "realtime", "--arm", "kinematic", "--config", str(sim_config),
        stderr_path=tmp_path / "sim.log",
    )  # fmt: skip
    try:
        config = write_config(
            tmp_path, sim.port, robot={"ptp_rel_vel": 0.1}, control={"pace": "realtime"}
        )
        daemon = start_daemon(config, tmp_path / "c.log")
        daemon.request({"cmd": "run", "iterations": 1, "new": True})
        daemon.wait_for(lambda s: bool(s["progress"]))
        time.sleep(0.5)
        daemon.request({"cmd": "stop"})
        status = daemon.wait_for(lambda s: s["state"] == "fault", timeout=10)
        assert "start posture" in status["fault"]
        assert status["iteration"] == 0
        assert daemon.stop() == 0
    finally:
        sim.stop()


def test_kst_demo_reports_the_papers_uchailc_stopped_by_the_convergence_check(
    tmp_path: Path,
) -> None:
    out = tmp_path / "demo"
    result = subprocess.run(
        [sys.executable, "-m", "controller.demo", "--law", "uchailc-paper", "--iterations", "3",
         "--out", str(out)],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr + result.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["law"] == "uchailc-paper"
    assert summary["params"]["compensation"] is True
    assert summary["params"]["innovation"] == "ppd"
    assert summary["stopped_reason"].startswith("predicted divergence (growth 1.")
    assert [row["k"] for row in summary["iterations"]] == [1]
    assert summary["iterations"][0]["predicted_growth"] > 1.05
