"""Logged episodes (and gate verdicts) from a bag feed a Learner's update() as if live."""

from __future__ import annotations

import json
from dataclasses import asdict

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.serialization import serialize_message
from std_msgs.msg import String

from creps_ros.bag.qos import make_profile
from creps_ros.bag.writer import BagWriter
from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.problems import SafeRegionProblem
from creps_ros.core.search import CrepsSettings
from creps_ros.learning.bag_episodes import extract_episodes
from creps_ros.learning.learner import Learner
from creps_ros.learning.store import LearnerStore
from test.bag.helpers import T0, run_cli

SETTINGS = CrepsSettings(epsilon=0.5, min_expected=(0.8, 0.9), n_samples=20)


def new_learner(path, seed=0) -> Learner:
    return Learner(LearnerStore(path), SETTINGS,
                   LinearGaussianPolicy(np.zeros(6), 0.36 * np.eye(6)), seed)


def verdict_msg(cid: str, omega, status: str = "safe") -> DiagnosticStatus:
    d = {"candidate_id": cid, "status": status, "omega": list(omega), "reward": 0.7,
         "constraints": [1.0, 1.0], "failing_variant": None, "event": None,
         "margins": {"pitch": 0.2}, "seconds": 1.5}
    return DiagnosticStatus(level=DiagnosticStatus.OK if status == "safe" else
                            DiagnosticStatus.ERROR, name="safety_gate/verdict",
                            message=f"{status}: ok", hardware_id=cid,
                            values=[KeyValue(key=k, value=json.dumps(v)) for k, v in d.items()])


@pytest.fixture
def live_run(tmp_path):
    """A live learner records 8 real episodes; the bag holds what the nodes published:
    each episode (learner/episodes), gate verdicts (a rejected try first for some), and
    unrelated traffic."""
    live = new_learner(tmp_path / "live")
    problem = SafeRegionProblem()
    rng = np.random.default_rng(1)
    bag = BagWriter(tmp_path / "bag")
    h_ep = bag.add_topic("/learner/episodes", "std_msgs/msg/String", [make_profile(depth=50)])
    h_v = bag.add_topic("/safety_gate/verdicts", "diagnostic_msgs/msg/DiagnosticStatus",
                        [make_profile(depth=50)])
    h_x = bag.add_topic("/chatter", "std_msgs/msg/String", [make_profile()])
    t = T0
    for k in range(8):
        if k % 3 == 0:                    # an unsafe try, resampled
            cid_bad, om_bad = live.propose()
            bag.write(h_v, serialize_message(verdict_msg(cid_bad, om_bad, "unsafe")), t)
            t += 1000
        cid, omega = live.propose()
        bag.write(h_v, serialize_message(verdict_msg(cid, omega)), t)
        r, c = problem.evaluate(omega[None], None, rng)
        rec = live.record_episode(cid, omega, float(r[0]), [1.0, float(c[0, 1])],
                                  extra={"distance": 1.0 + k})
        bag.write(h_ep, serialize_message(String(data=json.dumps(rec.__dict__))), t + 500)
        bag.write(h_x, serialize_message(String(data="noise")), t + 600)
        t += 10_000_000
    bag.close()
    return live, tmp_path / "bag"


def test_extracted_episodes_update_a_learner_like_live(live_run, tmp_path):
    live, bag_dir = live_run
    res = extract_episodes(bag_dir)
    assert len(res.episodes) == 8 and res.verdicts == 11 and res.attached == 8
    assert not res.skipped
    for ep, rec in zip(res.episodes, live.episodes, strict=True):
        expected = asdict(rec)
        got = dict(ep)
        verdict = got.pop("verdict")
        expected.pop("verdict")
        assert got == expected
        assert verdict["candidate_id"] == rec.candidate_id and verdict["status"] == "safe"
        assert verdict["omega"] == pytest.approx(rec.omega) and verdict["level"] == 0

    state = tmp_path / "replayed_state"
    out = run_cli("creps_ros.cli.bag_tool", "episodes", bag_dir, "--out",
                  state / "episodes.jsonl", "--source", "real")
    assert out.returncode == 0, out.stderr
    assert "8 episodes, 11 gate verdicts, 8 verdicts attached" in out.stdout
    offline = new_learner(state)
    assert len(offline.pending_real_episodes()) == 8
    summary_off = offline.update()
    summary_live = live.update()
    assert summary_off["episode_ids"] == summary_live["episode_ids"] == list(range(8))
    for key in ("mean_reward", "expected_reward", "kl", "feasible", "status"):
        assert summary_off[key] == pytest.approx(summary_live[key]), key
    np.testing.assert_allclose(summary_off["new_mean"], summary_live["new_mean"])
    assert offline.next_episode_id == 8              # new episodes continue the numbering

    again = run_cli("creps_ros.cli.bag_tool", "episodes", bag_dir, "--out",
                    state / "episodes.jsonl")
    assert again.returncode == 1 and "already exists" in again.stderr


def test_filters_and_missing_topic(live_run, tmp_path):
    _, bag_dir = live_run
    assert [e["episode_id"] for e in extract_episodes(bag_dir, iteration=0).episodes] == \
        list(range(8))
    assert extract_episodes(bag_dir, source="sim").episodes == []
    res = run_cli("creps_ros.cli.bag_tool", "episodes", bag_dir, "--out", tmp_path / "x.jsonl",
                  "--topic", "/nope")
    assert res.returncode == 1 and "no topic /nope" in res.stderr
    assert "Traceback" not in res.stderr
