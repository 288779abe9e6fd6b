"""The one exception type of :mod:`creps_ros.bag`: a message fit for one line on stderr."""

from __future__ import annotations

from pathlib import Path


class BagError(Exception):
    """A bag that cannot be read or written; ``str()`` names the file and, when known, the
    byte offset, so command-line tools print it as a single line instead of a traceback."""

    def __init__(self, message: str, path: str | Path | None = None,
                 offset: int | None = None) -> None:
        self.path = None if path is None else Path(path)
        self.offset = offset
        self.reason = message
        where = ""
        if path is not None:
            where = f"{path}: "
            if offset is not None:
                where = f"{path} (offset {offset}): "
        super().__init__(where + message)
