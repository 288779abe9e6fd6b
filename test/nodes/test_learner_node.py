"""The learner node's subscriptions survive any message and its services still answer
(in-process node; its callbacks are called directly, as its executor would)."""

from __future__ import annotations

import json
import math
import threading

import pytest
import rclpy
from nav_msgs.msg import Odometry
from rclpy.context import Context
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

from test.nodes.harness import next_domain_id

ACTIVE = {"candidate_id": "it0-c0", "omega": [0.5, 2.0, 0.3, 0.0, 0.0, -0.2]}


@pytest.fixture
def learner(tmp_path):
    from creps_ros.nodes.learner import LearnerNode

    ctx = Context()
    rclpy.init(context=ctx, domain_id=next_domain_id(), args=[
        "--ros-args", "-p", f"state_dir:={tmp_path / 'state'}", "-p", "duration:=0.1",
        "-p", "cmd_rate:=50.0"])
    node = LearnerNode(context=ctx)
    yield node
    node.destroy_node()
    rclpy.shutdown(context=ctx)


def odometry(x: float, qw: float = 1.0, qx: float = 0.0) -> Odometry:
    msg = Odometry()
    msg.pose.pose.position.x = x
    msg.pose.pose.orientation.w = qw
    msg.pose.pose.orientation.x = qx
    return msg


def run_episode(node) -> Trigger.Response:
    return node.run_episode(Trigger.Request(), Trigger.Response())


class Episode:
    """run_episode on a thread with the node's clock stopped: the episode records until
    :meth:`finish` moves the clock past its end (no timing in the test)."""

    def __init__(self, node) -> None:
        self.node, self.t, self.result = node, 0.0, {}
        node._now = lambda: self.t
        self.thread = threading.Thread(target=lambda: self.result.update(
            resp=run_episode(node)))
        self.thread.start()
        while not node._recording and self.thread.is_alive():
            self.thread.join(0.001)
        assert node._recording

    def finish(self) -> Trigger.Response:
        self.t = 1e6
        self.thread.join()
        return self.result["resp"]


@pytest.mark.parametrize("text", [
    "5", json.dumps({"candidate_id": "x"}), json.dumps({"candidate_id": "x", "omega": "abc"}),
    '{"candidate_id": "x", "omega": ' + "[" * 100_000 + "]" * 100_000 + "}",
])
def test_an_unexpected_active_policy_is_ignored_and_the_services_answer(learner, text):
    """Was: the message was stored as it came and run_episode raised on it (TypeError,
    KeyError, ValueError): the node exited and the service call was never answered."""
    learner._on_active(String(data=text))                  # never raises
    learner._on_odom(odometry(0.0))
    resp = run_episode(learner)
    assert not resp.success and resp.message == "no active certified policy"
    learner._on_active(String(data=json.dumps(ACTIVE)))
    learner._on_active(String(data=text))                  # the previous one stays
    resp = run_episode(learner)
    assert resp.success, resp.message
    assert learner.learner.episodes[-1].candidate_id == "it0-c0"


def test_non_finite_odometry_during_an_episode_is_dropped(learner):
    """Was: a NaN pose became the episode's end point, record_episode raised ValueError and
    the node exited. Now every bad sample is dropped and the last good pose counts."""
    learner._on_active(String(data=json.dumps(ACTIVE)))
    learner._on_odom(odometry(0.0))
    episode = Episode(learner)
    learner._on_odom(odometry(0.06))
    for msg in [odometry(math.nan), odometry(math.inf), odometry(0.1, qw=1e200),
                odometry(0.1, qw=0.0), odometry(0.1, qx=math.nan)]:
        learner._on_odom(msg)
    resp = episode.finish()
    assert resp.success, resp.message
    ep = learner.learner.episodes[-1]
    assert ep.extra["distance"] == pytest.approx(0.06)
    assert math.isfinite(ep.reward) and ep.constraints == [1.0, 1.0]


def test_unreadable_unsafe_events_and_states_never_stop_an_episode(learner):
    """Was: json.loads raised ValueError on a 5000-digit integer inside the subscription
    callback and the node exited. An unreadable event still counts as unsafe."""
    learner._on_active(String(data=json.dumps(ACTIVE)))
    learner._on_odom(odometry(0.0))
    episode = Episode(learner)
    learner._on_event(String(data='{"cause": "tip_over", "value": ' + "1" * 5000 + "}"))
    for _ in range(20):
        learner._on_event(String(data="[" * 100_000))
    learner._on_state(Float64MultiArray(data=[0.0, 0.0, 0.0, 0.0, 1.0, math.nan]))
    learner._on_state(Float64MultiArray(data=[0.0]))
    learner._on_state(Float64MultiArray(data=[0.0, 0.0, 0.0, 0.0, 1.0, 1.0]))
    resp = episode.finish()
    assert resp.success, resp.message
    ep = learner.learner.episodes[-1]
    assert ep.constraints == [0.0, 0.0]            # unsafe; saturated in the one good state
    assert ep.extra["n_events"] == 21 and len(ep.extra["events"]) == 10
    assert {e["cause"] for e in ep.extra["events"]} == {"unreadable"}


def test_long_services_run_one_at_a_time(learner):
    from creps_ros.nodes.learner import BUSY

    learner._active = None
    with learner._lock:  # as if another long service were running
        for service in (learner.request_policy, learner.run_episode, learner.update):
            resp = service(Trigger.Request(), Trigger.Response())
            assert not resp.success and resp.message == BUSY
        assert learner.learn_in_sim(Trigger.Request(), Trigger.Response()).message == BUSY
    # free again: each service answers for itself (here: nothing to run on)
    assert run_episode(learner).message == "no active certified policy"
    assert not learner._lock.locked()
