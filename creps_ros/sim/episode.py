"""The Safe Traversal episode (paper section IV-A) on the PyBullet rover.

Gymnasium-like shape without the dependency: ``reset(seed=...)`` -> observation,
``step(front, rear)`` -> (observation, done), ``result()`` -> :class:`RolloutResult`;
:func:`rollout` runs one whole episode with a :class:`LinearFlipperPolicy`.
"""

from __future__ import annotations

import functools
import math
import threading
import time as _time
from collections import deque
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
import pybullet as pb
from pybullet_utils.bullet_client import BulletClient

from creps_ros.common.rotations import pitch_of, yaw_of
from creps_ros.core import task
from creps_ros.core.flipper_policy import LinearFlipperPolicy
from creps_ros.perception.terrain_map import HeightSource
from creps_ros.sim.config import SimConfig, load_config
from creps_ros.sim.detectors import (
    EventLog,
    HardHitDetector,
    UnsafeEvent,
    tilt_from_quaternion,
)
from creps_ros.sim.height_sources import (
    ExactHeightAhead,
    HeightContext,
    HeightSourceFactory,
    resolve_height_source,
)
from creps_ros.sim.rover import Rover, flat_tip_reach
from creps_ros.sim.terrain import Terrain

__all__ = [
    "ExactHeightAhead",
    "HeightSource",
    "HeightSourceFactory",
    "Observation",
    "RolloutResult",
    "SafeTraversalEpisode",
    "rollout",
]


@dataclass(frozen=True)
class Observation:
    """What the policy sees at ``time``: ``pitch`` and ``height_ahead`` carry the sensor
    noise of the episode and ``height_ahead`` is NaN where the height source does not know
    the terrain (the controller's watchdog then holds the safe pose); ``true_*`` are the
    noise-free values."""

    time: float
    pitch: float
    height_ahead: float
    true_pitch: float = math.nan
    true_height_ahead: float = math.nan


class Termination(StrEnum):
    """Why an episode stopped before its duration (a ``str``: equal to its value)."""

    #: crossed: the robot is past the obstacle and has driven steadily for settle_time
    CLEAR = "clear"
    #: stuck: no progress and steady flippers for settle_time
    STALL = "stall"
    #: the first unsafe event, with stop_on_unsafe
    UNSAFE = "unsafe"
    #: the body tilted past topple_tilt_deg: toppled past recovery
    TOPPLED = "toppled"


@dataclass(frozen=True, eq=False)
class RolloutResult:
    """Outcome of one episode.

    ``constraints`` is the CREPS constraint vector C: [safe in {0, 1}, fraction of control
    steps whose flipper command was within the joint limits].  Traces are per control step.
    """

    reward: float
    distance: float
    safe: bool
    constraints: np.ndarray
    first_unsafe: UnsafeEvent | None
    #: Peak of every monitored signal: tilt_deg, hit (m/s^2), scanner/self contacts (count).
    peaks: dict[str, float]
    #: why it stopped early, or None (ran the full duration)
    terminated: Termination | None
    sim_time: float
    traces: dict[str, np.ndarray] = field(repr=False)
    wall_time: float = 0.0

    def same_outcome(self, other: RolloutResult) -> bool:
        """Bit-identical outcome (everything except the wall time)."""
        return (
            self.reward == other.reward
            and self.safe == other.safe
            and np.array_equal(self.constraints, other.constraints)
            and self.first_unsafe == other.first_unsafe
            and self.peaks == other.peaks
            and self.terminated == other.terminated
            and self.traces.keys() == other.traces.keys()
            and all(np.array_equal(self.traces[k], other.traces[k], equal_nan=True)
                    for k in self.traces)
        )


#: Early-termination tests run every this many control steps.
ET_EVERY = 5

#: Per control step.  ``pitch`` / ``height_ahead`` are the true values (NaN height =
#: unknown to the height source), ``pitch_seen`` / ``height_seen`` what the policy got
#: (with sensor noise), ``front_cmd`` / ``rear_cmd`` the commands sent (before any delay).
TRACE_KEYS = ("time", "x", "y", "yaw", "pitch", "tilt", "height_ahead", "front_cmd",
              "rear_cmd", "flipper_angles", "base_accel", "pitch_seen", "height_seen")


class SafeTraversalEpisode:
    """One world (own DIRECT-mode ``BulletClient``) reused across episodes via ``reset``."""

    def __init__(
        self,
        config: SimConfig | None = None,
        height_source: str | HeightSourceFactory | None = None,
        client: BulletClient | None = None,
    ) -> None:
        self.config = config if config is not None else load_config()
        #: Height source factory: a name (``exact`` | ``octomap``), a factory taking a
        #: :class:`HeightContext`, or None for the config's ``perception.source``.
        self._height_factory = resolve_height_source(height_source, self.config)
        #: A client passed in is borrowed (``close`` leaves it connected).
        self._owns_client = client is None
        self.client = BulletClient(connection_mode=pb.DIRECT) if client is None else client
        self.rover: Rover | None = None
        self.terrain: Terrain | None = None
        ph = self.config.physics
        ep = self.config.episode
        self.dt = 1.0 / ph.rate_hz
        self.substeps = max(1, round(ph.rate_hz / ep.control_hz))
        self.control_dt = self.substeps * self.dt
        self._done = True

    def close(self) -> None:
        if self._owns_client:
            self.client.disconnect()

    @property
    def time(self) -> float:
        """Simulated time since the last reset [s]."""
        return self._t

    @property
    def first_unsafe(self):
        """The first unsafe event since the last reset (an ``UnsafeEvent``), or None."""
        return self._log.first

    # ------------------------------------------------------------------ reset
    def reset(self, seed: int | None = None, initial_flippers: tuple[float, float] = (0.0, 0.0)
              ) -> Observation:
        """Rebuild the world and place the robot in front of the obstacle.

        ``seed`` drives all randomness through one Generator: first the start-pose jitter,
        then (only if configured) the sensor noise of every control step, and a spawned
        child for the height source (laser range noise)."""
        cfg = self.config
        ep, rc = cfg.episode, cfg.rover
        rng = np.random.default_rng(seed)
        jx = float(rng.uniform(-ep.start_x_jitter, ep.start_x_jitter))
        jyaw = float(rng.uniform(-ep.start_yaw_jitter, ep.start_yaw_jitter))
        self._noise: np.ndarray | None = None
        if ep.pitch_noise > 0.0 or ep.height_noise > 0.0:
            n = round(ep.duration / self.control_dt) + 2
            self._noise = rng.standard_normal((n, 2)) * np.array([ep.pitch_noise,
                                                                  ep.height_noise])
        self._noise_hold = max(1, round(1.0 / (cfg.perception.scan_rate_hz * self.control_dt)))
        self._delay = round(ep.actuation_delay / self.control_dt)
        self._queue: deque[tuple[float, float]] = deque()
        c = self.client
        c.resetSimulation()
        c.setGravity(0.0, 0.0, -cfg.physics.gravity)
        c.setPhysicsEngineParameter(
            fixedTimeStep=self.dt,
            numSolverIterations=cfg.physics.solver_iterations,
            solverResidualThreshold=cfg.physics.solver_residual_threshold,
            enableConeFriction=int(cfg.physics.cone_friction),
            numSubSteps=0,
            deterministicOverlappingPairs=1,
            contactBreakingThreshold=cfg.physics.contact_breaking_threshold,
        )
        self._step_sim = c.stepSimulation
        self.terrain = Terrain.from_config(cfg.terrain, face_x=face_x(cfg))
        self.terrain.build(c)
        z0 = rc.wheel_radius + rc.belt_protrusion + 0.0005
        self.rover = Rover(c, rc, (jx, 0.0, z0), yaw=jyaw)
        self.rover.set_flipper_angles(*initial_flippers)
        # Called every physics step: bound with positional arguments, because PyBullet's
        # keyword parsing costs more than the query (getContactPoints 5.4 -> 1.8 us).
        # BulletClient keeps its server id in ``_client``.
        body, cid = self.rover.body_id, c._client
        self._base_velocity = functools.partial(pb.getBaseVelocity, body, cid)
        self._scanner_contacts = functools.partial(
            pb.getContactPoints, body, -1, self.rover.links.scanner, -2, cid)
        self._self_contacts = functools.partial(pb.getContactPoints, body, body, -2, -2, cid)
        self._targets = (float(initial_flippers[0]), float(initial_flippers[1]))
        self.rover.set_flipper_targets(*self._targets)
        for _ in range(self._delay):
            self._queue.append(self._targets)
        self._front_offset = 0.5 * rc.body_size[0]
        self._heights = self._height_factory(
            HeightContext(cfg, self.terrain, c, self.rover, rng.spawn(1)[0]))
        self._height_update = getattr(self._heights, "update", None)
        if self._height_update is not None:
            self._height_update(0.0)
        sf = cfg.safety
        self._hit = HardHitDetector(round(sf.hit_window / self.dt), self.dt)
        self._log = EventLog()
        self._t = 0.0
        self._k = 0
        self._x0 = self._origin()[0][0]
        self._within = 0
        self._traces: dict[str, list] = {k: [] for k in TRACE_KEYS}
        # Noise-free commands (steadiness of early termination); == the commands without noise.
        self._ref_cmd: list[tuple[float, float]] = []
        self._terminated: Termination | None = None
        #: the "clear" stop's measured speed and the episode time left (None: no stop)
        self._clear: tuple[float, float] | None = None
        self._wall0 = _time.perf_counter()
        self._done = False
        self._obs = self._observe()
        return self._obs

    def _origin(self) -> tuple[np.ndarray, tuple[float, float, float, float]]:
        assert self.rover is not None
        return self.rover.origin_pose()

    def _observe(self) -> Observation:
        assert self.rover is not None
        origin, quat = self._origin()
        # Reference height: the ground plane under the robot (base_footprint z).
        q = self._heights.height_ahead(
            (origin, quat), lookahead=self.config.episode.lookahead,
            front_offset=self._front_offset,
            reference_z=float(origin[2]) - self.rover.footprint_offset())
        h = float(q.height) if q.ok else math.nan
        self._origin_now, self._quat_now = origin, quat
        pitch = pitch_of(quat)
        if self._noise is None:
            return Observation(self._t, pitch, h, pitch, h)
        k = min(len(self._traces["time"]), len(self._noise) - 1)
        # Pitch noise is new every control step (IMU); the height error changes only when
        # the map does, at the scan rate (sample and hold).
        dp = self._noise[k, 0]
        dh = self._noise[k - k % self._noise_hold, 1]
        return Observation(self._t, pitch + float(dp), h + float(dh), pitch, h)

    # ------------------------------------------------------------------ step
    def step(self, front: float, rear: float, within_limits: bool = True,
             reference: tuple[float, float] | None = None) -> tuple[Observation, bool]:
        """Apply one control period with flipper commands (front, rear) [rad].

        ``reference``: the command the policy would give on noise-free inputs (default:
        the command itself); early termination judges steadiness on it, so sensor noise
        does not keep a settled robot running to the end."""
        if self._done:
            raise RuntimeError("episode is done; call reset()")
        assert self.rover is not None
        cfg, rover = self.config, self.rover
        ep, sf = cfg.episode, cfg.safety
        self._within += int(within_limits)
        self._last_within = bool(within_limits)
        self._ref_cmd.append((front, rear) if reference is None else
                             (float(reference[0]), float(reference[1])))
        # Flipper speed limit ~0.8 rad/s: ramp the position targets.
        max_step = cfg.rover.flipper_speed * self.control_dt
        cmd = (float(front), float(rear))
        if self._delay:
            # Actuation delay: the command takes effect self._delay control steps later.
            self._queue.append(cmd)
            cmd = self._queue.popleft()
        # Plain floats (2 values, every control step): numpy's clip costs more than this.
        tf, tr_ = self._targets
        self._targets = (tf + min(max(cmd[0] - tf, -max_step), max_step),
                         tr_ + min(max(cmd[1] - tr_, -max_step), max_step))
        rover.set_flipper_targets(*self._targets)
        speed = ep.speed * min(1.0, (self._t + self.control_dt) / ep.ramp_time) \
            if ep.ramp_time > 0 else ep.speed
        if speed != rover.track_speed:
            rover.set_track_speed(speed)
        tilt_limit = math.radians(sf.tilt_limit_deg)
        peak_hit = 0.0
        log = self._log
        step_sim, base_velocity = self._step_sim, self._base_velocity
        scanner_contacts = self._scanner_contacts
        hit_update, recentre = self._hit.update, rover.recentre_belts
        for _ in range(self.substeps):
            step_sim()
            recentre()
            self._k += 1
            t = self._k * self.dt
            hit = hit_update(base_velocity()[0])
            if t < sf.settle:
                continue
            if hit > peak_hit:
                peak_hit = hit
            if hit > sf.hit_limit:
                log.fire(t, "hard_hit", hit)
            n_scan = len(scanner_contacts())
            if n_scan:
                log.fire(t, "scanner_contact", n_scan)
                log.observe("scanner_contact", n_scan)
        self._t = self._k * self.dt
        t = self._t
        if self._height_update is not None:
            self._height_update(t)
        log.observe("hit", peak_hit)
        n_self = len(self._self_contacts())
        if n_self:
            log.fire(t, "self_collision", n_self)
            log.observe("self_collision", n_self)
        obs = self._observe()
        tilt = tilt_from_quaternion(self._quat_now)
        log.observe("tilt_deg", math.degrees(tilt))
        if tilt > tilt_limit:
            log.fire(t, "tip_over", math.degrees(tilt))
        angles = rover.flipper_angles()
        tr = self._traces
        tr["time"].append(t)
        tr["x"].append(self._origin_now[0])
        tr["y"].append(self._origin_now[1])
        tr["yaw"].append(yaw_of(self._quat_now))
        tr["pitch"].append(obs.true_pitch)
        tr["tilt"].append(tilt)
        tr["height_ahead"].append(obs.true_height_ahead)
        tr["pitch_seen"].append(obs.pitch)
        tr["height_seen"].append(obs.height_ahead)
        tr["front_cmd"].append(front)
        tr["rear_cmd"].append(rear)
        tr["flipper_angles"].append(angles)
        tr["base_accel"].append(peak_hit)
        self._obs = obs
        done = t >= ep.duration - 1e-9
        # Checked every ET_EVERY control steps: the window statistics cost more than a step.
        if not done and ep.early_termination and len(tr["time"]) % ET_EVERY == 0:
            done = self._early_termination()
        if not done and ep.stop_on_unsafe and log.first is not None:
            self._terminated = Termination.UNSAFE
            done = True
        if not done and 0.0 < ep.topple_tilt_deg < math.degrees(tilt):
            self._terminated = Termination.TOPPLED
            done = True
        self._done = done
        return obs, done

    def _early_termination(self) -> bool:
        """Stop when the rest of the episode is predictable (see docs/simulator.md)."""
        ep = self.config.episode
        assert self.rover is not None and self.terrain is not None
        tr = self._traces
        t = self._t
        if t < ep.ramp_time + 1.0:
            return False
        # Clear: the whole robot past the obstacle and steady on flat ground.
        n_settle = max(2, round(ep.settle_time / self.control_dt))
        if (self._origin_now[0] > clear_line(self.terrain, self.config)
                and len(tr["time"]) >= n_settle
                and self._steady(n_settle, ep.steady_tilt, ep.steady_flipper)):
            xs = np.asarray(tr["x"][-n_settle:])
            speed = (xs[-1] - xs[0]) / ((n_settle - 1) * self.control_dt)
            if abs(speed - ep.speed) <= ep.steady_speed:
                # At the measured speed, not the commanded one: a yawed or slipping robot
                # makes less than ep.speed along x, and over the ~18 s left the difference
                # (up to steady_speed) would be worth up to 0.04 of reward.
                self._clear = (speed, ep.duration - t)
                self._terminated = Termination.CLEAR
                return True
        # Stall: no progress and nothing moving for stall_time.  "Nothing moving" includes
        # sliding sideways along the face and turning: a robot pinned in x can slide
        # along the pallet face to a gap and then lurch forward (docs/simulator.md).
        for window, distance, angle, flipper in (
                (ep.still_time, ep.still_distance, ep.still_angle, ep.still_angle),
                (ep.stall_time, ep.stall_distance, ep.stall_tilt, ep.stall_flipper)):
            if window > 0.0 and self._stalled(window, distance, angle, flipper):
                self._terminated = Termination.STALL
                return True
        return False

    def _stalled(self, window: float, distance: float, angle: float, flipper: float) -> bool:
        """No progress and nothing moving over the last ``window`` seconds."""
        tr = self._traces
        n = max(2, round(window / self.control_dt))
        if len(tr["time"]) < n or self._t < self.config.episode.ramp_time + window:
            return False
        xs = np.asarray(tr["x"][-n:])
        ys = np.asarray(tr["y"][-n:])
        yaw = np.unwrap(np.asarray(tr["yaw"][-n:]))
        return bool(np.ptp(xs) <= distance and np.ptp(ys) <= distance
                    and np.ptp(yaw) <= angle and self._steady(n, angle, flipper))

    def _steady(self, n: int, tilt_tol: float, flipper_tol: float) -> bool:
        """Pose, flipper angles and commands all within tolerance over the last n steps.

        Commands are the noise-free ones; the flipper angles may in addition jitter by as
        much as the noise moved the commands (zero without sensor noise)."""
        tr = self._traces
        tilt = np.asarray(tr["tilt"][-n:])
        pitch = np.asarray(tr["pitch"][-n:])
        ang = np.asarray(tr["flipper_angles"][-n:])
        ref = np.asarray(self._ref_cmd[-n:])
        angle_tol = flipper_tol
        if self._noise is not None:
            sent = np.column_stack([tr["front_cmd"][-n:], tr["rear_cmd"][-n:]])
            angle_tol = flipper_tol + float(np.ptp(sent - ref, axis=0).max())
        return bool(
            np.ptp(tilt) <= tilt_tol
            and np.ptp(pitch) <= tilt_tol
            and np.all(np.ptp(ang, axis=0) <= angle_tol)
            and np.ptp(ref[:, 0]) <= flipper_tol
            and np.ptp(ref[:, 1]) <= flipper_tol
        )

    # ------------------------------------------------------------------ result
    def result(self) -> RolloutResult:
        tr = {k: np.asarray(v, dtype=float) for k, v in self._traces.items()}
        n = len(tr["time"])
        x_end = float(tr["x"][-1]) if n else self._x0
        distance = x_end - self._x0
        if self._clear is not None:
            distance = task.extrapolated_distance(distance, *self._clear)
        ep = self.config.episode
        reward = task.traverse_reward(distance, ep.speed, ep.duration)
        safe = self._log.first is None
        # After an early stop the commands are steady: the remaining control steps keep the
        # last step's within-limits flag.
        total = n
        within = self._within
        if self._terminated in (Termination.CLEAR, Termination.STALL):
            rest = max(0, round((ep.duration - self._t) / self.control_dt))
            total += rest
            within += rest * int(self._last_within)
        frac = within / total if total else 1.0
        return RolloutResult(
            reward=float(reward),
            distance=float(distance),
            safe=safe,
            constraints=np.array(task.constraints(safe, frac)),
            first_unsafe=self._log.first,
            peaks=dict(self._log.peaks),
            terminated=self._terminated,
            sim_time=float(self._t),
            traces=tr,
            wall_time=_time.perf_counter() - self._wall0,
        )

    def run_policy(self, policy: LinearFlipperPolicy, seed: int | None = 0,
                   safe_pose: tuple[float, float] = (0.0, 0.0)) -> RolloutResult:
        """Reset, then run ``policy`` on the simulated IMU pitch and height ahead.

        Where the height ahead is unknown the flippers go to ``safe_pose``, as the
        controller's watchdog does on the robot (creps_ros.control.flipper_loop)."""
        obs = self.reset(seed=seed)
        noisy = self._noise is not None
        done = False
        while not done:
            front, rear, within = _command(policy, obs.pitch, obs.height_ahead, safe_pose)
            ref = None
            if noisy:
                ref = _command(policy, obs.true_pitch, obs.true_height_ahead, safe_pose)[:2]
            obs, done = self.step(front, rear, within_limits=within, reference=ref)
        return self.result()


def _command(policy: LinearFlipperPolicy, pitch: float, height: float,
             safe_pose: tuple[float, float]) -> tuple[float, float, bool]:
    """(front, rear, within limits) of the policy, or the safe pose on unknown inputs."""
    if math.isfinite(pitch) and math.isfinite(height):
        cmd = policy.command(pitch, height)
        return cmd.front, cmd.rear, not cmd.saturated
    return float(safe_pose[0]), float(safe_pose[1]), True


def clear_line(terrain: Terrain, cfg: SimConfig) -> float:
    """World x the robot's base origin must pass for the whole robot (flat rear flippers
    included) to be ``episode.clear_margin`` past the obstacle's far edge."""
    return terrain.x_far + cfg.episode.clear_margin + flat_tip_reach(cfg.rover)


def clear_distance(cfg: SimConfig) -> float:
    """The same line as a distance along the start heading from the robot's start (its
    start jitter included), for episodes on a robot that measures distance by odometry
    (:class:`creps_ros.learning.clear.ClearRule`)."""
    return (clear_line(Terrain.from_config(cfg.terrain, face_x=face_x(cfg)), cfg)
            + cfg.episode.start_x_jitter)


def face_x(cfg: SimConfig) -> float:
    """World x of the obstacle's (unyawed) front face: ``terrain.start_gap`` ahead of the
    flat front flipper tips of a robot starting at x = 0."""
    return flat_tip_reach(cfg.rover) + cfg.terrain.start_gap


def rollout(
    omega: object,
    seed: int | None = 0,
    config: SimConfig | None = None,
    height_source: str | HeightSourceFactory | None = None,
    **episode_overrides: object,
) -> RolloutResult:
    """One Safe Traversal rollout of the 6-parameter policy ``omega`` in a fresh world.

    ``height_source``: ``"exact"`` | ``"octomap"`` | a factory | None (the config's
    ``perception.source``).  ``episode_overrides`` replace fields of the episode config,
    e.g. ``rollout(omega, early_termination=False)``."""
    cfg = config if config is not None else load_config()
    if episode_overrides:
        cfg = cfg.replace(episode=episode_overrides)
    policy = LinearFlipperPolicy(
        omega, front_limits=cfg.rover.flipper_limits, rear_limits=cfg.rover.flipper_limits
    )
    env = SafeTraversalEpisode(cfg, height_source, client=thread_client())
    try:
        return env.run_policy(policy, seed=seed)
    finally:
        env.close()


_local = threading.local()


def thread_client() -> BulletClient:
    """This thread's DIRECT client, kept between rollouts.  A fresh client costs ~35 ms
    per rollout (connect plus a slow first world build), ~5% of a rollout; ``reset``
    rebuilds the world with ``resetSimulation`` and sets every engine parameter, so a
    reused client gives bit-identical results (test_determinism.py).  Per thread: a
    client must not be stepped from two threads at once."""
    client = getattr(_local, "client", None)
    if client is None:
        client = _local.client = BulletClient(connection_mode=pb.DIRECT)
    return client
