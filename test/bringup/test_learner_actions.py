"""The learner's actions, a real learner process and a client in the test (GraphClient):
a run_episode goal gives feedback and a result, a second one for the same candidate is
refused, so is one whose duration differs from the episodes since the last update, a
cancelled one stops the rover and is recorded as aborted, and learn_in_sim
gives feedback per iteration and keeps the finished iteration when cancelled.

The test acts as the gate and the controller with the graph's key (the gate's evaluate
action with genuine verdicts and certificates, active_policy reports) and as the rover
(odometry)."""

from __future__ import annotations

import json

import pytest
from action_msgs.msg import GoalStatus
from creps_ros_interfaces.action import LearnInSim, RunEpisode
from creps_ros_interfaces.msg import ActivePolicy, ControllerState, LearnerProgress
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from creps_ros.bringup.client import GraphClient
from creps_ros.common.stamps import seconds_of
from creps_ros.nodes.fields import constraint_vector
from creps_ros.nodes.topic_messages import active_policy, read_upper_policy
from creps_ros.safety.certificate import generate_key_file, load_key
from test.nodes.fake_gate import FakeGateServer
from test.nodes.harness import NodeProcess, next_domain_id

BUSY = "busy with another long request"
ROVER_SPEED = 0.25   # the fake rover's speed over ground [m/s]


class GateAndRover:
    """On the client's node: certifies and activates every candidate the learner sends,
    publishes odometry moving forward and a controller state, and keeps cmd_vel."""

    def __init__(self, client: GraphClient, key: bytes) -> None:
        node, self.key, self.client = client.node, key, client
        self.t0 = client.node.get_clock().now().nanoseconds * 1e-9
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             reliability=ReliabilityPolicy.RELIABLE)
        self.active_pub = node.create_publisher(ActivePolicy,
                                                "flipper_controller/active_policy", latched)
        self.gate = FakeGateServer(node, key, on_answer=self.activate)
        self.odom_pub = node.create_publisher(Odometry, "odom", qos_profile_sensor_data)
        self.state_pub = node.create_publisher(ControllerState, "flipper_controller/state",
                                               10)
        self.twists: list[float] = []
        self.cmd_sub = node.create_subscription(
            Twist, "cmd_vel", lambda m: self.twists.append(m.linear.x), 50)
        self.odom = Odometry()
        self.odom.pose.pose.orientation.w = 1.0
        #: the mode of the controller states it publishes
        self.mode = ControllerState.MODE_POLICY
        node.create_timer(0.02, self.drive)

    def activate(self, cid: str, omega: list[float], verdict) -> None:
        """The controller's report of the certified candidate."""
        self.active_pub.publish(active_policy(cid, omega, "test", self.gate.now()))

    def drive(self) -> None:
        # 0.25 m/s in ROS time (the learner's clock here), however the timer is scheduled;
        # stamped, so that the learner measures the speed between the poses' own times and
        # not between their (jittering) arrivals
        now = self.client.node.get_clock().now()
        self.odom.header.stamp = now.to_msg()
        self.odom.pose.pose.position.x = ROVER_SPEED * (now.nanoseconds * 1e-9 - self.t0)
        self.odom_pub.publish(self.odom)
        self.state_pub.publish(ControllerState(pitch=0.05, mode=self.mode))

    def matched(self) -> bool:
        return (self.active_pub.get_subscription_count() > 0
                and self.odom_pub.get_subscription_count() > 0
                and self.cmd_sub.get_publisher_count() > 0)


def test_episode_goals_feedback_refusal_and_cancel(tmp_path):
    domain = next_domain_id()
    key_file = generate_key_file(tmp_path / "gate.key")
    state = tmp_path / "state"
    learner = NodeProcess("creps_ros.nodes.learner", domain, tmp_path, [
        "-p", f"key_file:={key_file}", "-p", f"state_dir:={state}", "-p", "duration:=60.0",
        "-p", "max_tries:=1", "-p", "verdict_timeout:=30.0",
        "-p", "activation_timeout:=30.0",
        # the test's own timer stamps the poses with the wall clock: on a loaded machine it
        # can stall for more than a second, which is no clock jump
        "-p", "max_tick_gap:=0.0"])
    client = GraphClient(domain, "operator")
    world = GateAndRover(client, load_key(key_file))
    try:
        missing = client.wait_for_services(["/learner/request_policy", "/learner/run_episode",
                                            "/learner/abort_episode"], timeout=60)
        assert not missing, f"{missing}\n{learner.log()}"
        assert client.spin(60.0, until=world.matched), learner.log()
        client.spin(1.0)
        # a long episode, cancelled while the rover drives (aborted: it counts for nothing)
        resp = client.call("/learner/request_policy", timeout=120)
        assert resp.success, f"{resp.message}\n{learner.log()}"
        long_goal = client.send_goal("/learner/run_episode")
        assert long_goal.accepted
        assert client.spin(30.0, until=lambda: len(long_goal.feedback) >= 5), learner.log()
        assert 0.3 in world.twists[-5:]                            # driving
        # the other services answer meanwhile (busy: one long request at a time)
        busy = client.call("/learner/request_policy", timeout=10)
        assert not busy.success and busy.message == BUSY
        assert long_goal.cancel(timeout=10), learner.log()
        cancelled = long_goal.result(timeout=30)
        assert long_goal.status == GoalStatus.STATUS_CANCELED, cancelled.message
        assert not cancelled.success and cancelled.aborted
        assert cancelled.abort_reason == "operator: the run_episode goal was cancelled"
        assert seconds_of(long_goal.feedback[-1].elapsed) < 30.0
        assert client.spin(10.0, until=lambda: world.twists[-1:] == [0.0])  # stopped
        n_twists = len(world.twists)
        client.spin(1.0)
        assert world.twists[n_twists:] == []                       # and stays so

        resp = client.call("/learner/request_policy", timeout=120)
        assert resp.success, f"{resp.message}\n{learner.log()}"

        # a short episode (the goal's duration, not the parameter's 60 s): feedback, result
        goal = client.send_goal("/learner/run_episode", RunEpisode.Goal(duration=1.5))
        ep = goal.result(timeout=60)
        assert ep.success and goal.status == GoalStatus.STATUS_SUCCEEDED, ep.message
        assert not ep.aborted and ep.safe and ep.within_limits == 1.0 and ep.reward > 0.0
        assert len(goal.feedback) >= 5, goal.feedback
        times = [seconds_of(f.elapsed) for f in goal.feedback]
        assert times == sorted(times) and times[-1] <= 1.5
        assert goal.feedback[-1].distance > 0.0 and goal.feedback[-1].pitch == 0.05
        assert client.spin(10.0, until=lambda: world.twists[-1:] == [0.0])  # stopped
        assert client.spin(10.0, until=lambda: any(
            e.episode_id == ep.episode_id for e in client.episodes))
        rec = next(e for e in client.episodes if e.episode_id == ep.episode_id)
        assert rec.candidate_id == resp.candidate_id and list(rec.omega) == list(resp.omega)
        assert rec.source == rec.SOURCE_REAL and not rec.aborted and rec.abort_reason == ""
        assert rec.reward == ep.reward and rec.distance > 0.0 and rec.n_events == 0
        assert 0.0 <= rec.safe_pose_fraction <= 1.0
        assert constraint_vector(rec.constraints) == [1.0, 1.0]

        # one episode per candidate: a second goal is refused before the rover moves
        n_twists = len(world.twists)
        again = client.send_goal("/learner/run_episode", RunEpisode.Goal(duration=1.5))
        refused = again.result(timeout=30)
        assert not refused.success and "already has an episode" in refused.message
        assert again.status == GoalStatus.STATUS_ABORTED and not refused.aborted
        assert again.feedback == [] and world.twists[n_twists:] == []

        # the episodes of one update share speed and duration: a 60 s one is refused now
        mixed = client.send_goal("/learner/run_episode")
        refused = mixed.result(timeout=30)
        assert not refused.success and "ran at 0.3 m/s for 1.5 s" in refused.message
        assert mixed.status == GoalStatus.STATUS_ABORTED and world.twists[n_twists:] == []

        lines = [json.loads(x) for x in (state / "episodes.jsonl").read_text().splitlines()]
        assert [e["aborted"] for e in lines] == [cancelled.abort_reason, None]
        assert lines[0]["episode_id"] == cancelled.episode_id
        idle = client.call("/learner/abort_episode", timeout=10)
        assert not idle.success and "no episode" in idle.message
        assert learner.alive(), learner.log()
    finally:
        client.close()
        learner.stop()


def test_an_episode_past_the_clear_line_ends_early_with_the_rest_counted(tmp_path):
    """With clear_distance set, an episode driving steadily past it stops early: the rover
    is stopped and the rest of the duration counts at the measured speed (the simulator's
    clear stop); the record says how much was added."""
    domain = next_domain_id()
    key_file = generate_key_file(tmp_path / "gate.key")
    state = tmp_path / "state"
    learner = NodeProcess("creps_ros.nodes.learner", domain, tmp_path, [
        "-p", f"key_file:={key_file}", "-p", f"state_dir:={state}", "-p", "duration:=60.0",
        "-p", f"speed:={ROVER_SPEED}", "-p", "clear_distance:=0.5", "-p", "max_tries:=1",
        "-p", "verdict_timeout:=30.0", "-p", "activation_timeout:=30.0",
        "-p", "max_tick_gap:=0.0"])   # wall-clock stamps from the test's timer (see above)
    client = GraphClient(domain, "operator")
    world = GateAndRover(client, load_key(key_file))
    try:
        missing = client.wait_for_services(["/learner/request_policy",
                                            "/learner/run_episode"], timeout=60)
        assert not missing, f"{missing}\n{learner.log()}"
        assert client.spin(60.0, until=world.matched), learner.log()
        client.spin(1.0)
        resp = client.call("/learner/request_policy", timeout=120)
        assert resp.success, f"{resp.message}\n{learner.log()}"
        goal = client.send_goal("/learner/run_episode")
        ep = goal.result(timeout=120)
        assert ep.success and not ep.aborted, f"{ep.message}\n{learner.log()}"
        # ended soon after 0.5 m at 0.25 m/s and a settle time, not after 60 s
        assert seconds_of(goal.feedback[-1].elapsed) < 20.0, goal.feedback[-1]
        assert "for the time left after crossing" in ep.message
        assert 0.9 < ep.reward < 1.1, ep.message   # ~ the whole 60 s at the rover's speed
        assert client.spin(10.0, until=lambda: world.twists[-1:] == [0.0])  # stopped
        rec = json.loads((state / "episodes.jsonl").read_text().splitlines()[-1])
        assert rec["extra"]["extrapolated"] > 0.5 * ROVER_SPEED * 60.0
    finally:
        client.close()
        learner.stop()


def test_a_shield_latch_stops_the_episode_and_records_it_as_shielded(tmp_path):
    """A controller state in MODE_SHIELD stops the running episode at once: the rover is
    stopped, the goal ends aborted with a "shielded: " reason, and the record is aborted
    (never in an update) with the outcome shielded, not unsafe."""
    domain = next_domain_id()
    key_file = generate_key_file(tmp_path / "gate.key")
    state = tmp_path / "state"
    learner = NodeProcess("creps_ros.nodes.learner", domain, tmp_path, [
        "-p", f"key_file:={key_file}", "-p", f"state_dir:={state}", "-p", "duration:=60.0",
        "-p", "max_tries:=1", "-p", "verdict_timeout:=30.0",
        "-p", "activation_timeout:=30.0",
        # the test's own timer stamps the poses with the wall clock: on a loaded machine it
        # can stall for more than a second, which is no clock jump
        "-p", "max_tick_gap:=0.0"])
    client = GraphClient(domain, "operator")
    world = GateAndRover(client, load_key(key_file))
    try:
        missing = client.wait_for_services(["/learner/request_policy",
                                            "/learner/run_episode"], timeout=60)
        assert not missing, f"{missing}\n{learner.log()}"
        assert client.spin(60.0, until=world.matched), learner.log()
        client.spin(1.0)
        resp = client.call("/learner/request_policy", timeout=120)
        assert resp.success, f"{resp.message}\n{learner.log()}"
        goal = client.send_goal("/learner/run_episode")
        assert client.spin(30.0, until=lambda: len(goal.feedback) >= 3), learner.log()
        world.mode = ControllerState.MODE_SHIELD             # the shield latched
        ep = goal.result(timeout=60)
        assert not ep.success and ep.aborted, ep.message
        assert ep.abort_reason.startswith("shielded: the controller's tilt shield latched")
        assert seconds_of(goal.feedback[-1].elapsed) < 30.0      # not the whole 60 s
        assert client.spin(10.0, until=lambda: world.twists[-1:] == [0.0])  # stopped
        rec = json.loads((state / "episodes.jsonl").read_text().splitlines()[-1])
        assert rec["aborted"].startswith("shielded: ")
        assert rec["extra"]["outcome"] == "shielded" and rec["extra"]["n_events"] == 0
    finally:
        client.close()
        learner.stop()


@pytest.mark.slow
def test_learn_in_sim_gives_feedback_per_iteration_and_a_cancel_keeps_one(tmp_path):
    domain = next_domain_id()
    key_file = generate_key_file(tmp_path / "gate.key")
    state = tmp_path / "state"
    learner = NodeProcess("creps_ros.nodes.learner", domain, tmp_path, [
        "-p", f"key_file:={key_file}", "-p", f"state_dir:={state}", "-p", "sim_workers:=1"])
    client = GraphClient(domain, "operator")
    try:
        missing = client.wait_for_services(["/learner/learn_in_sim"], timeout=60)
        assert not missing, f"{missing}\n{learner.log()}"
        first: list = []

        def finished(fb: LearnInSim.Feedback) -> bool:
            return fb.rollouts_done == 0 and fb.has_batch

        goal = client.send_goal("/learner/learn_in_sim",
                                LearnInSim.Goal(iterations=3, samples=3),
                                on_feedback=lambda fb: first.append(fb) if finished(fb)
                                else None)
        assert goal.accepted
        assert client.spin(600.0, until=lambda: bool(first) or goal.done()), learner.log()
        assert first, f"no iteration finished:\n{learner.log()}"
        assert goal.cancel(timeout=10), learner.log()
        result = goal.result(timeout=600)
        assert goal.status == GoalStatus.STATUS_CANCELED, result.message
        assert result.iterations_done == 1 and not result.success, result.message
        assert "cancelled" in result.message
        # the feedback before: rollouts of iteration 0, then the finished batch's figures
        waves = [f for f in goal.feedback if f.rollouts_done > 0]
        assert waves and waves[0].iteration == 0 and not waves[0].has_batch
        assert waves[0].batch_mean_reward == 0.0         # no NaN before the first batch
        assert all(f.rollouts_total == waves[0].rollouts_total for f in waves)
        fb = first[0]
        assert fb.iteration == 1 and 0.0 <= fb.batch_mean_safety <= 1.0
        assert result.mean_reward == fb.batch_mean_reward
        assert [c.name for c in result.mean_constraints] == ["safety", "within_limits"]
        assert result.mean_constraints[0].value == fb.batch_mean_safety
        updates = [json.loads(x) for x in (state / "updates.jsonl").read_text().splitlines()]
        assert [u["kind"] for u in updates] == ["sim"]             # one iteration kept
        assert list(result.policy_mean) == pytest.approx(
            json.loads((state / "state.json").read_text())["policy"]["mean"])
        # ~/progress: the waves of iteration 0, the finished iteration, the phase's end
        assert client.spin(10.0, until=lambda: any(p.finished for p in client.progress))
        sim = [p for p in client.progress if p.phase == LearnerProgress.PHASE_SIM]
        assert any(p.iteration == 0 and 0 < p.done <= p.total for p in sim)
        kept = [p for p in sim if p.finished_iteration]
        assert len(kept) == 1 and kept[0].mean_reward == result.mean_reward
        assert list(kept[0].mean_constraints) == list(result.mean_constraints)
        assert sim[-1].finished and sim[-1].failed == ""
        # ~/policy: the policy after the kept iteration, the whole of it in its document
        assert client.spin(10.0, until=lambda: bool(client.policies)
                           and client.policies[-1].iteration >= 1)
        assert list(client.policies[-1].mean) == pytest.approx(list(result.policy_mean))
        saved = json.loads((state / "state.json").read_text())["policy"]
        assert json.loads(client.policies[-1].document) == saved
        assert read_upper_policy(client.policies[-1]).mean() == pytest.approx(saved["mean"])
        assert learner.alive(), learner.log()
    finally:
        client.close()
        learner.stop()
