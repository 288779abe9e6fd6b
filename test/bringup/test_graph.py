"""The whole graph as real processes: request_policy -> gate -> activation -> episodes on
sim_rover (run_episode goals) -> update; a learner killed mid-run resumes with no episode
lost."""

from __future__ import annotations

import json
import signal

import numpy as np
import pytest
from action_msgs.msg import GoalStatus

from creps_ros.bringup.client import GraphClient
from creps_ros.bringup.graph import graph
from creps_ros.bringup.runner import GraphProcesses, prepare_key
from creps_ros.common.stamps import seconds_of
from test.nodes.harness import REPO, next_domain_id, node_env

pytestmark = pytest.mark.slow


def start(tmp_path, domain, only=None):
    extra = {
        "sim_rover": {"real_time_factor": 3.0},
        "learner": {"state_dir": str(tmp_path / "state"), "duration": 6.0,
                    "verdict_timeout": 240.0},
        "safety_gate": {"workers": 2},
    }
    specs = [s for s in graph("demo") if only is None or s.name in only]
    return GraphProcesses(specs, REPO / "config", prepare_key(None, tmp_path), extra,
                          env=node_env(domain), log_dir=tmp_path / "logs", echo=False)


def logs(tmp_path) -> str:
    return "\n".join(f"--- {p.name}\n{p.read_text()[-3000:]}"
                     for p in sorted((tmp_path / "logs").glob("*.log")))


def test_gated_episodes_update_and_resume(tmp_path):
    domain = next_domain_id()
    procs = start(tmp_path, domain)
    client = GraphClient(domain)
    try:
        missing = client.wait_for_services(
            ["/learner/request_policy", "/learner/run_episode", "/learner/update",
             "/sim_rover/reset"], timeout=90)
        assert not missing, f"{missing}\n{logs(tmp_path)}"
        client.spin(3.0)  # let discovery of every topic settle
        initial_policy = client.policies[-1] if client.policies else None

        resp = client.call("/learner/request_policy", timeout=600)
        assert resp.success, f"{resp.message}\n{logs(tmp_path)}"
        assert client.verdicts, "the gate published no verdict"
        safe = [v for v in client.verdicts if v.safe]
        assert safe and safe[-1].candidate_id in resp.message
        assert safe[-1].status == safe[-1].STATUS_SAFE and len(safe[-1].mac) == 64
        # the typed answer names the candidate it activated, with the gate's verdict
        assert resp.candidate_id == safe[-1].candidate_id == resp.verdict.candidate_id
        assert resp.verdict.safe and resp.attempts >= 1 and len(resp.omega) == 6
        client.spin(5.0, until=lambda: bool(client.active))
        assert client.active and client.active[-1].candidate_id == safe[-1].candidate_id

        rewards = []
        for k in range(2):
            if k:  # one episode per candidate: the second needs a new one
                again = client.run("/learner/run_episode", timeout=60)
                assert not again.success and "already has an episode" in again.message
                assert not again.aborted                  # refused: nothing recorded
                resp = client.call("/learner/request_policy", timeout=600)
                assert resp.success, f"{resp.message}\n{logs(tmp_path)}"
            goal = client.send_goal("/learner/run_episode")
            ep = goal.result(timeout=300)
            assert ep.success, f"{ep.message}\n{logs(tmp_path)}"
            assert goal.status == GoalStatus.STATUS_SUCCEEDED and not ep.aborted
            # feedback every 0.1 s of sim time while the rover drove
            assert len(goal.feedback) > 10
            assert seconds_of(goal.feedback[-1].elapsed) <= 6.0
            assert goal.feedback[-1].distance > 0.0
            rewards.append(ep.reward)
        assert all(np.isfinite(rewards)) and max(rewards) > 0.0
        lines = (tmp_path / "state" / "episodes.jsonl").read_text().splitlines()
        assert len(lines) == 2 and json.loads(lines[0])["source"] == "real"

        # the learner is killed mid-run and restarted: no episode lost, it resumes
        learner = procs.procs["learner"]
        learner.send_signal(signal.SIGKILL)
        learner.wait(10)
        n_policies = len(client.policies)
        procs2 = start(tmp_path, domain, only={"learner"})
        try:
            # the restarted learner re-publishes its (latched) policy once discovery is
            # done; the dead one still looks alive to DDS until its lease runs out
            assert client.spin(90.0, until=lambda: len(client.policies) > n_policies)
            assert client.policies[-1] == client.policies[n_policies - 1]  # resumed as is
            client.spin(2.0)
            up = client.call("/learner/update", timeout=120)
            assert up.success, f"{up.message}\n{logs(tmp_path)}"
            assert "update on 2 real episodes" in up.message
            assert up.n_episodes == 2 and len(up.expected_constraints) == 2
            assert np.isfinite([up.expected_reward, up.kl, up.policy_kl]).all()
            client.spin(3.0, until=lambda: client.policies and client.policies[-1]
                        != initial_policy)
            assert client.policies[-1] != initial_policy
            updates = (tmp_path / "state" / "updates.jsonl").read_text().splitlines()
            assert len(updates) == 1 and json.loads(updates[0])["n_episodes"] == 2
            assert "resumed state" in (tmp_path / "logs" / "learner.log").read_text()
        finally:
            procs2.stop()
    finally:
        client.close()
        codes = procs.stop()
    assert all(c in (0, -2, -9) for c in codes.values()), codes
