"""sim_rover: the PyBullet rover as the robot — the embedded default of the package.

Publishes ``/clock`` (sim time; ``real_time_factor`` > 1 runs faster than real
time), ``imu`` (sensor_msgs/Imu), ``odom`` (nav_msgs/Odometry, base_link in the
``odom`` frame), ``joint_states`` (the four flipper joints), ``points``
(sensor_msgs/PointCloud2 from the simulated laser, in the ``laser`` frame) and
``unsafe_events`` (creps_ros_interfaces/UnsafeEvent: the first unsafe event the robot actually
experiences after each reset — tip-over, hard hit, scanner or self contact).
Follows ``cmd_vel`` (linear.x; turning is not modelled: tracks share one speed; clipped to
``max_speed``, a non-finite one stops the tracks) and ``flipper_position_controller/commands``
(joint order from ``joint_names``; clipped to the joint limits), each with a throttled
warning when a command is changed. The robot itself is :class:`creps_ros.sim.robot.SimulatedRobot`.
``~/reset`` (std_srvs/Trigger) puts the robot back in front of the obstacle.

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
from creps_ros_interfaces.msg import UnsafeEvent
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState, PointCloud2
from std_msgs.msg import Float64MultiArray, Header
from std_srvs.srv import Trigger

from creps_ros.nodes.conversions import points_to_cloud
from creps_ros.nodes.params import ParamSpec, declare
from creps_ros.nodes.runtime import run_node
from creps_ros.nodes.topic_messages import unsafe_event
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
    ParamSpec("real_time_factor", 1.0, "simulated seconds per wall second", 0.05, 20.0,
              read_only=True),
    ParamSpec("scan_rate", 10.0, "laser scans per simulated second", 0.5, 50.0),
    ParamSpec("pace_period", 30.0, "how often the real-time factor reached is logged [s of "
              "wall time] (0: never)", 0.0, 3600.0, read_only=True),
    ParamSpec("imu_rate", 40.0, "IMU and odometry messages per simulated second (at most "
              "the control rate of the simulator)", 1.0, 1000.0),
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


def _stamp(t: float) -> Time:
    sec = math.floor(t)
    return Time(sec=int(sec), nanosec=int(round((t - sec) * 1e9)) % 1_000_000_000)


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
        self.imu_pub = self.create_publisher(Imu, "imu", qos_profile_sensor_data)
        self.odom_pub = self.create_publisher(Odometry, "odom", qos_profile_sensor_data)
        self.joint_pub = self.create_publisher(JointState, "joint_states", 10)
        self.points_pub = self.create_publisher(PointCloud2, "points", qos_profile_sensor_data)
        self.event_pub = self.create_publisher(UnsafeEvent, "unsafe_events", q)
        self.create_subscription(Twist, "cmd_vel", self.cmd_vel_callback, 10)
        self.create_subscription(Float64MultiArray, "flipper_position_controller/commands",
                                 self.flipper_callback, 10)
        self.create_service(Trigger, "~/reset", self.reset_callback)
        self.create_timer(self.robot.control_dt / p["real_time_factor"], self.step_callback)
        # how fast the simulation really runs (a busy machine falls behind the asked factor)
        self._pace = (time.monotonic(), self.robot.time)
        self.get_logger().info(
            f"sim rover up on '{p['obstacle']}' ({self.robot.description}); control step "
            f"{self.robot.control_dt * 1e3:.0f} ms at x{p['real_time_factor']:g} real time")

    # ------------------------------------------------------------- callbacks

    def _warn(self, reason: str | None) -> None:
        if reason is not None:
            self.get_logger().warning(reason, throttle_duration_sec=WARN_PERIOD)

    def cmd_vel_callback(self, msg: Twist) -> None:
        self._warn(self.robot.command_speed(float(msg.linear.x)))

    def flipper_callback(self, msg: Float64MultiArray) -> None:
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

    def reset_callback(self, req: Trigger.Request, resp: Trigger.Response):
        self.robot.reset()
        resp.success, resp.message = True, "robot placed in front of the obstacle"
        return resp

    def step_callback(self) -> None:
        robot, p = self.robot, self.p
        robot.step()
        t = robot.time
        wall0, sim0 = self._pace
        if p["pace_period"] > 0 and time.monotonic() - wall0 >= p["pace_period"]:
            self._report_pace(wall0, sim0, t)
        self.clock_pub.publish(Clock(clock=_stamp(t)))
        if t - self._last_imu >= 1.0 / p["imu_rate"] - 1e-9:
            self._last_imu = t
            self._publish_state(t)
        if t - self._last_scan >= 1.0 / p["scan_rate"] - 1e-9:
            self._last_scan = t
            self.points_pub.publish(points_to_cloud(robot.scan(), Header(
                stamp=_stamp(t), frame_id="laser")))
        event = robot.new_unsafe_event()
        if event is not None:
            self.event_pub.publish(unsafe_event(event))
            self.get_logger().warning(f"unsafe event: {event['cause']} ({event['value']:.3g}) "
                                      f"at {event['episode_time']:.2f} s")

    def _publish_state(self, t: float) -> None:
        r = self.robot.imu()
        stamp = _stamp(t)
        imu = Imu(header=Header(stamp=stamp, frame_id="base_link"))
        o = imu.orientation
        o.x, o.y, o.z, o.w = r.orientation
        imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z = (
            r.angular_velocity_body)
        imu.linear_acceleration.x, imu.linear_acceleration.y, imu.linear_acceleration.z = (
            r.specific_force_body)
        self.imu_pub.publish(imu)
        odom = Odometry(header=Header(stamp=stamp, frame_id="odom"), child_frame_id="base_link")
        pose, tw = odom.pose.pose, odom.twist.twist
        pose.position.x, pose.position.y, pose.position.z = r.position
        pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (
            r.orientation)
        tw.linear.x, tw.linear.y, tw.linear.z = r.velocity_body
        tw.angular.x, tw.angular.y, tw.angular.z = r.angular_velocity_body
        self.odom_pub.publish(odom)
        angles = self.robot.joint_angles()
        self.joint_pub.publish(JointState(
            header=Header(stamp=stamp), name=list(self.p["joint_names"]),
            position=[angles.get(j, math.nan) for j in self.p["joint_names"]]))

    def destroy_node(self) -> None:
        self.robot.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(SimRover, "sim_rover", args, (ValueError, FileNotFoundError))


if __name__ == "__main__":
    raise SystemExit(main())
