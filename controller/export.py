"""Data out: the samples and metrics of a run's iterations as CSV, Parquet or MATLAB files.

``kst-ctl export RUN [--iterations A-B] --format csv|parquet|mat --out DIR`` calls
:func:`export_run`, which reads the run from the store (never through the daemon, so an export
works while the daemon runs or when it is down) and writes into ``DIR``:

``<run_id>.json``
    The side-car: the manifest (law, trajectory, subject id, notes, software version, config
    digest), the configuration the run was created with, the iterations exported (and those
    in the range that are not stored), every column with its unit, and per iteration its
    timing, guard report, tracking metrics and movement metrics. Strict JSON: a value that is
    not a number (an undefined smoothness) is ``null``.
``csv``
    ``<run_id>-k000001.csv`` ... one file per iteration: a header line of column names, then
    one row per tick; numbers written with 17 significant digits, so they read back exactly.
    Plus ``<run_id>-iterations.csv``: one row per iteration with its metrics.
``parquet``
    ``<run_id>.parquet``: every exported iteration in one table (column ``k`` tells them
    apart), plus ``<run_id>-iterations.parquet``.
``mat``
    ``<run_id>.mat`` (MATLAB 5 format, scipy.io): ``t`` (T, 1), ``k`` (K, 1), ``y_d``, ``u``,
    ``y``, ``e``, ``tau_ext`` (K, T, 7), the per-iteration metrics as (K, 7) or (K, 1) arrays.

Columns of the sample tables: ``k``, ``tick``, ``t`` [s from the start of the iteration], then
``y_d_A1`` ... ``y_d_A7`` [rad] (desired), ``u_A1`` ... [rad] (input sent, after the guard),
``y_A1`` ... [rad] (measured), ``e_A1`` ... [rad] (``e = y_d - y``, the paper's sign) and
``tau_ext_A1`` ... [Nm] (external joint torques; NaN in iterations recorded without them).

Every file is written atomically (:mod:`controller.atomic`). An existing file is not
replaced unless ``overwrite`` is given: :class:`ExportExistsError` names it and nothing is
written.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller import atomic
from controller.errors import ControllerError
from controller.store import IterationRecord, Run

__all__ = [
    "FORMATS",
    "JOINTS",
    "ExportError",
    "ExportExistsError",
    "ExportResult",
    "export_run",
    "iteration_table",
    "metrics_table",
    "parse_iterations",
    "sample_columns",
]

FORMATS: tuple[str, ...] = ("csv", "parquet", "mat")
"""Values of ``--format``."""

JOINTS: tuple[str, ...] = tuple(f"A{j}" for j in range(1, 8))
_SIGNALS: tuple[tuple[str, str, str], ...] = (
    ("y_d", "rad", "desired joint angle"),
    ("u", "rad", "input sent to the robot, after the guard"),
    ("y", "rad", "measured joint angle"),
    ("e", "rad", "tracking error y_d - y"),
    ("tau_ext", "Nm", "external joint torque (NaN when not recorded)"),
)
_RANGE = re.compile(r"^\s*(\d+)\s*(?:-\s*(\d+)\s*)?$")


class ExportError(ControllerError, ValueError):
    """The export cannot be made as asked (bad range, no such iterations, bad format)."""


class ExportExistsError(ExportError, FileExistsError):
    """A file the export would write exists; nothing was written."""


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_run` wrote.

    Attributes
    ----------
    files : tuple of Path
        Every file written, the side-car first.
    iterations : tuple of int
        The iterations exported.
    missing : tuple of int
        Iterations in the asked range that the run does not have (not run yet, or quarantined).
    """

    files: tuple[Path, ...]
    iterations: tuple[int, ...]
    missing: tuple[int, ...]


def parse_iterations(text: str) -> tuple[int, int]:
    """``"A-B"`` or ``"A"`` as an inclusive range of iteration numbers.

    Raises
    ------
    ExportError
        If the text is not such a range, or ``A < 1`` or ``B < A``.
    """
    match = _RANGE.match(text)
    if match is None:
        raise ExportError(f"iterations: expected A-B or A (e.g. 3-10), got {text!r}")
    first = int(match.group(1))
    last = int(match.group(2)) if match.group(2) is not None else first
    if first < 1 or last < first:
        raise ExportError(f"iterations: need 1 <= A <= B, got {first}-{last}")
    return first, last


def sample_columns() -> list[str]:
    """Column names of a sample table, in order."""
    return ["k", "tick", "t", *(f"{name}_{joint}" for name, _, _ in _SIGNALS for joint in JOINTS)]


def _column_units() -> dict[str, str]:
    units = {"k": "iteration number", "tick": "sample index", "t": "s"}
    for name, unit, meaning in _SIGNALS:
        for joint in JOINTS:
            units[f"{name}_{joint}"] = f"{unit}, {meaning}"
    return units


def iteration_table(record: IterationRecord, t: NDArray[np.float64]) -> dict[str, NDArray[Any]]:
    """The samples of one iteration as named columns.

    Parameters
    ----------
    record : IterationRecord
    t : ndarray, shape (T,), [s]
        The run's sample times.

    Returns
    -------
    dict of str to ndarray, each shape (T,)
        Keys :func:`sample_columns`; ``k`` and ``tick`` are int64, the rest float64.
    """
    samples = t.size
    columns: dict[str, NDArray[Any]] = {
        "k": np.full(samples, record.k, dtype=np.int64),
        "tick": np.arange(samples, dtype=np.int64),
        "t": np.asarray(t, dtype=np.float64),
    }
    torques = record.tau_ext if record.tau_ext is not None else np.full(record.y.shape, np.nan)
    signals = {
        "y_d": record.y_d,
        "u": record.u,
        "y": record.y,
        "e": record.y_d - record.y,
        "tau_ext": torques,
    }
    for name, _, _ in _SIGNALS:
        for j, joint in enumerate(JOINTS):
            columns[f"{name}_{joint}"] = np.ascontiguousarray(signals[name][:, j], dtype=np.float64)
    return columns


_TRACKING = ("max_error_rate", "max_abs_error_rad", "rms_error_rad")
_MOVEMENT_SCALARS = ("movement_time_s", "peak_speed_m_s", "speed_peaks", "sparc", "ldlj")


def metrics_table(records: Sequence[IterationRecord]) -> dict[str, NDArray[Any]]:
    """One row per iteration: tracking metrics per joint and movement metrics.

    Returns
    -------
    dict of str to ndarray, each shape (K,)
        ``k``; ``<metric>_<joint>`` for the eq. (46) rate and the max and RMS error [rad];
        ``movement_time_s``, ``peak_speed_m_s``, ``speed_peaks``, ``sparc``, ``ldlj`` and
        ``range_of_motion_rad_<joint>`` (NaN, and -1 peaks, for iterations recorded without
        movement metrics).
    """
    table: dict[str, NDArray[Any]] = {"k": np.array([r.k for r in records], dtype=np.int64)}
    for name in _TRACKING:
        values = np.array([getattr(r.metrics, name) for r in records], dtype=np.float64)
        for j, joint in enumerate(JOINTS):
            table[f"{name}_{joint}"] = values[:, j] if values.size else np.empty(0)
    for name in _MOVEMENT_SCALARS:
        missing = -1 if name == "speed_peaks" else math.nan
        table[name] = np.array(
            [getattr(r.movement, name) if r.movement is not None else missing for r in records],
            dtype=np.int64 if name == "speed_peaks" else np.float64,
        )
    rom = np.array(
        [
            r.movement.range_of_motion_rad if r.movement is not None else np.full(7, np.nan)
            for r in records
        ],
        dtype=np.float64,
    ).reshape(len(records), 7)
    for j, joint in enumerate(JOINTS):
        table[f"range_of_motion_rad_{joint}"] = rom[:, j]
    return table


def _sidecar(
    run: Run, records: Sequence[IterationRecord], missing: Sequence[int], fmt: str
) -> dict[str, Any]:
    t, _ = run.trajectory()
    return {
        "export": {
            "format": fmt,
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "iterations": [r.k for r in records],
            "missing_iterations": list(missing),
            "period_s": float(t[1] - t[0]) if t.size > 1 else None,
            "samples_per_iteration": int(t.size),
            "columns": _column_units(),
            "sign_convention": "e = y_d - y",
        },
        "run": run.manifest,
        "config": run.config(),
        "iterations": [
            {
                "k": r.k,
                "timing": r.timing,
                "guard": r.guard,
                "metrics": r.metrics.to_dict(),
                "movement": r.movement.to_dict() if r.movement is not None else None,
                "tau_ext_recorded": r.tau_ext is not None,
            }
            for r in records
        ],
    }


def _finite(value: Any) -> Any:
    """``value`` with every NaN or infinity replaced by None (strict JSON has neither)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: _finite(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(item) for item in value]
    return value


def _select(run: Run, iterations: tuple[int, int] | None) -> tuple[list[int], list[int]]:
    completed = run.completed_iterations()
    if iterations is None:
        if not completed:
            raise ExportError(f"run {run.run_id} has no completed iteration")
        return completed, []
    first, last = iterations
    chosen = [k for k in completed if first <= k <= last]
    if not chosen:
        have = f"{completed[0]}-{completed[-1]}" if completed else "none"
        raise ExportError(
            f"run {run.run_id} has no iteration in {first}-{last} (completed: {have})"
        )
    held = set(chosen)
    return chosen, [k for k in range(first, last + 1) if k not in held]


def _write_csv(path: Path, columns: dict[str, NDArray[Any]]) -> None:
    names = list(columns)
    integer = {name for name, values in columns.items() if values.dtype.kind in "iu"}

    def write(target: Path) -> None:
        with target.open("w", encoding="utf-8", newline="") as handle:
            handle.write(",".join(names) + "\n")
            rows = zip(*(columns[name].tolist() for name in names), strict=True)
            for row in rows:
                handle.write(
                    ",".join(
                        str(v) if name in integer else _float_text(v)
                        for name, v in zip(names, row, strict=True)
                    )
                    + "\n"
                )

    atomic.write_with(path, write)


def _float_text(value: float) -> str:
    return "NaN" if math.isnan(value) else repr(float(value))


def _write_parquet(path: Path, columns: dict[str, NDArray[Any]], metadata: dict[str, str]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({name: pa.array(values) for name, values in columns.items()})
    table = table.replace_schema_metadata({k.encode(): v.encode() for k, v in metadata.items()})
    atomic.write_with(path, lambda target: pq.write_table(table, str(target)))


def _concatenate(tables: Iterable[dict[str, NDArray[Any]]]) -> dict[str, NDArray[Any]]:
    tables = list(tables)
    return {name: np.concatenate([table[name] for table in tables]) for name in tables[0]}


def _write_mat(
    path: Path,
    run: Run,
    records: Sequence[IterationRecord],
    metrics: dict[str, NDArray[Any]],
) -> None:
    from scipy.io import savemat

    t, _ = run.trajectory()
    manifest = run.manifest
    torques = [r.tau_ext if r.tau_ext is not None else np.full(r.y.shape, np.nan) for r in records]
    content: dict[str, Any] = {
        "run_id": run.run_id,
        "subject": manifest.get("subject") or "",
        "law": manifest.get("law", ""),
        "trajectory": manifest.get("trajectory", ""),
        "t": np.asarray(t, dtype=np.float64).reshape(-1, 1),
        "k": np.array([r.k for r in records], dtype=np.float64).reshape(-1, 1),
        "y_d": np.stack([r.y_d for r in records]),
        "u": np.stack([r.u for r in records]),
        "y": np.stack([r.y for r in records]),
        "e": np.stack([r.y_d - r.y for r in records]),
        "tau_ext": np.stack(torques),
    }
    for name in _TRACKING:
        content[name] = np.stack([getattr(r.metrics, name) for r in records])
    for name in _MOVEMENT_SCALARS:
        content[name] = metrics[name].astype(np.float64).reshape(-1, 1)
    content["range_of_motion_rad"] = np.stack(
        [metrics[f"range_of_motion_rad_{joint}"] for joint in JOINTS], axis=1
    )
    atomic.write_with(
        path,
        lambda target: savemat(target, content, do_compression=True, oned_as="column"),
    )


def export_run(
    run: Run,
    out: Path,
    fmt: str,
    *,
    iterations: tuple[int, int] | None = None,
    overwrite: bool = False,
) -> ExportResult:
    """Write a run's iterations (all, or those in ``iterations``) into ``out``.

    Parameters
    ----------
    run : Run
        An opened run (:meth:`controller.store.RunStore.open_run`).
    out : Path
        Directory to write into; created if missing.
    fmt : {"csv", "parquet", "mat"}
    iterations : (first, last), optional
        Inclusive range (:func:`parse_iterations`); every completed iteration by default.
    overwrite : bool
        Replace files of an earlier export of the same run.

    Returns
    -------
    ExportResult

    Raises
    ------
    ExportError
        Unknown format, or no completed iteration in the range.
    ExportExistsError
        A file to be written exists and ``overwrite`` is false; nothing was written.
    OSError
        The directory cannot be created or written.
    """
    if fmt not in FORMATS:
        raise ExportError(f"format: {fmt!r} is not one of {', '.join(FORMATS)}")
    chosen, missing = _select(run, iterations)
    base = run.run_id
    if fmt == "csv":
        names = [f"{base}-k{k:06d}.csv" for k in chosen] + [f"{base}-iterations.csv"]
    elif fmt == "parquet":
        names = [f"{base}.parquet", f"{base}-iterations.parquet"]
    else:
        names = [f"{base}.mat"]
    paths = [out / f"{base}.json", *(out / name for name in names)]
    if not overwrite:
        existing = [path for path in paths if path.exists()]
        if existing:
            raise ExportExistsError(
                f"{existing[0]} exists (an earlier export?); choose another --out or overwrite"
            )
    out.mkdir(parents=True, exist_ok=True)
    records = [run.read_iteration(k) for k in chosen]
    t, _ = run.trajectory()
    metrics = metrics_table(records)
    sidecar = json.dumps(
        _finite(_sidecar(run, records, missing, fmt)), indent=2, sort_keys=True, allow_nan=False
    )
    atomic.write_with(paths[0], lambda target: target.write_text(sidecar + "\n", encoding="utf-8"))
    if fmt == "csv":
        for record, path in zip(records, paths[1:], strict=False):
            _write_csv(path, iteration_table(record, np.asarray(t)))
        _write_csv(paths[-1], metrics)
    elif fmt == "parquet":
        meta = {"run_id": base, "subject": str(run.manifest.get("subject") or "")}
        samples = _concatenate(iteration_table(record, np.asarray(t)) for record in records)
        _write_parquet(paths[1], samples, meta)
        _write_parquet(paths[2], metrics, meta)
    else:
        _write_mat(paths[1], run, records, metrics)
    return ExportResult(files=tuple(paths), iterations=tuple(chosen), missing=tuple(missing))
