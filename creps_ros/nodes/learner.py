"""learner: holds the upper-level policy and the episode dataset; runs CREPS.

Services ``~/request_policy``, ``~/update`` and ``~/abort_episode``; actions
``~/run_episode`` and ``~/learn_in_sim``; publishes ``~/policy``, ``~/episodes`` and
``~/progress``; everything is persisted in ``state_dir`` before a service or goal answers.
This module is wiring; the logic is ROS-free in :mod:`creps_ros.learning` (the request
loop, one real episode, the simulation phase, the state), the parameters in
:mod:`~creps_ros.nodes.learner_params`. What each service and action does and refuses:
docs/nodes.md, section "learner".
"""

from __future__ import annotations

import time
from pathlib import Path

import rclpy
from creps_ros_interfaces.action import LearnInSim, RunEpisode
from creps_ros_interfaces.msg import ActivePolicy as ActivePolicyMsg
from creps_ros_interfaces.msg import ControllerState, LearnerProgress, UpperPolicy
from creps_ros_interfaces.msg import EpisodeRecord as EpisodeRecordMsg
from creps_ros_interfaces.msg import UnsafeEvent as UnsafeEventMsg
from creps_ros_interfaces.srv import RequestPolicy, ResetRobot, Update
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.action import ActionServer, CancelResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.context import Context
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from std_srvs.srv import Trigger

from creps_ros.common.resources import config_path
from creps_ros.common.stamps import ns_of
from creps_ros.common.throttle import WarnThrottle
from creps_ros.common.wire import InputError
from creps_ros.control.flipper_loop import Mode
from creps_ros.learning.creps_config import ConfigError
from creps_ros.learning.episode_session import (
    CANCELLED,
    OPERATOR,
    EpisodeHooks,
    EpisodeSession,
    EpisodeSettings,
)
from creps_ros.learning.learner_service import LearnerService, Refused, learner_loader
from creps_ros.learning.learner_state import Learner
from creps_ros.learning.policy_request import VerdictDesk
from creps_ros.learning.policy_request import request_policy as run_request
from creps_ros.learning.real_episode import EpisodeOutcome
from creps_ros.learning.sim_phase import run_sim_phase, sim_phase_refusal
from creps_ros.learning.store import StateError
from creps_ros.nodes.conversions import odometry_xy_yaw
from creps_ros.nodes.gate_client import GateClient
from creps_ros.nodes.learner_messages import (
    end_episode_goal,
    end_sim_goal,
    episode_feedback,
    episode_goal_values,
    fill_request_policy,
    fill_update,
    sim_feedback,
    sim_goal_values,
    sim_iteration_line,
    sim_iteration_progress,
    update_message,
    update_progress,
)
from creps_ros.nodes.learner_params import PARAMS, SPECS
from creps_ros.nodes.params import declare
from creps_ros.nodes.runtime import run_node
from creps_ros.nodes.safety_messages import episode_to_msg
from creps_ros.nodes.topic_messages import (
    learner_progress,
    read_active_policy,
    read_controller_state,
    read_unsafe_event,
    upper_policy,
)
from creps_ros.safety.certificate import KeyFileError, load_key

__all__ = ["CANCELLED", "OPERATOR", "PARAMS", "LearnerNode", "main"]

#: minimum time between two log lines about refused input of one kind [s]
WARN_PERIOD = 5.0
#: unsafe events kept with an episode record (all are counted)
KEPT_EVENTS = 10


class LearnerNode(Node):
    def __init__(self, *, context: Context | None = None) -> None:
        super().__init__("learner", context=context)
        p = self.p = declare(self, PARAMS)
        if not p["key_file"]:
            raise ValueError("parameter key_file is required (the gate's HMAC key: "
                             "candidates are signed with it)")
        self._key = load_key(p["key_file"])
        load_learner = learner_loader(
            Path(p["state_dir"]), p["learning_config"] or config_path("creps.yaml"),
            p["sim_samples"], p["seed"], p["initial_policy"] or None,
            (p["policy_kind"], p["initial_mean"], p["initial_std"]))
        self.service = LearnerService(
            load_learner, EpisodeSession(self._send_speed, lambda: self._now(), KEPT_EVENTS),
            p["state_dir"], self.get_logger())
        # refused input: one warning per kind and WARN_PERIOD
        self._warn = WarnThrottle(self.get_logger().warning, WARN_PERIOD, time.monotonic).warn

        subs = MutuallyExclusiveCallbackGroup()
        services = ReentrantCallbackGroup()
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             reliability=ReliabilityPolicy.RELIABLE)
        self.gate = GateClient(self, self._key, self._now, MutuallyExclusiveCallbackGroup(),
                               ok=self._ok,
                               silence_timeout=lambda: self.p["gate_silence_timeout"])
        self.cmd_pub = self.create_publisher(Twist, "cmd_vel", 10)
        self.policy_pub = self.create_publisher(UpperPolicy, "~/policy", latched)
        self.episode_pub = self.create_publisher(EpisodeRecordMsg, "~/episodes", reliable)
        self.progress_pub = self.create_publisher(LearnerProgress, "~/progress", reliable)
        self.create_subscription(ActivePolicyMsg, "flipper_controller/active_policy",
                                 self._on_active, latched, callback_group=subs)
        self.create_subscription(Odometry, "odom", self._on_odom, qos_profile_sensor_data,
                                 callback_group=subs)
        self.create_subscription(UnsafeEventMsg, "unsafe_events", self._on_event, reliable,
                                 callback_group=subs)
        self.create_subscription(ControllerState, "flipper_controller/state",
                                 self._on_state, 10, callback_group=subs)
        for srv_type, name, cb in ((RequestPolicy, "~/request_policy", self.request_policy),
                                   (Update, "~/update", self.update)):
            self.create_service(srv_type, name, cb, callback_group=services)
        # a goal runs on its own executor thread; a second one while any long request
        # runs ends at once as refused (busy)
        self.episode_server = ActionServer(
            self, RunEpisode, "~/run_episode", self.execute_episode,
            cancel_callback=self.cancel_episode, callback_group=services)
        self.sim_server = ActionServer(
            self, LearnInSim, "~/learn_in_sim", self.execute_sim,
            cancel_callback=lambda goal_handle: CancelResponse.ACCEPT,
            callback_group=services)
        # answered while run_episode runs (its own group: never queued behind a service)
        self.create_service(Trigger, "~/abort_episode", self.abort_episode,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self.reset_client = None
        if p["reset_service"]:
            self.reset_client = self.create_client(ResetRobot, p["reset_service"],
                                                   callback_group=services)
        self._publish_policy()
        for note in self.learner.notes:
            self.get_logger().warning(f"state repaired on load: {note}")
        state = "resumed" if self.learner.resumed else "new"
        self.get_logger().info(
            f"learner up ({state} state in {p['state_dir']}): iteration "
            f"{self.learner.iteration}, {len(self.learner.episodes)} episodes, "
            f"{len(self.learner.pending_real_episodes())} since the last update")

    @property
    def learner(self) -> Learner:
        return self.service.learner

    @property
    def desk(self) -> VerdictDesk:
        return self.service.desk

    @property
    def session(self) -> EpisodeSession:
        return self.service.session

    # ------------------------------------------------------------ subscriptions

    def _on_active(self, msg: ActivePolicyMsg) -> None:
        try:
            active = read_active_policy(msg)
        except InputError as exc:
            self._warn("active", f"active_policy ignored, the bound candidate stays: {exc}")
            return
        reason = self.desk.on_active(active.candidate_id, active.omega)
        if reason is not None:
            self._warn("active", f"active_policy refused, no episode is recorded for it: {reason}")

    def _on_odom(self, msg: Odometry) -> None:
        p, o = msg.pose.pose.position, msg.pose.pose.orientation
        try:
            pose = odometry_xy_yaw((p.x, p.y, p.z), (o.x, o.y, o.z, o.w))
        except InputError as exc:
            self._warn("odom", f"odometry dropped, the last good pose stays: {exc}")
            return
        self.session.on_pose(self._stamp_ns(msg.header.stamp), pose)

    def _on_event(self, msg: UnsafeEventMsg) -> None:
        if not self.session.recording:
            return
        try:
            event = read_unsafe_event(msg)
        except InputError as exc:
            event = {"cause": "unreadable", "reason": str(exc)}
            self._warn("event", f"unreadable unsafe event counted as unsafe: {exc}")
        self.session.on_unsafe_event(event)

    def _on_state(self, msg: ControllerState) -> None:
        try:
            pitch, mode, saturated = read_controller_state(msg)
        except InputError as exc:
            self._warn("state", f"controller state dropped: {exc}")
            return
        self.session.on_state(self._stamp_ns(msg.header.stamp), pitch, mode is Mode.POLICY,
                              mode is Mode.SHIELD, saturated, float(msg.front),
                              float(msg.rear))

    # ------------------------------------------------------------ helpers

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _stamp_ns(self, stamp) -> int:
        """A message's stamp [ns]; an unstamped (zero) one counts at its arrival on the
        node clock."""
        ns = ns_of(stamp)
        return ns if ns > 0 else round(self._now() * 1e9)

    def _publish_policy(self) -> None:
        self.policy_pub.publish(upper_policy(self.learner.policy, self.learner.iteration))

    def _progress(self, phase: str, **fields) -> None:
        """A LearnerProgress message of ``phase`` (PHASE_REQUEST_POLICY, PHASE_SIM) with
        ``fields``, stamped now on the node's clock."""
        self.progress_pub.publish(learner_progress(self.get_clock().now().to_msg(), phase,
                                                   **fields))

    def _ok(self) -> bool:
        return rclpy.ok(context=self.context)

    def _quietly(self, publish, msg) -> None:
        """Publish ``msg``; after a shutdown (mid-episode: the record is on disk) there is
        no context left to send it, and nobody to tell."""
        try:
            publish(msg)
        except Exception:
            if self._ok():
                raise

    def _send_speed(self, speed: float) -> None:
        """The tracks' command."""
        twist = Twist()
        twist.linear.x = float(speed)
        self._quietly(self.cmd_pub.publish, twist)

    def _reset_robot(self) -> int | str:
        """The reset service: when the robot was placed [ns], or why it failed."""
        if not self.reset_client.wait_for_service(timeout_sec=5.0):
            return "reset service unavailable"
        reset = self.reset_client.call(ResetRobot.Request())
        if reset is None or not reset.success:
            return "the reset failed: " + ("no answer" if reset is None
                                           else reset.message or "no reason")
        return ns_of(reset.stamp)

    # ------------------------------------------------------------ services

    def request_policy(self, req: RequestPolicy.Request,
                       resp: RequestPolicy.Response) -> RequestPolicy.Response:
        def progress(attempt: int, cid: str) -> None:
            self._progress(LearnerProgress.PHASE_REQUEST_POLICY,
                           iteration=self.learner.iteration, attempt=attempt,
                           candidate_id=cid)

        out = self.service.run(lambda learner: run_request(
            learner, self.desk, lambda c: self.gate.judge(c, self.p["verdict_timeout"]),
            self.p["max_tries"], self.p["activation_timeout"], progress,
            self.get_logger().info))
        if isinstance(out, Refused):
            resp.success, resp.message = False, out.reason
            return resp
        fill_request_policy(resp, out)
        if out.success:
            self.get_logger().info(out.message)
        else:
            self.get_logger().warning(f"request_policy failed: {out.message}")
        return resp

    def execute_episode(self, goal_handle) -> RunEpisode.Result:
        """The ``~/run_episode`` action: one episode, then its goal ends succeeded (recorded,
        counts), cancelled (the goal was cancelled) or aborted (refused, or recorded as
        aborted); the result says which."""
        goal = goal_handle.request
        values, refusal = episode_goal_values(goal, self.p, SPECS)
        if refusal is None:
            refusal = self.learner.setting_refusal(*values)
        if refusal is not None:
            return end_episode_goal(goal_handle, EpisodeOutcome(False, refusal))
        outcome = self.service.run(lambda learner: self._episode(goal_handle, learner, *values),
                                   on_write_failure=lambda: self._send_speed(0.0))
        if isinstance(outcome, Refused):   # busy, or recorded nothing: the disk refused it
            outcome = EpisodeOutcome(False, outcome.reason)
        if outcome.record is not None:
            self._quietly(self.episode_pub.publish, episode_to_msg(outcome.record))
        if outcome.success:   # rclpy: one log call site, one severity
            self.get_logger().info(outcome.message)
        else:
            self.get_logger().warning(outcome.message)
        return end_episode_goal(goal_handle, outcome)

    def _episode_settings(self) -> EpisodeSettings:
        """The episode parameters as they are now (they may change between episodes)."""
        return EpisodeSettings.from_params(self.p)

    def _episode(self, goal_handle, learner: Learner, speed: float,
                 duration: float) -> EpisodeOutcome:
        def feedback(t: float, distance: float, pitch: float) -> None:
            self._quietly(goal_handle.publish_feedback, episode_feedback(t, distance, pitch))

        hooks = EpisodeHooks(
            bound=self.desk.bound,
            reset=self._reset_robot if self.reset_client is not None else None,
            feedback=feedback, cancelled=lambda: goal_handle.is_cancel_requested,
            ok=self._ok, warn=self.get_logger().warning)
        return self.session.run(learner, speed, duration, self._episode_settings(), hooks,
                                owner=goal_handle)

    def abort_episode(self, req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        """Stop the running episode; it is recorded as aborted and left out of updates."""
        if not self.session.stop(OPERATOR):
            resp.success, resp.message = False, "no episode is running"
            return resp
        resp.success, resp.message = True, "episode aborted by the operator"
        return resp

    def cancel_episode(self, goal_handle) -> CancelResponse:
        """A cancelled ``~/run_episode`` goal: its episode stops as abort_episode stops it
        (one that has not started yet stops before the rover moves)."""
        self.session.stop(CANCELLED, goal_handle)
        return CancelResponse.ACCEPT

    def update(self, req: Update.Request, resp: Update.Response) -> Update.Response:
        def update(learner: Learner) -> dict | Refused:
            try:
                return learner.update(self.p["min_update_episodes"])
            except ValueError as exc:     # too few episodes, another duration, ...
                return Refused(str(exc))

        summary = self.service.run(update)
        if isinstance(summary, Refused):
            resp.success, resp.message = False, summary.reason
            return resp
        self._publish_policy()
        fill_update(resp, summary, self.learner.iteration)
        resp.success, resp.message = True, update_message(summary)
        self.get_logger().info(resp.message)
        self.get_logger().info(f"the update's step: {summary['why']}")
        self._progress(LearnerProgress.PHASE_UPDATE, **update_progress(summary))
        return resp

    def execute_sim(self, goal_handle) -> LearnInSim.Result:
        """The ``~/learn_in_sim`` action: the simulation phase, feedback as it goes; it
        ends succeeded (every iteration done), cancelled (the finished iterations kept) or
        aborted (refused, or failed)."""
        values, refusal = sim_goal_values(goal_handle.request, self.p, SPECS)
        if refusal is not None:
            return end_sim_goal(goal_handle, False, refusal, [], self.learner.policy)
        iterations, samples = values

        def phase(learner: Learner) -> list | Refused:
            if (refusal := sim_phase_refusal(learner)) is not None:
                return Refused(refusal)
            try:
                return self._sim_phase(goal_handle, iterations, samples)
            except Exception as exc:  # reported, never silently lost
                self.get_logger().error(f"simulation phase failed: {exc!r}")
                self._progress(LearnerProgress.PHASE_SIM, iteration=learner.iteration,
                               finished=True, failed=repr(exc))
                return Refused(f"simulation phase failed: {exc!r}")

        records = self.service.run(phase)
        if isinstance(records, Refused):
            return end_sim_goal(goal_handle, False, records.reason, [], self.learner.policy)
        self._progress(LearnerProgress.PHASE_SIM, iteration=self.learner.iteration,
                       finished=True)
        cancelled = goal_handle.is_cancel_requested
        message = (f"{len(records)} of {iterations} iterations x {samples} samples"
                   + (", cancelled: the finished iterations are kept" if cancelled else ""))
        self.get_logger().info(f"simulation phase: {message}")
        return end_sim_goal(goal_handle, len(records) == iterations, message, records,
                            self.learner.policy)

    def _sim_phase(self, goal_handle, iterations: int, samples: int) -> list:
        def stop() -> bool:
            return goal_handle.is_cancel_requested or not self._ok()

        def on_wave(done: int, total: int, last) -> None:
            self._progress(LearnerProgress.PHASE_SIM, iteration=self.learner.iteration,
                           done=done, total=total)
            self._quietly(goal_handle.publish_feedback,
                          sim_feedback(self.learner.iteration, done, total, last))

        def on_iteration(rec, total: int) -> None:
            self._progress(LearnerProgress.PHASE_SIM, **sim_iteration_progress(rec))
            self._publish_policy()
            self._quietly(goal_handle.publish_feedback,
                          sim_feedback(self.learner.iteration, 0, total, rec))
            self.get_logger().info(sim_iteration_line(rec))

        return run_sim_phase(self.learner, iterations, samples, self.p["sim_obstacle"],
                             self.p["sim_workers"], stop, on_wave, on_iteration)


def main(args: list[str] | None = None) -> int:
    return run_node(LearnerNode, "learner", args,
                    (ValueError, StateError, ConfigError, KeyFileError, FileNotFoundError),
                    threads=4, specs=PARAMS, summary=__doc__.split("\n\n")[0])


if __name__ == "__main__":
    raise SystemExit(main())
