"""Height sources of the simulator: the exact probe and the robot's octomap from the
simulated laser, behind the one perception protocol, and how well they agree."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from creps_ros.perception.terrain_map import (
    ExactHeightSource,
    HeightSource,
    HeightStatus,
    ProbeConfig,
)
from creps_ros.sim.episode import SafeTraversalEpisode, rollout
from creps_ros.sim.height_sources import (
    ExactHeightAhead,
    HeightContext,
    LaserTerrainMap,
    probe_config,
    resolve_height_source,
)
from creps_ros.sim.terrain import Terrain

from .conftest import AGGRESSIVE, CLIMB, FLAT

#: Octomap vs exact height with the same footprint: one 2 cm voxel plus the half voxel of a
#: surface inside its voxel (the map reports voxel centres).
TOLERANCE = 0.03


def test_sources_implement_the_perception_protocol(config) -> None:
    terrain = Terrain.from_config(config.terrain, face_x=1.1)
    assert isinstance(ExactHeightAhead(terrain), HeightSource)
    assert resolve_height_source(None, config) is resolve_height_source("exact", config)
    assert resolve_height_source("octomap", config) is LaserTerrainMap
    with pytest.raises(ValueError, match="unknown height source"):
        resolve_height_source("lidar", config)


def test_fast_point_probe_equals_the_perception_exact_source(config) -> None:
    terrain = Terrain.from_config(config.terrain, face_x=1.1)
    probe = ProbeConfig(footprint_radius=0.0)
    fast, ref = ExactHeightAhead(terrain, probe), ExactHeightSource(terrain.exact_height, probe)
    rng = np.random.default_rng(0)
    for _ in range(200):
        x, y, yaw = rng.uniform(0.3, 2.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.4, 0.4)
        pose = (np.array([x, y, 0.09]), np.array([0.0, 0.0, math.sin(yaw / 2),
                                                  math.cos(yaw / 2)]))
        a = fast.height_ahead(pose, reference_z=0.0)
        b = ref.height_ahead(pose, reference_z=0.0)
        assert a.status == b.status and a.height == pytest.approx(b.height, abs=1e-12)


def _episode_with_map(config, flippers: tuple[float, float]):
    cfg = config.replace(terrain={"kind": "flat"})
    env = SafeTraversalEpisode(cfg)
    env.reset(seed=0, initial_flippers=flippers)
    src = LaserTerrainMap(HeightContext(cfg, env.terrain, env.client, env.rover,
                                        np.random.default_rng(0)))
    return env, src


def test_self_filter_keeps_the_robot_out_of_the_map(config) -> None:
    # Flippers raised into the laser's view: their returns must not become terrain.
    env, src = _episode_with_map(config, (1.2, 0.0))
    try:
        src.scan()
        occ = src.map.occupied_voxels()
        pts, pose = src.laser.scan()
    finally:
        env.close()
    assert src.n_self_points > 100
    assert len(occ) > 50
    assert np.all(occ[:, 2] < 0.03)  # flat world: only the ground is occupied
    # Without the filter the flippers would be mapped (returns well above the ground).
    from creps_ros.perception.frames import transform_points
    world = transform_points(pts[np.all(np.isfinite(pts), axis=1)], pose)
    assert np.count_nonzero(world[:, 2] > 0.05) > 50


class _Shadow:
    """Drives the policy with the exact point probe (the reference trajectory) while the
    octomap from the laser and an exact probe with the map's footprint run alongside."""

    log: list[tuple[float, float, float, str]] = []

    def __init__(self, ctx: HeightContext) -> None:
        self.policy_source = ExactHeightAhead.from_context(ctx)
        # Both with the robot's footprint (the map's default).
        fp = ctx.config.perception.map_footprint_radius
        self.exact = ExactHeightAhead(ctx.terrain, probe_config(ctx.config, fp))
        self.octomap = LaserTerrainMap(ctx)

    def update(self, time: float) -> None:
        self.octomap.update(time)

    def height_ahead(self, base_pose, **kw):
        e = self.exact.height_ahead(base_pose, **kw)
        o = self.octomap.height_ahead(base_pose, **kw)
        _Shadow.log.append((float(base_pose[0][0]), e.height, o.height, o.status.value))
        return self.policy_source.height_ahead(base_pose, **kw)


def test_octomap_agrees_with_the_exact_probe_along_the_climb_episode(config) -> None:
    _Shadow.log = []
    res = rollout(CLIMB, seed=0, config=config, height_source=_Shadow)
    reference = rollout(CLIMB, seed=0, config=config)
    assert res.same_outcome(reference)  # the shadow map did not touch the episode
    log = _Shadow.log
    x = np.array([r[0] for r in log])
    exact = np.array([r[1] for r in log])
    octo = np.array([r[2] for r in log])
    ok = np.array([r[3] == "ok" for r in log])
    assert ok.mean() > 0.85
    diff = np.abs(octo[ok] - exact[ok])
    assert np.mean(diff <= TOLERANCE) >= 0.99
    assert diff.max() <= 0.144 + 0.02  # a miss is at most one voxel across an edge
    # Unknown mostly where the robot cannot see: the ground just ahead at the start
    # (hidden by its own body) and behind the pallet's far edge (hidden by the pallet);
    # else only a few steps on the top while the nose is up (the fan looks past the probe).
    x_far = 1.1 + 1.2
    probe = x + 0.45
    hidden = (x < x[0] + 0.15) | ((probe > x_far - 0.05) & (probe < x_far + 0.35))
    assert np.count_nonzero(~ok & hidden) >= 20
    assert np.count_nonzero(~ok & ~hidden) <= 10


@pytest.mark.slow
@pytest.mark.parametrize("name", ["FLAT", "CLIMB", "AGGRESSIVE"])
def test_reference_outcomes_hold_on_the_robots_own_map(config, name: str) -> None:
    # With the robot's 4 cm footprint.  (With a single voxel column AGGRESSIVE's height is
    # unknown on ~30% of its steps, the watchdog's safe pose takes over and it crosses.)
    omega = {"FLAT": FLAT, "CLIMB": CLIMB, "AGGRESSIVE": AGGRESSIVE}[name]
    res = rollout(omega, seed=0, config=config, height_source="octomap")
    assert not np.all(np.isfinite(res.traces["height_ahead"]))  # it did meet the unknown
    if name == "FLAT":
        assert res.safe and res.reward < 0.15
    elif name == "CLIMB":
        assert res.safe and res.reward > 0.85
    else:
        assert not res.safe and res.first_unsafe.cause == "tip_over"


def test_unknown_height_holds_the_safe_pose(config) -> None:
    class Blind:
        def __init__(self, ctx) -> None:
            self.exact = ExactHeightAhead.from_context(ctx)

        def height_ahead(self, base_pose, **kw):
            q = self.exact.height_ahead(base_pose, **kw)
            return replace(q, height=math.nan, status=HeightStatus.UNKNOWN)

    res = rollout(CLIMB, seed=0, config=config.replace(episode={"duration": 1.0}),
                  height_source=Blind)
    assert np.all(np.isnan(res.traces["height_ahead"]))
    assert np.all(res.traces["front_cmd"] == 0.0) and np.all(res.traces["rear_cmd"] == 0.0)
