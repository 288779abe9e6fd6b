"""The learner's simulation phase, without ROS: CREPS iterations whose every sample the
cautious simulator judges as the gate would (:class:`~creps_ros.safety.evaluator.
CautiousEvaluator`), each iteration persisted as it finishes."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from creps_ros.learning.learner_state import Learner, StopPhase

__all__ = ["run_sim_phase", "sim_phase_refusal"]


def sim_phase_refusal(learner: Learner) -> str | None:
    """Why a simulation phase may not start now, else None: it moves the policy on, so
    real episodes of the old one waiting for an update would never reach one."""
    pending = len(learner.pending_real_episodes())
    if pending:
        return (f"{pending} real episode(s) wait for an update; call ~/update first (a "
                f"simulation phase would leave them out)")
    return None


def run_sim_phase(learner: Learner, iterations: int, samples: int, obstacle: str,
                  workers: int, should_stop: Callable[[], bool],
                  on_wave: Callable[[int, int, Any], None] = lambda done, total, last: None,
                  on_iteration: Callable[[Any, int], None] = lambda rec, total: None
                  ) -> list:
    """``iterations`` x ``samples`` on ``obstacle`` with ``workers`` rollout processes;
    the finished iterations' records. ``on_wave(done, total, last record or None)`` after
    every wave of rollouts, ``on_iteration(record, rollouts per iteration)`` after every
    iteration; once ``should_stop()`` the iteration under way is given up."""
    from creps_ros.safety.evaluator import CautiousEvaluator

    last: list = []   # the last finished iteration's record
    with CautiousEvaluator(obstacle=obstacle, executor="process", workers=workers) as ev:
        def progress(done: int, total: int) -> None:
            on_wave(done, total, last[-1] if last else None)
            if should_stop():
                raise StopPhase  # the iteration under way is given up

        def batch(omegas, contexts):
            return ev.evaluate_batch(omegas, progress=progress)

        def finished(rec) -> None:
            last[:] = [rec]
            on_iteration(rec, samples * len(ev.variants))

        return learner.learn_in_sim(batch, iterations, finished, should_stop=should_stop,
                                    n_samples=samples)
