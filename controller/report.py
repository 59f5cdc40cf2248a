"""The clinician's report of a run: convergence plot, movement quality, a per-joint table, HTML.

``kst-ctl report RUN --out DIR`` calls :func:`write_report`, which reads the run from the store
and writes into ``DIR``:

``<run_id>-report.html``
    One page that opens in any browser, offline: who and what (subject id, notes, law,
    trajectory, date), the tracking error per iteration, the movement quality per iteration,
    the per-joint table, and a short glossary. The figures are embedded in the page, so the
    file alone can be passed on.
``<run_id>-convergence.png``
    Max tracking error per joint and iteration [deg], log scale; and the smoothness (SPARC,
    LDLJ) of the measured movement per iteration beside that of the desired one.
``<run_id>-joints.csv``
    The per-joint table: first and last iteration's max error, its reduction, RMS error,
    eq. (46) rate, and the range of motion measured and desired [deg].

The daemon keeps the same convergence plot up to date in the run's folder
(:class:`ConvergencePlotter`): after every iteration it asks for a new one and goes straight on
to the next iteration, while another process draws. Plots use matplotlib's object API with the
Agg canvas (no pyplot state). Human-facing numbers are in degrees; the exports keep radians.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from controller import atomic
from controller.errors import ControllerError
from controller.log import get_logger
from controller.movement_metrics import MovementMetrics, measure_movement
from controller.store import IterationRecord, Run
from kstpy.models import RobotModel, load_model

__all__ = [
    "CONVERGENCE_PNG",
    "ConvergenceData",
    "ConvergencePlotter",
    "PlotSkipped",
    "ReportResult",
    "convergence_data",
    "convergence_png",
    "joint_table",
    "render_convergence",
    "write_convergence_plot",
    "write_report",
]

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

CONVERGENCE_PNG = "convergence.png"
"""Name of the plot the daemon keeps up to date in each run's folder."""

JOINTS = tuple(f"A{j}" for j in range(1, 8))

log = get_logger("controller.report")


@dataclass(frozen=True)
class ReportResult:
    """Files written by :func:`write_report`: the page, the plot, the table."""

    html: Path
    png: Path
    table: Path


@dataclass(frozen=True)
class _RunView:
    """What the report shows of a run, gathered once."""

    records: tuple[IterationRecord, ...]
    movements: tuple[MovementMetrics, ...]
    desired: MovementMetrics
    period: float


def _model(run: Run) -> RobotModel:
    robot = run.config().get("robot")
    name = robot.get("model") if isinstance(robot, dict) else None
    return load_model(name) if isinstance(name, str) else load_model()


def _period(run: Run) -> float:
    t, _ = run.trajectory()
    return float(t[1] - t[0]) if t.size > 1 else 1.0 / 30.0


def _movements(run: Run, records: Sequence[IterationRecord]) -> tuple[MovementMetrics, ...]:
    model: RobotModel | None = None

    def measured(record: IterationRecord) -> MovementMetrics:
        nonlocal model
        if record.movement is not None:
            return record.movement
        model = model or _model(run)  # iterations recorded before movement metrics existed
        return measure_movement(model, record.y, _period(run))

    return tuple(measured(r) for r in records)


def _desired(run: Run) -> MovementMetrics:
    _, q = run.trajectory()
    return measure_movement(_model(run), q, _period(run))


def _view(run: Run, records: Sequence[IterationRecord]) -> _RunView:
    return _RunView(tuple(records), _movements(run, records), _desired(run), _period(run))


def _records(run: Run) -> list[IterationRecord]:
    return [run.read_iteration(k) for k in run.completed_iterations()]


@dataclass(frozen=True)
class ConvergenceData:
    """What the convergence plot shows of a run: a few numbers per iteration, small enough to be
    handed to another process to draw."""

    title: str
    ks: tuple[int, ...]
    """Iteration numbers, ascending."""
    max_abs_error_deg: tuple[tuple[float, ...], ...]
    """Max |e| per iteration and joint, (K, 7), deg."""
    sparc: tuple[float, ...]
    ldlj: tuple[float, ...]
    """Smoothness of the measured movement per iteration."""
    desired_sparc: float
    desired_ldlj: float


def _data(run: Run, view: _RunView) -> ConvergenceData:
    return ConvergenceData(
        title=run.run_id,
        ks=tuple(r.k for r in view.records),
        max_abs_error_deg=tuple(
            tuple(np.rad2deg(r.metrics.max_abs_error_rad).tolist()) for r in view.records
        ),
        sparc=tuple(m.sparc for m in view.movements),
        ldlj=tuple(m.ldlj for m in view.movements),
        desired_sparc=view.desired.sparc,
        desired_ldlj=view.desired.ldlj,
    )


def convergence_data(run: Run, records: Sequence[IterationRecord] | None = None) -> ConvergenceData:
    """Gather what the convergence plot of ``run`` shows (every completed iteration by default)."""
    chosen = list(records) if records is not None else _records(run)
    return _data(run, _view(run, chosen))


def convergence_png(run: Run, records: Sequence[IterationRecord] | None = None) -> bytes:
    """The convergence plot of a run as PNG bytes (:func:`render_convergence`)."""
    return render_convergence(convergence_data(run, records))


def render_convergence(data: ConvergenceData) -> bytes:
    """Draw the convergence plot as PNG bytes.

    Left: max |e| per joint and iteration [deg], log scale. Right: SPARC and LDLJ of the
    measured movement per iteration, with the desired movement's values dashed.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    fig = Figure(figsize=(10.0, 4.0), dpi=100)
    FigureCanvasAgg(fig)
    error_ax, smooth_ax = fig.subplots(1, 2)
    ks = list(data.ks)
    if ks:
        errors = np.array(data.max_abs_error_deg)
        for j, joint in enumerate(JOINTS):
            error_ax.semilogy(ks, np.maximum(errors[:, j], 1e-4), marker="o", ms=3, label=joint)
        error_ax.legend(ncol=4, fontsize=7)
    error_ax.set_xlabel("iteration")
    error_ax.set_ylabel("max |error| [deg]")
    error_ax.set_title("tracking error per joint", fontsize=10)
    error_ax.grid(True, which="both", alpha=0.3)
    ldlj_ax = smooth_ax.twinx()
    sparc_line = smooth_ax.plot(
        ks, list(data.sparc), color="tab:blue", marker="o", ms=3, label="SPARC"
    )
    ldlj_line = ldlj_ax.plot(ks, list(data.ldlj), color="tab:red", marker="s", ms=3, label="LDLJ")
    smooth_ax.axhline(data.desired_sparc, color="tab:blue", ls="--", lw=0.8)
    ldlj_ax.axhline(data.desired_ldlj, color="tab:red", ls="--", lw=0.8)
    smooth_ax.set_xlabel("iteration")
    smooth_ax.set_ylabel("SPARC (closer to 0: less smooth)", color="tab:blue")
    ldlj_ax.set_ylabel("LDLJ", color="tab:red")
    smooth_ax.set_title("movement smoothness (dashed: desired path)", fontsize=10)
    smooth_ax.grid(True, alpha=0.3)
    smooth_ax.legend(handles=sparc_line + ldlj_line, fontsize=7, loc="lower right")
    for ax in (error_ax, smooth_ax):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    fig.suptitle(data.title, fontsize=9)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    return buffer.getvalue()


def write_convergence_plot(run: Run) -> Path:
    """Draw the convergence plot of every completed iteration into the run's folder.

    The daemon calls this through :class:`ConvergencePlotter`, in its worker thread. The file
    is replaced atomically, so a reader never sees half a PNG.

    Returns
    -------
    Path
        ``<run folder>/convergence.png``.
    """
    path = run.path / CONVERGENCE_PNG
    atomic.write_bytes(path, convergence_png(run))
    return path


RENDER_TIMEOUT_S = 120.0
"""Longest a drawing process may take before the plot is given up (logged as failed)."""


class PlotSkipped(ControllerError, RuntimeError):
    """A plot given up because the plotter was closed while it was being made."""


_Row = tuple[tuple[float, ...], float, float]
"""One iteration of the plot: max |e| per joint (7,) [deg], SPARC, LDLJ."""


def _row(record: IterationRecord, movement: MovementMetrics) -> _Row:
    errors = tuple(float(v) for v in np.rad2deg(record.metrics.max_abs_error_rad))
    return errors, movement.sparc, movement.ldlj


@dataclass
class _Gathered:
    """The numbers of one run's plot: one row per iteration, and the desired path's smoothness
    (read from the store once per run, None until then)."""

    rows: dict[int, _Row]
    desired: tuple[float, float] | None = None


class ConvergencePlotter:
    """The daemon's convergence plots, made off the control path.

    :meth:`request` returns at once: the next iteration never waits for a plot (one takes
    about a second, several on a loaded machine). At most one plot is made at a time;
    requests that arrive meanwhile collapse into one, the latest, which is made when the
    current plot is done, so after the last request the run's folder gets the plot of every
    completed iteration. A plot that fails is logged (``report.plot_failed``) and never
    reaches the run. Each plot replaces ``convergence.png`` atomically.

    Each request brings the iteration's record, whose numbers the plotter keeps (seven errors
    and two smoothness values an iteration), so a plot reads nothing from the store but, once
    per run, the desired path and any iteration it has not been handed (a resumed run). A
    worker thread assembles the numbers and writes the file; the drawing itself
    (:func:`render_convergence`, matplotlib) runs in a short-lived process,
    ``python -m controller.report``, which gets the numbers as JSON on stdin and answers with
    the PNG on stdout. Drawn in a thread of the daemon, matplotlib held the interpreter lock for
    up to 0.7 s at a time on a loaded machine, and the 30 Hz loop waited for it
    (docs/data-and-reports.md). The thread and the process are started between iterations,
    outside the stream's real-time section: both keep the normal scheduling policy.

    Parameters
    ----------
    draw : callable, optional
        ``draw(run) -> path`` writes one plot; by default the thread and the process above.
    """

    def __init__(self, draw: Callable[[Run], Path] | None = None) -> None:
        self._draw = draw or self._draw_in_a_process
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="convergence-plot")
        self._lock = threading.Lock()
        self._pending: tuple[Run, int] | None = None
        self._drawing = False
        self._closed = False
        self._process: subprocess.Popen[bytes] | None = None
        self._gathered: dict[str, _Gathered] = {}
        """The numbers of the newest run only."""

    def request(self, run: Run, record: IterationRecord) -> None:
        """Ask for the plot of ``run`` now that ``record``, its newest iteration, is stored;
        returns at once.

        A request that is still waiting is replaced by this one (its iteration stays in the
        plot); after :meth:`close` it is ignored.
        """
        k = record.k
        with self._lock:
            if self._closed:
                return
            if run.run_id not in self._gathered:
                self._gathered = {run.run_id: _Gathered(rows={})}
            if record.movement is not None:
                self._gathered[run.run_id].rows[k] = _row(record, record.movement)
            if self._pending is not None:
                log.debug(
                    "report.plot_superseded", run_id=self._pending[0].run_id, k=self._pending[1]
                )
            self._pending = (run, k)
            if not self._drawing:
                self._drawing = True
                self._executor.submit(self._drain)

    def _drain(self) -> None:
        while True:
            with self._lock:
                if self._pending is None or self._closed:
                    self._drawing = False
                    return
                run, k = self._pending
                self._pending = None
            started = time.monotonic()
            try:
                path = self._draw(run)
            except PlotSkipped:
                log.info("report.plot_skipped", run_id=run.run_id, k=k)
                continue
            except Exception as exc:  # a plot must never stop a session
                log.warning("report.plot_failed", run_id=run.run_id, k=k, error=str(exc))
                continue
            log.info(
                "report.plot_written",
                run_id=run.run_id,
                k=k,
                path=str(path),
                seconds=round(time.monotonic() - started, 3),
            )

    def _data(self, run: Run) -> ConvergenceData:
        """The plot's numbers: the rows handed in, and once per run what the store adds."""
        with self._lock:
            gathered = self._gathered.setdefault(run.run_id, _Gathered(rows={}))
            missing = [k for k in run.completed_iterations() if k not in gathered.rows]
            need_desired = gathered.desired is None
        if missing:
            records = [run.read_iteration(k) for k in missing]
            rows = {r.k: _row(r, m) for r, m in zip(records, _movements(run, records), strict=True)}
        desired = _desired(run) if need_desired else None
        with self._lock:
            if missing:
                gathered.rows = {**rows, **gathered.rows}
            if desired is not None:
                gathered.desired = (desired.sparc, desired.ldlj)
            ks = sorted(gathered.rows)
            chosen = [gathered.rows[k] for k in ks]
            assert gathered.desired is not None
            desired_sparc, desired_ldlj = gathered.desired
        return ConvergenceData(
            title=run.run_id,
            ks=tuple(ks),
            max_abs_error_deg=tuple(row[0] for row in chosen),
            sparc=tuple(row[1] for row in chosen),
            ldlj=tuple(row[2] for row in chosen),
            desired_sparc=desired_sparc,
            desired_ldlj=desired_ldlj,
        )

    def _draw_in_a_process(self, run: Run) -> Path:
        data = json.dumps(asdict(self._data(run))).encode()
        with self._lock:
            if self._closed:
                raise PlotSkipped
            self._process = process = subprocess.Popen(
                [sys.executable, "-m", "controller.report"],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
            )
        try:
            png, errors = process.communicate(data, timeout=RENDER_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            process.kill()
            process.communicate()
            raise RuntimeError(f"drawing took more than {RENDER_TIMEOUT_S:g} s") from None
        finally:
            with self._lock:
                self._process = None
                closed = self._closed
        if process.returncode != 0 or not png.startswith(PNG_MAGIC):
            if closed:
                raise PlotSkipped
            last = errors.decode(errors="replace").strip().splitlines()[-1:] or ["no message"]
            raise RuntimeError(f"drawing process exited {process.returncode}: {last[0]}")
        path = run.path / CONVERGENCE_PNG
        atomic.write_bytes(path, png)
        return path

    def close(self) -> None:
        """Stop: skip the plot waiting, end a drawing process still running (its plot is
        skipped), let a plot already drawn be written, stop the thread; each skip is logged.

        Blocks until the thread has stopped (call it off the event loop). Nothing partial is
        left: a plot is either in place whole or not written.
        """
        with self._lock:
            self._closed = True
            skipped, self._pending = self._pending, None
            if self._process is not None:
                self._process.kill()
        if skipped is not None:
            log.info("report.plot_skipped", run_id=skipped[0].run_id, k=skipped[1])
        self._executor.shutdown(wait=True)


def _render_main() -> int:
    """``python -m controller.report``: a :class:`ConvergenceData` as JSON on stdin, the PNG
    on stdout (the daemon's drawing process)."""
    fields = json.loads(sys.stdin.buffer.read())
    data = ConvergenceData(
        title=str(fields["title"]),
        ks=tuple(int(k) for k in fields["ks"]),
        max_abs_error_deg=tuple(
            tuple(float(v) for v in row) for row in fields["max_abs_error_deg"]
        ),
        sparc=tuple(float(v) for v in fields["sparc"]),
        ldlj=tuple(float(v) for v in fields["ldlj"]),
        desired_sparc=float(fields["desired_sparc"]),
        desired_ldlj=float(fields["desired_ldlj"]),
    )
    sys.stdout.buffer.write(render_convergence(data))
    return 0


def joint_table(
    records: Sequence[IterationRecord],
    movements: Sequence[MovementMetrics],
    desired: MovementMetrics,
) -> list[dict[str, Any]]:
    """One row per joint, in degrees: first and last iteration's errors, range of motion.

    Returns
    -------
    list of dict
        Keys ``joint``, ``first_max_error_deg``, ``last_max_error_deg``, ``reduction_percent``,
        ``last_rms_error_deg``, ``last_error_rate`` (eq. (46), dimensionless),
        ``range_of_motion_deg`` (last iteration, measured), ``desired_range_of_motion_deg``.
    """
    if not records:
        return []
    first, last = records[0].metrics, records[-1].metrics
    rows = []
    for j, joint in enumerate(JOINTS):
        a = float(np.rad2deg(first.max_abs_error_rad[j]))
        b = float(np.rad2deg(last.max_abs_error_rad[j]))
        rows.append(
            {
                "joint": joint,
                "first_max_error_deg": a,
                "last_max_error_deg": b,
                "reduction_percent": 100.0 * (1.0 - b / a) if a > 0 else float("nan"),
                "last_rms_error_deg": float(np.rad2deg(last.rms_error_rad[j])),
                "last_error_rate": float(last.max_error_rate[j]),
                "range_of_motion_deg": float(np.rad2deg(movements[-1].range_of_motion_rad[j])),
                "desired_range_of_motion_deg": float(np.rad2deg(desired.range_of_motion_rad[j])),
            }
        )
    return rows


def _fmt(value: float, digits: int = 2) -> str:
    return "–" if not np.isfinite(value) else f"{value:.{digits}f}"


def _table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(cell)}</td>" for cell in row) + "</tr>" for row in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


_STYLE = """
body { font-family: system-ui, sans-serif; max-width: 60rem; margin: 2rem auto; color: #222; }
h1 { font-size: 1.5rem; } h2 { font-size: 1.15rem; margin-top: 2rem; }
table { border-collapse: collapse; margin: 0.5rem 0; }
th, td { border: 1px solid #ccc; padding: 0.25rem 0.6rem; text-align: right; }
th { background: #f2f2f2; } td:first-child, th:first-child { text-align: left; }
dl { display: grid; grid-template-columns: max-content auto; gap: 0.2rem 1rem; }
dt { font-weight: 600; } img { max-width: 100%; } .note { white-space: pre-wrap; }
.small { font-size: 0.85rem; color: #555; }
"""


def _page(run: Run, view: _RunView, png: bytes, joints: list[dict[str, Any]]) -> str:
    manifest = run.manifest
    records = view.records
    created = str(manifest.get("created", ""))
    try:
        when = datetime.fromisoformat(created).strftime("%Y-%m-%d %H:%M UTC")
    except ValueError:
        when = created
    facts = [
        ("Subject", str(manifest.get("subject") or "not recorded")),
        ("Session", when),
        ("Trajectory", str(manifest.get("trajectory", ""))),
        ("Learning law", str(manifest.get("law", ""))),
        (
            "Iterations",
            f"{len(records)} completed of {manifest.get('iterations_planned', len(records))}",
        ),
        ("Run", run.run_id),
    ]
    notes = str(manifest.get("notes") or "")
    facts_html = "".join(
        f"<dt>{html.escape(name)}</dt><dd>{html.escape(value)}</dd>" for name, value in facts
    )
    if notes:
        facts_html += f'<dt>Notes</dt><dd class="note">{html.escape(notes)}</dd>'
    per_iteration = [
        [
            str(r.k),
            _fmt(float(np.rad2deg(r.metrics.max_abs_error_rad.max()))),
            _fmt(m.movement_time_s),
            _fmt(m.peak_speed_m_s * 100.0, 1),
            str(m.speed_peaks),
            _fmt(m.sparc),
            _fmt(m.ldlj),
        ]
        for r, m in zip(records, view.movements, strict=True)
    ]
    d = view.desired
    per_iteration.append(
        [
            "desired",
            "–",
            _fmt(d.movement_time_s),
            _fmt(d.peak_speed_m_s * 100.0, 1),
            str(d.speed_peaks),
            _fmt(d.sparc),
            _fmt(d.ldlj),
        ]
    )
    joint_rows = [
        [
            row["joint"],
            _fmt(row["first_max_error_deg"]),
            _fmt(row["last_max_error_deg"]),
            _fmt(row["reduction_percent"], 0),
            _fmt(row["last_rms_error_deg"]),
            _fmt(row["range_of_motion_deg"], 1),
            _fmt(row["desired_range_of_motion_deg"], 1),
        ]
        for row in joints
    ]
    image = base64.b64encode(png).decode("ascii")
    iteration_html = _table(
        [
            "iteration",
            "worst joint max error [deg]",
            "movement time [s]",
            "peak speed [cm/s]",
            "speed peaks",
            "SPARC",
            "LDLJ",
        ],
        per_iteration,
    )
    joint_html = _table(
        [
            "joint",
            "first max error [deg]",
            "last max error [deg]",
            "reduction [%]",
            "last RMS error [deg]",
            "range of motion [deg]",
            "planned range [deg]",
        ],
        joint_rows,
    )
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>Training session {html.escape(run.run_id)}</title><style>{_STYLE}</style></head>
<body>
<h1>Robot-assisted training session</h1>
<dl>{facts_html}</dl>
<h2>Tracking and smoothness per iteration</h2>
<img alt="tracking error per joint and smoothness per iteration"
 src="data:image/png;base64,{image}">
<p class="small">Left: the largest difference between the planned and the measured angle of
each joint, per repetition (lower is closer to the plan). Right: the smoothness of the hand's
movement (the robot's flange) per repetition; dashed lines are the planned movement's values.
</p>
<h2>Movement per iteration</h2>
{iteration_html}
<h2>Per joint (first and last iteration)</h2>
{joint_html}
<h2>What the numbers mean</h2>
<dl>
<dt>Movement time</dt><dd>From the moment the hand's speed first reaches 5 % of its peak to
the moment it last falls below it.</dd>
<dt>Speed peaks</dt><dd>How many times the hand speeds up and slows down; one for a single
smooth reach, more for a halting movement or a task with several parts.</dd>
<dt>SPARC</dt><dd>Spectral arc length (Balasubramanian et al. 2015): always below zero;
closer to zero means less smooth. A single smooth reach scores about −1.4.</dd>
<dt>LDLJ</dt><dd>Log dimensionless jerk (Hogan and Sternad 2009): closer to zero means less
smooth; it also falls with longer movements, so compare it within one trajectory.</dd>
<dt>Range of motion</dt><dd>Largest minus smallest angle of each joint in the repetition.</dd>
</dl>
<p class="small">Written by kst-rehab {html.escape(str(manifest.get("software_version", "")))}
from the run's stored iterations. Research software, not a medical device; the robot moves
the arm, so these figures describe the assisted movement, not the person's alone.</p>
</body></html>
"""


def write_report(run: Run, out: Path) -> ReportResult:
    """Write the report of every completed iteration of ``run`` into ``out``.

    Parameters
    ----------
    run : Run
    out : Path
        Directory, created if missing; earlier report files of the same run are replaced.

    Returns
    -------
    ReportResult

    Raises
    ------
    ValueError
        If the run has no completed iteration.
    OSError
        If ``out`` cannot be written.
    """
    records = _records(run)
    if not records:
        raise ValueError(f"run {run.run_id} has no completed iteration to report")
    view = _view(run, records)
    png = render_convergence(_data(run, view))
    joints = joint_table(view.records, view.movements, view.desired)
    out.mkdir(parents=True, exist_ok=True)
    png_path = out / f"{run.run_id}-convergence.png"
    table_path = out / f"{run.run_id}-joints.csv"
    html_path = out / f"{run.run_id}-report.html"
    atomic.write_bytes(png_path, png)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(joints[0]))
    writer.writeheader()
    writer.writerows(joints)
    atomic.write_bytes(table_path, buffer.getvalue().encode("utf-8"))
    atomic.write_bytes(html_path, _page(run, view, png, joints).encode("utf-8"))
    return ReportResult(html=html_path, png=png_path, table=table_path)


if __name__ == "__main__":
    raise SystemExit(_render_main())
