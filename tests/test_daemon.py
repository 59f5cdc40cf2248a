"""The daemon end to end: the real simulator over TCP, the real daemon over its Unix socket.

Every test starts ``kst-fake-robot`` (lockstep clock) and ``kst-controller`` as subprocesses
and drives them as a user would, with ``kst-ctl`` or raw socket requests; results are read back
from the daemon's status and from its run files.
"""

from __future__ import annotations

import json
import socket
import stat
import time
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
from conftest import SimulatorProcess, start_simulator_process
from daemon_harness import DaemonProcess, kst_ctl, start_daemon, write_config

from controller.report import CONVERGENCE_PNG
from controller.store import RunStore

SIM_ARGS = ("--clock", "lockstep", "--arm", "kinematic")


def running_in(daemon: DaemonProcess, *, iteration: int, tick: int = 50) -> dict[str, object]:
    """Wait until the daemon streams ``tick`` of iteration ``iteration``."""

    def streaming(s: dict[str, object]) -> bool:
        p = s.get("progress")
        return isinstance(p, dict) and p["iteration"] >= iteration and p["tick"] >= tick

    return daemon.wait_for(streaming)


def test_short_run_reduces_the_tracking_error(daemon: DaemonProcess, tmp_path: Path) -> None:
    assert kst_ctl(daemon.socket, "home").returncode == 0
    result = kst_ctl(daemon.socket, "--json", "run", "--iterations", "3", "--new", "--follow")
    assert result.returncode == 0, result.stderr
    status = json.loads(result.stdout.splitlines()[-1])
    assert status["state"] == "idle"
    assert (status["iteration"], status["iterations_planned"]) == (3, 3)
    assert len(status["last_metrics"]["max_error_rate"]) == 7
    assert len(status["last_metrics"]["max_abs_error_rad"]) == 7
    run = RunStore(tmp_path / "state").open_run(status["run_id"])
    assert run.completed_iterations() == [1, 2, 3]
    first, last = run.read_iteration(1), run.read_iteration(3)
    assert np.max(last.metrics.max_abs_error_rad) < 0.5 * np.max(first.metrics.max_abs_error_rad)
    assert first.u.shape == first.y.shape == first.y_d.shape
    assert np.allclose(last.y_d, first.y_d)


def test_status_json_has_the_documented_fields(daemon: DaemonProcess) -> None:
    result = kst_ctl(daemon.socket, "--json", "status")
    assert result.returncode == 0
    status = json.loads(result.stdout)
    for key in ("state", "run_id", "iteration", "iterations_planned", "fault", "last_metrics"):
        assert key in status
    assert status["state"] == "idle"
    assert status["fault"] is None


def test_stop_during_a_run_holds_and_keeps_completed_iterations(
    daemon: DaemonProcess, tmp_path: Path
) -> None:
    daemon.request({"cmd": "run", "iterations": 50, "new": True})
    running_in(daemon, iteration=2, tick=100)
    result = kst_ctl(daemon.socket, "--json", "stop")
    assert result.returncode == 0, result.stderr
    status = json.loads(result.stdout)
    assert status["state"] == "idle"
    assert status["fault"] is None
    completed = status["iteration"]
    assert 1 <= completed < 50
    run = RunStore(tmp_path / "state").open_run(status["run_id"])
    assert run.completed_iterations() == list(range(1, completed + 1))
    stopped = [e for e in daemon.log_events() if e["event"] == "iteration.stopped"]
    assert len(stopped) == 1


def test_killed_simulator_faults_the_daemon_and_loses_nothing(
    daemon: DaemonProcess, simulator: SimulatorProcess, tmp_path: Path
) -> None:
    daemon.request({"cmd": "run", "iterations": 50, "new": True})
    running_in(daemon, iteration=2, tick=100)
    simulator.process.kill()
    status = daemon.wait_for(lambda s: s["state"] == "fault", timeout=10)
    assert "robot" in status["fault"] or "servo" in status["fault"]
    run = RunStore(tmp_path / "state").open_run(status["run_id"])
    completed = run.completed_iterations()
    assert completed == list(range(1, status["iteration"] + 1))
    assert completed, "the iteration before the kill completed"
    for k in completed:
        assert run.read_iteration(k).y.shape == (721, 7)
    refused = kst_ctl(daemon.socket, "run", "--iterations", "1")
    assert refused.returncode == 1
    assert "fault" in refused.stderr

    revived = start_simulator_process(
        *SIM_ARGS, "--port", str(simulator.port), stderr_path=tmp_path / "sim2.log"
    )
    try:
        assert kst_ctl(daemon.socket, "home").returncode == 0
        assert daemon.status()["fault"] is None
        accepted = daemon.request({"cmd": "run", "iterations": 1})
        assert accepted["run_id"] == status["run_id"]
        assert accepted["from_iteration"] == completed[-1] + 1
        done = daemon.wait_for(lambda s: s["state"] == "idle")
        assert done["iteration"] == completed[-1] + 1
    finally:
        revived.stop()


def test_sigkilled_daemon_restarts_disarmed_and_resumes_the_run(
    daemon: DaemonProcess, simulator: SimulatorProcess, tmp_path: Path
) -> None:
    daemon.request({"cmd": "run", "iterations": 50, "new": True})
    running_in(daemon, iteration=2, tick=100)
    before = daemon.status()
    daemon.kill()

    restarted = start_daemon(tmp_path / "controller.yaml", tmp_path / "controller2.log")
    try:
        status = restarted.status()
        assert status["state"] == "idle"
        assert status["run_id"] == before["run_id"]
        assert status["iteration"] >= before["iteration"]
        time.sleep(0.3)
        assert restarted.status()["iteration"] == status["iteration"], "nothing runs by itself"
        accepted = restarted.request({"cmd": "run", "iterations": 1})
        assert accepted["run_id"] == before["run_id"]
        assert accepted["from_iteration"] == status["iteration"] + 1
        done = restarted.wait_for(lambda s: s["state"] == "idle")
        assert done["iteration"] == status["iteration"] + 1
    finally:
        restarted.stop()


def _raw_exchange(path: Path, payload: bytes) -> list[dict[str, object]]:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.settimeout(5)
        sock.connect(str(path))
        sock.sendall(payload)
        sock.shutdown(socket.SHUT_WR)
        data = b""
        while chunk := sock.recv(65536):
            data += chunk
    return [json.loads(line) for line in data.splitlines()]


@pytest.mark.parametrize(
    ("payload", "error"),
    [
        (b"\x00\xff\xfe garbage\n", "not a JSON object"),
        (b"[1, 2, 3]\n", "cmd"),
        (b"{}\n", "cmd"),
        (b'{"cmd": "fly"}\n', "unknown command"),
        (b'{"cmd": "run", "iterations": "many"}\n', "iterations"),
        (b'{"cmd": "run", "iterations": 0}\n', "iterations"),
        (b'{"cmd": "run", "iterations": 2, "speed": 9}\n', "unknown field"),
        (b'{"cmd": "run", "iterations": 2, "law": "pid"}\n', "law"),
        (b'{"cmd": "run", "iterations": 2, "trajectory": "moonwalk"}\n', "trajectory"),
    ],
)
def test_malformed_control_requests_get_an_error_and_change_nothing(
    daemon: DaemonProcess, tmp_path: Path, payload: bytes, error: str
) -> None:
    (reply,) = _raw_exchange(daemon.socket, payload)
    assert reply["ok"] is False
    assert error in str(reply["error"])
    status = daemon.status()
    assert (status["state"], status["run_id"]) == ("idle", None)
    assert RunStore(tmp_path / "state").list_runs() == []


def test_an_overlong_control_line_is_refused_and_the_daemon_still_answers(
    daemon: DaemonProcess,
) -> None:
    replies = _raw_exchange(daemon.socket, b"{" + b" " * 200_000 + b"}\n")
    assert replies == [{"ok": False, "error": "request too long"}]
    assert daemon.status()["state"] == "idle"


def test_two_run_requests_at_once_start_one_run(daemon: DaemonProcess) -> None:
    payload = b'{"cmd": "run", "iterations": 2, "new": true}\n' * 2
    first, second = _raw_exchange(daemon.socket, payload)
    assert first["ok"] is True
    assert second == {"ok": False, "error": "busy: running"}
    done = daemon.wait_for(lambda s: s["state"] == "idle")
    assert done["iteration"] == 2


def test_control_socket_is_not_open_to_others(daemon: DaemonProcess) -> None:
    mode = stat.S_IMODE(daemon.socket.stat().st_mode)
    assert mode & 0o007 == 0
    assert mode <= 0o660


def test_unreachable_daemon_is_a_one_line_error(tmp_path: Path) -> None:
    result = kst_ctl(tmp_path / "nobody.sock", "status")
    assert result.returncode == 3
    assert result.stderr.startswith("kst-ctl: no daemon at")
    assert len(result.stderr.strip().splitlines()) == 1


def test_iterations_do_not_wait_for_the_convergence_plot(
    simulator: SimulatorProcess, tmp_path: Path
) -> None:
    """Each plot is made 4 s slower: the next iteration starts before the plot of the one
    before is written, the last plot covers the last iteration, and a stop while a plot is
    being made skips it and leaves the previous plot whole."""
    config = write_config(tmp_path, simulator.port)
    daemon = start_daemon(config, tmp_path / "controller.log", plot_delay_s=4.0)
    try:
        result = kst_ctl(daemon.socket, "--json", "run", "--iterations", "2", "--new", "--follow")
        assert result.returncode == 0, result.stderr
        run_id = daemon.status()["run_id"]
        daemon.wait_for_event("report.plot_written", run_id=run_id, k=2, timeout=180)
        run_dir = RunStore(tmp_path / "state").open_run(run_id).path
        drawn = (run_dir / CONVERGENCE_PNG).read_bytes()
        result = kst_ctl(daemon.socket, "--json", "run", "--iterations", "1", "--follow")
        assert result.returncode == 0, result.stderr
    finally:
        assert daemon.stop() == 0  # within the 4 s of the third plot's delay
    events = [
        (e["event"], e.get("k"))
        for e in daemon.log_events()
        if e["event"].startswith(("iteration.", "report.plot_", "service.stopped"))
    ]
    assert events.index(("iteration.started", 2)) < events.index(("report.plot_written", 1))
    assert ("report.plot_skipped", 3) in events
    assert ("report.plot_written", 3) not in events
    assert events[-1] == ("service.stopped", None)
    assert (run_dir / CONVERGENCE_PNG).read_bytes() == drawn
    image = matplotlib.image.imread(run_dir / CONVERGENCE_PNG)
    assert image.shape[:2] == (400, 1000)
    assert [p.name for p in run_dir.iterdir() if p.name.startswith(".")] == []
