"""Executors return the same results in task order, whatever runs them."""

from __future__ import annotations

import numpy as np
import pytest

from creps_ros.sim.executors import make_executor


def seeded_task(task: tuple[int, float]) -> tuple[int, float]:
    """Deterministic work that depends only on the task (like a seeded rollout)."""
    seed, scale = task
    rng = np.random.default_rng(seed)
    return seed, float(scale * rng.normal(size=1000).sum())


TASKS = [(s, 0.5 + s % 3) for s in range(17)]


def reference() -> list:
    return [seeded_task(t) for t in TASKS]


@pytest.mark.parametrize("kind, workers", [("serial", 1), ("process", 1), ("process", 2)])
def test_local_executors_match_serial_results_in_order(kind, workers):
    seen = []
    with make_executor(kind, workers=workers) as ex:
        out = ex.map(seeded_task, TASKS, progress=lambda d, t: seen.append((d, t)))
    assert out == reference()
    assert seen[-1] == (len(TASKS), len(TASKS))
    assert [d for d, _ in seen] == list(range(1, len(TASKS) + 1))


def test_ray_executor_on_a_local_two_cpu_instance():
    pytest.importorskip("ray")
    seen = []
    with make_executor("ray", workers=2) as ex:
        assert ex.workers == 2
        out = ex.map(seeded_task, TASKS, progress=lambda d, t: seen.append(d))
    assert out == reference()
    assert sorted(seen) == list(range(1, len(TASKS) + 1))


def test_unknown_executor_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown executor"):
        make_executor("threads")
