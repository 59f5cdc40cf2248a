"""Persistence of learning runs: one directory per run, one file per completed iteration (DESIGN 6).

Layout under ``state_dir``::

    runs/<run_id>/manifest.json        run_id, created, law, trajectory, config digest,
                                       iterations_planned, software version, samples, dof,
                                       subject (pseudonymous id or null), notes
    runs/<run_id>/config.yaml          the configuration the run was created with
    runs/<run_id>/trajectory.npz       t (T,) s, q (T, 7) rad
    runs/<run_id>/iterations/000001.npz  u, y, y_d (T, 7) rad, law/<key> arrays, metrics/<field>,
                                       optional tau_ext (T, 7) Nm, optional movement/<field>,
                                       meta (JSON: k, timing, guard, law scalars), sha256

Atomicity. Every file is written through :mod:`controller.atomic` (temporary file beside it,
fsync, move, fsync of the directory). An iteration file is moved with no-overwrite (``link`` +
``unlink``), so nothing is ever overwritten; the manifest is the one file rewritten, by atomic
``replace``. A new run is assembled in ``runs/.creating-*`` and renamed into place whole, so a run
directory either is complete or does not exist.

Recovery. Opening a run removes leftover temporary files and validates every iteration file
(loads, has the keys, shapes match the trajectory, the sha256 over all arrays matches, the
iteration number matches the name); a file that fails is moved aside to
``iterations/<k>.npz.corrupt-<UTC time>`` and reported in :attr:`Run.recovery`, so the run
resumes from its last intact iteration. :class:`RunStore` removes unfinished run directories.

Errors. Every OS failure (disk full, read-only file system, a path that is not a directory) is
raised as :class:`StoreError`, an :class:`OSError` carrying the path, and leaves no partial file.
"""

from __future__ import annotations

import copy
import errno
import hashlib
import io
import json
import re
import secrets
import shutil
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from controller import atomic
from controller.errors import ControllerError
from controller.metrics import IterationMetrics
from controller.movement_metrics import MovementMetrics
from controller.subject import check_note, check_subject_id

__all__ = [
    "CorruptRecordError",
    "IterationRecord",
    "QuarantinedFile",
    "RecordExistsError",
    "RecordNotFoundError",
    "RecoveryReport",
    "Run",
    "RunStore",
    "StoreError",
]

FORMAT = 1
"""Version of the file layout, written into every manifest and iteration file."""

_ITERATION_NAME = re.compile(r"^(\d{6})\.npz$")
_CREATING_PREFIX = ".creating-"
_METRIC_FIELDS = ("max_error_rate", "max_abs_error_rad", "rms_error_rad")
_LAW_PREFIX = "law/"
_METRICS_PREFIX = "metrics/"
_MOVEMENT_PREFIX = "movement/"
_TORQUES = "tau_ext"
_IMMUTABLE_MANIFEST_KEYS = frozenset({"format", "run_id", "created"})


class StoreError(ControllerError, OSError):
    """A store operation failed; ``path`` is the file or directory concerned.

    Parameters
    ----------
    message : str
    path : Path
    error_number : int
        ``errno`` of the underlying failure (``EIO`` when there is none).
    """

    def __init__(self, message: str, path: Path, error_number: int = errno.EIO) -> None:
        super().__init__(error_number, message, str(path))
        self.path = path


class RecordExistsError(StoreError, FileExistsError):
    """An iteration with this number is already stored; nothing is overwritten."""


class RecordNotFoundError(StoreError, FileNotFoundError):
    """No such run or iteration in the store."""


class CorruptRecordError(StoreError):
    """A stored file is unreadable, incomplete or fails its checksum."""


@dataclass(frozen=True, eq=False)
class IterationRecord:
    """Everything stored about one completed iteration.

    Attributes
    ----------
    k : int
        Iteration number, from 1.
    u : ndarray, shape (T, 7), [rad]
        Inputs sent (after the guard).
    y : ndarray, shape (T, 7), [rad]
        Measured joint angles.
    y_d : ndarray, shape (T, 7), [rad]
        Desired joint angles.
    law_state : dict of str to ndarray or scalar
        The law's state after this iteration. Arrays (not of object dtype) are stored as
        ``law/<key>``; ``bool``, ``int``, ``float``, ``str`` and numpy scalars are stored in the
        JSON header and come back as Python scalars.
    metrics : IterationMetrics
    timing : dict of str to float
        E.g. ``started``/``finished`` (Unix time, s), ``lateness_p50``/``_p99``/``_max`` (s),
        ``overruns``.
    guard : dict of str to Any
        The input guard's report (:meth:`controller.safety.GuardReport.to_dict`); JSON types.
    tau_ext : ndarray, shape (T, 7), [Nm], or None
        External joint torques measured at each tick, when the servo feedback carried them.
    movement : MovementMetrics or None
        Clinical movement metrics of ``y`` (:mod:`controller.movement_metrics`); None in
        iterations recorded before they existed.
    stability : dict or None
        The convergence prediction after this iteration's update
        (:meth:`controller.stability.Stability.to_dict`: ``predicted_growth``, ``worst_joint``,
        ``identified_at``, ``per_joint``); None in iterations recorded before it existed.
    """

    k: int
    u: NDArray[np.float64]
    y: NDArray[np.float64]
    y_d: NDArray[np.float64]
    law_state: dict[str, Any]
    metrics: IterationMetrics
    timing: dict[str, float]
    guard: dict[str, Any]
    tau_ext: NDArray[np.float64] | None = None
    movement: MovementMetrics | None = None
    stability: dict[str, Any] | None = None


@dataclass(frozen=True)
class QuarantinedFile:
    """An iteration file moved aside at start-up, and why."""

    path: Path
    reason: str


@dataclass(frozen=True)
class RecoveryReport:
    """What opening a run repaired.

    Attributes
    ----------
    quarantined : tuple of QuarantinedFile
        Iteration files found invalid and moved aside during this opening.
    removed_temporaries : tuple of Path
        Leftover temporary files (from a crash during a write) that were deleted.
    """

    quarantined: tuple[QuarantinedFile, ...] = ()
    removed_temporaries: tuple[Path, ...] = ()


# --- file primitives -----------------------------------------------------------------------------


@contextmanager
def _os_errors(message: str, path: Path) -> Iterator[None]:
    """Re-raise an OSError as StoreError naming ``path``."""
    try:
        yield
    except StoreError:
        raise
    except OSError as exc:
        raise StoreError(f"{message}: {exc.strerror or exc}", path, exc.errno or errno.EIO) from exc


def _write_new_file(path: Path, data: bytes, *, replace: bool) -> None:
    """Write ``data`` to ``path`` atomically (:func:`controller.atomic.write_bytes`).

    With ``replace=False`` nothing is overwritten: RecordExistsError if ``path`` exists. Every
    other OS failure is a StoreError; either way nothing new is at ``path``.
    """
    with _os_errors("cannot write", path):
        try:
            atomic.write_bytes(path, data, overwrite=replace)
        except atomic.TargetExistsError as exc:
            raise RecordExistsError("already stored, not overwritten", path, errno.EEXIST) from exc


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _to_json(value: Any, what: str) -> str:
    try:
        return json.dumps(value, sort_keys=True, default=_json_default)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: {exc}") from exc


def _digest(arrays: Mapping[str, NDArray[Any]]) -> str:
    """sha256 over every array's key, dtype, shape and bytes, in key order."""
    digest = hashlib.sha256()
    for key in sorted(arrays):
        array = np.ascontiguousarray(arrays[key])
        digest.update(key.encode())
        digest.update(f"\0{array.dtype.str}\0{array.shape}\0".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def _npz_bytes(arrays: Mapping[str, NDArray[Any]]) -> bytes:
    """The arrays and their sha256 as the bytes of an uncompressed ``.npz`` file."""
    buffer = io.BytesIO()
    payload: dict[str, Any] = {"sha256": np.array(_digest(arrays)), **arrays}
    np.savez(buffer, **payload)
    return buffer.getvalue()


def _load_npz(path: Path, required: tuple[str, ...]) -> dict[str, NDArray[Any]]:
    """Load a file written by :func:`_npz_bytes` and check its keys and checksum.

    Raises
    ------
    CorruptRecordError
        With the reason: unreadable, a key missing, or a checksum mismatch.
    """
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {key: npz[key] for key in npz.files}
    except Exception as exc:  # a damaged zip can fail in many ways (zlib, struct, zipfile, ...)
        raise CorruptRecordError(f"unreadable ({type(exc).__name__}: {exc})", path) from exc
    missing = [key for key in ("sha256", *required) if key not in arrays]
    if missing:
        raise CorruptRecordError(f"missing key(s) {', '.join(missing)}", path)
    stored = str(arrays.pop("sha256"))
    if _digest(arrays) != stored:
        raise CorruptRecordError("sha256 of the arrays does not match the stored one", path)
    return arrays


def _readonly(array: NDArray[Any]) -> NDArray[Any]:
    array.setflags(write=False)
    return array


# --- iteration files -----------------------------------------------------------------------------


def _iteration_name(k: int) -> str:
    return f"{k:06d}.npz"


def _samples_array(values: ArrayLike, name: str, shape: tuple[int, int]) -> NDArray[np.float64]:
    array = np.asarray(values, dtype=np.float64)
    if array.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {array.shape}")
    return array


def _split_law_state(
    law_state: Mapping[str, Any],
) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
    arrays: dict[str, NDArray[Any]] = {}
    scalars: dict[str, Any] = {}
    for key, value in law_state.items():
        if not isinstance(key, str) or not key:
            raise ValueError(f"law_state: keys must be non-empty strings, got {key!r}")
        if isinstance(value, np.ndarray):
            if value.dtype.hasobject:
                raise ValueError(f"law_state[{key!r}]: object arrays cannot be stored")
            arrays[_LAW_PREFIX + key] = value
        elif isinstance(value, np.generic):
            scalars[key] = value.item()
        elif isinstance(value, bool | int | float | str):
            scalars[key] = value
        else:
            raise ValueError(
                f"law_state[{key!r}]: {type(value).__name__} is neither an array nor a scalar"
            )
    return arrays, scalars


def _movement_arrays(movement: MovementMetrics, dof: int) -> dict[str, NDArray[Any]]:
    fields = movement.to_dict()
    if len(fields["range_of_motion_rad"]) != dof:
        raise ValueError(f"movement.range_of_motion_rad: expected {dof} values")
    arrays = {_MOVEMENT_PREFIX + name: np.asarray(value) for name, value in fields.items()}
    arrays[_MOVEMENT_PREFIX + "speed_peaks"] = np.asarray(movement.speed_peaks, dtype=np.int64)
    return arrays


def _read_movement(arrays: Mapping[str, NDArray[Any]], path: Path) -> MovementMetrics | None:
    fields = {
        key[len(_MOVEMENT_PREFIX) :]: value
        for key, value in arrays.items()
        if key.startswith(_MOVEMENT_PREFIX)
    }
    if not fields:
        return None
    try:
        return MovementMetrics.from_dict(
            {name: value.tolist() if value.ndim else value.item() for name, value in fields.items()}
        )
    except ValueError as exc:
        raise CorruptRecordError(f"bad movement metrics ({exc})", path) from exc


def _iteration_bytes(record: IterationRecord, shape: tuple[int, int]) -> bytes:
    if isinstance(record.k, bool) or not isinstance(record.k, int) or record.k < 1:
        raise ValueError(f"k: must be an int >= 1, got {record.k!r}")
    arrays: dict[str, NDArray[Any]] = {
        name: _samples_array(getattr(record, name), name, shape) for name in ("u", "y", "y_d")
    }
    metrics = record.metrics.to_dict()
    for name in _METRIC_FIELDS:
        values = np.asarray(metrics[name], dtype=np.float64)
        if values.shape != (shape[1],):
            raise ValueError(f"metrics.{name}: expected shape ({shape[1]},), got {values.shape}")
        arrays[_METRICS_PREFIX + name] = values
    if record.tau_ext is not None:
        arrays[_TORQUES] = _samples_array(record.tau_ext, _TORQUES, shape)
    if record.movement is not None:
        arrays.update(_movement_arrays(record.movement, shape[1]))
    law_arrays, law_scalars = _split_law_state(record.law_state)
    arrays.update(law_arrays)
    timing = {str(key): float(value) for key, value in record.timing.items()}
    meta = {
        "format": FORMAT,
        "k": record.k,
        "timing": timing,
        "guard": json.loads(_to_json(dict(record.guard), "guard")),
        "law_scalars": law_scalars,
    }
    if record.stability is not None:
        meta["stability"] = json.loads(_to_json(dict(record.stability), "stability"))
    arrays["meta"] = np.array(_to_json(meta, "iteration header"))
    return _npz_bytes(arrays)


def _read_iteration_file(path: Path, k: int, shape: tuple[int, int]) -> IterationRecord:
    required = ("u", "y", "y_d", "meta", *(_METRICS_PREFIX + name for name in _METRIC_FIELDS))
    arrays = _load_npz(path, required)
    try:
        meta = json.loads(str(arrays["meta"]))
        stored_k, timing, guard, scalars = (
            meta["k"],
            meta["timing"],
            meta["guard"],
            meta["law_scalars"],
        )
    except (ValueError, KeyError, TypeError) as exc:
        raise CorruptRecordError(f"bad header ({exc})", path) from exc
    if meta.get("format") != FORMAT:
        raise CorruptRecordError(f"unknown format {meta.get('format')!r}", path)
    if stored_k != k:
        raise CorruptRecordError(f"holds iteration {stored_k}, its name says {k}", path)
    for name in ("u", "y", "y_d", *((_TORQUES,) if _TORQUES in arrays else ())):
        if arrays[name].shape != shape or arrays[name].dtype != np.float64:
            raise CorruptRecordError(
                f"{name} has shape {arrays[name].shape} {arrays[name].dtype}, expected {shape}",
                path,
            )
    try:
        metrics = IterationMetrics(
            *(arrays[_METRICS_PREFIX + name] for name in _METRIC_FIELDS),
        )
    except ValueError as exc:
        raise CorruptRecordError(f"bad metrics ({exc})", path) from exc
    if metrics.max_error_rate.shape != (shape[1],):
        raise CorruptRecordError(f"metrics have shape {metrics.max_error_rate.shape}", path)
    law_state: dict[str, Any] = {
        key[len(_LAW_PREFIX) :]: _readonly(value)
        for key, value in arrays.items()
        if key.startswith(_LAW_PREFIX)
    }
    law_state.update(scalars)
    movement = _read_movement(arrays, path)
    if movement is not None and movement.range_of_motion_rad.shape != (shape[1],):
        raise CorruptRecordError("movement metrics have the wrong shape", path)
    torques = arrays.get(_TORQUES)
    return IterationRecord(
        k=k,
        u=_readonly(arrays["u"]),
        y=_readonly(arrays["y"]),
        y_d=_readonly(arrays["y_d"]),
        law_state=law_state,
        metrics=metrics,
        timing={str(key): float(value) for key, value in timing.items()},
        guard=dict(guard),
        tau_ext=_readonly(torques) if torques is not None else None,
        movement=movement,
        stability=dict(meta["stability"]) if isinstance(meta.get("stability"), dict) else None,
    )


def _utc_stamp(now: datetime) -> str:
    return now.strftime("%Y%m%dT%H%M%SZ")


# --- runs ----------------------------------------------------------------------------------------


class Run:
    """One learning run on disk. Obtain it from :class:`RunStore`.

    Opening a run validates its manifest and trajectory, removes leftover temporary files and
    quarantines invalid iteration files (see :attr:`recovery`).

    Parameters
    ----------
    path : Path
        The run directory ``state_dir/runs/<run_id>``.

    Raises
    ------
    RecordNotFoundError
        If the directory or its manifest does not exist.
    CorruptRecordError
        If the manifest or the trajectory is unreadable: the run cannot be resumed.
    StoreError
        On any other OS failure.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.run_id = self.path.name
        manifest_path = self.path / "manifest.json"
        if not manifest_path.is_file():
            raise RecordNotFoundError("no such run", self.path, errno.ENOENT)
        with _os_errors("cannot read", manifest_path):
            text = manifest_path.read_text(encoding="utf-8")
        try:
            manifest = json.loads(text)
            samples, dof = int(manifest["samples"]), int(manifest["dof"])
            known = manifest["format"] == FORMAT and manifest["run_id"] == self.run_id
        except (ValueError, KeyError, TypeError) as exc:
            raise CorruptRecordError(f"bad manifest ({exc})", manifest_path) from exc
        if not known:
            raise CorruptRecordError("manifest of another run or format", manifest_path)
        self._manifest: dict[str, Any] = manifest
        self._shape = (samples, dof)
        trajectory = _load_npz(self.path / "trajectory.npz", ("t", "q"))
        if trajectory["t"].shape != (samples,) or trajectory["q"].shape != self._shape:
            raise CorruptRecordError(
                f"trajectory shapes {trajectory['t'].shape}, {trajectory['q'].shape} do not "
                f"match the manifest ({samples}, {dof})",
                self.path / "trajectory.npz",
            )
        self._trajectory_t = _readonly(trajectory["t"])
        self._trajectory_q = _readonly(trajectory["q"])
        self._iterations_dir = self.path / "iterations"
        self._completed: set[int] = set()
        self.recovery = self._recover()

    @property
    def manifest(self) -> dict[str, Any]:
        """The manifest's fields (a copy)."""
        return copy.deepcopy(self._manifest)

    @property
    def samples(self) -> int:
        """T, samples per iteration."""
        return self._shape[0]

    def trajectory(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The desired trajectory the run was created with.

        Returns
        -------
        t : ndarray, shape (T,), [s]
        q : ndarray, shape (T, 7), [rad]
            Both read-only.
        """
        return self._trajectory_t, self._trajectory_q

    def config(self) -> dict[str, Any]:
        """The configuration stored with the run (``config.yaml``)."""
        path = self.path / "config.yaml"
        with _os_errors("cannot read", path):
            text = path.read_text(encoding="utf-8")
        loaded = yaml.safe_load(text)
        return dict(loaded) if isinstance(loaded, Mapping) else {}

    def _recover(self) -> RecoveryReport:
        removed: list[Path] = []
        quarantined: list[QuarantinedFile] = []
        with _os_errors("cannot recover", self._iterations_dir):
            for directory in (self.path, self._iterations_dir):
                for entry in sorted(directory.iterdir()):
                    if atomic.is_temporary(entry.name):
                        entry.unlink()
                        removed.append(entry)
            for entry in sorted(self._iterations_dir.iterdir()):
                match = _ITERATION_NAME.match(entry.name)
                if match is None:
                    continue
                k = int(match.group(1))
                try:
                    _read_iteration_file(entry, k, self._shape)
                except CorruptRecordError as exc:
                    quarantined.append(
                        QuarantinedFile(self._quarantine(entry), exc.strerror or str(exc))
                    )
                    continue
                self._completed.add(k)
            if removed or quarantined:
                atomic.fsync_directory(self._iterations_dir)
                atomic.fsync_directory(self.path)
        return RecoveryReport(tuple(quarantined), tuple(removed))

    def _quarantine(self, path: Path) -> Path:
        stamp = _utc_stamp(datetime.now(UTC))
        target = path.with_name(f"{path.name}.corrupt-{stamp}")
        suffix = 2
        while target.exists():
            target = path.with_name(f"{path.name}.corrupt-{stamp}-{suffix}")
            suffix += 1
        path.rename(target)
        return target

    def completed_iterations(self) -> list[int]:
        """Numbers of the intact iterations, ascending."""
        return sorted(self._completed)

    def quarantined(self) -> list[Path]:
        """Every iteration file ever moved aside in this run (``*.npz.corrupt-*``), sorted."""
        with _os_errors("cannot list", self._iterations_dir):
            return sorted(self._iterations_dir.glob("*.npz.corrupt-*"))

    def read_iteration(self, k: int) -> IterationRecord:
        """Read one iteration; arrays are read-only.

        Raises
        ------
        RecordNotFoundError
            If ``k`` is not a completed iteration.
        CorruptRecordError
            If the file was damaged after the run was opened.
        """
        path = self._iterations_dir / _iteration_name(k)
        if k not in self._completed:
            raise RecordNotFoundError(f"iteration {k} is not stored", path, errno.ENOENT)
        return _read_iteration_file(path, k, self._shape)

    def last_record(self) -> IterationRecord | None:
        """The highest-numbered intact iteration, or None."""
        return self.read_iteration(max(self._completed)) if self._completed else None

    def write_iteration(self, record: IterationRecord) -> Path:
        """Store a completed iteration atomically, never over an existing one.

        Returns
        -------
        Path
            The new file.

        Raises
        ------
        RecordExistsError
            If iteration ``record.k`` is already stored.
        ValueError
            If the arrays do not have the run's shape (T, 7) or a value cannot be stored.
        StoreError
            On an OS failure (e.g. disk full); no partial file remains.
        """
        path = self._iterations_dir / _iteration_name(record.k)
        if record.k in self._completed or path.exists():
            raise RecordExistsError("already stored, not overwritten", path, errno.EEXIST)
        _write_new_file(path, _iteration_bytes(record, self._shape), replace=False)
        self._completed.add(record.k)
        return path

    def update_manifest(self, **fields: Any) -> None:
        """Set manifest fields and rewrite ``manifest.json`` atomically (by replace).

        Raises
        ------
        ValueError
            For ``format``, ``run_id`` or ``created`` (fixed at creation) or a value that is not
            JSON serialisable.
        StoreError
            On an OS failure; the previous manifest stays intact.
        """
        fixed = sorted(_IMMUTABLE_MANIFEST_KEYS & fields.keys())
        if fixed:
            raise ValueError(f"manifest: {', '.join(fixed)} cannot change")
        updated = {**self._manifest, **json.loads(_to_json(fields, "manifest"))}
        data = (json.dumps(updated, indent=2, sort_keys=True) + "\n").encode()
        _write_new_file(self.path / "manifest.json", data, replace=True)
        self._manifest = updated


def _name_part(value: str, what: str) -> str:
    part = re.sub(r"[^A-Za-z0-9_.-]+", "_", value).strip("._-")[:40]
    if not part:
        raise ValueError(f"{what}: {value!r} gives an empty name")
    return part


def _software_version() -> str:
    try:
        return metadata.version("kst-rehab")
    except metadata.PackageNotFoundError:
        return "unknown"


class RunStore:
    """All runs under ``state_dir/runs``.

    Creating the store makes the directory if needed and removes run directories left unfinished
    by a crash during :meth:`create_run`.

    Parameters
    ----------
    state_dir : Path
    now : callable returning an aware datetime, optional
        Clock for run ids and ``created`` (UTC now by default).

    Raises
    ------
    StoreError
        If the directory cannot be created or cleaned (e.g. ``state_dir`` is a file).
    """

    def __init__(self, state_dir: Path, *, now: Callable[[], datetime] | None = None) -> None:
        self.state_dir = Path(state_dir)
        self._now = now or (lambda: datetime.now(UTC))
        self.runs_dir = self.state_dir / "runs"
        with _os_errors("cannot create", self.runs_dir):
            self.runs_dir.mkdir(parents=True, exist_ok=True)
            unfinished = [
                entry
                for entry in self.runs_dir.iterdir()
                if entry.name.startswith(_CREATING_PREFIX)
            ]
            for entry in unfinished:
                shutil.rmtree(entry)
        self.removed_unfinished: tuple[Path, ...] = tuple(unfinished)
        """Unfinished run directories removed when the store was opened."""

    def list_runs(self) -> list[str]:
        """Run ids, oldest first (by the manifest's ``created`` time, then by id)."""
        with _os_errors("cannot list", self.runs_dir):
            paths = [
                entry
                for entry in self.runs_dir.iterdir()
                if not entry.name.startswith(".") and (entry / "manifest.json").is_file()
            ]
        return [path.name for path in sorted(paths, key=_creation_key)]

    def all_run_ids(self) -> list[str]:
        """Every run directory's id, intact or not, oldest first (ids start with their
        creation time), so that a run with a damaged manifest is not skipped."""
        with _os_errors("cannot list", self.runs_dir):
            names = [
                entry.name
                for entry in self.runs_dir.iterdir()
                if entry.is_dir() and not entry.name.startswith(".")
            ]
        return sorted(names)

    def latest_run(self) -> Run | None:
        """Open the most recently created run, or return None if there is none."""
        runs = self.list_runs()
        return self.open_run(runs[-1]) if runs else None

    def open_run(self, run_id: str) -> Run:
        """Open (and recover) a run by id.

        Raises
        ------
        RecordNotFoundError
            If there is no such run.
        CorruptRecordError
            If its manifest or trajectory is damaged.
        """
        if not run_id or run_id in (".", "..") or "/" in run_id or run_id.startswith("."):
            raise RecordNotFoundError(f"not a run id: {run_id!r}", self.runs_dir, errno.ENOENT)
        return Run(self.runs_dir / run_id)

    def create_run(
        self,
        *,
        law: str,
        trajectory_name: str,
        trajectory_t: ArrayLike,
        trajectory_q: ArrayLike,
        config: Mapping[str, Any],
        iterations_planned: int,
        subject: str | None = None,
        notes: str = "",
    ) -> Run:
        """Create a new run directory, complete or not at all.

        Parameters
        ----------
        law : str
            Name of the learning law (``"uchailc"``, ``"mfailc"``).
        trajectory_name : str
        trajectory_t : array_like, shape (T,), [s]
            Strictly increasing sample times.
        trajectory_q : array_like, shape (T, 7), [rad]
            Desired joint angles.
        config : Mapping
            The configuration used, JSON-compatible types (e.g. ``model_dump(mode="json")``).
        iterations_planned : int, >= 0
        subject : str, optional
            Pseudonymous subject id (:func:`controller.subject.check_subject_id`), never a name.
        notes : str
            Free-text session notes (:func:`controller.subject.check_note`).

        Returns
        -------
        Run
            With run id ``<UTC yyyymmddThhmmssZ>-<law>-<trajectory>`` (``-2``, ``-3``, ...
            appended if that exists).

        Raises
        ------
        ValueError
            On bad arrays, names, subject id or notes, or a config that is not JSON
            serialisable (:class:`controller.subject.SubjectIdError` for the subject and notes).
        StoreError
            On an OS failure; no run directory is left behind.
        """
        subject = None if subject is None else check_subject_id(subject)
        notes = check_note(notes)
        t = np.array(trajectory_t, dtype=np.float64)
        q = np.array(trajectory_q, dtype=np.float64)
        if t.ndim != 1 or t.size == 0 or q.ndim != 2 or q.shape[0] != t.size:
            raise ValueError(f"trajectory: expected t (T,) and q (T, n), got {t.shape}, {q.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
            raise ValueError("trajectory: values must be finite")
        if np.any(np.diff(t) <= 0):
            raise ValueError("trajectory: t must be strictly increasing")
        if isinstance(iterations_planned, bool) or not isinstance(iterations_planned, int):
            raise ValueError(f"iterations_planned: must be an int, got {iterations_planned!r}")
        if iterations_planned < 0:
            raise ValueError(f"iterations_planned: must be >= 0, got {iterations_planned}")
        config_json = _to_json(dict(config), "config")
        now = self._now().astimezone(UTC)
        law_part = _name_part(law, "law")
        base = f"{_utc_stamp(now)}-{law_part}-{_name_part(trajectory_name, 'trajectory_name')}"
        run_id, suffix = base, 2
        while (self.runs_dir / run_id).exists():
            run_id, suffix = f"{base}-{suffix}", suffix + 1
        manifest = {
            "format": FORMAT,
            "run_id": run_id,
            "created": now.isoformat(timespec="microseconds"),
            "law": law,
            "trajectory": trajectory_name,
            "config_digest": "sha256:" + hashlib.sha256(config_json.encode()).hexdigest(),
            "iterations_planned": iterations_planned,
            "software_version": _software_version(),
            "samples": int(t.size),
            "dof": int(q.shape[1]),
            "subject": subject,
            "notes": notes,
        }
        building = self.runs_dir / f"{_CREATING_PREFIX}{run_id}-{secrets.token_hex(4)}"
        final = self.runs_dir / run_id
        try:
            with _os_errors("cannot create run", building):
                building.mkdir()
                (building / "iterations").mkdir()
                config_yaml = yaml.safe_dump(json.loads(config_json), sort_keys=True)
                _write_new_file(building / "config.yaml", config_yaml.encode(), replace=False)
                _write_new_file(
                    building / "trajectory.npz", _npz_bytes({"t": t, "q": q}), replace=False
                )
                manifest_bytes = (json.dumps(manifest, indent=2, sort_keys=True) + "\n").encode()
                _write_new_file(building / "manifest.json", manifest_bytes, replace=False)
                atomic.fsync_directory(building / "iterations")
                atomic.fsync_directory(building)
                building.rename(final)
                atomic.fsync_directory(self.runs_dir)
        finally:
            if building.exists():
                shutil.rmtree(building, ignore_errors=True)
        return Run(final)


def _creation_key(run_dir: Path) -> tuple[str, str]:
    """(created, run id); a run whose manifest cannot be read sorts first."""
    try:
        created = str(json.loads((run_dir / "manifest.json").read_text("utf-8"))["created"])
    except (OSError, ValueError, KeyError, TypeError):
        created = ""
    return created, run_dir.name
