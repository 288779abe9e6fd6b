"""The demo's record of the real phase: each update's figures in table1.json and the policy
after each update in the policy format (creps_ros.bringup.demo)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from creps_ros.bringup import demo
from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.policies import load_policy
from creps_ros.core.search import CrepsSettings
from creps_ros.learning.learner_state import Learner
from creps_ros.learning.store import LearnerStore


def test_table1_carries_each_real_update_and_its_saved_policy(tmp_path):
    state = tmp_path / "learner_state"
    settings = CrepsSettings(epsilon=0.5, min_expected=(0.8, 0.9))
    learner = Learner(LearnerStore(state), settings,
                      LinearGaussianPolicy(np.zeros(6), 0.36 * np.eye(6)), 0,
                      real_settings=dataclasses.replace(settings, relative_refit=True),
                      noise_from_crossings=True)
    rng = np.random.default_rng(0)
    rewards = 0.98 + 0.003 * rng.normal(size=10)
    for r in rewards:
        drawn = learner.propose()
        cid, omega = drawn.id, np.array(drawn.omega)
        learner.record_episode(cid, omega, float(r), [1.0, 1.0], extra={"extrapolated": 4.0})
    learner.update()
    saved = demo._save_policy(state, tmp_path / "policies" / "update_1.json")
    assert load_policy(saved).to_dict() == learner.policy.to_dict()

    args = demo._parser().parse_args(["--no-render"])   # every option the demo has
    batch = {"iteration": 0, "kind": "sim", "rewards": list(rewards), "safe": [1.0] * 10,
             "within": [1.0] * 10, "sampled": 10, "rejected": 0, "aborted": 0,
             "aborted_unsafe": 0, "shielded": 0, "unsafe_events": 0, "error": None}
    report = demo._report(args, tmp_path, state, [batch], None, tmp_path / "key",
                          tmp_path / "no_bag", 1.0)
    table = json.loads((tmp_path / "table1.json").read_text())
    (update,) = table["updates"]
    assert update["step_cut"] and update["policy_file"] == "policies/update_1.json"
    assert set(demo.UPDATE_RECORD_KEYS) <= set(update)
    assert update["mean_shift"] < 0.1 and update["weight_kl"] < 0.5
    assert "Update 1 (on batch 0): small step" in report["markdown"]
