"""Keep PyBullet's C-level prints off standard output.

PyBullet's C code writes to file descriptor 1 directly (``argv[0]=`` on every DIRECT
connect, solver warnings), bypassing ``sys.stdout``. A command whose standard output is
JSON, or a demo printing a table while workers open one world per rollout, must move those
bytes elsewhere; only a file-descriptor redirect does that.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def c_stdout_redirected(to_stderr: bool = True) -> Iterator[None]:
    """Point file descriptor 1 at stderr (default) or at ``os.devnull`` for the block.

    Python's own ``sys.stdout`` is flushed first so nothing already printed is reordered.
    If fd 1 cannot be duplicated (an unusual embedding), the block runs unredirected."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:
        yield
        return
    target = os.dup(2) if to_stderr else os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(target, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
        os.close(target)
