"""Where the simulated policy's "height ahead" comes from: exact terrain or the robot's map.

One concept, one protocol: every source here implements
:class:`creps_ros.perception.terrain_map.HeightSource` (``height_ahead(base_pose, *,
lookahead, front_offset, reference_z) -> HeightQuery``), the same call the flipper
controller makes on the robot.  A source may also have ``update(time)``, which the episode
calls after every control step (sources that sense, e.g. a laser at its scan rate).

* :class:`ExactHeightAhead` -- the analytic terrain (:meth:`Terrain.exact_height`) through
  the probe geometry of the robot's map, without sensing: fast, the learning default.
* :class:`LaserTerrainMap` -- the simulated laser (:mod:`creps_ros.sim.laser`) at a scan
  rate, the robot's own body removed with
  :func:`creps_ros.perception.frames.points_in_box` (a box round the body and one round each
  flipper at its current angle, as the controller does from its joint states), into
  :class:`creps_ros.perception.terrain_map.TerrainMap` -- the code the robot runs.

Sources are built per episode by a factory from a :class:`HeightContext`;
:func:`resolve_height_source` maps the config names ``exact`` / ``octomap`` to factories.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from creps_ros.common.rotations import yaw_of
from creps_ros.perception.frames import (
    IDENTITY_QUATERNION,
    Pose,
    compose_poses,
    points_in_box,
    transform_points,
)
from creps_ros.perception.terrain_map import (
    ExactHeightSource,
    HeightQuery,
    HeightSource,
    HeightStatus,
    ProbeConfig,
    TerrainMap,
    TerrainMapConfig,
)
from creps_ros.sim.config import SimConfig
from creps_ros.sim.laser import LaserConfig, SimulatedLaser
from creps_ros.sim.terrain import Terrain

__all__ = [
    "ExactHeightAhead",
    "HeightContext",
    "HeightSource",
    "HeightSourceFactory",
    "LaserTerrainMap",
    "resolve_height_source",
]


@dataclass(frozen=True)
class HeightContext:
    """What a height source of one episode may use: the model, the world and a Generator
    (seeded from the episode seed) for sensor noise."""

    config: SimConfig
    terrain: Terrain
    client: Any
    rover: Any
    rng: np.random.Generator


#: Builds the height source of an episode.
HeightSourceFactory = Callable[[HeightContext], HeightSource]


def probe_config(cfg: SimConfig, footprint_radius: float | None = None) -> ProbeConfig:
    """The probe of the robot's map with this model's geometry: the body front
    (half the body length) plus ``episode.lookahead``; footprint ``footprint_radius``
    (default: the exact source's ``perception.footprint_radius``)."""
    return ProbeConfig(
        front_offset=0.5 * cfg.rover.body_size[0],
        lookahead=cfg.episode.lookahead,
        footprint_radius=cfg.perception.footprint_radius if footprint_radius is None
        else float(footprint_radius),
    )


class ExactHeightAhead:
    """Height ahead from the analytic terrain: what a perfect octomap would report.

    Footprint 0 takes a pure-Python single-point path (~10 us, called every control
    step); a footprint > 0 uses :class:`~creps_ros.perception.terrain_map.ExactHeightSource`
    (same footprint sampling, window and reduction as the map)."""

    def __init__(self, terrain: Terrain, probe: ProbeConfig | None = None) -> None:
        self.terrain = terrain
        self.probe = probe or ProbeConfig()
        self._footprint = ExactHeightSource(terrain.exact_height, self.probe)

    @classmethod
    def from_context(cls, ctx: HeightContext) -> ExactHeightAhead:
        return cls(ctx.terrain, probe_config(ctx.config))

    def height_ahead(
        self,
        base_pose: Pose | tuple,
        *,
        lookahead: float | None = None,
        front_offset: float | None = None,
        reference_z: float | None = None,
    ) -> HeightQuery:
        p = self.probe
        la = p.lookahead if lookahead is None else float(lookahead)
        fo = p.front_offset if front_offset is None else float(front_offset)
        position, quat = base_pose[0], base_pose[1]
        ref = float(position[2]) - p.base_height if reference_z is None else float(reference_z)
        yaw = yaw_of(quat)
        dist = fo + la
        x = position[0] + dist * math.cos(yaw)
        y = position[1] + dist * math.sin(yaw)
        if p.footprint_radius > 0.0:
            return self._footprint.height_at(float(x), float(y), ref)
        h = float(self.terrain.exact_height(float(x), float(y))) - ref
        if h < -p.max_drop:
            return HeightQuery(math.nan, HeightStatus.NO_SURFACE, 0, 1, 1, 0, False,
                               float(x), float(y), ref)
        clipped = h > p.max_rise
        return HeightQuery(min(h, p.max_rise), HeightStatus.OK, 1, 1, 1, 1, clipped,
                           float(x), float(y), ref)


class MountedLaser(SimulatedLaser):
    """The simulated laser at a fixed mount in ``base_link`` (not at a link's centre: the
    rays must start outside the scanner housing, and the base pose PyBullet reports is the
    centre of mass, which moves with the centre-of-mass variants)."""

    def __init__(self, client: Any, rover: Any, mount: tuple[float, float, float],
                 config: LaserConfig, rng: np.random.Generator | None) -> None:
        super().__init__(client, rover.body_id, -1, config, rng=rng)
        self.rover = rover
        self.mount = Pose(np.asarray(mount, dtype=float), IDENTITY_QUATERNION)

    def sensor_pose(self) -> Pose:
        origin, quat = self.rover.origin_pose()
        return compose_poses(Pose(origin, np.asarray(quat, dtype=float)), self.mount)


class LaserTerrainMap:
    """Simulated laser -> self-filter -> :class:`TerrainMap`, scanned at ``scan_rate_hz``.

    Odometry is perfect (the true sensor pose); what differs from the exact source is what
    the robot's map really sees: voxels, occlusion (the body hides the ground right in
    front of it until it was seen from farther back; the pallet hides the ground behind its
    far edge), and returns of the robot's own flippers that the self-filter must remove.
    """

    def __init__(self, ctx: HeightContext) -> None:
        cfg = ctx.config
        pc, rc = cfg.perception, cfg.rover
        self.rover = ctx.rover
        self.client = ctx.client
        self.map = TerrainMap(TerrainMapConfig(resolution=pc.resolution,
                                               probe=probe_config(
                                                   cfg, pc.map_footprint_radius)))
        top = rc.body_z + rc.body_size[2] / 2 + rc.scanner_size[2]
        laser_cfg = LaserConfig(n_azimuth=pc.laser_azimuth, n_elevation=pc.laser_elevation,
                                elevation_deg=tuple(pc.laser_elevation_deg),
                                range_noise=pc.laser_range_noise)
        self.laser = MountedLaser(ctx.client, ctx.rover, pc.laser_mount, laser_cfg,
                                   ctx.rng if pc.laser_range_noise > 0 else None)
        self.period = 1.0 / pc.scan_rate_hz
        self._next = 0.0
        m = pc.self_filter_margin
        r = rc.wheel_radius
        # Body with tracks and sprockets: from 1 cm above the track bottom (the ground
        # under the robot stays) to the scanner top.
        z_lo, z_hi = -r + 0.01, top + m
        self._body_box = (
            np.array([0.0, 0.0, 0.5 * (z_lo + z_hi)]),
            np.array([rc.axis_x + r + m, rc.flipper_y + rc.flipper_width / 2 + m,
                      0.5 * (z_hi - z_lo)]),
        )
        reach = rc.flipper_length + rc.flipper_tip_radius
        # One box per flipper, at either side of its pair's link frame.
        fhalf = np.array([0.5 * (reach + r) + m, rc.flipper_width / 2 + m, r + m])
        self._flipper_boxes = [
            (Pose(np.array([0.5 * (reach - r), y, 0.0]), IDENTITY_QUATERNION), fhalf)
            for y in (rc.flipper_y, -rc.flipper_y)]
        self.n_scans = 0
        self.n_self_points = 0

    def self_boxes(self) -> list[tuple[Pose, np.ndarray]]:
        """World poses and half extents of the self-filter boxes (body, four flippers)."""
        origin, quat = self.rover.origin_pose()
        base = Pose(origin, np.asarray(quat, dtype=float))
        centre, half = self._body_box
        boxes = [(compose_poses(base, Pose(centre, IDENTITY_QUATERNION)), half)]
        for link in self.rover.links.flippers:
            state = self.client.getLinkState(self.rover.body_id, link,
                                             computeForwardKinematics=True)
            frame = Pose(np.asarray(state[4], dtype=float), np.asarray(state[5], dtype=float))
            boxes += [(compose_poses(frame, offset), fhalf)
                      for offset, fhalf in self._flipper_boxes]
        return boxes

    def scan(self) -> None:
        """One scan: world points minus the robot's own, into the map."""
        pts, pose = self.laser.scan()
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        world = transform_points(pts, pose)
        own = np.zeros(len(world), dtype=bool)
        for box_pose, half in self.self_boxes():
            own |= points_in_box(world, box_pose, half)
        self.n_self_points += int(np.count_nonzero(own))
        self.map.insert_scan(world[~own], pose.position)
        self.n_scans += 1

    def update(self, time: float) -> None:
        """Scan if a scan is due at ``time`` [s] (first scan at 0)."""
        if time + 1e-9 >= self._next:
            self.scan()
            while self._next <= time + 1e-9:
                self._next += self.period

    def height_ahead(
        self,
        base_pose: Pose | tuple,
        *,
        lookahead: float | None = None,
        front_offset: float | None = None,
        reference_z: float | None = None,
    ) -> HeightQuery:
        return self.map.height_ahead(base_pose, lookahead=lookahead,
                                     front_offset=front_offset, reference_z=reference_z)


_NAMED: dict[str, HeightSourceFactory] = {
    "exact": ExactHeightAhead.from_context,
    "octomap": LaserTerrainMap,
}


def resolve_height_source(source: str | HeightSourceFactory | None,
                          cfg: SimConfig) -> HeightSourceFactory:
    """A factory from a name (``exact`` | ``octomap``), a factory, or None (the config's
    ``perception.source``)."""
    if source is None:
        source = cfg.perception.source
    if isinstance(source, str):
        try:
            return _NAMED[source]
        except KeyError:
            raise ValueError(f"unknown height source {source!r}; "
                             f"choose one of {sorted(_NAMED)}") from None
    return source
