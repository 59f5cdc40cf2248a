"""The real daemon as a subprocess, its config, and ``kst-ctl`` calls, for end-to-end tests."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from controller import cli
from controller.resources import SIM_CONFIG


def write_config(folder: Path, port: int, **sections: Mapping[str, Any]) -> Path:
    """the shipped ``sim.yaml`` pointed at ``port`` with its socket and store in ``folder``."""
    config = yaml.safe_load(SIM_CONFIG.read_text(encoding="utf-8"))
    config["robot"]["port"] = port
    config["service"] = {"socket": str(folder / "control.sock"), "state_dir": str(folder / "state")}
    config["logging"] = {"level": "debug", "json_lines": True}
    # A loaded 2-core test machine can stall a lockstep reply well past 3 periods.
    config["control"]["reply_timeout_periods"] = 30
    # These daemons serve tests of faults, the CLI and the store over several iterations; the
    # predictor's stop is tested on its own (test_daemon_stability.py sets it back).
    config.setdefault("safety", {})["allow_predicted_divergence"] = True
    for name, values in sections.items():
        config.setdefault(name, {}).update(values)
    path = folder / "controller.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False), encoding="utf-8")
    return path


@dataclass
class DaemonProcess:
    """A ``kst-controller`` subprocess and where it listens."""

    process: subprocess.Popen[bytes]
    socket: Path
    log_path: Path

    def status(self) -> dict[str, Any]:
        return cli.status(self.socket)

    def request(self, message: dict[str, Any]) -> dict[str, Any]:
        return cli.request(self.socket, message)

    def wait_for(
        self,
        predicate: Callable[[dict[str, Any]], bool],
        *,
        timeout: float = 60.0,
        interval: float = 0.01,
    ) -> dict[str, Any]:
        """Poll the status every ``interval`` s until ``predicate`` holds; fail the test after
        ``timeout`` s."""
        deadline = time.monotonic() + timeout
        status = self.status()
        while not predicate(status):
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out waiting; last status {status}\n{self.log()}")
            time.sleep(interval)
            status = self.status()
        return status

    def log_events(self) -> list[dict[str, Any]]:
        """The daemon's JSON log lines so far."""
        events = []
        for line in self.log_path.read_text().splitlines():
            if line.startswith("{"):
                events.append(json.loads(line))
        return events

    def wait_for_event(self, event: str, *, timeout: float = 60.0, **fields: Any) -> dict[str, Any]:
        """Wait until the daemon has logged ``event`` with ``fields``; fail the test after
        ``timeout`` s. Work done off the control path (the convergence plot) is awaited so."""
        deadline = time.monotonic() + timeout
        while True:
            for entry in self.log_events():
                if entry["event"] == event and all(entry.get(k) == v for k, v in fields.items()):
                    return entry
            if time.monotonic() > deadline:
                raise AssertionError(f"no {event} {fields} logged\n{self.log()}")
            time.sleep(0.05)

    def log(self) -> str:
        return self.log_path.read_text()

    def stop(self, timeout: float = 20.0) -> int:
        """SIGTERM and wait; the exit status."""
        if self.process.poll() is None:
            self.process.terminate()
        return self.process.wait(timeout)

    def kill(self) -> None:
        """SIGKILL, as a crash would."""
        self.process.kill()
        self.process.wait(10)


# The real daemon, with its convergence plot made slower by a sleep before each drawing: the
# fault that shows whether anything on the control path waits for a plot.
_SLOW_PLOT_DAEMON = """
import sys, time
from controller import report, service
gather = report.ConvergencePlotter._data
def slow(self, run):
    time.sleep({delay})
    return gather(self, run)
report.ConvergencePlotter._data = slow
sys.exit(service.main())
"""


def start_daemon(
    config: Path,
    log_path: Path,
    *,
    env: Mapping[str, str] | None = None,
    timeout: float = 30.0,
    plot_delay_s: float | None = None,
) -> DaemonProcess:
    """Start ``python -m controller.service --config CONFIG`` and wait for its socket.

    ``plot_delay_s`` makes every convergence plot that much slower to draw."""
    socket = Path(yaml.safe_load(config.read_text())["service"]["socket"])
    program = ["-m", "controller.service"]
    if plot_delay_s is not None:
        program = ["-c", _SLOW_PLOT_DAEMON.format(delay=float(plot_delay_s))]
    with log_path.open("a") as log:
        process = subprocess.Popen(
            [sys.executable, *program, "--config", str(config)],
            stdout=log,
            stderr=log,
            env={**os.environ, **(env or {})},
        )
    daemon = DaemonProcess(process, socket, log_path)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"daemon exited with {process.returncode}:\n{daemon.log()}")
        try:
            daemon.status()
            return daemon
        except cli.DaemonUnreachableError:
            time.sleep(0.05)
    process.kill()
    raise RuntimeError(f"daemon did not open {socket}:\n{daemon.log()}")


def kst_ctl(socket: Path, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    """Run the real ``kst-ctl`` program."""
    return subprocess.run(
        [sys.executable, "-m", "controller.cli", "--socket", str(socket), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
