"""controller.store under faults: crashes mid-write, damaged files, full and read-only disks.

Crashes are simulated by leaving on disk what a crash would leave (a partial temporary file, a
truncated or altered iteration file, an unfinished run directory), then opening the store anew.
Write failures are real: a file-size limit (RLIMIT_FSIZE, which fails a write midway like a full
disk), a directory made immutable with ``chattr +i`` and, where mounting is permitted (root),
a tiny tmpfs that fills up and a tmpfs remounted read-only. Tests run as root, where ``chmod``
does not stop writes, so it is not used.
"""

from __future__ import annotations

import errno
import os
import resource
import shutil
import signal
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from mounts import tmpfs
from test_store import new_run, record

from controller.store import IterationRecord, RecordExistsError, RunStore, StoreError


def leftovers(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.rglob("*") if ".tmp-" in p.name)


# --- crashes and damage ------------------------------------------------------------------------


def test_a_partial_temporary_file_is_removed_on_open(tmp_path: Path) -> None:
    run = new_run(RunStore(tmp_path))
    run.write_iteration(record(1))
    partial = run.path / "iterations" / ".000002.npz.tmp-4242-deadbeef"
    partial.write_bytes(b"PK\x03\x04 half an iteration")
    reopened = RunStore(tmp_path).open_run(run.run_id)
    assert not partial.exists()
    assert reopened.recovery.removed_temporaries == (partial,)
    assert reopened.completed_iterations() == [1]


def test_a_leftover_manifest_temporary_is_removed_and_the_manifest_intact(tmp_path: Path) -> None:
    run = new_run(RunStore(tmp_path))
    (run.path / ".manifest.json.tmp-4242-deadbeef").write_text('{"run_id": "trunc')
    reopened = RunStore(tmp_path).open_run(run.run_id)
    assert reopened.manifest["run_id"] == run.run_id
    assert leftovers(run.path) == []


def test_a_truncated_iteration_is_quarantined_and_the_rest_listed(tmp_path: Path) -> None:
    run = new_run(RunStore(tmp_path))
    for k in (1, 2, 3):
        run.write_iteration(record(k))
    damaged = run.path / "iterations" / "000002.npz"
    damaged.write_bytes(damaged.read_bytes()[: damaged.stat().st_size // 2])
    reopened = RunStore(tmp_path).latest_run()
    assert reopened is not None
    assert reopened.completed_iterations() == [1, 3]
    [moved] = reopened.quarantined()
    assert moved.parent == damaged.parent
    assert moved.name.startswith("000002.npz.corrupt-")
    assert not damaged.exists()
    [report] = reopened.recovery.quarantined
    assert report.path == moved
    assert "unreadable" in report.reason


def test_an_altered_array_fails_the_checksum(tmp_path: Path) -> None:
    run = new_run(RunStore(tmp_path))
    path = run.write_iteration(record(1))
    with np.load(path) as npz:
        arrays = {key: npz[key] for key in npz.files}
    arrays["u"] = arrays["u"] + 1e-9  # a valid npz, but not the data that was checksummed
    path.unlink()
    np.savez(path, **arrays)
    reopened = RunStore(tmp_path).open_run(run.run_id)
    assert reopened.completed_iterations() == []
    assert "sha256" in reopened.recovery.quarantined[0].reason


def test_an_iteration_missing_keys_is_quarantined(tmp_path: Path) -> None:
    run = new_run(RunStore(tmp_path))
    np.savez(run.path / "iterations" / "000001.npz", u=np.zeros((20, 7)))
    reopened = RunStore(tmp_path).open_run(run.run_id)
    assert reopened.completed_iterations() == []
    assert "missing key(s) sha256" in reopened.recovery.quarantined[0].reason


def test_an_iteration_of_the_wrong_shape_is_quarantined(tmp_path: Path) -> None:
    store = RunStore(tmp_path)
    long_run = new_run(store)
    path = long_run.write_iteration(record(1))
    t, q = np.arange(10) / 30, np.zeros((10, 7))
    short_run = store.create_run(
        law="uchailc",
        trajectory_name="short",
        trajectory_t=t,
        trajectory_q=q,
        config={},
        iterations_planned=1,
    )
    shutil.copy(path, short_run.path / "iterations" / "000001.npz")
    reopened = store.open_run(short_run.run_id)
    assert reopened.completed_iterations() == []
    assert "expected (10, 7)" in reopened.recovery.quarantined[0].reason


def test_an_iteration_under_another_number_is_quarantined(tmp_path: Path) -> None:
    run = new_run(RunStore(tmp_path))
    path = run.write_iteration(record(1))
    path.rename(path.with_name("000005.npz"))
    reopened = RunStore(tmp_path).open_run(run.run_id)
    assert reopened.completed_iterations() == []
    assert "holds iteration 1, its name says 5" in reopened.recovery.quarantined[0].reason


def test_quarantined_files_stay_listed_and_the_run_resumes(tmp_path: Path) -> None:
    run = new_run(RunStore(tmp_path))
    run.write_iteration(record(1))
    (run.path / "iterations" / "000002.npz").write_bytes(b"garbage")
    reopened = RunStore(tmp_path).open_run(run.run_id)
    reopened.write_iteration(record(2))
    again = RunStore(tmp_path).open_run(run.run_id)
    assert again.completed_iterations() == [1, 2]
    assert len(again.quarantined()) == 1
    assert again.recovery.quarantined == ()


def test_an_unfinished_run_directory_is_removed_and_not_listed(tmp_path: Path) -> None:
    store = RunStore(tmp_path)
    done = new_run(store)
    unfinished = tmp_path / "runs" / ".creating-20261213T103000Z-uchailc-circle-0123abcd"
    unfinished.mkdir()
    (unfinished / "config.yaml").write_text("control: {")
    reopened = RunStore(tmp_path)
    assert not unfinished.exists()
    assert reopened.removed_unfinished == (unfinished,)
    assert reopened.list_runs() == [done.run_id]


# --- write failures ----------------------------------------------------------------------------


@contextmanager
def file_size_limit(limit: int) -> Iterator[None]:
    """Fail writes past ``limit`` bytes with EFBIG (SIGXFSZ ignored), like a disk that fills up."""
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    previous = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, previous)


def big_record(k: int) -> IterationRecord:
    return record(k, {"past_inputs": np.ones((50, 20, 7))})  # 56 kB of law state


def test_a_write_failing_midway_raises_store_error_and_leaves_no_file(tmp_path: Path) -> None:
    run = new_run(RunStore(tmp_path))
    run.write_iteration(record(1))
    target = run.path / "iterations" / "000002.npz"
    with file_size_limit(16_384), pytest.raises(StoreError) as info:
        run.write_iteration(big_record(2))
    assert info.value.errno == errno.EFBIG
    assert info.value.path == target
    assert str(target) in str(info.value)
    assert not target.exists()
    assert leftovers(run.path) == []
    assert RunStore(tmp_path).open_run(run.run_id).completed_iterations() == [1]


def test_after_a_failed_write_the_same_iteration_can_be_written(tmp_path: Path) -> None:
    run = new_run(RunStore(tmp_path))
    with file_size_limit(16_384), pytest.raises(StoreError):
        run.write_iteration(big_record(1))
    run.write_iteration(big_record(1))
    assert RunStore(tmp_path).open_run(run.run_id).completed_iterations() == [1]


def test_a_failed_manifest_update_keeps_the_old_manifest(tmp_path: Path) -> None:
    run = new_run(RunStore(tmp_path))
    with file_size_limit(64), pytest.raises(StoreError):
        run.update_manifest(note="x" * 1000)
    assert "note" not in RunStore(tmp_path).open_run(run.run_id).manifest
    assert leftovers(run.path) == []


def test_a_failed_create_run_leaves_no_run_directory(tmp_path: Path) -> None:
    store = RunStore(tmp_path)
    with file_size_limit(256), pytest.raises(StoreError):
        new_run(store)
    assert list((tmp_path / "runs").iterdir()) == []


def test_a_state_dir_that_is_a_file_raises_store_error(tmp_path: Path) -> None:
    state_dir = tmp_path / "state"
    state_dir.write_text("not a directory")
    with pytest.raises(StoreError) as info:
        RunStore(state_dir)
    assert info.value.errno in (errno.ENOTDIR, errno.EEXIST)
    assert info.value.path == state_dir / "runs"


def test_an_iterations_path_that_is_a_file_raises_store_error(tmp_path: Path) -> None:
    run = new_run(RunStore(tmp_path))
    iterations = run.path / "iterations"
    iterations.rmdir()
    iterations.write_text("not a directory")
    with pytest.raises(StoreError) as info:
        run.write_iteration(record(1))
    assert info.value.errno == errno.ENOTDIR
    assert iterations.read_text() == "not a directory"


@pytest.fixture
def chattr_immutable(tmp_path: Path) -> None:
    """Skip unless ``chattr +i`` works here (it needs the tool and ext4-like file systems)."""
    if shutil.which("chattr") is None:
        pytest.skip("chattr is not installed")
    probe = tmp_path / "probe"
    probe.mkdir()
    done = subprocess.run(["chattr", "+i", str(probe)], capture_output=True, check=False)
    if done.returncode != 0:
        pytest.skip(f"chattr +i not supported here: {done.stderr.decode().strip()}")
    subprocess.run(["chattr", "-i", str(probe)], check=True)


@pytest.mark.usefixtures("chattr_immutable")
def test_an_immutable_iterations_directory_raises_store_error(tmp_path: Path) -> None:
    run = new_run(RunStore(tmp_path))
    iterations = run.path / "iterations"
    subprocess.run(["chattr", "+i", str(iterations)], check=True)
    try:
        with pytest.raises(StoreError) as info:
            run.write_iteration(record(1))
        assert info.value.errno == errno.EPERM
        assert os.listdir(iterations) == []
    finally:
        subprocess.run(["chattr", "-i", str(iterations)], check=True)


def test_a_full_disk_raises_store_error_and_keeps_every_completed_iteration(
    tmp_path: Path,
) -> None:
    with tmpfs(tmp_path / "small", "256k") as mount:
        run = new_run(RunStore(mount))
        written: list[int] = []
        failure: StoreError | None = None
        for k in range(1, 100):
            try:
                run.write_iteration(big_record(k))
            except StoreError as exc:
                failure = exc
                break
            written.append(k)
        assert failure is not None
        assert failure.errno == errno.ENOSPC
        assert len(written) >= 1
        assert leftovers(mount) == []
        assert not (run.path / "iterations" / f"{len(written) + 1:06d}.npz").exists()
        assert RunStore(mount).open_run(run.run_id).completed_iterations() == written


def test_a_read_only_file_system_raises_store_error(tmp_path: Path) -> None:
    with tmpfs(tmp_path / "ro", "4m") as mount:
        run = new_run(RunStore(mount))
        run.write_iteration(record(1))
        subprocess.run(["mount", "-o", "remount,ro", str(mount)], check=True)
        with pytest.raises(StoreError) as info:
            run.write_iteration(record(2))
        assert info.value.errno == errno.EROFS
        with pytest.raises(StoreError):
            run.update_manifest(state="finished")
        with pytest.raises(RecordExistsError):
            run.write_iteration(record(1))
        assert sorted(p.name for p in (run.path / "iterations").iterdir()) == ["000001.npz"]
