"""Running a node: spin until Ctrl-C / SIGTERM, shut down cleanly, report bad config."""

from __future__ import annotations

import sys
from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor


def run_node(factory: Callable[[], object], name: str, args: list[str] | None = None,
             expected_errors: tuple[type[BaseException], ...] = (ValueError,),
             threads: int = 1) -> int:
    """Create the node with ``factory`` and spin it.

    Returns 0 on a normal shutdown (SIGINT/SIGTERM), 1 with a one-line message on
    stderr when construction fails with one of ``expected_errors`` (a broken config
    or key file is not a crash). An exception raised by a callback *during*
    shutdown (a publisher whose context just closed) is part of stopping, not an
    error; any other exception propagates.
    """
    rclpy.init(args=args)
    node = None
    try:
        try:
            node = factory()
        except expected_errors as exc:
            print(f"{name}: error: {exc}", file=sys.stderr)
            return 1
        executor = SingleThreadedExecutor() if threads == 1 else MultiThreadedExecutor(threads)
        executor.add_node(node)
        try:
            executor.spin()
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except Exception:
            if rclpy.ok():
                raise
    except KeyboardInterrupt:
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
