"""controller.report.ConvergencePlotter: the daemon's plots drawn by one worker thread.

A request returns at once; at most one plot is drawn at a time, and requests made meanwhile
collapse into the latest; a failing plot is logged and the next one is drawn; ``close``
finishes the plot being drawn and skips the one waiting. The draw function here is the real
:func:`write_convergence_plot` behind a gate the test opens, on a stored run on real files.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
import structlog
from stored_runs import make_run

from controller.report import CONVERGENCE_PNG, ConvergencePlotter, write_convergence_plot
from controller.store import Run

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class GatedDraw:
    """``write_convergence_plot`` that waits for ``gate`` first and notes the run's state."""

    def __init__(self) -> None:
        self.gate = threading.Event()
        self.started = threading.Event()
        self.drawn: list[int] = []
        self.fail_next = False

    def __call__(self, run: Run) -> Path:
        self.started.set()
        assert self.gate.wait(30), "the test never opened the gate"
        if self.fail_next:
            self.fail_next = False
            raise OSError("disk full")
        path = write_convergence_plot(run)
        self.drawn.append(int(run.manifest["iterations_planned"]))
        return path


@pytest.fixture
def draw() -> Iterator[GatedDraw]:
    gated = GatedDraw()
    yield gated
    gated.gate.set()


def until(condition: Callable[[], bool], timeout: float = 30.0) -> None:
    """Wait for the worker thread to reach ``condition``; fail the test after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "the plotter's thread never got there"
        time.sleep(0.01)


def planned(run: Run, k: int) -> Run:
    """Mark the run so that the draw can tell which request it is serving."""
    run.update_manifest(iterations_planned=k)
    return run


def test_requests_made_during_a_plot_collapse_into_the_latest(
    tmp_path: Path, draw: GatedDraw
) -> None:
    runs = [make_run(tmp_path / f"r{k}") for k in (1, 2, 3)]
    plotter = ConvergencePlotter(draw)
    plotter.request(
        planned(runs[0], 1), runs[0].read_iteration(1)
    )  # returns at once, though the draw is blocked
    assert draw.started.wait(10)
    plotter.request(planned(runs[1], 2), runs[1].read_iteration(2))
    plotter.request(
        planned(runs[2], 3), runs[2].read_iteration(3)
    )  # replaces the waiting request for 2
    draw.gate.set()
    until(lambda: len(draw.drawn) == 2)
    plotter.close()
    assert draw.drawn == [1, 3]
    for run in (runs[0], runs[2]):
        assert (run.path / CONVERGENCE_PNG).read_bytes().startswith(PNG_MAGIC)
    assert not (runs[1].path / CONVERGENCE_PNG).exists()


def test_a_failing_plot_is_logged_and_the_next_is_drawn(tmp_path: Path, draw: GatedDraw) -> None:
    run = make_run(tmp_path)
    plotter = ConvergencePlotter(draw)
    draw.fail_next = True
    draw.gate.set()
    with structlog.testing.capture_logs() as logs:
        plotter.request(planned(run, 1), run.read_iteration(1))
        until(lambda: not draw.fail_next)
        plotter.request(planned(run, 2), run.read_iteration(2))
        until(lambda: len(draw.drawn) == 1)
        plotter.close()
    failed = [e for e in logs if e["event"] == "report.plot_failed"]
    assert [(e["k"], e["error"], e["log_level"]) for e in failed] == [(1, "disk full", "warning")]
    assert draw.drawn == [2]
    assert [e["k"] for e in logs if e["event"] == "report.plot_written"] == [2]


def test_close_finishes_the_plot_being_drawn_and_skips_the_waiting_one(
    tmp_path: Path, draw: GatedDraw
) -> None:
    run = make_run(tmp_path)
    plotter = ConvergencePlotter(draw)
    with structlog.testing.capture_logs() as logs:
        plotter.request(planned(run, 1), run.read_iteration(1))
        assert draw.started.wait(10)
        plotter.request(run, run.read_iteration(2))
        closing = threading.Thread(target=plotter.close)
        closing.start()
        closing.join(0.2)
        assert closing.is_alive(), "close waits for the plot being drawn"
        draw.gate.set()
        closing.join(30)
        plotter.request(run, run.read_iteration(3))  # after close: ignored
    assert not closing.is_alive()
    assert draw.drawn == [1]
    assert [e["k"] for e in logs if e["event"] == "report.plot_skipped"] == [2]
    assert (run.path / CONVERGENCE_PNG).read_bytes().startswith(PNG_MAGIC)
    assert [p.name for p in run.path.iterdir() if p.name.startswith(".")] == []


def test_the_daemons_plotter_draws_in_another_process(tmp_path: Path) -> None:
    run = make_run(tmp_path)
    plotter = ConvergencePlotter()
    with structlog.testing.capture_logs() as logs:
        plotter.request(run, run.read_iteration(3))
        until(lambda: any(e["event"] == "report.plot_written" for e in logs), timeout=120)
        plotter.close()
    assert [e["k"] for e in logs if e["event"] == "report.plot_written"] == [3]
    image = matplotlib.image.imread(run.path / CONVERGENCE_PNG)
    assert image.shape[:2] == (400, 1000)
    assert [p.name for p in run.path.iterdir() if p.name.startswith(".")] == []


def test_close_ends_the_drawing_process_and_skips_its_plot(tmp_path: Path) -> None:
    run = make_run(tmp_path)
    plotter = ConvergencePlotter()
    with structlog.testing.capture_logs() as logs:
        plotter.request(run, run.read_iteration(3))
        until(lambda: plotter._process is not None, timeout=60)
        process = plotter._process
        plotter.close()
    assert process is not None
    assert process.returncode == -9
    assert [(e["event"], e["k"]) for e in logs if e["event"].startswith("report.plot_")] == [
        ("report.plot_skipped", 3)
    ]
    assert sorted(p.name for p in run.path.iterdir() if "convergence" in p.name) == []


def test_a_plot_reads_from_the_store_only_what_it_was_not_handed(tmp_path: Path) -> None:
    run = make_run(tmp_path)
    plotter = ConvergencePlotter(lambda run: run.path / CONVERGENCE_PNG)  # draws nothing
    plotter.request(run, run.read_iteration(3))  # as after a restart: 1 and 2 were never handed in
    plotter.close()
    data = plotter._data(run)
    assert data.ks == (1, 2, 3)
    for k, errors in zip(data.ks, data.max_abs_error_deg, strict=True):
        expected = np.rad2deg(run.read_iteration(k).metrics.max_abs_error_rad)
        assert np.allclose(errors, expected)
    record = run.read_iteration(3)
    assert record.movement is not None
    assert data.sparc[-1] == record.movement.sparc
