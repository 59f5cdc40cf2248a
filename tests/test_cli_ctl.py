"""``kst-ctl`` under a person's hands: Ctrl-C, pipes, option order, messages, units.

The end-to-end tests start the real simulator and daemon and run the real ``kst-ctl`` program;
Ctrl-C is a SIGINT sent to that process.
"""

from __future__ import annotations

import json
import math
import os
import re
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

from daemon_harness import DaemonProcess, kst_ctl

from controller import cli
from controller.store import RunStore


def _ctl_process(socket: Path, *args: str) -> subprocess.Popen[str]:
    """The real ``kst-ctl``, with SIGINT at its default (a test runner may start us ignoring it)."""
    return subprocess.Popen(
        [sys.executable, "-m", "controller.cli", "--socket", str(socket), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def _printed(ctl: subprocess.Popen[str], pattern: str, timeout: float = 60.0) -> str:
    """Read ``ctl``'s stdout until a line matches ``pattern``; return that line."""
    assert ctl.stdout is not None
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        ready, _, _ = select.select([ctl.stdout], [], [], left)
        line = ctl.stdout.readline() if ready else ""
        if not line:
            break
        if re.search(pattern, line):
            return line
    raise AssertionError(f"kst-ctl printed no line matching {pattern!r} within {timeout:g} s")


def _streaming(daemon: DaemonProcess, iteration: int, tick: int = 50) -> dict[str, object]:
    def streams(s: dict[str, object]) -> bool:
        p = s.get("progress")
        return isinstance(p, dict) and p["iteration"] >= iteration and p["tick"] >= tick

    return daemon.wait_for(streams)


def test_ctrl_c_in_follow_stops_the_run_says_which_iteration_and_exits_130(
    daemon: DaemonProcess, tmp_path: Path
) -> None:
    homed = kst_ctl(daemon.socket, "home")
    assert homed.returncode == 0, homed.stderr
    ctl = _ctl_process(daemon.socket, "run", "--iterations", "40", "--new", "--follow")
    _printed(ctl, r"iteration +1/40 +max\|e\| \[deg\]")  # --follow shows each iteration
    _streaming(daemon, iteration=2)
    ctl.send_signal(signal.SIGINT)
    _, err = ctl.communicate(timeout=60)
    assert ctl.returncode == 130, err
    assert "Traceback" not in err
    after = daemon.status()
    assert after["state"] == "idle"
    kept = after["iteration"]
    assert 1 <= kept < 40
    assert f"iteration {kept + 1} abandoned at tick" in err
    assert f"keeps iterations 1-{kept}" in err
    assert RunStore(tmp_path / "state").open_run(after["run_id"]).completed_iterations() == list(
        range(1, kept + 1)
    )


def test_ctrl_c_with_detach_leaves_the_run_going(daemon: DaemonProcess) -> None:
    homed = kst_ctl(daemon.socket, "home")
    assert homed.returncode == 0, homed.stderr
    ctl = _ctl_process(daemon.socket, "run", "--iterations", "40", "--new", "--follow", "--detach")
    _streaming(daemon, iteration=1)
    ctl.send_signal(signal.SIGINT)
    _, err = ctl.communicate(timeout=30)
    assert ctl.returncode == 130
    assert "detached" in err
    time.sleep(0.5)
    assert daemon.status()["state"] == "running"
    stopped = kst_ctl(daemon.socket, "stop")
    assert stopped.returncode == 0
    after = daemon.status()
    kept = after["iteration"]
    # at lockstep speed the stop may land between two iterations; either way it says so
    assert (f"stopped: iteration {kept + 1} abandoned at tick" in stopped.stdout) or (
        f"stopped: no iteration was abandoned; run {after['run_id']} has {kept}" in stopped.stdout
    )


def test_stop_says_which_iteration_was_abandoned(daemon: DaemonProcess) -> None:
    daemon.request({"cmd": "run", "iterations": 40, "new": True})
    _streaming(daemon, iteration=2, tick=100)
    result = kst_ctl(daemon.socket, "stop")
    assert result.returncode == 0, result.stderr
    kept = daemon.status()["iteration"]
    assert f"stopped: iteration {kept + 1} abandoned at tick" in result.stdout


def test_json_goes_before_or_after_the_subcommand(daemon: DaemonProcess) -> None:
    before = kst_ctl(daemon.socket, "--json", "status")
    after = kst_ctl(daemon.socket, "status", "--json")
    assert before.returncode == after.returncode == 0
    assert json.loads(before.stdout)["state"] == json.loads(after.stdout)["state"] == "idle"


def test_socket_goes_after_the_subcommand_too(daemon: DaemonProcess) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "controller.cli", "status", "--socket", str(daemon.socket)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("state: idle")


def test_a_closed_pipe_ends_quietly(daemon: DaemonProcess) -> None:
    ctl = _ctl_process(daemon.socket, "status")
    assert ctl.stdout is not None
    ctl.stdout.close()  # the reader is gone before kst-ctl writes, as `| head -0` would be
    _, err = ctl.communicate(timeout=60)
    assert ctl.returncode == 141
    assert err == ""


def test_status_through_head_prints_one_line_and_no_traceback(daemon: DaemonProcess) -> None:
    command = f"{sys.executable} -m controller.cli --socket {daemon.socket} status | head -1"
    result = subprocess.run(
        ["bash", "-c", command], capture_output=True, text=True, timeout=60, check=False
    )
    assert result.stdout == "state: idle\n"
    assert result.stderr == ""


def test_no_daemon_names_the_socket_and_how_to_point_at_another(tmp_path: Path) -> None:
    missing = tmp_path / "nobody.sock"
    result = subprocess.run(
        [sys.executable, "-m", "controller.cli", "status"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
        env={**os.environ, cli.SOCKET_ENV: str(missing)},
    )
    assert result.returncode == 3
    (line,) = result.stderr.strip().splitlines()
    assert f"no daemon at {missing}" in line
    assert "socket from $KST_CONTROLLER_SOCKET" in line
    assert "--socket PATH or KST_CONTROLLER_SOCKET=PATH" in line


def test_human_status_is_in_degrees_and_json_in_radians() -> None:
    rad = [0.01, 0.02, 0.0, 0.0, 0.0, 0.0, math.pi]
    status = {
        "state": "idle",
        "iteration": 3,
        "iterations_planned": 3,
        "last_metrics": {"max_abs_error_rad": rad, "max_error_rate": [0.1] * 7},
        "robot": "127.0.0.1:30001",
        "connected": False,
    }
    text = cli.format_status(status)
    assert "max |e| [deg]: 0.573 1.146 0.000 0.000 0.000 0.000 180.000" in text
    assert "robot: 127.0.0.1:30001 not connected" in text
    line = cli.format_iteration(status)
    assert line.endswith("max|e| [deg] 0.573 1.146 0.000 0.000 0.000 0.000 180.000")


def test_abandoned_names_the_iteration_the_tick_and_what_is_kept() -> None:
    progress = {"iteration": 4, "tick": 120, "ticks": 721}
    after = {"run_id": "r1", "iteration": 3}
    assert cli.abandoned(progress, after) == (
        "iteration 4 abandoned at tick 120/721 (not recorded); run r1 keeps iterations 1-3"
    )
    assert cli.abandoned(progress, {"run_id": "r1", "iteration": 4}).startswith(
        "no iteration was abandoned"
    )


def test_run_naming_another_trajectory_without_new_is_refused_with_the_reason(
    daemon: DaemonProcess,
) -> None:
    homed = kst_ctl(daemon.socket, "home")
    assert homed.returncode == 0, homed.stderr
    first = kst_ctl(daemon.socket, "run", "--iterations", "1", "--new", "--follow")
    assert first.returncode == 0, first.stderr
    before = daemon.status()
    refused = kst_ctl(daemon.socket, "run", "--trajectory", "drinking", "--iterations", "1")
    assert refused.returncode == 1
    assert (
        f"run {before['run_id']} uses trajectory 'circle', not 'drinking': add --new"
        in refused.stderr
    )
    law = kst_ctl(daemon.socket, "run", "--law", "mfailc")
    assert law.returncode == 1
    assert "uses law 'uchailc', not 'mfailc'" in law.stderr
    after = daemon.status()
    assert (after["run_id"], after["iteration"], after["state"]) == (before["run_id"], 1, "idle")
