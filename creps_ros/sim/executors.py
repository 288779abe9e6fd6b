"""Rollout executors: serial, a local process pool, and Ray — same results from all three.

Every task carries everything its result depends on (policy, variant, seed), and
results come back in task order, so the outcome never depends on the executor or
the number of workers. Progress is reported as ``(done, total)`` while results
arrive.

    with make_executor("process", workers=2) as ex:
        results = ex.map(evaluate_one, tasks, progress=lambda d, t: print(d, "/", t))

The task function must be importable at module level (it is pickled to workers).
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Iterable
from typing import Any, Protocol, TypeVar

T = TypeVar("T")
R = TypeVar("R")
Progress = Callable[[int, int], None]

EXECUTOR_KINDS = ("serial", "process", "ray")


class Executor(Protocol):
    """Maps a function over tasks and returns the results in task order."""

    workers: int

    def map(self, fn: Callable[[T], R], tasks: Iterable[T],
            progress: Progress | None = None) -> list[R]: ...

    def close(self) -> None: ...

    def __enter__(self) -> Executor: ...

    def __exit__(self, *exc: object) -> None: ...


class _Base:
    workers = 1

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        pass


class SerialExecutor(_Base):
    """Runs every task in this process, one after another."""

    def map(self, fn: Callable[[T], R], tasks: Iterable[T],
            progress: Progress | None = None) -> list[R]:
        items = list(tasks)
        out = []
        for i, task in enumerate(items):
            out.append(fn(task))
            if progress is not None:
                progress(i + 1, len(items))
        return out


class ProcessExecutor(_Base):
    """A persistent local process pool (default: one worker per core).

    Workers are started with ``spawn``: PyBullet and DDS libraries do not survive a
    ``fork`` of a process that already uses them, and spawn behaves the same on
    every platform. The pool is kept between ``map`` calls so workers can cache
    their simulation worlds.
    """

    def __init__(self, workers: int | None = None) -> None:
        self.workers = max(1, int(workers or os.cpu_count() or 1))
        self._pool = mp.get_context("spawn").Pool(self.workers)

    def map(self, fn: Callable[[T], R], tasks: Iterable[T],
            progress: Progress | None = None) -> list[R]:
        items = list(tasks)
        out = []
        for i, result in enumerate(self._pool.imap(fn, items, chunksize=1)):
            out.append(result)
            if progress is not None:
                progress(i + 1, len(items))
        return out

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool.join()
            self._pool = None


class RayExecutor(_Base):
    """Ray tasks: an existing cluster by ``address`` or a local instance with ``workers`` CPUs.

    Needs the optional extra (``pip install 'creps_ros[ray]'``). Results are put back
    in task order, so they equal the serial ones.
    """

    def __init__(self, workers: int | None = None, address: str | None = None) -> None:
        try:
            import ray
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise RuntimeError("the 'ray' executor needs Ray: pip install 'ray==2.60.0'") from exc
        self._ray = ray
        self._owns = not ray.is_initialized()
        if self._owns:
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                      "configure_logging": False}
            if address:
                ray.init(address=address, **kwargs)
            else:
                ray.init(num_cpus=max(1, int(workers or os.cpu_count() or 1)), **kwargs)
        self.workers = int(ray.cluster_resources().get("CPU", 1))
        self._remote_cache: dict[Callable, Any] = {}

    def map(self, fn: Callable[[T], R], tasks: Iterable[T],
            progress: Progress | None = None) -> list[R]:
        ray = self._ray
        remote = self._remote_cache.get(fn)
        if remote is None:
            remote = self._remote_cache[fn] = ray.remote(num_cpus=1)(fn)
        items = list(tasks)
        refs = [remote.remote(task) for task in items]
        index = {ref: i for i, ref in enumerate(refs)}
        out: list[Any] = [None] * len(items)
        pending = list(refs)
        done = 0
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                out[index[ref]] = ray.get(ref)
                done += 1
                if progress is not None:
                    progress(done, len(items))
        return out

    def close(self) -> None:
        if self._owns and self._ray.is_initialized():
            self._ray.shutdown()


def make_executor(kind: str = "process", workers: int | None = None,
                  address: str | None = None) -> SerialExecutor | ProcessExecutor | RayExecutor:
    """Executor by name: ``serial``, ``process`` (default) or ``ray``."""
    if kind == "serial":
        return SerialExecutor()
    if kind == "process":
        return ProcessExecutor(workers)
    if kind == "ray":
        return RayExecutor(workers, address)
    raise ValueError(f"unknown executor {kind!r}; choose one of {EXECUTOR_KINDS}")

