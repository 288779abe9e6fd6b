"""The creps_ros_interfaces types travel between two processes over rclpy and Fast DDS:
a topic each way, the RequestPolicy and Update services, the RunEpisode action with
feedback, a result and a cancel."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time

import pytest
import yaml
from action_msgs.msg import GoalStatus
from creps_ros_interfaces.action import RunEpisode
from creps_ros_interfaces.msg import (
    ControllerState,
    EpisodeRecord,
    GateVerdict,
    Margin,
)
from creps_ros_interfaces.srv import RequestPolicy, Update
from rclpy.action import ActionClient

from creps_ros.common.stamps import seconds_of
from test.interfaces.peer import constraints
from test.nodes.harness import REPO, RosDriver, next_domain_id, node_env

pytestmark = pytest.mark.slow

OMEGA = [0.5, 2.0, 0.3, -0.1, 0.0, -0.2]


class Peer:
    """``python -m test.interfaces.peer ROLE`` on ``domain``; its stdout read in a thread."""

    def __init__(self, role: str, domain: int) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "test.interfaces.peer", role], cwd=REPO,
            env=node_env(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def output(self) -> str:
        return "\n".join(self.lines)

    def wait_ready(self, timeout: float = 30.0) -> None:
        end = time.monotonic() + timeout
        while "ready" not in self.lines:
            assert self.proc.poll() is None, f"peer exited:\n{self.output()}"
            assert time.monotonic() < end, f"peer not ready:\n{self.output()}"
            time.sleep(0.05)

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(5)
        return self.proc.returncode


@pytest.fixture
def graph():
    """(driver, start_peer): the test's own node and peers, on a domain of their own."""
    domain = next_domain_id()
    driver = RosDriver(domain)
    peers: list[Peer] = []

    def start(role: str) -> Peer:
        peer = Peer(role, domain)
        peers.append(peer)
        peer.wait_ready()
        return peer

    yield driver, start
    for peer in peers:
        peer.stop()
    driver.close()


def test_messages_from_another_process_arrive_whole(graph):
    driver, start = graph
    states: list[ControllerState] = []
    episodes: list[EpisodeRecord] = []
    driver.node.create_subscription(ControllerState, "state", states.append, 10)
    driver.node.create_subscription(EpisodeRecord, "episodes", episodes.append, 10)
    peer = start("talk")
    assert driver.pump(20.0, until=lambda: bool(states) and bool(episodes)), peer.output()
    s = states[-1]
    assert s.mode == ControllerState.MODE_POLICY and s.saturated
    assert s.header.frame_id == "base_link"
    assert (s.pitch, s.height_ahead, s.front, s.rear) == (0.12, 0.05, 0.7, -0.3)
    e = episodes[-1]
    assert e.episode_id == 7 and e.source == EpisodeRecord.SOURCE_REAL
    assert list(e.omega) == OMEGA and e.constraints == constraints(1.0, 0.95)
    assert e.wall_time.sec == 1_800_000_000
    assert [(ev.cause, ev.header.stamp.sec, ev.header.stamp.nanosec, ev.header.frame_id,
             ev.episode_time.sec, ev.episode_time.nanosec, ev.value) for ev in e.events] == [
        ("hard_hit", 12, 500_000_000, "base_link", 3, 250_000_000, 41.0)]


def test_a_message_to_another_process_arrives_whole(graph):
    driver, start = graph
    pub = driver.node.create_publisher(GateVerdict, "verdicts", 10)
    peer = start("listen")
    verdict = GateVerdict(
        candidate_id="it1-c2-f00d", status=GateVerdict.STATUS_UNSAFE, safe=False,
        reason="tip_over in variant heavy", omega=OMEGA, reward=0.4,
        constraints=constraints(0.0, 1.0), failing_variant="heavy", event="tip_over",
        margins=[Margin(name="tilt", value=1.3)], seconds=1.7)

    def received() -> bool:
        return any(line.startswith("{") for line in peer.lines)

    assert driver.pump(20.0, every=lambda: pub.publish(verdict), period=0.1,
                       until=received), peer.output()
    got = json.loads(next(line for line in peer.lines if line.startswith("{")))
    assert got == {"candidate_id": "it1-c2-f00d", "status": "unsafe", "safe": False,
                   "omega": OMEGA, "reward": 0.4,
                   "constraints": {"safety": 0.0, "within_limits": 1.0},
                   "failing_variant": "heavy", "margins": {"tilt": 1.3}, "seconds": 1.7}
    assert peer.proc.wait(10) == 0


def call(driver: RosDriver, client, request, timeout: float = 20.0):
    assert client.wait_for_service(timeout_sec=timeout), f"{client.srv_name} not found"
    future = client.call_async(request)
    assert driver.pump(timeout, until=future.done), f"{client.srv_name} did not answer"
    return future.result()


def test_services_answer_with_typed_responses(graph):
    driver, start = graph
    start("serve")
    resp = call(driver, driver.node.create_client(RequestPolicy, "/peer/request_policy"),
                RequestPolicy.Request())
    assert resp.success and resp.candidate_id == "it0-c1-peer" and resp.attempts == 2
    assert list(resp.omega) == OMEGA
    v = resp.verdict
    assert v.status == GateVerdict.STATUS_SAFE and v.safe and v.candidate_id == "it0-c1-peer"
    assert {m.name: m.value for m in v.margins} == {"tilt": 0.4, "hit": 0.2}
    up = call(driver, driver.node.create_client(Update, "/peer/update"), Update.Request())
    assert up.success and up.feasible and up.status == "optimal"
    assert (up.expected_reward, up.kl, up.policy_kl) == (0.7, 0.5, 0.3)
    assert up.expected_constraints == constraints(0.95, 1.0) and list(up.new_mean) == OMEGA


def send_goal(driver: RosDriver, client: ActionClient, goal, feedback: list):
    assert client.wait_for_server(timeout_sec=20.0), "action server not found"
    future = client.send_goal_async(goal, feedback_callback=lambda f: feedback.append(
        f.feedback))
    assert driver.pump(20.0, until=future.done), "goal not answered"
    return future.result()


def test_an_action_gives_feedback_a_result_and_can_be_cancelled(graph):
    driver, start = graph
    start("serve")
    client = ActionClient(driver.node, RunEpisode, "/peer/run_episode")

    feedback: list = []
    handle = send_goal(driver, client, RunEpisode.Goal(duration=0.6, speed=0.3), feedback)
    assert handle.accepted
    result = handle.get_result_async()
    assert driver.pump(20.0, until=result.done)
    assert result.result().status == GoalStatus.STATUS_SUCCEEDED
    r = result.result().result
    assert r.success and r.safe and not r.aborted and (r.reward, r.episode_id) == (0.9, 4)
    assert len(feedback) >= 3
    elapsed = [seconds_of(f.elapsed) for f in feedback]
    assert all(math.isclose(f.distance, 0.3 * t, abs_tol=1e-9)
               for f, t in zip(feedback, elapsed, strict=True))
    assert elapsed == sorted(elapsed)

    feedback.clear()
    handle = send_goal(driver, client, RunEpisode.Goal(duration=30.0, speed=0.3), feedback)
    assert driver.pump(20.0, until=lambda: len(feedback) >= 2)
    cancel = handle.cancel_goal_async()
    assert driver.pump(20.0, until=cancel.done)
    assert len(cancel.result().goals_canceling) == 1
    result = handle.get_result_async()
    assert driver.pump(20.0, until=result.done)
    assert result.result().status == GoalStatus.STATUS_CANCELED
    r = result.result().result
    assert r.aborted and r.abort_reason == "cancelled" and not r.success
    assert seconds_of(feedback[-1].elapsed) < 30.0

    rejected = send_goal(driver, client, RunEpisode.Goal(duration=0.0), [])
    assert not rejected.accepted
    client.destroy()


def test_an_action_is_recorded_with_its_feedback_and_status(graph, tmp_path):
    """bag_record --all-actions records an action's hidden feedback and status topics, and
    an independent reader decodes them from the definitions in the bag; --all alone does
    not record them (they are hidden topics)."""
    from rosbags.highlevel import AnyReader

    from test.bag.helpers import start as start_process

    driver, start = graph
    start("serve")
    feedback_topic = "/peer/run_episode/_action/feedback"
    recorders = {}
    for name, flags in (("actions", ["--all", "--all-actions"]), ("plain", ["--all"])):
        recorders[name] = start_process(
            "creps_ros.nodes.bag_record",
            ["-o", tmp_path / name, *flags, "--exclude", "^/(parameter_events|rosout)$"],
            driver.domain_id, tmp_path / f"{name}.log")
    status_topic = "/peer/run_episode/_action/status"
    log = tmp_path / "actions.log"
    assert driver.pump(30.0, until=lambda: all(f"recording {topic}" in log.read_text()
                                               for topic in (feedback_topic, status_topic))
                       ), log.read_text()
    driver.pump(1.0)   # the recorder subscribed; its subscriptions match the server's now
    client = ActionClient(driver.node, RunEpisode, "/peer/run_episode")
    feedback: list = []
    handle = send_goal(driver, client, RunEpisode.Goal(duration=1.0, speed=0.2), feedback)
    result = handle.get_result_async()
    assert driver.pump(20.0, until=result.done)
    client.destroy()

    def recorded(topic: str) -> int:   # from the metadata.yaml the recorder refreshes
        try:
            meta = yaml.safe_load((tmp_path / "actions" / "metadata.yaml").read_text()) or {}
        except (FileNotFoundError, yaml.YAMLError):
            return 0
        return sum(t["message_count"] for t in meta.get("rosbag2_bagfile_information", {})
                   .get("topics_with_message_count", []) if t["topic_metadata"]["name"] == topic)

    # accepted, executing, succeeded: three status messages (metadata.yaml every 5 s)
    driver.pump(30.0, until=lambda: recorded(feedback_topic) >= len(feedback)
                and recorded(status_topic) >= 3)
    for name, proc in recorders.items():
        proc.send_signal(2)
        assert proc.wait(30) == 0, (tmp_path / f"{name}.log").read_text()

    with AnyReader([tmp_path / "actions"]) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert conns[feedback_topic].msgtype == \
            "creps_ros_interfaces/action/RunEpisode_FeedbackMessage"
        got = [reader.deserialize(raw, c.msgtype) for c, _, raw in
               reader.messages(connections=[conns[feedback_topic]])]
        statuses = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(
            connections=[conns[status_topic]])]
    # what the recorder got is what the client got: all of it, or (had a subscription
    # matched late under load) all but the first few
    times = [(f.elapsed.sec, f.elapsed.nanosec) for f in feedback]
    assert got and len(got) >= len(feedback) // 2, (len(got), len(feedback))
    assert [(m.feedback.elapsed.sec, m.feedback.elapsed.nanosec) for m in got] == \
        times[len(times) - len(got):]
    assert [m.feedback.distance for m in got] == [f.distance for f in feedback][
        len(times) - len(got):]
    assert all(bytes(m.goal_id.uuid) == bytes(handle.goal_id.uuid) for m in got)
    assert any(s.status == GoalStatus.STATUS_SUCCEEDED for m in statuses for s in m.status_list)
    with AnyReader([tmp_path / "plain"]) as reader:
        assert not [c.topic for c in reader.connections if "/_action/" in c.topic]
