"""Atomic file writes: a reader, or the file system after a crash, sees the old file or the new one.

Every file the controller and the experiments leave on disk is written the same way (DESIGN 6):
the data goes to a temporary file in the target's own directory, named
``.<name>.tmp-<pid>-<random>``; the temporary file is fsync'ed, so its content is on the disk
before any name points at it; it is then moved onto the target, and the directory is fsync'ed, so
that the move itself survives a power loss. Whatever happens at any instant, the target either
does not exist, or holds the complete old content, or the complete new content; never part of
either. On any failure (including an exception from a caller's writer) the temporary file is
removed and the target is as it was.

Two ways to move the temporary file into place:

* replace (``overwrite=True``): ``os.replace``, which atomically swaps the target's content;
* no-overwrite (``overwrite=False``): ``os.link`` + ``unlink``, which fails if the target exists,
  so that nothing is ever overwritten (the iteration files of a run). The file system must support
  hard links (ext4, xfs, btrfs and tmpfs do). A refusal raises :class:`TargetExistsError`.

A crash can still leave a temporary file behind (the process died between creating it and
removing it). :func:`is_temporary` recognises those names, so the owner of a directory can remove
them when it next opens it.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Callable
from contextlib import suppress
from pathlib import Path

from controller.errors import ControllerError

__all__ = [
    "TEMPORARY_MARK",
    "TargetExistsError",
    "fsync_directory",
    "is_temporary",
    "write_bytes",
    "write_with",
]

TEMPORARY_MARK = ".tmp-"
"""Part of every temporary file's name, between the target's name and the writer's pid."""


class TargetExistsError(ControllerError, FileExistsError):
    """A no-overwrite write found its target already there; the target is untouched."""


def is_temporary(name: str) -> bool:
    """Whether a file name is one this module gives its temporary files."""
    return name.startswith(".") and TEMPORARY_MARK in name


def fsync_directory(directory: Path) -> None:
    """Flush a directory's entries (new, renamed or removed names) to the disk."""
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_bytes(path: Path, data: bytes, *, overwrite: bool = True) -> None:
    """Write ``data``, the whole new content, to ``path`` atomically: :func:`write_with` with a
    writer that writes the bytes (same ``overwrite``, same errors)."""

    def write(temporary: Path) -> None:
        fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o644)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view) :]
        finally:
            os.close(fd)

    write_with(path, write, overwrite=overwrite)


def write_with(path: Path, write: Callable[[Path], object], *, overwrite: bool = True) -> None:
    """Have ``write`` create a temporary file, then move it onto ``path`` atomically.

    For writers that need a path rather than bytes (pyarrow, scipy.io, numpy). ``write`` must
    create the file it is given and close it before it returns; this function fsyncs it.

    Parameters
    ----------
    path : Path
        The target; its directory must exist.
    write : callable
        ``write(temporary)`` creates and fills the file ``temporary`` (same directory as ``path``).
        What it returns is ignored; what it raises is raised, after the temporary file is removed.
    overwrite : bool
        Replace an existing target (True), or refuse to (False).

    Raises
    ------
    TargetExistsError
        With ``overwrite=False``, when ``path`` exists.
    OSError
        Any failure of the file system; the target is as it was and no temporary file is left.
    """
    directory = path.parent
    temporary = directory / f".{path.name}{TEMPORARY_MARK}{os.getpid()}-{secrets.token_hex(4)}"
    try:
        write(temporary)
        fd = os.open(temporary, os.O_RDONLY | os.O_CLOEXEC)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        if overwrite:
            os.replace(temporary, path)
        else:
            try:
                os.link(temporary, path)
            except FileExistsError as exc:
                raise TargetExistsError(exc.errno, "exists, not overwritten", str(path)) from exc
        fsync_directory(directory)
    finally:
        with suppress(OSError):
            os.unlink(temporary)
