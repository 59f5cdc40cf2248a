"""The data path end to end: simulator over TCP, daemon over its socket, kst-ctl as a process.

A run with a subject and notes records movement metrics per iteration, one ``.rrd`` named by
the run id, and the convergence plot in the run's folder; ``status`` shows them; ``export``
finds the store through the daemon and its files read back equal to the store.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from conftest import SimulatorProcess, start_simulator_process
from daemon_harness import DaemonProcess, kst_ctl, start_daemon, write_config

from controller.report import CONVERGENCE_PNG
from controller.store import RunStore

SIM_ARGS = ("--clock", "lockstep", "--arm", "kinematic")


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[DaemonProcess]:
    sim: SimulatorProcess = start_simulator_process(
        *SIM_ARGS, stderr_path=tmp_path / "simulator.log", startup_timeout=120.0
    )
    (tmp_path / "recordings").mkdir()
    config = write_config(
        tmp_path,
        sim.port,
        telemetry={"mode": "save", "path": str(tmp_path / "recordings")},
        session={"trajectory": "drinking"},
    )
    process = start_daemon(
        config, tmp_path / "controller.log", env={"XDG_CONFIG_HOME": str(tmp_path / "xdg")}
    )
    yield process
    if process.process.poll() is None:
        process.stop()
    sim.stop()


def test_a_run_records_subject_movement_plot_and_one_recording(
    daemon: DaemonProcess, tmp_path: Path
) -> None:
    recordings = tmp_path / "recordings"
    assert list(recordings.glob("*.rrd")) == []  # the start recorded nothing
    assert kst_ctl(daemon.socket, "home").returncode == 0
    result = kst_ctl(
        daemon.socket, "--json", "run", "--iterations", "2", "--new", "--subject", "S07",
        "--note", "seated, right arm", "--follow",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    status = daemon.status()
    run_id = status["run_id"]
    assert (status["subject"], status["notes"]) == ("S07", "seated, right arm")
    movement = status["last_movement"]
    assert movement["speed_peaks"] >= 1
    assert -10.0 < movement["sparc"] <= -1.0
    assert len(movement["range_of_motion_rad"]) == 7
    assert status["telemetry"]["recording"] == str(recordings / f"{run_id}.rrd")

    run = RunStore(tmp_path / "state").open_run(run_id)
    assert run.manifest["subject"] == "S07"
    record = run.read_iteration(2)
    assert record.movement is not None
    assert record.movement.sparc == pytest.approx(movement["sparc"])
    daemon.wait_for_event("report.plot_written", run_id=run_id, k=2)  # drawn off the control path
    assert (run.path / CONVERGENCE_PNG).read_bytes().startswith(b"\x89PNG")

    assert daemon.stop() == 0  # closes the recording
    (entry,) = rr.chunk.RrdReader(recordings / f"{run_id}.rrd").recordings()
    assert entry.recording_id == run_id
    assert [p.name for p in recordings.glob("*.rrd")] == [f"{run_id}.rrd"]


def test_export_finds_the_store_through_the_daemon(daemon: DaemonProcess, tmp_path: Path) -> None:
    assert kst_ctl(daemon.socket, "home").returncode == 0
    assert kst_ctl(daemon.socket, "run", "--new", "--subject", "S01", "--follow").returncode == 0
    out = tmp_path / "export"
    result = kst_ctl(daemon.socket, "--json", "export", "latest", "--format", "csv",
                     "--out", str(out))  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    run = RunStore(tmp_path / "state").open_run(summary["run_id"])
    data = np.genfromtxt(out / f"{run.run_id}-k000001.csv", delimiter=",", names=True)
    np.testing.assert_array_equal(data["y_A4"], run.read_iteration(1).y[:, 3])
    sidecar = json.loads((out / f"{run.run_id}.json").read_text(encoding="utf-8"))
    assert sidecar["run"]["subject"] == "S01"
    assert sidecar["iterations"][0]["movement"]["speed_peaks"] >= 1


def test_a_name_as_subject_is_refused_with_the_rule(daemon: DaemonProcess) -> None:
    result = kst_ctl(daemon.socket, "run", "--new", "--subject", "Anna")
    assert result.returncode == 1
    assert "may be a name" in result.stderr
    assert daemon.status()["run_id"] is None


def test_a_subject_for_a_continuing_run_is_refused(daemon: DaemonProcess) -> None:
    assert kst_ctl(daemon.socket, "home").returncode == 0
    assert kst_ctl(daemon.socket, "run", "--new", "--subject", "S01", "--follow").returncode == 0
    result = kst_ctl(daemon.socket, "run", "--subject", "S02")
    assert result.returncode == 1
    assert "belong to a new run" in result.stderr
    assert daemon.status()["subject"] == "S01"


def test_external_torques_recorded_with_interaction_monitoring_reach_the_export(
    tmp_path: Path,
) -> None:
    sim = start_simulator_process(
        *SIM_ARGS, stderr_path=tmp_path / "simulator.log", startup_timeout=120.0
    )
    try:
        config = write_config(tmp_path, sim.port, safety={"interaction": {"monitor": True}})
        daemon = start_daemon(config, tmp_path / "controller.log")
        assert kst_ctl(daemon.socket, "home").returncode == 0
        assert kst_ctl(daemon.socket, "run", "--new", "--follow").returncode == 0
        out = tmp_path / "export"
        result = kst_ctl(daemon.socket, "export", "latest", "--format", "parquet",
                         "--out", str(out))  # fmt: skip
        assert result.returncode == 0, result.stderr
        assert daemon.stop() == 0
    finally:
        sim.stop()
    import pyarrow.parquet as pq

    run = RunStore(tmp_path / "state").latest_run()
    assert run is not None
    record = run.read_iteration(1)
    assert record.tau_ext is not None
    assert np.all(np.isfinite(record.tau_ext))
    table = pq.read_table(out / f"{run.run_id}.parquet")
    np.testing.assert_array_equal(table.column("tau_ext_A2").to_numpy(), record.tau_ext[:, 1])
