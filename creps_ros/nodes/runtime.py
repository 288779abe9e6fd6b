"""Running a node: spin until Ctrl-C / SIGTERM, shut down cleanly, report bad config."""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor

from creps_ros.nodes.params import ParamSpec


def help_text(name: str, summary: str, specs: Sequence[ParamSpec]) -> str:
    """``--help``: how to start the node and its parameters (name, default, range,
    description; read-only ones marked)."""
    lines = [f"usage: {name} [--ros-args [--params-file FILE] [-p NAME:=VALUE ...] "
             f"[-r FROM:=TO ...]]", "", summary.strip(), "",
             f"parameters (config/{name}.yaml holds every one; docs/parameters.md):"]
    for spec in specs:
        default = list(spec.default) if isinstance(spec.default, tuple) else spec.default
        accepted = spec.range_text()
        lines.append(f"  {spec.name} = {default!r}  ({accepted}"
                     f"{', read-only' if spec.read_only else ''})")
        lines.append(f"      {spec.description}")
    return "\n".join(lines) + "\n"


def wants_help(argv: Sequence[str]) -> bool:
    """``-h`` or ``--help`` among the arguments before ``--ros-args``."""
    ours = list(argv[1:])
    if "--ros-args" in ours:
        ours = ours[:ours.index("--ros-args")]
    return "-h" in ours or "--help" in ours


def run_node(factory: Callable[[], object], name: str, args: list[str] | None = None,
             expected_errors: tuple[type[BaseException], ...] = (ValueError,),
             threads: int = 1, specs: Sequence[ParamSpec] = (), summary: str = "") -> int:
    """Create the node with ``factory`` and spin it.

    Returns 0 on a normal shutdown (SIGINT/SIGTERM), 1 with a one-line message on
    stderr when construction fails with one of ``expected_errors`` (a broken config
    or key file is not a crash). An exception raised by a callback *during*
    shutdown (a publisher whose context just closed) is part of stopping, not an
    error; any other exception propagates. ``-h`` / ``--help`` prints the usage and
    ``specs`` (the node's parameters) and returns 0 without starting anything.
    """
    if wants_help(sys.argv if args is None else args):
        print(help_text(name, summary, specs), end="")
        return 0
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
