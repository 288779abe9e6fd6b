"""flipper_controller: runs the certified 6-parameter flipper policy on the rover.

Subscribes ``imu``, ``points`` (laser frame), ``odom`` and ``certified_policy`` (gate
certificates); publishes ``flipper_position_controller/commands`` (one angle per joint
in ``joint_names`` order), ``~/state``, ``/diagnostics``, ``~/active_policy``,
``~/certificate_events`` and ``~/markers``; services ``~/enable`` and ``~/reset_map``.
A command goes out on every IMU message and from a watchdog on the steady clock, so stale
inputs drive the flippers to the safe pose; no message stops the node, and its last act
is the safe pose.

This module is wiring: messages in and out, parameters, the command thread and the map
process. Every decision is :class:`creps_ros.control.flipper_loop.FlipperLoop`'s (the
watchdog, certified activation, the tilt shield); lock-step inputs are
:class:`creps_ros.control.lockstep_inputs.LockstepFeed`'s. Topics, clocks, parameters,
threads and what the node refuses: docs/nodes.md, section "flipper_controller".
"""

from __future__ import annotations

import sys
import threading
import time

import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from creps_ros_interfaces.msg import ActivePolicy as ActivePolicyMsg
from creps_ros_interfaces.msg import Certificate as CertificateMsg
from creps_ros_interfaces.msg import CertificateEvent as CertificateEventMsg
from creps_ros_interfaces.msg import ControllerState
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Imu, PointCloud2
from std_msgs.msg import Float64MultiArray, Header
from std_srvs.srv import SetBool, Trigger
from visualization_msgs.msg import MarkerArray

from creps_ros.common.stamps import ns_of
from creps_ros.common.throttle import WarnThrottle
from creps_ros.common.wire import InputError
from creps_ros.control.flipper_loop import (
    ControlOutput,
    FlipperLoop,
    Mode,
    loop_config_from_params,
)
from creps_ros.control.lockstep_inputs import LockstepFeed
from creps_ros.control.map_worker import MapWorker
from creps_ros.control.markers import MarkerGeometry, controller_markers
from creps_ros.control.resend import ResendSchedule
from creps_ros.core.flipper_policy import DEFAULT_LIMITS
from creps_ros.nodes.conversions import cloud_to_points, nonfinite_points
from creps_ros.nodes.fields import time_msg_ns
from creps_ros.nodes.params import ParamSpec, declare
from creps_ros.nodes.runtime import run_node
from creps_ros.nodes.safety_messages import certificate_from_msg
from creps_ros.nodes.topic_messages import (
    active_policy,
    certificate_event,
    controller_diagnostics,
    controller_state,
    marker_array,
)
from creps_ros.safety.certificate import (
    CertificateVerifier,
    KeyFileError,
    load_key,
)

#: seconds a thread may hold the GIL while another waits (CPython default 0.005): bounds
#: how long main-thread Python (the scan handling around the octomap insert) delays the
#: command thread; with 10 Hz scans and the map in this process (map_process false),
#: p99 IMU -> command 2.6 ms at 0.5 ms, 4.6 ms at 5 ms
GIL_SWITCH_INTERVAL = 0.0005

JOINTS = ["front_left_flipper_j", "front_right_flipper_j", "rear_left_flipper_j",
          "rear_right_flipper_j"]

#: parameters applied to a running node (post-set callback); all others are read-only
LIVE_PARAMS = frozenset({"rate_hz", "imu_timeout", "odom_timeout", "points_timeout",
                         "max_probe_offset", "max_imu_stamp_offset", "warn_period",
                         "max_cloud_points"})

PARAMS = [
    ParamSpec("joint_names", JOINTS, "flipper joints in command order; front joints get the "
              "front angle, rear joints the rear angle (by the words front/rear in the name)",
              read_only=True),
    ParamSpec("rate_hz", 50.0, "watchdog rate: commands are re-sent at least this often "
              "(also without IMU; a fast IMU adds none)", 1.0, 1000.0),
    ParamSpec("imu_timeout", 0.2, "IMU older than this [s] -> safe pose", 0.001, 10.0),
    ParamSpec("max_imu_stamp_offset", 1.0, "an IMU message stamped further than this from "
              "the node's clock [s], ahead or behind (a stale driver buffer, a bag played "
              "into the live graph), is refused like a bad value: the safe pose once the "
              "last good one is imu_timeout old; unstamped (zero) messages are not checked; "
              "0: no check", 0.0, 3600.0),
    ParamSpec("odom_timeout", 0.5, "odometry older than this [s] -> safe pose", 0.001, 10.0),
    ParamSpec("points_timeout", 1.0, "point cloud older than this [s] -> safe pose",
              0.001, 30.0),
    ParamSpec("max_probe_offset", 0.05, "the height ahead is used only if it was measured "
              "within this distance [m] of the current probe point (a map process that fell "
              "behind -> safe pose)", 0.001, 1.0),
    ParamSpec("safe_pose", [0.0, 0.0], "flipper angles [rad] (front, rear) used whenever "
              "the policy may not run", read_only=True),
    ParamSpec("shield", True, "the tilt shield: above shield_latch_deg of body tilt (pitch "
              "and roll together, from the IMU orientation) the recovery pose replaces the "
              "policy until the tilt is below shield_release_deg (false: never)",
              read_only=True),
    ParamSpec("shield_latch_deg", 32.0, "body tilt [deg] above which the shield latches "
              "(crossings on sim_rover peak at 19-30 deg, the gate's verdict limit is 38.25, "
              "the ground truth's 45)", 1.0, 89.0, read_only=True),
    ParamSpec("shield_release_deg", 25.0, "body tilt [deg] below which a latched shield "
              "releases (less than shield_latch_deg)", 0.5, 88.0, read_only=True),
    ParamSpec("recovery_pose", [0.0, 0.0], "flipper angles [rad] (front, rear) while the "
              "shield is latched", read_only=True),
    ParamSpec("flipper_limits", list(DEFAULT_LIMITS), "joint limits [rad] (lower, upper) "
              "for both pairs", read_only=True),
    ParamSpec("laser_mount", [0.14, 0.0, 0.16, 0.0, 0.0, 0.0], "laser frame in base_link: "
              "x, y, z [m], roll, pitch, yaw [rad] (tf2 is not on pip)", read_only=True),
    ParamSpec("base_height", 0.092, "height of base_link above the ground under the robot [m]",
              0.0, 1.0, read_only=True),
    ParamSpec("lookahead", 0.20, "terrain height is probed this far in front of the body [m]",
              0.0, 2.0, read_only=True),
    ParamSpec("front_offset", 0.25, "base_link origin to the body front [m]", 0.0, 2.0,
              read_only=True),
    ParamSpec("base_frame", "base_link", "the robot's base frame: frame_id of ~/state and "
              "~/markers", read_only=True),
    ParamSpec("flipper_axle_x", 0.25, "the flipper axles are this far ahead of and behind "
              "base_link [m] (~/markers only)", 0.0, 2.0, read_only=True),
    ParamSpec("flipper_length", 0.35, "flipper axle to tip [m] (~/markers only)", 0.0, 2.0,
              read_only=True),
    ParamSpec("markers_rate_hz", 5.0, "~/markers are published this often [Hz], with the "
              "latest command (0: never)", 0.0, 50.0, read_only=True),
    ParamSpec("map_resolution", 0.02, "octomap voxel size [m]", 0.005, 0.5, read_only=True),
    ParamSpec("map_box_half_extent", 0.8, "the map is kept in a box of this half size [m] "
              "around the sensor (bounded memory and update time)", 0.2, 20.0,
              read_only=True),
    ParamSpec("max_cloud_points", 50000, "a point cloud with more points (width x height) "
              "is dropped before conversion, with a warning (the rover's scans have ~10k; "
              "a 3M-point cloud would hold the main thread for seconds)", 1, 10_000_000),
    ParamSpec("map_process", True, "keep the terrain map (octomap insert and height query, "
              "which hold the GIL for milliseconds) in a child process, so an IMU message "
              "never waits for them; restarted if it dies (height unknown meanwhile). false: "
              "in this process", read_only=True),
    ParamSpec("key_file", "", "HMAC key shared with the safety gate (mode 0600)",
              read_only=True),
    ParamSpec("nonce_file", "", "accepted certificate nonces are kept in this file, so a "
              "captured certificate is refused after a restart too (empty: in memory only)",
              read_only=True),
    ParamSpec("warn_period", 2.0, "minimum time between two warnings of one kind (watchdog, "
              "refused certificate, cloud or scan) [s]; the next says how many were held back",
              0.0, 600.0),
    ParamSpec("diagnostics_period", 1.0, "/diagnostics status of the latest command (mode, "
              "reasons, tilt) at least this often [s]; also at once when the tilt shield "
              "latches or releases", 0.1, 60.0, read_only=True),
    ParamSpec("lockstep", False, "sim_rover's lock-step mode (simulation only): inputs in "
              "stamp order on one thread, ages on the stamps, the map in this process, no "
              "watchdog timer, one command and ~/state (stamped as the IMU) per IMU message",
              read_only=True),
    ParamSpec("start_enabled", True, "run the policy as soon as one is certified (at "
              "start-up; at run time use the ~/enable service)", read_only=True),
]


class FlipperController(Node):
    def __init__(self, *, context: Context | None = None) -> None:
        super().__init__("flipper_controller", context=context)
        p = declare(self, PARAMS)
        self.joint_names = list(p["joint_names"])
        self._is_front = tuple("front" in j for j in self.joint_names)
        if not all(("front" in j) != ("rear" in j) for j in self.joint_names):
            raise ValueError("every joint name must contain exactly one of 'front' / 'rear'")
        cfg = loop_config_from_params(p)
        map_cfg = cfg.map
        if not p["key_file"]:
            raise ValueError("parameter key_file is required (the gate's HMAC key)")
        verifier = CertificateVerifier(load_key(p["key_file"]),
                                       nonce_file=p["nonce_file"] or None)
        # started last among the things that can fail, so a bad config leaves no child
        self._lockstep = bool(p["lockstep"])
        backend = MapWorker(map_cfg, log_error=self.get_logger().error) \
            if p["map_process"] and not self._lockstep else None
        self.loop = FlipperLoop(cfg, verifier, map_backend=backend)
        self._feed = LockstepFeed(self.loop) if self._lockstep else None
        self._dropped_scans = 0                     # main thread
        #: scans with non-finite points (no return) and those points, for /diagnostics
        self._nonfinite_scans = self._nonfinite_points = 0
        self.loop.enabled = bool(p["start_enabled"])
        self.max_cloud_points = int(p["max_cloud_points"])
        #: warnings of one kind at most once per warn_period, on the watchdog's clock
        self.warnings = WarnThrottle(self.get_logger().warning, p["warn_period"],
                                     self._watch_time)
        self._warn = self.warnings.warn
        self._schedule = ResendSchedule(1.0 / p["rate_hz"])  # command thread only
        self._pending_period: float | None = None   # main thread -> command thread
        self._clock = self.get_clock()              # certificates only (sim time possible)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)  # the watchdog's timer
        self._cmd_msg = Float64MultiArray()         # reused: command thread only
        self.base_frame = str(p["base_frame"])
        self._marker_geometry = MarkerGeometry(
            front_offset=p["front_offset"], lookahead=p["lookahead"],
            base_height=p["base_height"], axle_x=p["flipper_axle_x"],
            flipper_length=p["flipper_length"])
        self._last_output: ControlOutput | None = None  # command thread -> markers timer

        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             reliability=ReliabilityPolicy.RELIABLE)
        self.cmd_pub = self.create_publisher(
            Float64MultiArray, "flipper_position_controller/commands", 10)
        self.state_pub = self.create_publisher(ControllerState, "~/state", 10)
        self.policy_pub = self.create_publisher(ActivePolicyMsg, "~/active_policy", latched)
        self.event_pub = self.create_publisher(CertificateEventMsg, "~/certificate_events", 10)
        self.marker_pub = self.create_publisher(MarkerArray, "~/markers", 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(p["diagnostics_period"], self.diagnostics_callback,
                          clock=self._steady)
        self._marker_period = 1.0 / p["markers_rate_hz"] if p["markers_rate_hz"] > 0 else 0.0
        if self._marker_period:
            self.create_timer(self._marker_period, self.markers_callback, clock=self._steady)
        self.create_subscription(Odometry, "odom", self.odom_callback, qos_profile_sensor_data)
        self.create_subscription(PointCloud2, "points", self.points_callback,
                                 qos_profile_sensor_data)
        if self._lockstep:  # after odom and points: the IMU closes a tick
            self.create_subscription(Imu, "imu", self.imu_callback, qos_profile_sensor_data)
        self.create_subscription(CertificateMsg, "certified_policy", self.certificate_callback,
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.create_service(SetBool, "~/enable", self.enable_callback)
        self.create_service(Trigger, "~/reset_map", self.reset_map_callback)
        self._destroyed = False
        self._command_error: BaseException | None = None
        self._command_failed = self.create_guard_condition(self._reraise_command_error)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self.get_logger().info(
            f"flipper controller up: joints {self.joint_names}, safe pose {cfg.safe_pose}, "
            f"waiting for a certified policy")
        self._start_command_path()

    def _now(self) -> float:
        """The ROS clock (sim time with ``use_sim_time``): certificates only."""
        return self._clock.now().nanoseconds * 1e-9

    @staticmethod
    def _watch_time() -> float:
        """The watchdog's clock: steady, always advancing, whatever ``use_sim_time``."""
        return time.monotonic()

    def _apply_parameters(self, params: list[Parameter]) -> None:
        """Main thread, after a successful set: apply every changed live parameter (the
        others are read-only and never get here)."""
        timeouts = {}
        for param in params:
            name, value = param.name, param.value
            if name in ("imu_timeout", "odom_timeout", "points_timeout", "max_probe_offset",
                        "max_imu_stamp_offset"):
                timeouts[name] = float(value)
            elif name == "warn_period":
                self.warnings.period = float(value)
            elif name == "max_cloud_points":
                self.max_cloud_points = int(value)
            elif name == "rate_hz":
                self._pending_period = 1.0 / float(value)
                self._period_changed.trigger()  # the command thread owns the timer
        if timeouts:
            self.loop.reconfigure(**timeouts)
        applied = [f"{p.name}={p.value}" for p in params if p.name in LIVE_PARAMS]
        if applied:
            self.get_logger().info("applied " + ", ".join(applied))

    # ------------------------------------------------------------- command thread

    def _start_command_path(self) -> None:
        """The IMU subscription and the watchdog timer on a helper node with its own
        executor thread (see the module docstring)."""
        self._cmd_node = Node(
            f"_{self.get_name()}_imu", namespace=self.get_namespace(), context=self.context,
            use_global_arguments=False, enable_rosout=False, start_parameter_services=False,
            parameter_overrides=[Parameter("start_type_description_service", value=False)])
        self._watchdog_timer = None
        if not self._lockstep:  # lock-step: the IMU on the main thread, no watchdog timer
            self._cmd_node.create_subscription(Imu, self.resolve_topic_name("imu"),
                                               self.imu_callback, qos_profile_sensor_data)
            self._watchdog_timer = self._cmd_node.create_timer(
                self._schedule.tick_period, self.watchdog_callback, clock=self._steady)
        self._period_changed = self._cmd_node.create_guard_condition(self._set_period)
        self._cmd_executor = SingleThreadedExecutor(context=self.context)
        self._cmd_executor.add_node(self._cmd_node)
        self._cmd_thread = threading.Thread(target=self._spin_command_path,
                                            name="flipper_commands", daemon=True)
        self._cmd_thread.start()

    def _set_period(self) -> None:
        """Command thread: a new ``rate_hz`` takes effect now (the next tick one new tick
        period from now)."""
        period, self._pending_period = self._pending_period, None
        if period is None or self._watchdog_timer is None:
            return
        self._schedule.set_period(period)
        self._watchdog_timer.timer_period_ns = int(round(self._schedule.tick_period * 1e9))
        self._watchdog_timer.reset()

    def _spin_command_path(self) -> None:
        try:
            self._cmd_executor.spin()
        except ExternalShutdownException:
            pass
        except Exception as exc:  # handed to the main thread, which re-raises it
            if rclpy.ok(context=self.context):
                self._command_error = exc
                self._command_failed.trigger()

    def _reraise_command_error(self) -> None:
        """Main thread: a failure on the command thread stops the node like a failure of
        any other callback (the process exits with the traceback)."""
        if self._command_error is not None:
            raise self._command_error

    def destroy_node(self) -> None:
        """Stop the command thread, send the safe pose as the last command, release all
        (a second call does nothing)."""
        if self._destroyed:
            return
        self._destroyed = True
        self._cmd_executor.shutdown(timeout_sec=1.0)
        self._cmd_thread.join(2.0)
        self._send_safe_pose()
        self._cmd_node.destroy_node()
        self.loop.close()
        super().destroy_node()

    def _send_safe_pose(self) -> None:
        """The safe pose on the command topic and up to 0.5 s for it to be acknowledged,
        if the ROS context still allows it (not after a signal shut it down)."""
        if not rclpy.ok(context=self.context):
            return
        front, rear = self.loop.config.safe_pose
        try:
            self.cmd_pub.publish(Float64MultiArray(
                data=[front if f else rear for f in self._is_front]))
            self.cmd_pub.wait_for_all_acked(Duration(seconds=0.5))
        except Exception as exc:  # stopping anyway: must not hide the error that stops us
            self.get_logger().error(f"could not send the safe pose on exit: {exc!r}")

    # ------------------------------------------------------------- callbacks

    def imu_callback(self, msg: Imu) -> None:
        """Command thread (lock-step: main thread)."""
        if self._feed is not None:
            o = msg.orientation
            return self._lockstep_outputs(self._feed.on_imu(ns_of(msg.header.stamp),
                                                            (o.x, o.y, o.z, o.w)))
        now = self._watch_time()
        o = msg.orientation
        stamp = ns_of(msg.header.stamp)   # unstamped (zero): judged by arrival only
        offset = None if stamp == 0 else stamp * 1e-9 - self._now()
        refused = self.loop.on_imu(now, (o.x, o.y, o.z, o.w), offset)
        if refused is not None:
            self._warn("imu", f"{refused}; the last good pitch is used until it is "
                       f"imu_timeout old")
        self._publish(self.loop.step(now), now)

    def odom_callback(self, msg: Odometry) -> None:
        p, o = msg.pose.pose.position, msg.pose.pose.orientation
        if self._feed is not None:
            return self._lockstep_outputs(self._feed.on_odom(
                ns_of(msg.header.stamp), (p.x, p.y, p.z), (o.x, o.y, o.z, o.w)))
        self.loop.on_odom(self._watch_time(), (p.x, p.y, p.z), (o.x, o.y, o.z, o.w))

    def points_callback(self, msg: PointCloud2) -> None:
        n_points = int(msg.width) * int(msg.height)
        if n_points > self.max_cloud_points:  # before any conversion
            self._warn("cloud_size", f"dropped a point cloud of {n_points} points "
                       f"(max_cloud_points {self.max_cloud_points})")
            return
        try:
            pts = cloud_to_points(msg)
        except InputError as exc:
            self._warn("cloud", f"dropped a malformed point cloud: {exc}")
            return
        # a non-dense cloud marks the beams without a return non-finite (the rover's own
        # laser does, thousands per scan): counted on /diagnostics, not a warning; a cloud
        # that says it is dense and is not is malformed input
        bad = nonfinite_points(pts)
        if bad:
            self._nonfinite_scans += 1
            self._nonfinite_points += bad
            if msg.is_dense:
                self._warn("nan_points", f"a point cloud marked dense holds {bad} non-finite "
                           f"points of {len(pts)} (they are dropped)")
        if self._feed is not None:
            return self._lockstep_outputs(self._feed.on_points(ns_of(msg.header.stamp), pts))
        try:
            self.loop.on_points(self._watch_time(), pts)
        except ValueError as exc:  # e.g. the sensor outside the octree's range
            self._warn("map_insert", f"scan not inserted into the terrain map: {exc}")
            return
        skipped = getattr(self.loop.map, "dropped_scans", 0)
        if skipped > self._dropped_scans:
            self._dropped_scans = skipped
            self._warn("map_behind", f"terrain map process behind: {skipped} scans skipped "
                       f"so far (the newest is kept)")

    def certificate_callback(self, msg: CertificateMsg) -> None:
        now = self._now()
        ok, reason = self.loop.offer_certificate(certificate_from_msg(msg), now)
        if ok:
            cert = self.loop.certificate
            event = certificate_event(now, True, reason, cert.candidate_id, cert.omega)
            self.get_logger().info(f"certificate accepted: {reason}, omega {list(cert.omega)}")
            self.policy_pub.publish(active_policy(cert.candidate_id, cert.omega,
                                                  cert.model_id, now))
        else:
            event = certificate_event(now, False, reason)
            self._warn("certificate", f"certificate rejected ({reason}); keeping the "
                       f"previous policy")
        self.event_pub.publish(event)

    def watchdog_callback(self) -> None:
        """Command thread: a timer tick; sends when the schedule says a command is due."""
        now = self._watch_time()
        if self._schedule.tick(now):
            self._publish(self.loop.step(now), now)

    def markers_callback(self) -> None:
        """Main thread: the markers of the latest command (none before the first)."""
        out = self._last_output
        if out is None:
            return
        header = Header(stamp=self._clock.now().to_msg(), frame_id=self.base_frame)
        self.marker_pub.publish(marker_array(
            controller_markers(out, self._marker_geometry), header, self.get_name(),
            lifetime=3.0 * self._marker_period))

    def diagnostics_callback(self) -> None:
        """Main thread (and the command thread at a shield latch or release): the latest
        command's mode, reasons and tilt on /diagnostics."""
        self.diag_pub.publish(controller_diagnostics(
            self._last_output, self.get_name(), Header(stamp=self._clock.now().to_msg()),
            extra=(("scans_with_nonfinite_points", str(self._nonfinite_scans)),
                   ("nonfinite_points_dropped", str(self._nonfinite_points)))))

    def enable_callback(self, req: SetBool.Request, resp: SetBool.Response):
        self.loop.enabled = bool(req.data)
        resp.success = True
        resp.message = "enabled" if req.data else "disabled: flippers held at the safe pose"
        self.get_logger().info(resp.message)
        return resp

    def reset_map_callback(self, req: Trigger.Request, resp: Trigger.Response):
        self.loop.reset_map()  # with map_process: queued, the child clears its map next
        resp.success, resp.message = True, "terrain map cleared"
        return resp

    # ------------------------------------------------------------- output

    def _lockstep_outputs(self, outputs: list) -> None:
        """Lock-step (main thread): publish the answers to the ticks just completed."""
        for problem in self._feed.take_problems():
            self._warn("lockstep", problem)
        for tick in outputs:
            stamp = tick.stamp_ns
            self._publish(tick.output, stamp * 1e-9, time_msg_ns(stamp))

    def _publish(self, out: ControlOutput, now: float, stamp: TimeMsg | None = None) -> None:
        """Command thread: the command first, then the state (off the latency path),
        stamped ``stamp`` (lock-step: the IMU's) or now on the ROS clock."""
        front, rear = out.front, out.rear
        msg = self._cmd_msg
        msg.data = [front if f else rear for f in self._is_front]
        self.cmd_pub.publish(msg)
        self.state_pub.publish(controller_state(out, Header(
            stamp=stamp if stamp is not None else self._clock.now().to_msg(),
            frame_id=self.base_frame)))
        last, self._last_output = self._last_output, out
        self._schedule.sent(now)
        shield_moved = (out.mode is Mode.SHIELD) != (last is not None
                                                     and last.mode is Mode.SHIELD)
        if shield_moved:  # rare: at once, not at the next diagnostics period
            self.diagnostics_callback()
            if out.mode is Mode.SHIELD:
                self.get_logger().error(f"recovery pose {out.front:.3f}, {out.rear:.3f}: "
                                        + "; ".join(out.reasons))
            else:
                self.get_logger().warning(f"tilt shield released at {out.tilt:.1f} deg: "
                                          f"{out.mode}")
        elif out.mode is Mode.SHIELD:
            self._warn("shield", "recovery pose: " + "; ".join(out.reasons))
        elif out.reasons and out.reasons != ("no certified policy",):
            self._warn("watchdog", "safe pose: " + "; ".join(out.reasons))


def main(args: list[str] | None = None) -> int:
    sys.setswitchinterval(GIL_SWITCH_INTERVAL)
    return run_node(FlipperController, "flipper_controller", args, (ValueError, KeyFileError),
                    specs=PARAMS, summary=__doc__.split("\n\n")[0])


if __name__ == "__main__":
    raise SystemExit(main())
