"""Files that are either wholly old or wholly new: the one atomic write of the package."""

from __future__ import annotations

import os
import tempfile
from os import PathLike
from pathlib import Path

__all__ = ["atomic_write_text"]


def atomic_write_text(path: str | PathLike[str], text: str, mode: int = 0o644) -> Path:
    """Write ``text`` to ``path`` so that a reader, or a crash, sees the old file or the new
    one, never part of one: a temporary file in the same directory, fsync, os.replace, then
    fsync of the directory so the rename itself survives a power cut. Creates the
    directory if needed; returns the path. ``mode``: the file's permissions (0644, as
    rosbag2 and most tools write shared files; the temporary file would be 0600)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
    return path
