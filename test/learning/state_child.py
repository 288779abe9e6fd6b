"""A learner that records and updates until it is killed (for the SIGKILL test).

``python -m test.learning.state_child STATE_DIR SEED`` prints ``ready`` once loaded, then
``ack <episode_id>`` after each record_episode returns and ``update <index>`` after each
update returns: what the parent may count as acknowledged.
"""

from __future__ import annotations

import sys

import numpy as np

from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.problems import SafeRegionProblem
from creps_ros.core.search import CrepsSettings
from creps_ros.learning.learner_state import Learner
from creps_ros.learning.store import LearnerStore

SETTINGS = CrepsSettings(epsilon=0.5, min_expected=(0.8, 0.9), n_samples=20)
EPISODES_PER_UPDATE = 3


def new_learner(state_dir: str) -> Learner:
    return Learner(LearnerStore(state_dir), SETTINGS,
                   LinearGaussianPolicy(np.zeros(6), 0.36 * np.eye(6)), 0)


def main(state_dir: str, seed: int) -> None:
    learner = new_learner(state_dir)
    problem = SafeRegionProblem()
    rng = np.random.default_rng(seed)
    print("ready", flush=True)
    while True:
        drawn = learner.propose()
        cid, omega = drawn.id, np.array(drawn.omega)
        r, c = problem.evaluate(omega[None], None, rng)
        rec = learner.record_episode(cid, omega, float(r[0]), [1.0, float(c[0, 1])])
        print(f"ack {rec.episode_id}", flush=True)
        if len(learner.pending_real_episodes()) >= EPISODES_PER_UPDATE:
            summary = learner.update(EPISODES_PER_UPDATE)
            print(f"update {summary['update_index']}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]))
