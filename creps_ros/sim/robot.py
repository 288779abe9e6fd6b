"""The simulator as a robot: velocity and flipper commands in, sensor readings out.

:class:`SimulatedRobot` is what the ``sim_rover`` node wraps: a safe-traversal world with
its physical parameters drawn from the uncertainty ranges (or the nominal model), tracks
that follow a speed command through an acceleration limit and stop when the command is
older than ``command_timeout``, flipper targets, an IMU that measures specific force (as
a real one does, gravity included), odometry, the mounted laser, and the first unsafe
event after each reset. Commands beyond what the robot can do are clipped and reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from creps_ros.sim.cautious import draw_variant
from creps_ros.sim.config import load_config
from creps_ros.sim.episode import SafeTraversalEpisode
from creps_ros.sim.height_sources import MountedLaser
from creps_ros.sim.laser import LaserConfig
from creps_ros.sim.obstacles import obstacle_config
from creps_ros.sim.real_world import WORLDS, load_real_world, real_world_config

__all__ = ["ImuReading", "SimulatedRobot"]

GRAVITY = 9.81


@dataclass(frozen=True)
class ImuReading:
    """One IMU + odometry sample (world = odom frame; body = base_link)."""

    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]   # x, y, z, w
    velocity_body: np.ndarray                       # m/s
    angular_velocity_body: np.ndarray               # rad/s
    specific_force_body: np.ndarray                 # m/s^2, +g upwards at rest


class SimulatedRobot:
    """The embedded robot (see the module docstring)."""

    def __init__(self, *, obstacle: str = "pallet", sim_config: str | None = None,
                 seed: int = 7, world: str = "real", world_config: str | None = None,
                 command_timeout: float = 0.5, max_accel: float = 1.0,
                 max_speed: float = 1.0) -> None:
        base = obstacle_config(obstacle, load_config(sim_config))
        rng = np.random.default_rng(seed)
        if world not in WORLDS:
            raise ValueError(f"unknown world {world!r}; choose one of {WORLDS}")
        #: what this robot is, in words (for the node's log and the docs)
        self.world = world
        if world == "nominal":
            cfg, self.variant = base, None
            self.description = "the gate's nominal model (no reality gap)"
        elif world == "draw":
            self.variant = draw_variant(base, rng, name="sim_rover")
            cfg = self.variant.apply(base)
            v = self.variant
            self.description = (
                f"a draw inside the gate's ranges: friction {v.terrain_friction:.2f}, mass "
                f"x{v.mass_scale:.2f}, COM ({v.com_x:+.3f}, {v.com_z:+.3f}) m, delay "
                f"{v.actuation_delay * 1e3:.0f} ms")
        else:
            real = load_real_world(world_config)
            self.variant = real.model
            cfg = real_world_config(base, real, seed)
            self.description = real.describe()
        # driven by commands, not by the episode's constant speed, and never ending by
        # itself; sensor noise belongs to the sensors, not to the episode
        cfg = cfg.replace(episode={"duration": 1e9, "early_termination": False,
                                   "stop_on_unsafe": False, "ramp_time": 0.0, "speed": 0.0,
                                   "pitch_noise": 0.0, "height_noise": 0.0})
        self.env = SafeTraversalEpisode(cfg)
        self.control_dt = self.env.control_dt
        self.flipper_limits = tuple(cfg.rover.flipper_limits)
        self.command_timeout = command_timeout
        self.max_accel = max_accel
        self.max_speed = max_speed
        self._episode_seed = int(rng.integers(2**31))
        self._time_before = 0.0
        self._place()

    # ------------------------------------------------------------------ world
    def reset(self) -> None:
        """Put the robot back in front of the obstacle (simulated time runs on)."""
        self._time_before += self.env.time
        self._place()

    def _place(self) -> None:
        self.env.reset(seed=self._episode_seed)
        self._episode_seed += 1
        pc = self.env.config.perception
        # the simulator's own laser model; returns from the robot itself are dropped (on
        # the real rover a body filter removes them before the controller sees the cloud)
        noise = pc.laser_range_noise
        self.laser = MountedLaser(
            self.env.client, self.env.rover, pc.laser_mount,
            LaserConfig(n_azimuth=pc.laser_azimuth, n_elevation=pc.laser_elevation,
                        elevation_deg=tuple(pc.laser_elevation_deg), range_noise=noise),
            np.random.default_rng([self._episode_seed, 1]) if noise > 0 else None)
        self.laser.ignore_body = True
        self._targets = (0.0, 0.0)
        self._speed_cmd, self._speed = 0.0, 0.0
        self._cmd_time = -1e9
        self._event_reported = False
        self._prev_velocity: tuple[float, np.ndarray] | None = None

    @property
    def time(self) -> float:
        """Simulated time since the robot was made [s] (runs on across resets)."""
        return self._time_before + self.env.time

    @property
    def laser_mount(self) -> tuple[float, float, float]:
        """Where the laser's optical centre is in ``base_link`` [m] (its axes are
        base_link's): the simulator's ``perception.laser_mount``, the one the rays start
        from."""
        return tuple(float(v) for v in self.laser.mount.position)

    @property
    def speed(self) -> float:
        """The track speed the drive is running at now [m/s] (after the ramp)."""
        return self._speed

    def close(self) -> None:
        self.env.close()

    # ------------------------------------------------------------------ commands
    def command_speed(self, speed: float) -> str | None:
        """Take a track speed command [m/s]; returns why it was changed, if it was."""
        self._cmd_time = self.time
        if not math.isfinite(speed):
            self._speed_cmd = 0.0
            return f"speed command {speed} is not finite: tracks stopped"
        self._speed_cmd = min(max(speed, -self.max_speed), self.max_speed)
        if self._speed_cmd != speed:
            return f"speed command {speed:.4g} m/s clipped to {self._speed_cmd:+.2f} m/s"
        return None

    def command_flippers(self, front: float, rear: float) -> str | None:
        """Take flipper targets [rad]; clipped to the joint limits (returns why, if so)."""
        lo, hi = self.flipper_limits
        clipped = (min(max(front, lo), hi), min(max(rear, lo), hi))
        self._targets = clipped
        if clipped != (front, rear):
            return (f"flipper command ({front:.4g}, {rear:.4g}) rad clipped to the joint "
                    f"limits [{lo:.3f}, {hi:.3f}]")
        return None

    # ------------------------------------------------------------------ time
    def step(self) -> None:
        """One control step: tracks towards the speed command, flippers towards targets."""
        dt = self.control_dt
        fresh = self.time - self._cmd_time <= self.command_timeout
        want = self._speed_cmd if fresh else 0.0
        self._speed += float(np.clip(want - self._speed, -self.max_accel * dt,
                                     self.max_accel * dt))
        if self.env.config.episode.speed != self._speed:
            self.env.config = self.env.config.replace(episode={"speed": self._speed})
        self.env.step(*self._targets)

    # ------------------------------------------------------------------ sensors
    def imu(self) -> ImuReading:
        """Pose, body velocities and specific force (acceleration from the velocity change
        since the previous reading, plus gravity, in the body frame)."""
        client, rover = self.env.client, self.env.rover
        pos, quat = rover.origin_pose()
        (vx, vy, vz), (wx, wy, wz) = client.getBaseVelocity(rover.body_id)
        rot = np.array(client.getMatrixFromQuaternion(quat)).reshape(3, 3)
        vel = np.array([vx, vy, vz])
        t = self.time
        if self._prev_velocity is None:
            acc = np.zeros(3)
        else:
            acc = (vel - self._prev_velocity[1]) / max(t - self._prev_velocity[0], 1e-6)
        self._prev_velocity = (t, vel)
        return ImuReading(
            position=tuple(float(v) for v in pos), orientation=tuple(quat),
            velocity_body=rot.T @ vel, angular_velocity_body=rot.T @ np.array([wx, wy, wz]),
            specific_force_body=rot.T @ (acc + np.array([0.0, 0.0, GRAVITY])))

    def joint_angles(self) -> dict[str, float]:
        """Flipper joint angles by joint name [rad]."""
        rover = self.env.rover
        return dict(zip(rover.joint_names, map(float, rover.flipper_angles()), strict=True))

    def scan(self) -> np.ndarray:
        """One laser scan, (N, 3) points in the laser frame."""
        return self.laser.scan()[0]

    def new_unsafe_event(self) -> dict | None:
        """The first unsafe event since the last reset, once; else None."""
        first = self.env.first_unsafe
        if first is None or self._event_reported:
            return None
        self._event_reported = True
        return {"time": self.time, "episode_time": first.time, "cause": first.cause,
                "value": first.value}
