"""learner: holds the upper-level policy and the episode dataset; runs CREPS.

Services ``~/request_policy`` (sample, have the gate judge, resample while unsafe, wait
for the controller to activate the certified candidate), ``~/update`` (CREPS on the real
episodes since the last update) and ``~/abort_episode``; actions ``~/run_episode`` (one
real episode over the obstacle, recorded) and ``~/learn_in_sim`` (the simulation phase).
Publishes ``~/policy``, ``~/episodes`` and ``~/progress``; everything is persisted in
``state_dir`` before a service or goal answers.

This module is wiring: messages in and out, parameters, services and actions. The logic
is ROS-free in :mod:`creps_ros.learning`: the request loop and the verdicts it waits for
(:mod:`~creps_ros.learning.policy_request`), one real episode
(:mod:`~creps_ros.learning.episode_session`), the simulation phase
(:mod:`~creps_ros.learning.sim_phase`) and the learner's state
(:mod:`~creps_ros.learning.learner_state`). What each service and action does, what the node
refuses and why: docs/nodes.md, section "learner".
"""

from __future__ import annotations

import dataclasses
import functools
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import rclpy
from creps_ros_interfaces.action import LearnInSim, RunEpisode
from creps_ros_interfaces.msg import ActivePolicy as ActivePolicyMsg
from creps_ros_interfaces.msg import ControllerState, LearnerProgress, UpperPolicy
from creps_ros_interfaces.msg import EpisodeRecord as EpisodeRecordMsg
from creps_ros_interfaces.msg import GateVerdict as GateVerdictMsg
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

from creps_ros.common.resources import config_path, resolve_path
from creps_ros.common.stamps import ns_of
from creps_ros.common.wire import InputError
from creps_ros.control.flipper_loop import Mode
from creps_ros.core.policies import context_free, initial_policy, load_policy
from creps_ros.learning.clear import ClearRule
from creps_ros.learning.creps_config import ConfigError, load_learning_config
from creps_ros.learning.episode_session import (
    CANCELLED,
    OPERATOR,
    EpisodeHooks,
    EpisodeSession,
    EpisodeSettings,
)
from creps_ros.learning.learner_state import EpisodeRecord, Learner
from creps_ros.learning.policy_request import Verdict, VerdictDesk
from creps_ros.learning.policy_request import request_policy as run_request
from creps_ros.learning.real_episode import EpisodeOutcome
from creps_ros.learning.sim_phase import run_sim_phase
from creps_ros.learning.store import LearnerStore, StateError
from creps_ros.nodes.conversions import odometry_xy_yaw
from creps_ros.nodes.gate_client import GateClient
from creps_ros.nodes.learner_messages import (
    UPDATE_PROGRESS_FIELDS,
    end_episode_goal,
    end_sim_goal,
    episode_feedback,
    episode_goal_values,
    fill_update,
    sim_feedback,
    sim_goal_values,
    update_progress,
)
from creps_ros.nodes.params import ParamSpec, declare
from creps_ros.nodes.runtime import run_node
from creps_ros.nodes.safety_messages import episode_to_msg, reported_verdict
from creps_ros.nodes.topic_messages import (
    learner_progress,
    read_active_policy,
    read_controller_state,
    read_unsafe_event,
    upper_policy,
)
from creps_ros.safety.certificate import KeyFileError, load_key

__all__ = ["CANCELLED", "OPERATOR", "LearnerNode", "main"]

#: minimum time between two log lines about refused input of one kind [s]
WARN_PERIOD = 5.0
#: unsafe events kept with an episode record (all are counted)
KEPT_EVENTS = 10

PARAMS = [
    ParamSpec("key_file", "", "HMAC key shared with the safety gate and the flipper "
              "controller (mode 0600): candidates are signed with it, verdicts and "
              "certificates checked", read_only=True),
    ParamSpec("state_dir", "creps_state", "directory holding policy, dataset and counters",
              read_only=True),
    ParamSpec("policy_kind", "gaussian", "gaussian | importance_sampling (new state only)",
              read_only=True),
    ParamSpec("initial_mean", [0.0, 2.0, 0.3, 0.0, 0.0, 0.0], "initial policy mean (omega)",
              read_only=True),
    ParamSpec("initial_std", [0.5, 1.0, 0.2, 0.5, 1.0, 0.2], "initial policy std per omega",
              read_only=True),
    ParamSpec("initial_policy", "", "start from this upper-level policy file (a path, or "
              "relative to the package's config/, e.g. policies/pallet_sim.json, converged "
              "in the cautious simulator; new state only; empty: policy_kind, initial_mean, "
              "initial_std)",
              read_only=True),
    ParamSpec("learning_config", "", "YAML with the CREPS settings in its 'creps:' section "
              "(epsilon, bounds, constraint priority, policy-KL limit, the small-batch "
              "update of the real phase; empty: the package's config/creps.yaml, the one "
              "source of these settings)", read_only=True),
    ParamSpec("seed", 1, "seed of the learner's random stream (new state only)", 0, 2**31 - 1,
              read_only=True),
    ParamSpec("max_tries", 10, "request_policy resamples at most this many candidates", 1,
              1000),
    ParamSpec("verdict_timeout", 120.0, "seconds to wait for one gate verdict, from the "
              "candidate's first goal on (the gate's safety_gate/evaluate action; before the "
              "first goal, for the gate to serve it)", 1.0, 3600.0),
    ParamSpec("gate_silence_timeout", 30.0, "a candidate's goal the gate says nothing about "
              "(no feedback, no result) for this long is sent again [wall s]: a gate that "
              "restarted judges it anew, a running one answers with the verdict it gave",
              1.0, 3600.0),
    ParamSpec("activation_timeout", 10.0, "seconds to wait for the controller to activate",
              0.1, 600.0),
    ParamSpec("speed", 0.3, "episode drive speed [m/s]", 0.01, 2.0),
    ParamSpec("duration", 30.0, "episode duration [s] (in the node's clock: sim time if set)",
              0.1, 600.0),
    ParamSpec("reset_settle_time", 0.5, "an episode starts this long after the reset "
              "service answered [s, node clock] (sim_rover's settle_time in lock-step must be "
              "the same)", 0.0, 60.0),
    ParamSpec("tick_timeout", 30.0, "an episode in which no tick (odometry paired with a "
              "controller state) comes for this long [wall s] stops the rover and ends "
              "aborted, nothing used; 0: it waits (logging every 30 s) until a tick, "
              "abort_episode or a cancel (lock-step: the demo sets 0, a busy machine only "
              "slows the ticks down)", 0.0, 3600.0),
    ParamSpec("max_tick_gap", 1.0, "two ticks of a running episode further apart than this "
              "on the robot's clock (a /clock or system-time jump, forward or back) end it, "
              "recorded as aborted [s]; 0: no check", 0.0, 3600.0),
    ParamSpec("reset_service", "", "creps_ros_interfaces/ResetRobot service called before "
              "each episode (e.g. /sim_rover/reset); empty on the real robot",
              read_only=True),
    ParamSpec("min_update_episodes", 2, "episodes needed for an update", 2, 10000),
    ParamSpec("max_safe_pose_time", 5.0, "an episode in which the controller held its safe "
              "pose (watchdog, stale sensors, terrain unknown) longer than this in total [s] "
              "is recorded as aborted and left out of updates (a crossing on sim_rover "
              "spends 0.7-1 s there in perception gaps)", 0.0, 3600.0),
    ParamSpec("clear_distance", 0.0, "an episode ends once the robot is this far along its "
              "start heading [m] (the whole robot past the obstacle) and driving steadily; "
              "the rest of the duration counts at its measured speed, as in the simulator's "
              "clear stop; 0: every episode runs its whole duration", 0.0, 1000.0),
    ParamSpec("clear_settle_time", 0.5, "steady driving past clear_distance for this long "
              "ends the episode [s]", 0.05, 10.0),
    ParamSpec("clear_steady_pitch", 0.005, "steady: body pitch within this, peak to peak "
              "[rad]", 0.0, 1.0),
    ParamSpec("clear_steady_flipper", 0.005, "steady: each flipper command within this, "
              "peak to peak [rad]", 0.0, 1.0),
    ParamSpec("clear_steady_speed", 0.02, "steady: speed over ground within this of the "
              "commanded speed [m/s]", 0.0, 1.0),
    ParamSpec("sim_iterations", 10, "learn_in_sim: CREPS iterations", 1, 1000),
    ParamSpec("sim_samples", 150, "learn_in_sim: rollouts per iteration", 2, 100000,
              read_only=True),
    ParamSpec("sim_workers", 2, "learn_in_sim: rollout processes", 1, 64),
    ParamSpec("sim_obstacle", "pallet", "learn_in_sim: obstacle preset"),
]


SPECS = {spec.name: spec for spec in PARAMS}

BUSY = "busy with another long request"


def verdict_message(v: Verdict) -> GateVerdictMsg:
    """A verified verdict as a GateVerdict message: id and status as the MAC covers them, the
    figures as the gate reported them (one that does not read keeps its default)."""
    return reported_verdict(v.report, v.checked.candidate_id, v.checked.status)


def _one_at_a_time(service: Callable) -> Callable:
    """A long service of the learner: refused at once while another one runs."""

    @functools.wraps(service)
    def wrapper(self: LearnerNode, req, resp):
        if not self._lock.acquire(blocking=False):
            resp.success, resp.message = False, BUSY
            return resp
        try:
            problem = self._reload_if_failed()
            if problem is not None:
                resp.success, resp.message = False, problem
                return resp
            return service(self, req, resp)
        except (OSError, StateError) as exc:   # a full disk: refused, the node stays up
            resp.success, resp.message = False, self._write_failed(exc)
            return resp
        finally:
            self._lock.release()

    return wrapper


class LearnerNode(Node):
    def __init__(self, *, context: Context | None = None) -> None:
        super().__init__("learner", context=context)
        p = self.p = declare(self, PARAMS)
        if not p["key_file"]:
            raise ValueError("parameter key_file is required (the gate's HMAC key: "
                             "candidates are signed with it)")
        self._key = load_key(p["key_file"])
        cfg = load_learning_config(p["learning_config"] or config_path("creps.yaml"))
        settings = dataclasses.replace(cfg.settings, n_samples=p["sim_samples"])
        if p["initial_policy"]:
            initial = context_free(load_policy(resolve_path(p["initial_policy"])),
                                   f"initial_policy {p['initial_policy']}")
        else:
            initial = initial_policy(p["policy_kind"], p["initial_mean"], p["initial_std"])

        def load_learner() -> Learner:
            return Learner(LearnerStore(Path(p["state_dir"])), settings, initial,
                           p["seed"], real_settings=cfg.real_settings,
                           noise_from_crossings=cfg.noise_from_crossings)

        self._load_learner = load_learner
        self.learner = load_learner()
        self._lock = threading.Lock()  # one long service at a time
        self.desk = VerdictDesk()      # the requested candidate's binding
        self._warned: dict[str, float] = {}   # kind of refused input -> last warning
        self.session = EpisodeSession(self._send_speed, lambda: self._now(), KEPT_EVENTS)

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

    # ------------------------------------------------------------ subscriptions

    def _warn(self, kind: str, text: str) -> None:
        """A warning about refused input, at most one per WARN_PERIOD of each kind."""
        now = time.monotonic()
        if now - self._warned.get(kind, -WARN_PERIOD) >= WARN_PERIOD:
            self._warned[kind] = now
            self.get_logger().warning(text)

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

    def _send_speed(self, speed: float) -> None:
        """The tracks' command; after a shutdown there is no context left to send it."""
        twist = Twist()
        twist.linear.x = float(speed)
        try:
            self.cmd_pub.publish(twist)
        except Exception:
            if self._ok():
                raise

    def _reset_robot(self) -> int | str:
        """The reset service: when the robot was placed [ns], or why it failed."""
        if not self.reset_client.wait_for_service(timeout_sec=5.0):
            return "reset service unavailable"
        reset = self.reset_client.call(ResetRobot.Request())
        if reset is None or not reset.success:
            return "the reset failed: " + ("no answer" if reset is None
                                           else reset.message or "no reason")
        return ns_of(reset.stamp)

    def _publish_episode(self, rec: EpisodeRecord) -> None:
        try:
            self.episode_pub.publish(episode_to_msg(rec))
        except Exception:
            if self._ok():
                raise
            # shut down mid-episode: the record is on disk, there is nobody to tell

    def _feedback(self, goal_handle,
                  feedback: RunEpisode.Feedback | LearnInSim.Feedback) -> None:
        """Publish a goal's feedback; after a shutdown there is nobody to send it to."""
        try:
            goal_handle.publish_feedback(feedback)
        except Exception:
            if self._ok():
                raise

    def _write_failed(self, exc: BaseException) -> str:
        text = (f"the learner's state in {self.p['state_dir']} could not be written "
                f"({exc}); nothing after the last committed change was kept, and the next "
                f"request loads the committed state again (free the disk first)")
        self.get_logger().error(text)
        return text

    def _reload_if_failed(self) -> str | None:
        """After a failed write: the committed state loaded again from the store (what a
        restart would do), so the node goes on once the disk takes writes again; None if
        the learner is usable, else why not yet."""
        if self.learner.failed is None:
            return None
        try:
            fresh = self._load_learner()   # reading; the next write says if the disk is back
        except (OSError, StateError) as exc:
            return (f"the learner's state in {self.p['state_dir']} cannot be loaded again "
                    f"({exc}); free the disk and ask again")
        self.learner = fresh
        self.get_logger().info(f"learner state reloaded from {self.p['state_dir']} after a "
                               f"failed write: iteration {fresh.iteration}, "
                               f"{len(fresh.episodes)} episodes")
        return None

    # ------------------------------------------------------------ services

    @_one_at_a_time
    def request_policy(self, req: RequestPolicy.Request,
                       resp: RequestPolicy.Response) -> RequestPolicy.Response:
        def progress(attempt: int, cid: str) -> None:
            self._progress(LearnerProgress.PHASE_REQUEST_POLICY,
                           iteration=self.learner.iteration, attempt=attempt,
                           candidate_id=cid)

        out = run_request(self.learner, self.desk,
                          lambda c: self.gate.judge(c, self.p["verdict_timeout"]),
                          self.p["max_tries"], self.p["activation_timeout"], progress,
                          self.get_logger().info)
        resp.success, resp.message, resp.attempts = out.success, out.message, out.attempts
        if out.verdict is not None:
            resp.verdict = verdict_message(out.verdict)
        if out.success:
            resp.candidate_id, resp.omega = out.candidate_id, list(out.omega)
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
        if refusal is None and not self._lock.acquire(blocking=False):
            refusal = BUSY
        if refusal is not None:
            return end_episode_goal(goal_handle, EpisodeOutcome(False, refusal))
        try:
            problem = self._reload_if_failed()
            outcome = (EpisodeOutcome(False, problem) if problem is not None
                       else self._episode(goal_handle, *values))
        except (OSError, StateError) as exc:   # recorded nothing: the disk refused it
            self._send_speed(0.0)
            outcome = EpisodeOutcome(False, self._write_failed(exc))
        finally:
            self._lock.release()
        if outcome.record is not None:
            self._publish_episode(outcome.record)
        if outcome.success:   # rclpy: one log call site, one severity
            self.get_logger().info(outcome.message)
        else:
            self.get_logger().warning(outcome.message)
        return end_episode_goal(goal_handle, outcome)

    def _episode_settings(self) -> EpisodeSettings:
        """The episode parameters as they are now (they may change between episodes)."""
        p = self.p
        return EpisodeSettings(
            reset_settle_time=p["reset_settle_time"], tick_timeout=p["tick_timeout"],
            max_tick_gap=p["max_tick_gap"], max_safe_pose_time=p["max_safe_pose_time"],
            clear=ClearRule(distance=p["clear_distance"], settle_time=p["clear_settle_time"],
                            steady_pitch=p["clear_steady_pitch"],
                            steady_flipper=p["clear_steady_flipper"],
                            steady_speed=p["clear_steady_speed"]))

    def _episode(self, goal_handle, speed: float, duration: float) -> EpisodeOutcome:
        def feedback(t: float, distance: float, pitch: float) -> None:
            self._feedback(goal_handle, episode_feedback(t, distance, pitch))

        hooks = EpisodeHooks(
            bound=self.desk.bound,
            reset=self._reset_robot if self.reset_client is not None else None,
            feedback=feedback, cancelled=lambda: goal_handle.is_cancel_requested,
            ok=self._ok, warn=self.get_logger().warning)
        return self.session.run(self.learner, speed, duration, self._episode_settings(), hooks,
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

    @_one_at_a_time
    def update(self, req: Update.Request, resp: Update.Response) -> Update.Response:
        try:
            summary = self.learner.update(self.p["min_update_episodes"])
        except ValueError as exc:
            resp.success, resp.message = False, str(exc)
            return resp
        self._publish_policy()
        fill_update(resp, summary, self.learner.iteration)
        resp.success = True
        resp.message = (f"update on {summary['n_episodes']} real episodes: mean reward "
                        f"{summary['mean_reward']:.3f}, {summary['status']}, KL "
                        f"{summary['kl']:.3f}; policy mean "
                        f"{np.round(summary['new_mean'], 3).tolist()}")
        self.get_logger().info(resp.message)
        self.get_logger().info(f"the update's step: {summary['why']}")
        self._publish_update_progress(summary)
        return resp

    def _publish_update_progress(self, summary: dict) -> None:
        """The real update's record on ``~/progress`` (LearnerProgress PHASE_UPDATE)."""
        fields = update_progress(summary)
        known = LearnerProgress.get_fields_and_field_types()
        missing = [name for name in UPDATE_PROGRESS_FIELDS if name not in known]
        if missing:  # an interface package built before these fields: the rest still goes
            self.get_logger().warning(
                f"LearnerProgress has no fields {missing}: rebuild creps_ros_interfaces "
                f"(make venv) to publish the whole update record on ~/progress")
            fields = {k: v for k, v in fields.items() if k in known}
        self._progress(getattr(LearnerProgress, "PHASE_UPDATE", "update"), **fields)

    def execute_sim(self, goal_handle) -> LearnInSim.Result:
        """The ``~/learn_in_sim`` action: the simulation phase, feedback as it goes; it
        ends succeeded (every iteration done), cancelled (the finished iterations kept) or
        aborted (refused, or failed)."""
        values, refusal = sim_goal_values(goal_handle.request, self.p, SPECS)
        if refusal is None and not self._lock.acquire(blocking=False):
            refusal = BUSY
        if refusal is not None:
            return end_sim_goal(goal_handle, False, refusal, [], self.learner.policy)
        try:
            pending = len(self.learner.pending_real_episodes())
            if pending:
                # a simulation phase moves the policy on: real episodes of the old one
                # would never reach an update
                return end_sim_goal(goal_handle, False, (
                    f"{pending} real episode(s) wait for an update; call ~/update first (a "
                    f"simulation phase would leave them out)"), [], self.learner.policy)
            iterations, samples = values
            try:
                records = self._sim_phase(goal_handle, iterations, samples)
            except Exception as exc:  # reported, never silently lost
                self.get_logger().error(f"simulation phase failed: {exc!r}")
                self._progress(LearnerProgress.PHASE_SIM, iteration=self.learner.iteration,
                               finished=True, failed=repr(exc))
                return end_sim_goal(goal_handle, False, f"simulation phase failed: {exc!r}",
                                    [], self.learner.policy)
        finally:
            self._lock.release()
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
            self._feedback(goal_handle, sim_feedback(self.learner.iteration, done, total,
                                                     last))

        def on_iteration(rec, total: int) -> None:
            self._progress(LearnerProgress.PHASE_SIM, iteration=rec.iteration,
                           finished_iteration=True, mean_reward=rec.mean_reward,
                           mean_constraints=rec.mean_constraints,
                           status=str(rec.result.status))
            self._publish_policy()
            self._feedback(goal_handle, sim_feedback(self.learner.iteration, 0, total, rec))
            self.get_logger().info(
                f"sim iteration {rec.iteration}: mean reward {rec.mean_reward:.3f}, "
                f"mean safety {rec.mean_constraints[0]:.2f}, {rec.result.status}")

        return run_sim_phase(self.learner, iterations, samples, self.p["sim_obstacle"],
                             self.p["sim_workers"], stop, on_wave, on_iteration)


def main(args: list[str] | None = None) -> int:
    return run_node(LearnerNode, "learner", args,
                    (ValueError, StateError, ConfigError, KeyFileError, FileNotFoundError),
                    threads=4, specs=PARAMS, summary=__doc__.split("\n\n")[0])


if __name__ == "__main__":
    raise SystemExit(main())
