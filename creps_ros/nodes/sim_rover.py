"""sim_rover: the PyBullet rover as the robot — the embedded default of the package.

Publishes ``/clock`` (sim time; ``real_time_factor`` > 1 runs faster than real
time), ``imu`` (sensor_msgs/Imu), ``odom`` (nav_msgs/Odometry, base_link in the
``odom`` frame), ``joint_states`` (the four flipper joints), ``points``
(sensor_msgs/PointCloud2 from the simulated laser, in the ``laser`` frame),
``unsafe_events`` (creps_ros_interfaces/UnsafeEvent: the first unsafe event the robot actually
experiences after each reset — tip-over, hard hit, scanner or self contact), and the frames
as tf2 has them: ``/tf`` (tf2_msgs/TFMessage: ``odom -> base_link`` with the pose and stamp
of each odometry message) and ``/tf_static`` (``base_link -> laser``, the simulator's laser
mount; transient local, once at start-up).
Follows ``cmd_vel`` (linear.x; turning is not modelled: tracks share one speed; clipped to
``max_speed``, a non-finite one stops the tracks) and ``flipper_position_controller/commands``
(joint order from ``joint_names``; clipped to the joint limits), each with a throttled
warning when a command is changed. The robot itself is :class:`creps_ros.sim.robot.SimulatedRobot`.
``~/reset`` (creps_ros_interfaces/ResetRobot) puts the robot back in front of the obstacle
and answers with the simulated time at which it did.

Time (``lockstep``): free-running, a wall-clock timer steps the physics every
``control_dt / real_time_factor`` and never waits for anyone, so what the controller and the
learner do lands on whichever tick their threads happen to see (an outcome changes with the
machine's load). In lock-step (:mod:`creps_ros.sim.lockstep`) a step waits for the
controller's answer to the last tick (its ``flipper_controller/state`` stamped with the
tick's time: the command in it is applied ``command_latency`` later; the command topic is
not read) and, during an episode, for the driver's next ``cmd_vel``; after a reset time runs
``settle_time`` and then holds until a drive command, and a zero speed holds it until the
next reset. ``real_time_factor`` is then only a cap. IMU, odometry and joint states go out
on every control step, scans every ``control rate / scan_rate`` steps counted from the
reset, all stamped with the tick's exact time. A missing answer stalls the simulation: the
tick's messages are sent again every second (duplicates are ignored by their stamps) and
after ``stall_grace`` wall seconds a warning says what is missing.

What the robot is (``world``): by default the stated real world of
config/real_world.yaml, outside the gate's model family (physics rate, a pallet as
built, the controller's own octomap, its own physical parameters), so there is a reality gap to
cross, as on the real robot; ``draw`` is a seeded draw inside the gate's ranges,
``nominal`` the gate's nominal model.
"""

from __future__ import annotations

import math
import time

import numpy as np
from builtin_interfaces.msg import Time
from creps_ros_interfaces.msg import ControllerState
from creps_ros_interfaces.msg import UnsafeEvent as UnsafeEventMsg
from creps_ros_interfaces.srv import ResetRobot
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_system_default,
)
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState, PointCloud2
from std_msgs.msg import Float64MultiArray, Header
from tf2_msgs.msg import TFMessage

from creps_ros.common.stamps import ns_of
from creps_ros.nodes.conversions import points_to_cloud, tf_message
from creps_ros.nodes.fields import time_msg, time_msg_ns
from creps_ros.nodes.params import ParamSpec, declare
from creps_ros.nodes.runtime import run_node
from creps_ros.nodes.topic_messages import unsafe_event
from creps_ros.perception.frame_tree import (
    BASE_LINK,
    LASER,
    ODOM,
    mount_transform,
    odometry_transform,
)
from creps_ros.sim.lockstep import Lockstep
from creps_ros.sim.real_world import WORLDS
from creps_ros.sim.robot import SimulatedRobot

JOINTS = ["front_left_flipper_j", "front_right_flipper_j", "rear_left_flipper_j",
          "rear_right_flipper_j"]

PARAMS = [
    ParamSpec("sim_config", "", "simulator YAML (empty: the package's config/sim.yaml)",
              read_only=True),
    ParamSpec("obstacle", "pallet", "obstacle preset in front of the robot", read_only=True),
    ParamSpec("seed", 7, "seed of the physical-parameter draw and start poses", 0, 2**31 - 1,
              read_only=True),
    ParamSpec("world", "real", "what the robot is: real (config/real_world.yaml, outside "
              "the gate's model family), draw (inside the gate's ranges), nominal (the "
              "gate's nominal model: no reality gap)", read_only=True, choices=WORLDS),
    ParamSpec("world_config", "", "real-world YAML (empty: the package's "
              "config/real_world.yaml)", read_only=True),
    ParamSpec("real_time_factor", 1.0, "simulated seconds per wall second (lock-step: the "
              "most, a busy machine gets less)", 0.05, 20.0, read_only=True),
    ParamSpec("lockstep", False, "lock-step time: a step waits for the controller's answer "
              "to the last tick and, during an episode, the driver's cmd_vel (outcomes "
              "independent of the machine's load); false: a wall-clock timer", read_only=True),
    ParamSpec("command_latency", 0.025, "lock-step: sensor-to-actuation latency of the "
              "controller's commands [sim s], rounded to control steps (added to the "
              "world's actuation delay)", 0.0, 0.5, read_only=True),
    ParamSpec("settle_time", 0.5, "lock-step: after a reset time runs this long, then holds "
              "until a drive command [sim s]; equal to the driver's wait after a reset (the "
              "learner's reset_settle_time)", 0.025, 10.0, read_only=True),
    ParamSpec("stall_grace", 5.0, "lock-step: an answer missing for this long [wall s] is "
              "logged (the simulation keeps waiting)", 0.1, 3600.0, read_only=True),
    ParamSpec("scan_rate", 10.0, "laser scans per simulated second", 0.5, 50.0),
    ParamSpec("pace_period", 30.0, "how often the real-time factor reached is logged [s of "
              "wall time] (0: never)", 0.0, 3600.0, read_only=True),
    ParamSpec("imu_rate", 40.0, "IMU and odometry messages per simulated second (at most "
              "the control rate of the simulator; lock-step: every control step)", 1.0,
              1000.0),
    ParamSpec("joint_names", JOINTS, "flipper joints in command order", read_only=True),
    ParamSpec("command_timeout", 0.5, "cmd_vel older than this [sim s] stops the tracks",
              0.01, 10.0, read_only=True),
    ParamSpec("max_accel", 1.0, "track acceleration limit [m/s^2]", 0.01, 20.0,
              read_only=True),
    ParamSpec("max_speed", 1.0, "fastest track speed [m/s]; faster cmd_vel is clipped",
              0.01, 10.0, read_only=True),
]

#: minimum time between two log lines about one kind of refused command [s]
WARN_PERIOD = 5.0
#: lock-step: a tick's messages are sent again after this long without its answer [wall s]
RESEND_PERIOD = 1.0
#: tf2's static-transform QoS: the last message kept for every later subscriber
TF_STATIC_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)


class SimRover(Node):
    def __init__(self, *, context: Context | None = None) -> None:
        super().__init__("sim_rover", context=context)
        p = self.p = declare(self, PARAMS)
        self.robot = SimulatedRobot(
            obstacle=p["obstacle"], sim_config=p["sim_config"] or None, seed=p["seed"],
            world=p["world"], world_config=p["world_config"] or None,
            command_timeout=p["command_timeout"],
            max_accel=p["max_accel"], max_speed=p["max_speed"])
        self.front_mask = np.array(["front" in j for j in p["joint_names"]])
        self._last_scan = self._last_imu = -1e9
        q = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.clock_pub = self.create_publisher(Clock, "/clock", 10)
        # REP-2003: a driver publishes its sensors with the system default (reliable), so
        # a reliable subscriber (RViz, ros2 topic echo) and a sensor-data (best-effort)
        # one both match; the graph's own nodes subscribe best-effort
        self.imu_pub = self.create_publisher(Imu, "imu", qos_profile_system_default)
        self.odom_pub = self.create_publisher(Odometry, "odom", qos_profile_system_default)
        self.joint_pub = self.create_publisher(JointState, "joint_states", 10)
        self.points_pub = self.create_publisher(PointCloud2, "points",
                                                qos_profile_system_default)
        self.event_pub = self.create_publisher(UnsafeEventMsg, "unsafe_events", q)
        # absolute, as tf2 listens (remappable: -r /tf:=/robot2/tf)
        self.tf_pub = self.create_publisher(TFMessage, "/tf", 100)
        self.tf_static_pub = self.create_publisher(TFMessage, "/tf_static", TF_STATIC_QOS)
        self.tf_static_pub.publish(tf_message([mount_transform(
            self.robot.laser_mount, stamp_ns=int(round(self.robot.time * 1e9)))]))
        self.create_subscription(Twist, "cmd_vel", self.cmd_vel_callback, 10)
        self.create_subscription(Float64MultiArray, "flipper_position_controller/commands",
                                 self.flipper_callback, 10)
        self.create_service(ResetRobot, "~/reset", self.reset_callback)
        self.lockstep: Lockstep | None = None
        step = self.step_callback
        if p["lockstep"]:
            dt = self.robot.control_dt
            self.lockstep = Lockstep(int(round(dt * 1e9)), max(1, round(p["settle_time"] / dt)),
                                     round(p["command_latency"] / dt))
            self._tick_msgs: list = []
            self._waiting_since = self._sent_at = self._stepped_at = time.monotonic()
            self._min_period = dt / p["real_time_factor"]
            self.create_subscription(ControllerState, "flipper_controller/state",
                                     self.answer_callback, q)
            step = self.lockstep_callback
        self.create_timer(self.robot.control_dt / p["real_time_factor"], step)
        # how fast the simulation really runs (a busy machine falls behind the asked factor)
        self._pace = (time.monotonic(), self.robot.time)
        self.get_logger().info(
            f"sim rover up on '{p['obstacle']}' ({self.robot.description}); control step "
            f"{self.robot.control_dt * 1e3:.0f} ms at x{p['real_time_factor']:g} real time"
            + (f" at most, lock-step (command latency "
               f"{self.lockstep.latency_ticks * self.robot.control_dt * 1e3:.0f} ms, settle "
               f"{self.lockstep.settle_ticks * self.robot.control_dt:g} s)"
               if self.lockstep else ", free-running"))

    # ------------------------------------------------------------- callbacks

    def _warn(self, reason: str | None) -> None:
        if reason is not None:
            self.get_logger().warning(reason, throttle_duration_sec=WARN_PERIOD)

    def cmd_vel_callback(self, msg: Twist) -> None:
        speed = float(msg.linear.x)
        self._warn(self.robot.command_speed(speed))
        if self.lockstep is not None:
            self._warn(self.lockstep.on_drive(speed))
            self.lockstep_callback()

    def answer_callback(self, msg: ControllerState) -> None:
        """Lock-step: the controller's state stamped with a tick is its answer to it."""
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        front, rear = float(msg.front), float(msg.rear)
        if not (math.isfinite(front) and math.isfinite(rear)):
            self._warn(f"ignored a controller answer with command ({front}, {rear})")
            return
        if self.lockstep.on_answer(stamp, front, rear):
            self.lockstep_callback()

    def flipper_callback(self, msg: Float64MultiArray) -> None:
        if self.lockstep is not None:
            return  # lock-step applies the command of the answer, after command_latency
        data = np.asarray(msg.data, dtype=float)
        if data.shape != self.front_mask.shape or not np.all(np.isfinite(data)):
            self._warn(f"ignored flipper command {list(msg.data)[:8]}: need "
                       f"{self.front_mask.size} finite values")
            return
        self._warn(self.robot.command_flippers(float(data[self.front_mask].mean()),
                                               float(data[~self.front_mask].mean())))

    def _report_pace(self, wall0: float, sim0: float, t: float) -> None:
        now = time.monotonic()
        factor = (t - sim0) / (now - wall0)
        self._pace = (now, t)
        self.get_logger().info(
            f"simulated {t - sim0:.1f} s in {now - wall0:.1f} s: x{factor:.2f} real time "
            f"(asked x{self.p['real_time_factor']:g})")

    def reset_callback(self, req: ResetRobot.Request, resp: ResetRobot.Response):
        """The answer carries the time of the reset: in lock-step the settle time runs from
        it at once, so a learner reading its own clock as the answer comes would see a
        later tick on a busy machine."""
        self.robot.reset()
        if self.lockstep is not None:
            self.lockstep.on_reset()
            resp.stamp = time_msg_ns(self.lockstep.stamp_ns)
        else:
            resp.stamp = time_msg(self.robot.time)
        resp.success, resp.message = True, "robot placed in front of the obstacle"
        return resp

    def step_callback(self) -> None:
        robot, p = self.robot, self.p
        robot.step()
        t = robot.time
        wall0, sim0 = self._pace
        if p["pace_period"] > 0 and time.monotonic() - wall0 >= p["pace_period"]:
            self._report_pace(wall0, sim0, t)
        self.clock_pub.publish(Clock(clock=time_msg(t)))
        if t - self._last_imu >= 1.0 / p["imu_rate"] - 1e-9:
            self._last_imu = t
            self._publish_state(t)
        if t - self._last_scan >= 1.0 / p["scan_rate"] - 1e-9:
            self._last_scan = t
            self.points_pub.publish(points_to_cloud(robot.scan(), Header(
                stamp=time_msg(t), frame_id=LASER)))
        self._publish_event()

    def lockstep_callback(self) -> None:
        """Lock-step: one step when the last tick is answered (see the module docstring);
        from the timer and as soon as an answer completes a tick, at most one step per
        ``control_dt / real_time_factor`` of wall time."""
        ls, robot, p = self.lockstep, self.robot, self.p
        now = time.monotonic()
        if ls.tick < 0:
            ls.first_tick()
            self._publish_tick(scan=True)
            return
        if not ls.can_step():
            if ls.stalled_on_answer:
                if now - self._sent_at >= RESEND_PERIOD:   # e.g. sent before discovery
                    self._sent_at = now
                    for pub, msg in self._tick_msgs:
                        pub.publish(msg)
                if now - self._waiting_since >= p["stall_grace"]:
                    self.get_logger().warning(
                        f"lock-step: simulated time stands at {ls.stamp_ns * 1e-9:.3f} s "
                        f"waiting {now - self._waiting_since:.0f} s (wall) for "
                        + " and ".join(ls.missing()), throttle_duration_sec=WARN_PERIOD)
            else:
                self._waiting_since = now
            return
        if now - self._stepped_at < 0.8 * self._min_period:
            return   # the real-time factor's cap; the timer steps next
        self._stepped_at = now
        apply = ls.step()
        if apply is not None:
            self._warn(robot.command_flippers(*apply))
        robot.step()
        self._waiting_since = now
        wall0, sim0 = self._pace
        if p["pace_period"] > 0 and now - wall0 >= p["pace_period"]:
            self._report_pace(wall0, sim0, robot.time)
        # the event first: it reaches the learner before the tick it belongs to ends
        self._publish_event()
        every = max(1, round(1.0 / (p["scan_rate"] * robot.control_dt)))
        self._publish_tick(scan=(ls.since_reset - 1) % every == 0)

    def _publish_tick(self, scan: bool) -> None:
        """Lock-step: the tick's sensors, all stamped with its exact time (kept for a
        resend)."""
        stamp = time_msg_ns(self.lockstep.stamp_ns)
        self._sent_at = time.monotonic()
        msgs = [(self.clock_pub, Clock(clock=stamp))]
        if scan:
            msgs.append((self.points_pub, points_to_cloud(self.robot.scan(), Header(
                stamp=stamp, frame_id=LASER))))
        msgs += self._state_msgs(stamp)
        self._tick_msgs = msgs
        for pub, msg in msgs:
            pub.publish(msg)
            if pub is self.odom_pub:
                self._publish_tf(msg)   # not resent: tf2 warns about repeated stamps

    def _publish_event(self) -> None:
        event = self.robot.new_unsafe_event()
        if event is not None:
            self.event_pub.publish(unsafe_event(event))
            self.get_logger().warning(f"unsafe event: {event['cause']} ({event['value']:.3g}) "
                                      f"at {event['episode_time']:.2f} s")

    def _publish_state(self, t: float) -> None:
        for pub, msg in self._state_msgs(time_msg(t)):
            pub.publish(msg)
            if pub is self.odom_pub:
                self._publish_tf(msg)

    def _publish_tf(self, odom: Odometry) -> None:
        """``odom -> base_link`` on /tf: the odometry message's pose at its stamp."""
        p, o = odom.pose.pose.position, odom.pose.pose.orientation
        self.tf_pub.publish(tf_message([odometry_transform(
            (p.x, p.y, p.z), (o.x, o.y, o.z, o.w), ns_of(odom.header.stamp),
            parent=odom.header.frame_id, child=odom.child_frame_id)]))

    def _state_msgs(self, stamp: Time) -> list:
        """Odometry, joint states and the IMU (last: the controller's tick) of one stamp."""
        r = self.robot.imu()
        imu = Imu(header=Header(stamp=stamp, frame_id=BASE_LINK))
        o = imu.orientation
        o.x, o.y, o.z, o.w = r.orientation
        imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z = (
            r.angular_velocity_body)
        imu.linear_acceleration.x, imu.linear_acceleration.y, imu.linear_acceleration.z = (
            r.specific_force_body)
        odom = Odometry(header=Header(stamp=stamp, frame_id=ODOM), child_frame_id=BASE_LINK)
        pose, tw = odom.pose.pose, odom.twist.twist
        pose.position.x, pose.position.y, pose.position.z = r.position
        pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (
            r.orientation)
        tw.linear.x, tw.linear.y, tw.linear.z = r.velocity_body
        tw.angular.x, tw.angular.y, tw.angular.z = r.angular_velocity_body
        angles = self.robot.joint_angles()
        joints = JointState(
            header=Header(stamp=stamp), name=list(self.p["joint_names"]),
            position=[angles.get(j, math.nan) for j in self.p["joint_names"]])
        return [(self.odom_pub, odom), (self.joint_pub, joints), (self.imu_pub, imu)]

    def destroy_node(self) -> None:
        self.robot.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(SimRover, "sim_rover", args, (ValueError, FileNotFoundError),
                    specs=PARAMS, summary=__doc__.split("\n\n")[0])


if __name__ == "__main__":
    raise SystemExit(main())
