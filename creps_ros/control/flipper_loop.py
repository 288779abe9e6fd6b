"""The flipper controller's logic without ROS: inputs, watchdog, certified activation.

The node feeds it messages (already converted to numbers) with their arrival
times and asks for a command; everything that decides *what* the flippers do
lives here, so it is tested without DDS:

* the active policy changes only through :meth:`FlipperLoop.offer_certificate`,
  which verifies the gate's HMAC certificate (forged, tampered, expired or
  replayed ones are rejected and the previous policy stays). The expiry bounds
  how long an approval may wait before activation; an activated policy keeps
  running until another certified one replaces it;
* the watchdog: stale or missing IMU / odometry / point cloud, refused values,
  unknown terrain ahead, no certified policy, or the controller disabled -> the
  configured safe flipper pose, with the reasons; it recovers by itself when the
  inputs come back.

Inputs are outside data and no input raises: an IMU or odometry value that is not
finite, or whose quaternion is not a rotation (``|norm^2 - 1| > 0.1``: zero, huge;
within it, normalised), is refused (:func:`creps_ros.common.wire.unit_quaternion`).
A refused IMU sample counts as a lost one: the last good pitch is used while it is
younger than ``imu_timeout`` (a NaN sample among good ones must not send the flippers
to the safe pose for one command and back), and the refusal is named in the "imu
stale" reason once it is older. A refused odometry pose is a reason for the safe pose
until a good one arrives. A certificate that does not verify, for whatever reason,
leaves the previous policy (:meth:`offer_certificate`).

Only a scan that puts points into the map counts as fresh: a cloud with no finite
point (all NaN, or empty) is not handed to the map and does not reset the
``points_timeout`` watchdog, and a map answer's ``scan_time`` is that of the newest
scan that inserted points, so clouds whose points all fall outside the map box do
not keep the map fresh either.

The tilt shield: every IMU orientation taken also gives the body tilt (the angle between
the body up axis and world up: pitch and roll together, :func:`creps_ros.common.rotations.tilt_of`,
the angle the simulator's tip-over limit is on). A tilt above ``shield_latch_deg`` latches
the shield: whatever the policy, the watchdog or ``enabled`` say, the command is the
``recovery_pose`` (mode SHIELD, with the reason), until a measured tilt is below
``shield_release_deg`` (hysteresis: a robot hovering at the latch threshold does not
chatter between the policy and the recovery pose). The policy that was active at the
latch does not run again: after the release the command is the safe pose (with the
reason) until a newly certified policy is activated, since that policy drove the robot
there and, given the flippers back, drives it there again. Only a measured tilt moves the latch:
a refused IMU value (NaN, not a rotation) neither latches nor releases it, so a latched
shield stays latched while the tilt cannot be measured (the reason says so), and an
unlatched one leaves the refused sample to the watchdog like any lost one. The shield
acts on slow failures (rearing up at a step face over seconds); a pose change takes
hundreds of milliseconds (flipper slew ~0.8 rad/s plus the actuation delay), so it
cannot undo a fast event such as a hard hit on a drop.

The timeouts and ``max_probe_offset`` can change while the loop runs
(:meth:`reconfigure`, the node's parameters); the rest of the configuration is fixed
at construction (the terrain map is built from it).

Threads: the node calls :meth:`on_imu` and :meth:`step` from its command thread
while :meth:`on_odom`, :meth:`on_points`, :meth:`offer_certificate`,
:meth:`reset_map` and ``enabled`` run on its main thread (a scan insert takes
milliseconds and must not hold up a command). No lock is needed: every input is
handed over by replacing one attribute with an immutable value (a tuple, a frozen
map answer, a policy object, a bool), each attribute has a single writer thread,
:meth:`step` reads each attribute once into a local, and the terrain map is only
fed by the main-thread methods. A step that overlaps an update sees each input
either before or after it, never half of one.

The terrain map is a :class:`~creps_ros.control.map_worker.MapBackend`: by default
a :class:`~creps_ros.control.map_worker.LocalMap` (the octomap in this thread:
each scan or query is answered before the call returns, so the main thread
holds the GIL for the insert), or a
:class:`~creps_ros.control.map_worker.MapWorker` (the same map in a child
process; the node's default). The height cache is the same for both: a query
after each scan, and one whenever the odometry pose has moved half a voxel or
turned since the last query was *asked*. With the worker the answer arrives
asynchronously (a few ms later; the worker thread is the answer's only writer),
and :meth:`step` meanwhile uses the previous answer, which carries the pose it
was computed at and the time of the newest scan in the map. The
``points_timeout`` watchdog applies to the scans received and to that newest
scan in the map (a map process that stops inserting is stale too), and while
the map process is down (died, restarting) the height is unknown: safe pose,
with the backend's reason.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from creps_ros.common.resources import config_path
from creps_ros.common.rotations import pitch_of, roll_of, tilt_of
from creps_ros.common.wire import InputError, finite_vector, unit_quaternion
from creps_ros.common.yaml_config import node_parameters, read_yaml
from creps_ros.control.map_worker import LocalMap, MapBackend, count_nonfinite
from creps_ros.core.flipper_policy import DEFAULT_LIMITS, LinearFlipperPolicy
from creps_ros.perception.frames import Pose, compose_poses, quaternion_from_euler
from creps_ros.perception.terrain_map import ProbeConfig, TerrainMapConfig
from creps_ros.safety.certificate import (
    Certificate,
    CertificateError,
    CertificateVerifier,
    SignedCertificate,
)


@dataclass(frozen=True)
class LoopConfig:
    imu_timeout: float = 0.2
    #: an IMU sample stamped further than this from the node's clock [s], in either
    #: direction (a stale driver buffer, a bag played into the live graph, a wrong RTC),
    #: is refused like a bad value; 0: stamps are not checked
    max_imu_stamp_offset: float = 1.0
    odom_timeout: float = 0.5
    points_timeout: float = 1.0
    #: flipper angles [rad] (front, rear) used whenever the policy may not run
    safe_pose: tuple[float, float] = (0.0, 0.0)
    front_limits: tuple[float, float] = DEFAULT_LIMITS
    rear_limits: tuple[float, float] = DEFAULT_LIMITS
    #: laser mount in base_link: (x, y, z, roll, pitch, yaw)
    laser_mount: tuple[float, float, float, float, float, float] = (0.14, 0.0, 0.16, 0, 0, 0)
    #: height of base_link above the ground plane under the robot [m]
    base_height: float = 0.092
    map: TerrainMapConfig = field(default_factory=TerrainMapConfig)
    #: the height ahead is used only if its probe point lies within this distance [m] of
    #: the probe point at the current odometry pose (position offset + reach x turn
    #: angle); an answer from a map process that fell behind is not acted on
    max_probe_offset: float = 0.05
    #: the tilt shield latches above this body tilt [deg] and releases below
    #: ``shield_release_deg``; ``shield`` False: never (the policy and watchdog alone)
    shield: bool = True
    shield_latch_deg: float = 32.0
    shield_release_deg: float = 25.0
    #: flipper angles [rad] (front, rear) while the shield is latched
    recovery_pose: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if not 0.0 < self.shield_release_deg < self.shield_latch_deg < 90.0:
            raise ValueError(f"the shield needs 0 < shield_release_deg "
                             f"({self.shield_release_deg:g}) < shield_latch_deg "
                             f"({self.shield_latch_deg:g}) < 90")
        for name, pose in (("safe_pose", self.safe_pose),
                           ("recovery_pose", self.recovery_pose)):
            lo_hi = (self.front_limits, self.rear_limits)
            if not all(math.isfinite(a) and lo <= a <= hi
                       for a, (lo, hi) in zip(pose, lo_hi, strict=True)):
                raise ValueError(f"{name} {tuple(pose)} is outside the flipper limits "
                                 f"{self.front_limits} / {self.rear_limits}")


#: how a shield reason begins (:attr:`ControlOutput.reasons`, the node's diagnostics)
SHIELD_REASON = "tilt shield latched"

#: why the policy active at a latch does not run after the release
TRIPPED_REASON = ("the active policy latched the tilt shield: the safe pose until a newly "
                  "certified policy is activated")

#: the :class:`LoopConfig` fields :meth:`FlipperLoop.reconfigure` may change at run time
RUNTIME_FIELDS = frozenset({"imu_timeout", "odom_timeout", "points_timeout",
                            "max_probe_offset", "max_imu_stamp_offset"})


def loop_config_from_params(p: Mapping[str, Any], **changes: Any) -> LoopConfig:
    """The LoopConfig of the flipper_controller node's parameters (``p``: their values by
    name, as the node declares them or as config/flipper_controller.yaml holds them), with
    ``changes`` to its fields: one mapping for the node and for every ROS-free run of
    the controller's loop."""
    map_cfg = TerrainMapConfig(
        resolution=p["map_resolution"],
        local_box_half_extents=(p["map_box_half_extent"], p["map_box_half_extent"], 0.75),
        probe=ProbeConfig(front_offset=p["front_offset"], lookahead=p["lookahead"]))
    values: dict[str, Any] = dict(
        imu_timeout=p["imu_timeout"], odom_timeout=p["odom_timeout"],
        max_imu_stamp_offset=p["max_imu_stamp_offset"],
        points_timeout=p["points_timeout"], max_probe_offset=p["max_probe_offset"],
        safe_pose=tuple(p["safe_pose"]), front_limits=tuple(p["flipper_limits"]),
        rear_limits=tuple(p["flipper_limits"]), laser_mount=tuple(p["laser_mount"]),
        base_height=p["base_height"], map=map_cfg, shield=bool(p["shield"]),
        shield_latch_deg=p["shield_latch_deg"], shield_release_deg=p["shield_release_deg"],
        recovery_pose=tuple(p["recovery_pose"]))
    values.update(changes)
    return LoopConfig(**values)


def configured_loop_config(**changes: Any) -> LoopConfig:
    """The LoopConfig of config/flipper_controller.yaml, the node's shipped parameters
    (map, probe, limits, poses, shield), with ``changes``: the controller of every
    ROS-free run (benchmarks, replays)."""
    path = config_path("flipper_controller.yaml")
    p = node_parameters(read_yaml(path), "flipper_controller", str(path))
    return loop_config_from_params(p, **changes)


class Mode(StrEnum):
    """Who decided a command (a ``str``: equal to its value)."""

    #: the certified policy ran
    POLICY = "policy"
    #: the safe pose: watchdog, no policy, or the controller disabled
    SAFE = "safe"
    #: the recovery pose: the tilt shield latched (above ``shield_latch_deg``, not yet
    #: below ``shield_release_deg``)
    SHIELD = "shield"


@dataclass(frozen=True)
class ShieldState:
    """The tilt shield after the latest IMU sample (immutable: handed over whole)."""

    latched: bool = False
    #: when it latched [s] (loop clock) and the tilt that latched it [deg]
    since: float = math.nan
    latched_tilt: float = math.nan
    #: the peak tilt while latched [deg]
    peak: float = math.nan
    #: the policy that was active when the shield last latched (kept after the release):
    #: it does not run again; a newly certified policy does
    tripped: object | None = None


@dataclass(frozen=True)
class ControlOutput:
    front: float
    rear: float
    mode: Mode
    reasons: tuple[str, ...]
    pitch: float
    height_ahead: float
    #: the policy asked for an angle beyond the joint limits (clipped)
    saturated: bool = False
    #: body tilt (pitch and roll together) of the latest good IMU sample [deg]; roll [rad]
    tilt: float = math.nan
    roll: float = math.nan
    #: ages of the inputs at this command [s] (nan: none yet): imu, odometry, point cloud,
    #: and the newest scan in the terrain map's answer
    ages: tuple[tuple[str, float], ...] = ()


class FlipperLoop:
    """Holds the latest inputs and the certified policy; :meth:`step` gives the command.

    ``map_backend`` replaces the in-process terrain map (built from ``config.map``), e.g.
    by a :class:`~creps_ros.control.map_worker.MapWorker`; the loop then owns it
    (:meth:`close`).
    """

    def __init__(self, config: LoopConfig, verifier: CertificateVerifier,
                 map_backend: MapBackend | None = None) -> None:
        self.config = config
        self.verifier = verifier
        self.map: MapBackend = map_backend if map_backend is not None else LocalMap(config.map)
        self.enabled = True
        self.policy: LinearFlipperPolicy | None = None
        self.certificate: Certificate | None = None
        self._imu: tuple[float, float, float, float] | None = None
        # (time, pitch [rad], roll [rad], tilt [deg]) of the last good IMU sample
        self.shield = ShieldState()                       # command thread only
        self._odom: tuple[float, Pose] | None = None      # (time, base_link pose)
        self._points_time: float | None = None
        self._imu_bad: str | None = None                  # why the last IMU value was refused
                                                          # (None after a good one)
        self._odom_bad: str | None = None                 # why the last odometry was refused
        self._height_pose: Pose | None = None             # pose of the last query asked
        self._requery_dist = 0.5 * config.map.resolution
        x, y, z, r, p, yw = config.laser_mount
        self._mount = Pose(np.array([x, y, z], float), quaternion_from_euler(r, p, yw))

    # ----------------------------------------------------------------- inputs

    def reconfigure(self, **changes: float) -> None:
        """Change the fields in :data:`RUNTIME_FIELDS` (ValueError for any other); the next
        :meth:`step` uses them."""
        fixed = set(changes) - RUNTIME_FIELDS
        if fixed:
            raise ValueError(f"cannot change {', '.join(sorted(fixed))} while running")
        self.config = dataclasses.replace(self.config, **changes)  # one attribute: atomic

    def on_imu(self, now: float, quaternion_xyzw: tuple[float, float, float, float],
               stamp_offset: float | None = None) -> str | None:
        """Take an IMU orientation and move the tilt shield. ``stamp_offset``: the
        sample's stamp minus the node's clock [s] (None: unstamped, not checked). A
        refused one is like a lost one: the last good pitch stays in use until
        ``imu_timeout`` and the shield stays as it is; returns why it was refused (None:
        taken)."""
        limit = self.config.max_imu_stamp_offset
        if stamp_offset is not None and limit > 0 and not abs(stamp_offset) <= limit:
            where = "ahead of" if stamp_offset > 0 else "behind"
            self._imu_bad = (f"imu stamp refused ({abs(stamp_offset):.3g} s {where} the "
                             f"clock, max_imu_stamp_offset {limit:g} s)")
            return self._imu_bad
        try:
            q = unit_quaternion(quaternion_xyzw, "imu orientation")
        except InputError as exc:
            self._imu_bad = f"imu value refused ({exc})"
            return self._imu_bad
        tilt = math.degrees(tilt_of(q))
        self._imu = (now, pitch_of(q), roll_of(q), tilt)  # REP-103: + is nose down
        self._imu_bad = None
        self._move_shield(now, tilt)
        return None

    def _move_shield(self, now: float, tilt: float) -> None:
        """Latch above ``shield_latch_deg``, release below ``shield_release_deg``."""
        c, sh = self.config, self.shield
        if not c.shield:
            if sh.latched:
                self.shield = ShieldState()
            return
        if sh.latched:
            if tilt < c.shield_release_deg:
                self.shield = ShieldState(tripped=sh.tripped)
            elif tilt > sh.peak:
                self.shield = dataclasses.replace(sh, peak=tilt)
        elif tilt > c.shield_latch_deg:
            self.shield = ShieldState(True, now, tilt, tilt, tripped=self.policy)

    def on_odom(self, now: float, position: tuple[float, float, float],
                quaternion_xyzw: tuple[float, float, float, float]) -> None:
        """Take an odometry pose (queries the height ahead when it moved); a refused one is
        a reason for the safe pose until the next good one."""
        try:
            pose = Pose(np.array(finite_vector(position, 3, "odometry position")),
                        np.array(unit_quaternion(quaternion_xyzw, "odometry orientation")))
        except InputError as exc:
            self._odom_bad = f"odometry refused ({exc})"
            return
        self._odom = (now, pose)
        self._odom_bad = None
        if self._height_pose is None or (
                np.linalg.norm(pose.position - self._height_pose.position) > self._requery_dist
                or abs(float(np.dot(pose.orientation, self._height_pose.orientation))) < 0.99995):
            self._refresh_height(now)

    def on_points(self, now: float, points_sensor: np.ndarray) -> int:
        """Insert a scan (laser frame) at the latest odometry pose, then query the height
        ahead there; returns the number of non-finite points dropped. A scan without a
        finite point is not inserted and does not count as fresh. Raises ValueError
        (only) for a scan the map cannot take (in this process: the sensor outside the
        octree's range); the caller drops it."""
        if self._odom is None:
            return len(points_sensor)
        nonfinite = count_nonfinite(points_sensor)
        if nonfinite == len(points_sensor):  # nothing to insert: the map stays as old as it is
            return nonfinite
        pose = self._odom[1]
        sensor_pose = compose_poses(pose, self._mount)
        dropped = self.map.insert_scan(now, points_sensor, sensor_pose, pose,
                                       float(pose.position[2]) - self.config.base_height)
        self._points_time = now
        self._height_pose = pose
        return dropped

    def _refresh_height(self, now: float) -> None:
        """Ask the map for the height ahead; cached, because a query costs ~1 ms and the
        answer only changes with a new scan or when the robot has moved (half a voxel)."""
        if self._odom is None:
            return
        pose = self._odom[1]
        self.map.query(now, pose, float(pose.position[2]) - self.config.base_height)
        self._height_pose = pose

    def _probe_offset(self, asked: Pose, now_pose: Pose) -> float:
        """Upper bound of how far apart the probe points of two base poses are [m]."""
        probe = self.config.map.probe           # fixed: not a runtime field
        reach = probe.front_offset + probe.lookahead
        dot = min(1.0, abs(float(np.dot(asked.orientation, now_pose.orientation))))
        turn = 2.0 * math.acos(dot)
        return float(np.linalg.norm(now_pose.position - asked.position)) + reach * turn

    def reset_map(self) -> None:
        """Forget the terrain: the height is unknown until the next scan."""
        self.map.reset()
        self._points_time = None
        self._height_pose = None

    def close(self) -> None:
        """Release the terrain map (stops a map process)."""
        self.map.close()

    def offer_certificate(self, wire: SignedCertificate | str, now: float) -> tuple[bool, str]:
        """Activate the certified policy if its certificate (the fields of a Certificate
        message, or the JSON wire form) verifies; else keep the old one."""
        try:
            cert = self.verifier.verify(wire, now)
        except CertificateError as exc:
            return False, str(exc)
        self.policy = LinearFlipperPolicy(cert.omega_array, self.config.front_limits,
                                          self.config.rear_limits)
        self.certificate = cert
        return True, f"activated candidate {cert.candidate_id}"

    # ----------------------------------------------------------------- output

    def step(self, now: float) -> ControlOutput:
        c = self.config
        # one read of each input (see "Threads" in the module docstring)
        enabled, policy, imu, odom = self.enabled, self.policy, self._imu, self._odom
        points_time, answer, map_fault = self._points_time, self.map.latest(), self.map.fault()
        imu_bad, odom_bad, shield = self._imu_bad, self._odom_bad, self.shield
        reasons: list[str] = []
        if not enabled:
            reasons.append("controller disabled")
        if policy is None:
            reasons.append("no certified policy")
        if odom_bad is not None:
            reasons.append(odom_bad)
        pitch = height = roll = tilt = float("nan")
        refused = "" if imu_bad is None else f"; last {imu_bad}"
        if imu is None:
            reasons.append("no imu yet" + refused)
        elif now - imu[0] > c.imu_timeout:
            reasons.append(f"imu stale ({now - imu[0]:.2f} s){refused}")
        else:
            # the last good sample, also when newer ones were refused
            pitch, roll, tilt = imu[1], imu[2], imu[3]
        if odom is None:
            reasons.append("no odometry yet")
        elif now - odom[0] > c.odom_timeout:
            reasons.append(f"odometry stale ({now - odom[0]:.2f} s)")
        points_fresh = False
        if points_time is None:
            reasons.append("no point cloud yet")
        elif now - points_time > c.points_timeout:
            reasons.append(f"point cloud stale ({now - points_time:.2f} s)")
        else:
            points_fresh = True
        if map_fault is not None:
            reasons.append(map_fault)
        elif answer is None:
            reasons.append("terrain ahead not measured yet")
        else:
            if points_fresh and answer.scan_time is not None and (
                    now - answer.scan_time > c.points_timeout):  # scans come, none goes in
                reasons.append(f"terrain map stale ({now - answer.scan_time:.2f} s)")
            offset = self._probe_offset(answer.pose, odom[1]) if odom is not None else 0.0
            if offset > c.max_probe_offset:
                reasons.append(f"terrain ahead measured {offset:.2f} m from the probe point")
            elif answer.height.ok:
                height = answer.height.height
            else:
                reasons.append(f"terrain ahead {answer.height.status.value}")
        if policy is not None and policy is shield.tripped:
            reasons.append(TRIPPED_REASON)
        nan = math.nan
        scan_time = answer.scan_time if answer is not None else None
        ages = (("imu", now - imu[0] if imu is not None else nan),
                ("odom", now - odom[0] if odom is not None else nan),
                ("points", now - points_time if points_time is not None else nan),
                ("map_scan", now - scan_time if scan_time is not None else nan))
        if shield.latched:  # before everything: a tilted robot gets the recovery pose
            front, rear = c.recovery_pose
            return ControlOutput(front, rear, Mode.SHIELD,
                                 (self._shield_reason(now, shield, imu, imu_bad), *reasons),
                                 pitch, height, tilt=tilt, roll=roll, ages=ages)
        if reasons or policy is None:
            front, rear = c.safe_pose
            return ControlOutput(front, rear, Mode.SAFE, tuple(reasons), pitch, height,
                                 tilt=tilt, roll=roll, ages=ages)
        cmd = policy.command(pitch, height)
        return ControlOutput(cmd.front, cmd.rear, Mode.POLICY, (), pitch, height, cmd.saturated,
                             tilt=tilt, roll=roll, ages=ages)

    def _shield_reason(self, now: float, shield: ShieldState,
                       imu: tuple[float, float, float, float] | None,
                       imu_bad: str | None) -> str:
        c = self.config
        text = (f"{SHIELD_REASON}: tilt {shield.latched_tilt:.1f} deg above "
                f"{c.shield_latch_deg:g} deg {now - shield.since:.2f} s ago (peak "
                f"{shield.peak:.1f}); recovery pose until below {c.shield_release_deg:g} deg")
        if imu_bad is not None:
            text += f"; tilt not measured now ({imu_bad}), the shield stays latched"
        elif imu is not None:
            text += (f"; now {imu[3]:.1f} deg (pitch {math.degrees(imu[1]):+.1f}, roll "
                     f"{math.degrees(imu[2]):+.1f})")
        return text
