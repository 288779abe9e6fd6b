"""learner: holds the upper-level policy and the episode dataset; runs CREPS.

Services (each answers when its work is done, while the node keeps serving everything
else — services and actions run in a reentrant callback group on a multi-threaded
executor):

* ``~/request_policy`` (creps_ros_interfaces/RequestPolicy) — sample omega, send it to
  the gate (``safety_gate/candidates``, creps_ros_interfaces/PolicyCandidate, signed with
  ``key_file``: the gate evaluates only signed candidates), wait for its verdict
  (``safety_gate/verdicts``, GateVerdict; a safe one paired by candidate id with its
  certificate on ``certified_policy``, Certificate), resample while unsafe (at most
  ``max_tries``; a ``rejected`` verdict ends the request with its reason), and wait
  until the flipper controller reports the certified policy active; the response
  carries the activated candidate's id and omega, the number of candidates sent and the
  gate's verdict on the last one judged;
* ``~/update`` (creps_ros_interfaces/Update) — CREPS on the real episodes since the last
  update; the response carries the update's figures (expected reward and constraints of
  the weights, KL of the weights and of the policy, feasible, the solver's status);
* ``~/abort_episode`` (std_srvs/Trigger) — stop the running episode: the rover stops at
  once and the episode is recorded as aborted (left out of updates).

A controller state in MODE_SHIELD (the controller's tilt shield latched) stops the running
episode the same way at once: it is recorded as aborted with a reason beginning
"shielded: " and ``extra["outcome"]`` "shielded" (or "unsafe" if an unsafe event came
too), neither a crossing nor unsafe, and never enters an update
(:mod:`creps_ros.learning.real_episode`).

Actions (creps_ros_interfaces/action; each goal runs on its own executor thread, and a
goal or a service that comes while one of these or ``request_policy`` / ``update`` runs
is refused as busy):

* ``~/run_episode`` (RunEpisode) — drive forward at the goal's speed for its duration
  (0: the ``speed`` / ``duration`` parameters) on ``cmd_vel``, one command per tick (an
  odometry pose paired with the controller's state of that stamp:
  :mod:`creps_ros.learning.drive`; after a reset the drive starts ``reset_settle_time``
  later), with feedback (time,
  distance, pitch) every 0.1 s; measure the reward from odometry (distance along the start
  heading / (speed x duration)), the safety from reported unsafe events, the within-limits
  fraction from the controller state, and record the episode
  (:mod:`creps_ros.learning.real_episode`); one episode per candidate of the current
  iteration (a second one, or one of a policy left active from before an update, is
  refused before the rover moves). A refused goal ends aborted at once with the reason
  in the result's message and nothing recorded. Cancelling the goal stops the episode the
  way ``~/abort_episode`` does: the rover stops, the episode is recorded as aborted and
  the goal ends cancelled;
* ``~/learn_in_sim`` (LearnInSim) — the simulation phase: the goal's iterations x samples
  (0: ``sim_iterations`` / ``sim_samples``) judged in the cautious simulator, with
  feedback after every wave of rollouts and every iteration; cancelling gives up the
  iteration under way and keeps the finished ones (each is persisted as it finishes).
  Refused while real episodes wait for an update.

Published: ``~/policy`` (creps_ros_interfaces/UpperPolicy, transient local: the current
upper-level policy's kind, mean and std, and the whole policy as a policy-file document;
at start-up and after every update), ``~/episodes`` (every recorded episode,
creps_ros_interfaces/EpisodeRecord: :func:`creps_ros.nodes.safety_messages.episode_to_msg`
says where the record's ``extra`` goes) and ``~/progress``
(creps_ros_interfaces/LearnerProgress: request_policy's candidates, the simulation
phase's rollouts and iterations, and each real update's record: eta, the KL of the weights
and of the policy, the mean shift in old-policy standard deviations, the reward noise used,
whether the step was cut, and why). Everything is persisted in
``state_dir`` before a service or a goal answers.

Episodes are bound to the learner's own candidates
(:mod:`creps_ros.learning.binding`): candidate ids carry a random suffix, a verdict
counts only if the gate's MAC on it verifies (and, if safe, its certificate, checked
with the same key as the controller does: the GateVerdict message has no certificate
field, so the learner pairs a safe verdict with the certificate for the same candidate
id it receives on ``certified_policy``, whichever comes first,
:class:`creps_ros.safety.signing.CertificatePairing`), and an episode is recorded only for the
candidate that request_policy got a verified safe certificate for, with exactly that
omega, and that ``active_policy`` (creps_ros_interfaces/ActivePolicy) then reported. Any
other well-formed ``active_policy`` is refused (logged at most once per 5 s) and unbinds
the candidate until it is reported again or a new request succeeds: it never reaches the
dataset.
An episode during which the bound candidate changed (or was unbound) is not recorded.

Subscribed data is outside data and no message stops the node or a service
(:mod:`creps_ros.learning.inputs`): an ``active_policy`` whose candidate id is over 128
characters or whose omega is not finite is ignored (the bound candidate stays);
odometry with a non-finite position or a quaternion that is not a rotation is dropped
(the last good pose stays); a controller state (``flipper_controller/state``,
creps_ros_interfaces/ControllerState) whose mode is none of MODE_SAFE, MODE_POLICY and
MODE_SHIELD is dropped, and a non-finite pitch in one is not kept; an ``unsafe_events`` message
(creps_ros_interfaces/UnsafeEvent) that cannot be read (a time or value that is not
finite, an empty cause or one over 128 characters) still counts as an unsafe event,
recorded as cause "unreadable". Each kind is logged at most once per 5 s. An episode whose
reward would not be finite is not recorded; the result says so.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rclpy
from creps_ros_interfaces.action import LearnInSim, RunEpisode
from creps_ros_interfaces.msg import ActivePolicy as ActivePolicyMsg
from creps_ros_interfaces.msg import (
    Certificate,
    ControllerState,
    GateVerdict,
    LearnerProgress,
    PolicyCandidate,
    UnsafeEvent,
    UpperPolicy,
)
from creps_ros_interfaces.msg import EpisodeRecord as EpisodeRecordMsg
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
from creps_ros.common.wire import InputError
from creps_ros.control.flipper_loop import Mode
from creps_ros.core.policies import context_free, initial_policy, load_policy
from creps_ros.learning.binding import CandidateBinding
from creps_ros.learning.clear import ClearRule, ClearWatch
from creps_ros.learning.config import ConfigError, load_learning_config
from creps_ros.learning.drive import TickDrive, TickPairs
from creps_ros.learning.inputs import ActivePolicy
from creps_ros.learning.learner import EpisodeRecord, Learner, StopPhase
from creps_ros.learning.real_episode import (
    EpisodeMeter,
    EpisodeOutcome,
    record_real_episode,
    shield_abort_reason,
)
from creps_ros.learning.store import LearnerStore, StateError
from creps_ros.nodes.conversions import odometry_xy_yaw
from creps_ros.nodes.learner_messages import (
    UPDATE_PROGRESS_FIELDS,
    end_episode_goal,
    end_sim_goal,
    episode_goal_values,
    fill_update,
    sim_feedback,
    sim_goal_values,
    update_progress,
)
from creps_ros.nodes.params import ParamSpec, declare
from creps_ros.nodes.runtime import run_node
from creps_ros.nodes.safety_messages import (
    MAX_REASON_CHARS,
    candidate_to_msg,
    certificate_from_msg,
    episode_to_msg,
    reported_verdict,
    verdict_fields,
)
from creps_ros.nodes.topic_messages import (
    learner_progress,
    read_active_policy,
    read_controller_state,
    read_unsafe_event,
    upper_policy,
)
from creps_ros.safety.certificate import (
    CertificateError,
    CertificateVerifier,
    KeyFileError,
    load_key,
)
from creps_ros.safety.signing import (
    CertificatePairing,
    CheckedVerdict,
    sign_candidate,
    verify_verdict,
)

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
    ParamSpec("verdict_timeout", 120.0, "seconds to wait for one gate verdict (and, before "
              "the first candidate of a request, for the gate to subscribe)", 1.0, 3600.0),
    ParamSpec("gate_node", "safety_gate", "name of the safety gate's node: request_policy "
              "waits until that node subscribes to the candidates (another subscriber, e.g. "
              "a recorder, does not judge them)", read_only=True),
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
#: why an episode stopped by ~/abort_episode, or by cancelling its goal, does not count
OPERATOR = "operator: abort_episode was called"
CANCELLED = "operator: the run_episode goal was cancelled"
#: period of the RunEpisode feedback [wall s]
FEEDBACK_PERIOD = 0.1
#: an episode waiting for a tick (odometry paired with a controller state) logs it this
#: often [wall s]; parameter tick_timeout decides whether it ends
TICK_LOG_PERIOD = 30.0


@dataclass(frozen=True)
class _Verdict:
    checked: CheckedVerdict
    #: the verdict as the gate published it
    msg: GateVerdict

    @property
    def reason(self) -> str:
        return str(self.msg.reason)[:MAX_REASON_CHARS]


def verdict_message(v: _Verdict) -> GateVerdict:
    """A verified verdict as a GateVerdict: id and status as the MAC covers them, the
    figures as the gate reported them (one that does not read keeps its default)."""
    return reported_verdict(v.msg, v.checked.candidate_id, v.checked.status)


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
        self._cert_verifier = CertificateVerifier(self._key)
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
        self._verdicts: dict[str, _Verdict] = {}   # for the candidate being requested
        self._verdict_msgs: dict[str, GateVerdict] = {}  # its verdict as received
        self._pairing = CertificatePairing()       # safe verdict + certified_policy
        self._verdict_cv = threading.Condition()       # guards _verdicts and binding
        self.binding = CandidateBinding()
        self._odom: tuple[float, float, float] | None = None  # x, y, yaw
        self._meter = EpisodeMeter(KEPT_EVENTS)
        self._clear: ClearWatch | None = None   # the running episode's clear stop
        self._pairs = TickPairs()               # subscription callbacks only
        self._drive: TickDrive | None = None    # the running episode's drive (_episode_lock)
        self._recording = False
        self._abort = threading.Event()   # abort_episode: stop the running episode
        # an abort is acknowledged only for an episode that has not yet been judged
        self._episode_lock = threading.Lock()
        self._in_episode = False
        self._episode_goal = None   # the goal handle of the running episode
        self._abort_why: str | None = None   # why it was stopped (with _abort)

        subs = MutuallyExclusiveCallbackGroup()
        services = ReentrantCallbackGroup()
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             reliability=ReliabilityPolicy.RELIABLE)
        self.candidate_pub = self.create_publisher(PolicyCandidate, "safety_gate/candidates",
                                                   reliable)
        self.cmd_pub = self.create_publisher(Twist, "cmd_vel", 10)
        self.policy_pub = self.create_publisher(UpperPolicy, "~/policy", latched)
        self.episode_pub = self.create_publisher(EpisodeRecordMsg, "~/episodes", reliable)
        self.progress_pub = self.create_publisher(LearnerProgress, "~/progress", reliable)
        # every verdict of a burst must arrive: the learner's own is among them
        self.create_subscription(GateVerdict, "safety_gate/verdicts", self._on_verdict,
                                 QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE),
                                 callback_group=subs)
        self.create_subscription(Certificate, "certified_policy", self._on_certificate,
                                 reliable, callback_group=subs)
        self.create_subscription(ActivePolicyMsg, "flipper_controller/active_policy",
                                 self._on_active, latched, callback_group=subs)
        self.create_subscription(Odometry, "odom", self._on_odom, qos_profile_sensor_data,
                                 callback_group=subs)
        self.create_subscription(UnsafeEvent, "unsafe_events", self._on_event, reliable,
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

    def _on_verdict(self, msg: GateVerdict) -> None:
        with self._verdict_cv:
            if not self.binding.is_issued(msg.candidate_id):
                return  # another candidate's (an earlier request's, or anyone's)
        try:
            checked = verify_verdict(self._key, verdict_fields(msg))
        except InputError as exc:
            self.get_logger().warning(f"verdict for {msg.candidate_id!r} ignored: {exc}",
                                      throttle_duration_sec=WARN_PERIOD)
            return
        with self._verdict_cv:
            if not self.binding.is_issued(checked.candidate_id):
                return  # a new request began meanwhile
            self._verdict_msgs.setdefault(checked.candidate_id, msg)
            self._on_paired(self._pairing.on_verdict(checked))

    def _on_certificate(self, msg: Certificate) -> None:
        with self._verdict_cv:
            if not self.binding.is_issued(msg.candidate_id):
                return  # another candidate's: the controller judges those on its own
        try:
            cert = self._cert_verifier.verify(certificate_from_msg(msg), self._now())
        except CertificateError as exc:
            self.get_logger().warning(f"certificate for {msg.candidate_id!r} ignored: {exc}",
                                      throttle_duration_sec=WARN_PERIOD)
            return
        with self._verdict_cv:
            if not self.binding.is_issued(cert.candidate_id):
                return
            self._on_paired(self._pairing.on_certificate(cert))

    def _on_paired(self, checked: CheckedVerdict | None) -> None:
        """A verdict complete (a safe one with its certificate); holds _verdict_cv."""
        if checked is None:
            return  # a safe verdict waiting for its certificate, or the reverse
        if checked.certificate is not None:
            reason = self.binding.on_certified(checked.candidate_id,
                                               checked.certificate.omega)
            if reason is not None:
                self.get_logger().warning(f"certificate ignored: {reason}",
                                          throttle_duration_sec=WARN_PERIOD)
                return
        self._verdicts.setdefault(checked.candidate_id, _Verdict(
            checked, self._verdict_msgs[checked.candidate_id]))
        self._verdict_cv.notify_all()

    def _on_active(self, msg: ActivePolicyMsg) -> None:
        try:
            active = read_active_policy(msg)
        except InputError as exc:
            self.get_logger().warning(f"active_policy ignored, the bound candidate stays: "
                                      f"{exc}", throttle_duration_sec=WARN_PERIOD)
            return
        with self._verdict_cv:
            reason = self.binding.on_active(active.candidate_id, active.omega)
            self._verdict_cv.notify_all()
        if reason is not None:
            self.get_logger().warning(f"active_policy refused, no episode is recorded for "
                                      f"it: {reason}", throttle_duration_sec=WARN_PERIOD)

    def _on_odom(self, msg: Odometry) -> None:
        p, o = msg.pose.pose.position, msg.pose.pose.orientation
        try:
            self._odom = odometry_xy_yaw((p.x, p.y, p.z), (o.x, o.y, o.z, o.w))
        except InputError as exc:
            self.get_logger().warning(f"odometry dropped, the last good pose stays: {exc}",
                                      throttle_duration_sec=WARN_PERIOD)
            return
        stamp = self._stamp_ns(msg.header.stamp)
        watch = self._clear
        if watch is not None and self._recording:
            # the pose's own time: the speed over ground is measured between poses, and
            # their arrival times jitter by the transport's delays
            watch.on_distance(stamp * 1e-9, self._meter.distance(self._odom[:2]))
        self._ticks(self._pairs.on_odom(stamp, self._odom))

    def _on_event(self, msg: UnsafeEvent) -> None:
        if not self._recording:
            return
        try:
            event = read_unsafe_event(msg)
        except InputError as exc:
            event = {"cause": "unreadable", "reason": str(exc)}
            self.get_logger().warning(f"unreadable unsafe event counted as unsafe: {exc}",
                                      throttle_duration_sec=WARN_PERIOD)
        self._meter.on_unsafe_event(event)

    def _on_state(self, msg: ControllerState) -> None:
        try:
            pitch, mode, saturated = read_controller_state(msg)
        except InputError as exc:
            self.get_logger().warning(f"controller state dropped: {exc}",
                                      throttle_duration_sec=WARN_PERIOD)
            return
        stamp = self._stamp_ns(msg.header.stamp)
        now = stamp * 1e-9   # the state's own time (lock-step: its tick)
        policy_ran = mode is Mode.POLICY
        if self._recording:
            if mode is Mode.SHIELD:
                seen = f"{math.degrees(pitch):+.1f} deg" if math.isfinite(pitch) else "unknown"
                reason = (f"the controller's tilt shield latched {now - self._meter.t0:.2f} "
                          f"s into the episode (pitch {seen}; its reason on /diagnostics)")
                if self._meter.on_shield(reason, now):
                    self._stop_episode(shield_abort_reason(reason))
            self._meter.on_pitch(pitch)  # a non-finite pitch is not kept
            self._meter.on_saturation(1.0 if saturated else 0.0, policy_ran=policy_ran,
                                      time=now)
            watch = self._clear
            if watch is not None:   # a non-finite value is not steady driving
                watch.on_state(now, pitch, float(msg.front), float(msg.rear), policy_ran)
        self._ticks(self._pairs.on_state(stamp))

    def _ticks(self, ticks: list) -> None:
        """The running episode's drive decides each tick (odometry and state paired); the
        answer goes out at once (lock-step: the simulation waits for it)."""
        for stamp, pose in ticks:
            with self._episode_lock:
                drive = self._drive
                if drive is None or self._abort.is_set():
                    return
                started = drive.start is not None
                speed = drive.on_tick(stamp, pose)
                if speed is None:
                    continue
                if not started:   # the start tick: measured from here
                    self._meter.start(pose, time=stamp * 1e-9)
                    self._clear = drive.clear
                    self._recording = True
                elif drive.end is not None:
                    self._recording = False
                twist = Twist()
                twist.linear.x = speed
                self.cmd_pub.publish(twist)

    # ------------------------------------------------------------ helpers

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _now_ns(self) -> int:
        return round(self._now() * 1e9)

    def _stamp_ns(self, stamp) -> int:
        """A message's stamp [ns]; an unstamped (zero) one counts at its arrival on the
        node clock."""
        ns = _ns(stamp)
        return ns if ns > 0 else self._now_ns()

    def _publish_policy(self) -> None:
        self.policy_pub.publish(upper_policy(self.learner.policy, self.learner.iteration))

    def _progress(self, phase: str, **fields) -> None:
        """A LearnerProgress message of ``phase`` (PHASE_REQUEST_POLICY, PHASE_SIM) with
        ``fields``, stamped now on the node's clock."""
        self.progress_pub.publish(learner_progress(self.get_clock().now().to_msg(), phase,
                                                   **fields))

    def _bound(self) -> tuple[ActivePolicy | None, int]:
        """The bound candidate and the binding's change count."""
        with self._verdict_cv:
            bound, changes = self.binding.bound, self.binding.changes
        return (None if bound is None else ActivePolicy(bound.candidate_id, bound.omega),
                changes)

    def _wait_verdict(self, cid: str, timeout: float) -> _Verdict | None:
        end = time.monotonic() + timeout
        with self._verdict_cv:
            while cid not in self._verdicts:
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self._verdict_cv.wait(left)
            return self._verdicts.pop(cid)

    def _gate_subscribed(self) -> bool:
        if self.candidate_pub.get_subscription_count() == 0:
            return False
        return any(info.node_name == self.p["gate_node"]
                   for info in self.get_subscriptions_info_by_topic(
                       self.candidate_pub.topic_name))

    def _wait_for_gate(self, timeout: float) -> bool:
        """Whether the gate's node subscribes to the candidates within ``timeout`` wall
        seconds (wall time: a simulated clock need not run while the graph starts)."""
        end = time.monotonic() + timeout
        while not self._gate_subscribed():
            if time.monotonic() >= end or not rclpy.ok(context=self.context):
                return False
            time.sleep(0.05)
        return True

    def _sleep_until(self, end: float) -> None:
        """Sleep until ``end`` on the node's clock (sim time aware); ends early on
        abort_episode."""
        while self._now() < end and rclpy.ok(context=self.context):
            if self._abort.wait(0.005):
                return

    # ------------------------------------------------------------ services

    @_one_at_a_time
    def request_policy(self, req: RequestPolicy.Request,
                       resp: RequestPolicy.Response) -> RequestPolicy.Response:
        # a candidate is published once (reliable, volatile): one sent before the gate has
        # subscribed (a graph still starting) would be lost and the wait would time out
        if not self._wait_for_gate(self.p["verdict_timeout"]):
            resp.success = False
            resp.message = (f"no safety gate ({self.p['gate_node']}) subscribes to "
                            f"{self.candidate_pub.topic_name} (waited "
                            f"{self.p['verdict_timeout']:g} s)")
            return resp
        for attempt in range(1, self.p["max_tries"] + 1):
            resp.attempts = attempt
            base_id, omega = self.learner.propose()
            with self._verdict_cv:
                cid = self.binding.issue(base_id, omega).candidate_id
                self._verdicts.clear()
                self._verdict_msgs.clear()
                self._pairing.clear()
            self.candidate_pub.publish(candidate_to_msg(sign_candidate(
                self._key, cid, omega, iteration=self.learner.iteration)))
            self._progress(LearnerProgress.PHASE_REQUEST_POLICY,
                           iteration=self.learner.iteration, attempt=attempt,
                           candidate_id=cid)
            verdict = self._wait_verdict(cid, self.p["verdict_timeout"])
            if verdict is None:
                resp.success = False
                resp.message = f"no verdict for {cid} within {self.p['verdict_timeout']} s"
                return resp
            resp.verdict = verdict_message(verdict)
            status = verdict.checked.status
            if status == "rejected":  # not a judgement of omega: resampling would skip it
                resp.success = False
                resp.message = f"the gate rejected {cid}: {verdict.reason}"
                return resp
            if status != "safe":
                self.get_logger().info(f"attempt {attempt}: {cid} {verdict.reason}")
                continue
            with self._verdict_cv:  # woken by _on_active
                bound = self._verdict_cv.wait_for(lambda c=cid: self.binding.is_bound(c),
                                                  timeout=self.p["activation_timeout"])
            if bound:
                resp.success = True
                resp.candidate_id, resp.omega = cid, [float(w) for w in omega]
                resp.message = (f"activated {cid} after {attempt} candidate(s): "
                                f"omega {np.round(omega, 4).tolist()}")
                self.get_logger().info(resp.message)
                return resp
            resp.success = False
            resp.message = f"{cid} certified but the controller did not activate it"
            return resp
        resp.success = False
        resp.message = f"no safe candidate in {self.p['max_tries']} tries"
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
            self._stop_rover()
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

    def _episode(self, goal_handle, speed: float, duration: float) -> EpisodeOutcome:
        with self._episode_lock:
            self._abort.clear()   # an abort from an earlier episode must not cut this one
            self._in_episode, self._episode_goal = True, goal_handle
        try:
            active, changes = self._bound()
            if active is None:
                return EpisodeOutcome(False, "no active certified policy")
            try:
                self.learner.check_candidate(active.candidate_id)
            except ValueError as exc:
                return EpisodeOutcome(False, f"episode refused: {exc}")
            start_ns = self._now_ns()
            if self.reset_client is not None:
                if not self.reset_client.wait_for_service(timeout_sec=5.0):
                    return EpisodeOutcome(False, "reset service unavailable")
                reset = self.reset_client.call(ResetRobot.Request())
                if reset is None or not reset.success:
                    return EpisodeOutcome(False, "the reset failed: " + (
                        "no answer" if reset is None else reset.message or "no reason"))
                # from the reset's own time: lock-step's settle time runs from it at once,
                # so this clock may already be later (a busy machine); zero: unknown
                placed = _ns(reset.stamp)
                start_ns = ((placed if placed > 0 else self._now_ns())
                            + round(self.p["reset_settle_time"] * 1e9))
                self._sleep_until(start_ns * 1e-9)
            if goal_handle.is_cancel_requested:  # cancelled before the cancel path saw it
                self._stop_episode(CANCELLED, goal_handle)
            if self._abort.is_set():
                return EpisodeOutcome(False, f"episode aborted before the rover moved "
                                             f"({self._abort_why}); nothing recorded")
            drive = TickDrive(start_ns, speed, round(duration * 1e9),
                              ClearWatch(self._clear_rule(), speed),
                              max_gap_ns=round(self.p["max_tick_gap"] * 1e9))
            with self._episode_lock:
                self._drive = drive
                last = self._pairs.last   # the robot may stand at the start tick already
            if last is not None:
                self._ticks([last])
            next_feedback = quiet_since = time.monotonic()
            seen = drive.last_tick
            tick_timeout, stalled = self.p["tick_timeout"], None
            while (drive.end is None and rclpy.ok(context=self.context)
                   and not self._abort.is_set() and stalled is None):
                if drive.start is not None and time.monotonic() >= next_feedback:
                    next_feedback = time.monotonic() + FEEDBACK_PERIOD
                    self._feedback(goal_handle, RunEpisode.Feedback(
                        time=max(self._now() - drive.start[0] * 1e-9, 0.0),
                        distance=self._meter.distance(self._odom[:2]),
                        pitch=self._meter.pitch))
                if goal_handle.is_cancel_requested:
                    self._stop_episode(CANCELLED, goal_handle)
                quiet = time.monotonic() - quiet_since
                if drive.last_tick != seen:
                    seen, quiet_since = drive.last_tick, time.monotonic()
                elif 0 < tick_timeout <= quiet:
                    stalled = (f"no tick (odometry with a controller state) for {quiet:.0f} "
                               f"s of wall time (tick_timeout {tick_timeout:g} s)"
                               + ("" if drive.start is not None else
                                  ": the drive did not start"))
                elif quiet > TICK_LOG_PERIOD:
                    self.get_logger().warning(
                        f"no tick (odometry with a controller state) for {quiet:.0f} s of "
                        f"wall time: the episode waits (abort_episode or a cancel stops it)",
                        throttle_duration_sec=TICK_LOG_PERIOD)
                self._abort.wait(0.02)
            with self._episode_lock:
                self._drive = None
                self._recording = self._in_episode = False
                operator = self._abort_why if self._abort.is_set() else None
                end_tick = drive.end
            if end_tick is None:
                self._stop_rover()
            end = end_tick.stamp_ns * 1e-9 if end_tick is not None else self._now()
            clear = end_tick.clear if end_tick is not None else None
            aborted = self._abort_reason(operator or stalled, end_tick is None, changes)
            if aborted is None and end_tick is not None:
                aborted = end_tick.aborted      # the robot's clock jumped
            if drive.start is None:
                aborted = aborted or "the drive did not start"
            end_xy = end_tick.pose[:2] if end_tick is not None else self._odom
            try:
                if drive.start is None or end_xy is None:
                    raise ValueError("the drive did not start")
                m = self._meter.finish(end_xy[:2], speed, duration, clear)
            except ValueError as exc:
                m, aborted = None, aborted or f"odometry: {exc}"
            if aborted is None:
                aborted = self._meter.abort_reason(end, self.p["max_safe_pose_time"])
            return record_real_episode(self.learner, active.candidate_id, active.omega, m,
                                       aborted)
        finally:
            with self._episode_lock:
                self._recording = self._in_episode = False
                self._episode_goal = None
                self._clear = None
                self._drive = None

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

    def _clear_rule(self) -> ClearRule:
        p = self.p
        return ClearRule(distance=p["clear_distance"], settle_time=p["clear_settle_time"],
                         steady_pitch=p["clear_steady_pitch"],
                         steady_flipper=p["clear_steady_flipper"],
                         steady_speed=p["clear_steady_speed"])

    def abort_episode(self, req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        """Stop the running episode; it is recorded as aborted and left out of updates."""
        if not self._stop_episode(OPERATOR):
            resp.success, resp.message = False, "no episode is running"
            return resp
        resp.success, resp.message = True, "episode aborted by the operator"
        return resp

    def cancel_episode(self, goal_handle) -> CancelResponse:
        """A cancelled ``~/run_episode`` goal: its episode stops as abort_episode stops it
        (one that has not started yet stops before the rover moves)."""
        self._stop_episode(CANCELLED, goal_handle)
        return CancelResponse.ACCEPT

    def _stop_episode(self, why: str, goal_handle=None) -> bool:
        """Stop the running episode (only if it is ``goal_handle``'s, when given): the
        rover stops at once, the episode is recorded as aborted ``why``. False if there is
        no such episode (an abort is acknowledged only for one not yet judged)."""
        with self._episode_lock:
            if not self._in_episode or (goal_handle is not None
                                        and goal_handle is not self._episode_goal):
                return False
            if not self._abort.is_set():
                self._abort_why = why
                self._abort.set()
        return True

    def _publish_episode(self, rec: EpisodeRecord) -> None:
        try:
            self.episode_pub.publish(episode_to_msg(rec))
        except Exception:
            if rclpy.ok(context=self.context):
                raise
            # shut down mid-episode: the record is on disk, there is nobody to tell

    def _feedback(self, goal_handle,
                  feedback: RunEpisode.Feedback | LearnInSim.Feedback) -> None:
        """Publish a goal's feedback; after a shutdown there is nobody to send it to."""
        try:
            goal_handle.publish_feedback(feedback)
        except Exception:
            if rclpy.ok(context=self.context):
                raise

    def _stop_rover(self) -> None:
        """Zero velocity; after a shutdown there is no context left to send it with."""
        try:
            self.cmd_pub.publish(Twist())
        except Exception:
            if rclpy.ok(context=self.context):
                raise

    def _abort_reason(self, operator: str | None, cut_short: bool,
                      changes: int) -> str | None:
        """Why the episode that just ended does not count (before its measurement)."""
        if operator is not None:
            return operator
        if cut_short:
            return "interrupted: the node shut down during the episode"
        if self._bound()[1] != changes:
            return "the certified policy was not the active one throughout (see the log)"
        return None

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
        from creps_ros.safety.evaluator import CautiousEvaluator

        def stop() -> bool:
            return goal_handle.is_cancel_requested or not rclpy.ok(context=self.context)

        last: list = []   # the last finished iteration's record
        with CautiousEvaluator(obstacle=self.p["sim_obstacle"], executor="process",
                               workers=self.p["sim_workers"]) as ev:
            def progress(done: int, total: int) -> None:
                self._progress(LearnerProgress.PHASE_SIM, iteration=self.learner.iteration,
                               done=done, total=total)
                self._feedback(goal_handle, sim_feedback(
                    self.learner.iteration, done, total, last[-1] if last else None))
                if stop():
                    raise StopPhase  # the iteration under way is given up

            def batch(omegas, contexts):
                return ev.evaluate_batch(omegas, progress=progress)

            def on_iter(rec) -> None:
                last[:] = [rec]
                self._progress(LearnerProgress.PHASE_SIM, iteration=rec.iteration,
                               finished_iteration=True, mean_reward=rec.mean_reward,
                               mean_constraints=rec.mean_constraints,
                               status=str(rec.result.status))
                self._publish_policy()
                self._feedback(goal_handle, sim_feedback(
                    self.learner.iteration, 0, samples * len(ev.variants), rec))
                self.get_logger().info(
                    f"sim iteration {rec.iteration}: mean reward {rec.mean_reward:.3f}, "
                    f"mean safety {rec.mean_constraints[0]:.2f}, {rec.result.status}")

            return self.learner.learn_in_sim(batch, iterations, on_iter, should_stop=stop,
                                             n_samples=samples)


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def main(args: list[str] | None = None) -> int:
    return run_node(LearnerNode, "learner", args,
                    (ValueError, StateError, ConfigError, KeyFileError, FileNotFoundError),
                    threads=4, specs=PARAMS, summary=__doc__.split("\n\n")[0])


if __name__ == "__main__":
    raise SystemExit(main())
