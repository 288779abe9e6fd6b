"""Helpers for integration tests: real nodes in real processes on an isolated domain."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

REPO = Path(__file__).resolve().parents[2]
_domains = itertools.count((os.getpid() * 7) % 150 + 20)


def next_domain_id() -> int:
    """A ROS_DOMAIN_ID per test, so parallel or leftover graphs never mix (20..169)."""
    return 20 + (next(_domains) - 20) % 150


def node_env(domain_id: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    return env


class NodeProcess:
    """A node started as ``python -m MODULE --ros-args ...`` with its output in a log file."""

    def __init__(self, module: str, domain_id: int, log_dir: Path, ros_args: list[str]) -> None:
        self.module = module
        self.log_path = log_dir / f"{module.rsplit('.', 1)[-1]}.log"
        self._log = open(self.log_path, "w")  # closed in stop()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", module, "--ros-args", *ros_args],
            env=node_env(domain_id), stdout=self._log, stderr=subprocess.STDOUT, cwd=REPO)

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig: int | None = None, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            if sig is None:
                self.proc.terminate()
            else:
                self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode


class RosDriver:
    """The test's own rclpy context + node on the same domain, with a pump loop."""

    def __init__(self, domain_id: int, name: str = "test_driver") -> None:
        self.domain_id = domain_id
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def pump(self, seconds: float, every: Callable[[], None] | None = None,
             period: float = 0.02, until: Callable[[], bool] | None = None) -> bool:
        """Spin for up to ``seconds``, calling ``every`` each ``period``; stop early when
        ``until`` becomes true (returns whether it did)."""
        end = time.monotonic() + seconds
        next_call = time.monotonic()
        while time.monotonic() < end:
            if every is not None and time.monotonic() >= next_call:
                every()
                next_call += period
            self.executor.spin_once(timeout_sec=min(period, 0.01))
            if until is not None and until():
                return True
        return until() if until is not None else True

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def spin_in_background(node, context: Context) -> tuple[SingleThreadedExecutor, threading.Thread]:
    """Spin ``node`` on its own executor in a daemon thread, as run_node would (until the
    executor is shut down); returns (executor, thread)."""
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)

    def spin() -> None:
        try:
            executor.spin()
        except ExternalShutdownException:
            pass

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    return executor, thread


def stop_background(executor: SingleThreadedExecutor, thread: threading.Thread, node,
                    context: Context) -> None:
    """Undo :func:`spin_in_background`: the spin thread ends before the node is destroyed
    (destroying it under a spinning executor races its wait set: 'NoneType' object has no
    attribute 'handle' in the spin thread)."""
    executor.shutdown()
    thread.join(5)
    node.destroy_node()
    rclpy.shutdown(context=context)

