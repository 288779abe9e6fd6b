"""sim_rover: the PyBullet rover as the robot — the embedded default of the package.

Publishes ``/clock`` (sim time; ``real_time_factor`` > 1 runs faster than real
time), ``imu`` (sensor_msgs/Imu), ``odom`` (nav_msgs/Odometry, base_link in the
``odom`` frame), ``joint_states`` (the four flipper joints), ``points``
(sensor_msgs/PointCloud2 from the simulated laser, in the ``laser`` frame) and
``unsafe_events`` (std_msgs/String JSON: the first unsafe event the robot actually
experiences after each reset — tip-over, hard hit, scanner or self contact).
Follows ``cmd_vel`` (linear.x; turning is not modelled: tracks share one speed) and
``flipper_position_controller/commands`` (joint order from ``joint_names``).
``~/reset`` (std_srvs/Trigger) puts the robot back in front of the obstacle.

Its physical parameters (friction, mass, centre of mass, actuation delay) are a
seeded draw from the simulator's uncertainty ranges, not the gate's nominal model,
so there is a reality gap to cross, as on the real robot.
"""

from __future__ import annotations

import json
import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState, PointCloud2
from std_msgs.msg import Float64MultiArray, Header, String
from std_srvs.srv import Trigger

from creps_ros.nodes.conversions import points_to_cloud
from creps_ros.nodes.params import ParamSpec, declare
from creps_ros.nodes.runtime import run_node
from creps_ros.sim.height_sources import MountedLaser
from creps_ros.sim.laser import LaserConfig

JOINTS = ["front_left_flipper_j", "front_right_flipper_j", "rear_left_flipper_j",
          "rear_right_flipper_j"]

PARAMS = [
    ParamSpec("sim_config", "", "simulator YAML (empty: the package's config/sim.yaml)",
              read_only=True),
    ParamSpec("obstacle", "pallet", "obstacle preset in front of the robot", read_only=True),
    ParamSpec("seed", 7, "seed of the physical-parameter draw and start poses", 0, 2**31 - 1,
              read_only=True),
    ParamSpec("nominal", False, "use the nominal model instead of a draw (no reality gap)",
              read_only=True),
    ParamSpec("real_time_factor", 1.0, "simulated seconds per wall second", 0.05, 20.0),
    ParamSpec("scan_rate", 10.0, "laser scans per simulated second", 0.5, 50.0),
    ParamSpec("imu_rate", 40.0, "IMU and odometry messages per simulated second (at most "
              "the control rate of the simulator)", 1.0, 1000.0),
    ParamSpec("joint_names", JOINTS, "flipper joints in command order"),
    ParamSpec("command_timeout", 0.5, "cmd_vel older than this [sim s] stops the tracks",
              0.01, 10.0),
    ParamSpec("max_accel", 1.0, "track acceleration limit [m/s^2]", 0.01, 20.0),
]


def _stamp(t: float) -> Time:
    sec = math.floor(t)
    return Time(sec=int(sec), nanosec=int(round((t - sec) * 1e9)) % 1_000_000_000)


class SimRover(Node):
    def __init__(self) -> None:
        super().__init__("sim_rover")
        p = self.p = declare(self, PARAMS)
        from creps_ros.sim.cautious import draw_variant
        from creps_ros.sim.config import load_config
        from creps_ros.sim.episode import SafeTraversalEpisode
        from creps_ros.sim.obstacles import obstacle_config

        base = obstacle_config(p["obstacle"], load_config(p["sim_config"] or None))
        rng = np.random.default_rng(p["seed"])
        if p["nominal"]:
            cfg, self.variant = base, None
        else:
            self.variant = draw_variant(base, rng, name="sim_rover")
            cfg = self.variant.apply(base)
        # the robot is driven by cmd_vel, not by the episode's constant speed, and never
        # ends by itself; sensor noise is added by this node, not inside the episode
        cfg = cfg.replace(episode={"duration": 1e9, "early_termination": False,
                                   "stop_on_unsafe": False, "ramp_time": 0.0, "speed": 0.0,
                                   "pitch_noise": 0.0, "height_noise": 0.0})
        self.env = SafeTraversalEpisode(cfg)
        self._episode_seed = int(rng.integers(2**31))
        self.front_mask = np.array(["front" in j for j in p["joint_names"]])
        self._reset_world()
        q = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.clock_pub = self.create_publisher(Clock, "/clock", 10)
        self.imu_pub = self.create_publisher(Imu, "imu", qos_profile_sensor_data)
        self.odom_pub = self.create_publisher(Odometry, "odom", qos_profile_sensor_data)
        self.joint_pub = self.create_publisher(JointState, "joint_states", 10)
        self.points_pub = self.create_publisher(PointCloud2, "points", qos_profile_sensor_data)
        self.event_pub = self.create_publisher(String, "unsafe_events", q)
        self.create_subscription(Twist, "cmd_vel", self.cmd_vel_callback, 10)
        self.create_subscription(Float64MultiArray, "flipper_position_controller/commands",
                                 self.flipper_callback, 10)
        self.create_service(Trigger, "~/reset", self.reset_callback)
        self.create_timer(self.env.control_dt / p["real_time_factor"], self.step_callback)
        v = self.variant
        drawn = ("nominal model" if v is None else
                 f"friction {v.terrain_friction:.2f}, mass x{v.mass_scale:.2f}, COM "
                 f"({v.com_x:+.3f}, {v.com_z:+.3f}) m, delay {v.actuation_delay * 1e3:.0f} ms")
        self.get_logger().info(
            f"sim rover up on '{p['obstacle']}' ({drawn}); control step "
            f"{self.env.control_dt * 1e3:.0f} ms at x{p['real_time_factor']:g} real time")

    # ------------------------------------------------------------- world

    def _reset_world(self) -> None:
        self.env.reset(seed=self._episode_seed)
        self._episode_seed += 1
        rover = self.env.rover
        # the simulator's own laser model (mount and fan of config/sim.yaml 'perception');
        # returns from the robot itself are dropped: a perfect self filter (on the real
        # rover a body filter removes them before the controller sees the cloud)
        pc = self.env.config.perception
        self.laser = MountedLaser(
            self.env.client, rover, pc.laser_mount,
            LaserConfig(n_azimuth=pc.laser_azimuth, n_elevation=pc.laser_elevation,
                        elevation_deg=tuple(pc.laser_elevation_deg)), None)
        self.laser.ignore_body = True
        self._targets = (0.0, 0.0)
        self._speed_cmd, self._speed = 0.0, 0.0
        self._cmd_time = -1e9
        self._t0 = getattr(self, "_t", 0.0)
        self._event_sent = False
        self._last_scan = -1e9
        self._last_imu = -1e9
        self._prev_vel = None

    @property
    def sim_time(self) -> float:
        return self._t0 + self.env._t  # episode time restarts at 0 on reset

    # ------------------------------------------------------------- callbacks

    def cmd_vel_callback(self, msg: Twist) -> None:
        self._speed_cmd = float(msg.linear.x) if math.isfinite(msg.linear.x) else 0.0
        self._cmd_time = self.sim_time

    def flipper_callback(self, msg: Float64MultiArray) -> None:
        data = np.asarray(msg.data, dtype=float)
        if data.shape != self.front_mask.shape or not np.all(np.isfinite(data)):
            self.get_logger().warning(f"ignored flipper command {list(msg.data)}: need "
                                      f"{self.front_mask.size} finite values")
            return
        self._targets = (float(data[self.front_mask].mean()),
                         float(data[~self.front_mask].mean()))

    def reset_callback(self, req: Trigger.Request, resp: Trigger.Response):
        self._t = self.sim_time
        self._reset_world()
        resp.success, resp.message = True, "robot placed in front of the obstacle"
        return resp

    def step_callback(self) -> None:
        env, p = self.env, self.p
        dt = env.control_dt
        want = self._speed_cmd if self.sim_time - self._cmd_time <= p["command_timeout"] else 0.0
        self._speed += float(np.clip(want - self._speed, -p["max_accel"] * dt,
                                     p["max_accel"] * dt))
        if env.config.episode.speed != self._speed:
            env.config = env.config.replace(episode={"speed": self._speed})
        env.step(*self._targets)
        t = self.sim_time
        self.clock_pub.publish(Clock(clock=_stamp(t)))
        if t - self._last_imu >= 1.0 / p["imu_rate"] - 1e-9:
            self._last_imu = t
            self._publish_state(t)
        if t - self._last_scan >= 1.0 / p["scan_rate"] - 1e-9:
            self._last_scan = t
            pts, _pose = self.laser.scan()
            self.points_pub.publish(points_to_cloud(pts, Header(stamp=_stamp(t),
                                                                frame_id="laser")))
        first = env._log.first
        if first is not None and not self._event_sent:
            self._event_sent = True
            ev = {"time": t, "episode_time": first.time, "cause": first.cause,
                  "value": first.value}
            self.event_pub.publish(String(data=json.dumps(ev)))
            self.get_logger().warning(f"unsafe event: {first.cause} ({first.value:.3g}) at "
                                      f"{first.time:.2f} s")

    def _publish_state(self, t: float) -> None:
        rover = self.env.rover
        pos, quat = rover.origin_pose()
        (vx, vy, vz), (wx, wy, wz) = self.env.client.getBaseVelocity(rover.body_id)
        stamp = _stamp(t)
        imu = Imu(header=Header(stamp=stamp, frame_id="base_link"))
        imu.orientation.x, imu.orientation.y, imu.orientation.z, imu.orientation.w = quat
        rot = np.array(self.env.client.getMatrixFromQuaternion(quat)).reshape(3, 3)
        w_body = rot.T @ np.array([wx, wy, wz])
        imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z = w_body
        vel = np.array([vx, vy, vz])
        acc = np.zeros(3) if self._prev_vel is None else (vel - self._prev_vel[1]) / max(
            t - self._prev_vel[0], 1e-6)
        self._prev_vel = (t, vel)
        f_body = rot.T @ (acc + np.array([0.0, 0.0, 9.81]))  # specific force, as an IMU
        imu.linear_acceleration.x, imu.linear_acceleration.y, imu.linear_acceleration.z = f_body
        self.imu_pub.publish(imu)
        odom = Odometry(header=Header(stamp=stamp, frame_id="odom"), child_frame_id="base_link")
        o = odom.pose.pose
        o.position.x, o.position.y, o.position.z = (float(v) for v in pos)
        o.orientation.x, o.orientation.y, o.orientation.z, o.orientation.w = quat
        v_body = rot.T @ vel
        odom.twist.twist.linear.x, odom.twist.twist.linear.y, odom.twist.twist.linear.z = v_body
        odom.twist.twist.angular.x, odom.twist.twist.angular.y, odom.twist.twist.angular.z = (
            w_body)
        self.odom_pub.publish(odom)
        js = JointState(header=Header(stamp=stamp), name=list(self.p["joint_names"]))
        angles = rover.flipper_angles()
        by_name = dict(zip(rover.joint_names, angles, strict=True))
        js.position = [float(by_name.get(j, np.nan)) for j in self.p["joint_names"]]
        self.joint_pub.publish(js)

    def destroy_node(self) -> None:
        self.env.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(SimRover, "sim_rover", args, (ValueError, FileNotFoundError))


if __name__ == "__main__":
    raise SystemExit(main())
