"""controller.atomic: the target holds the old content or the new, never part, and no temporary
file outlives a write. Real files in a temporary directory; failures are real exceptions raised
by the writer midway, or a real file-size limit (RLIMIT_FSIZE) that fails ``os.write``."""

from __future__ import annotations

import errno
from pathlib import Path

import pytest
from test_store_faults import file_size_limit

from controller import atomic


class WriterFailed(RuntimeError):
    """Raised by a test writer after it has written part of its file."""


def names(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir())


def half_then_fail(temporary: Path) -> None:
    with temporary.open("wb") as stream:
        stream.write(b"new conte")
    raise WriterFailed("midway")


def test_write_bytes_creates_the_target_with_exactly_the_data(tmp_path: Path) -> None:
    target = tmp_path / "manifest.json"
    atomic.write_bytes(target, b'{"k": 1}\n')
    assert target.read_bytes() == b'{"k": 1}\n'
    assert names(tmp_path) == ["manifest.json"]


def test_replace_replaces_an_existing_target(tmp_path: Path) -> None:
    target = tmp_path / "manifest.json"
    target.write_bytes(b"old content")
    atomic.write_bytes(target, b"new content")
    assert target.read_bytes() == b"new content"
    assert names(tmp_path) == ["manifest.json"]


def test_write_with_replaces_with_what_the_writer_wrote(tmp_path: Path) -> None:
    target = tmp_path / "table.csv"
    target.write_text("old\n")
    atomic.write_with(target, lambda temporary: temporary.write_text("a,b\n1,2\n"))
    assert target.read_text() == "a,b\n1,2\n"
    assert names(tmp_path) == ["table.csv"]


def test_the_writer_gets_a_temporary_name_beside_the_target(tmp_path: Path) -> None:
    seen: list[Path] = []

    def write(temporary: Path) -> None:
        seen.append(temporary)
        temporary.write_bytes(b"x")

    atomic.write_with(tmp_path / "trajectory.npz", write)
    [temporary] = seen
    assert temporary.parent == tmp_path
    assert atomic.is_temporary(temporary.name)
    assert temporary.name.startswith(".trajectory.npz.tmp-")


def test_a_writer_failing_midway_leaves_the_old_target_and_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "report.html"
    target.write_bytes(b"old content")
    with pytest.raises(WriterFailed, match="midway"):
        atomic.write_with(target, half_then_fail)
    assert target.read_bytes() == b"old content"
    assert names(tmp_path) == ["report.html"]


def test_a_writer_failing_midway_creates_no_target(tmp_path: Path) -> None:
    with pytest.raises(WriterFailed):
        atomic.write_with(tmp_path / "report.html", half_then_fail)
    assert names(tmp_path) == []


def test_a_write_failing_midway_on_a_full_disk_leaves_the_old_target(tmp_path: Path) -> None:
    target = tmp_path / "manifest.json"
    target.write_bytes(b"old content")
    with file_size_limit(4096), pytest.raises(OSError, match="too large") as failure:
        atomic.write_bytes(target, b"n" * 10_000)
    assert failure.value.errno == errno.EFBIG
    assert target.read_bytes() == b"old content"
    assert names(tmp_path) == ["manifest.json"]


def test_no_overwrite_refuses_an_existing_target_with_a_typed_error(tmp_path: Path) -> None:
    target = tmp_path / "000001.npz"
    target.write_bytes(b"stored iteration")
    with pytest.raises(atomic.TargetExistsError) as refused:
        atomic.write_bytes(target, b"another iteration", overwrite=False)
    assert isinstance(refused.value, FileExistsError)
    assert refused.value.errno == errno.EEXIST
    assert refused.value.filename == str(target)
    assert target.read_bytes() == b"stored iteration"
    assert names(tmp_path) == ["000001.npz"]


def test_no_overwrite_creates_a_missing_target(tmp_path: Path) -> None:
    target = tmp_path / "000001.npz"
    atomic.write_bytes(target, b"stored iteration", overwrite=False)
    assert target.read_bytes() == b"stored iteration"
    assert names(tmp_path) == ["000001.npz"]


def test_a_missing_directory_is_an_os_error_and_leaves_nothing(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        atomic.write_bytes(tmp_path / "absent" / "manifest.json", b"x")
    assert names(tmp_path) == []


@pytest.mark.parametrize(
    ("name", "temporary"),
    [
        (".000002.npz.tmp-4242-deadbeef", True),
        (".manifest.json.tmp-1-00", True),
        ("000002.npz", False),
        ("000002.npz.tmp-4242-deadbeef", False),
        (".creating-run-1", False),
    ],
)
def test_is_temporary_recognises_the_names_it_gives(name: str, temporary: bool) -> None:
    assert atomic.is_temporary(name) is temporary
