"""Writing a file so that a crash or a full disk never leaves a half-written one in its place.

Checkpoints, pretrained weights and demonstration caches are all written the same way: to a
temporary file beside the target, flushed to the disk (``fsync``), then renamed over the target, and
the folder's entry flushed too. A failed write removes its temporary file and leaves the previous
file as it was; a full disk (or quota, or an I/O error) becomes one :class:`DiskError` line naming
the disk, not a traceback.
"""

from __future__ import annotations

import errno
import os
import shutil
from collections.abc import Callable
from pathlib import Path

from harness.api.errors import HarnessError

DISK_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EROFS}


class DiskError(HarnessError):
    """A file could not be written for a reason of the disk's, not the harness's (full, read-only)."""


def mount_point(path: Path) -> Path:
    """The mount point of the filesystem ``path`` (or its nearest existing parent) is on."""
    p = Path(path).resolve()
    while not p.exists():
        p = p.parent
    while not os.path.ismount(p):
        p = p.parent
    return p


def _disk_error(path: Path, exc: OSError) -> DiskError:
    disk = mount_point(path.parent)
    try:
        free = f", {shutil.disk_usage(disk).free / 2**20:.0f} MiB free"
    except OSError:
        free = ""
    reason = os.strerror(exc.errno) if exc.errno else str(exc)
    return DiskError(f"{reason} on the disk at {disk}{free}: {path} was not written; the previous file is kept")


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomically(
    path: Path, write: Callable[[Path], None], before_replace: Callable[[], None] | None = None
) -> Path:
    """Call ``write(tmp)`` on a temporary path beside ``path``, flush it to the disk and rename it over
    ``path`` (after ``before_replace``, e.g. keeping the previous file as a backup). On any failure the
    temporary file is removed and ``path`` is left as it was; a disk failure raises :class:`DiskError`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.tmp{os.getpid()}")
    try:
        write(tmp)
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        if before_replace is not None:
            before_replace()
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.errno in DISK_ERRNOS:
            raise _disk_error(path, exc) from exc
        cause = exc.__cause__ or exc.__context__
        if isinstance(cause, OSError) and cause.errno in DISK_ERRNOS:  # a library that wraps the OSError
            raise _disk_error(path, cause) from exc
        raise
    return path


__all__ = ["DiskError", "mount_point", "write_atomically"]
