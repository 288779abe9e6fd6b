"""The embedded robot's world (config/real_world.yaml): outside the gate's model family,
seeded, and strictly read."""

from __future__ import annotations

import numpy as np
import pytest

from creps_ros.common.yaml_config import ConfigError
from creps_ros.sim.config import SimConfig, load_config
from creps_ros.sim.obstacles import obstacle_config
from creps_ros.sim.real_world import load_real_world, real_world_config
from creps_ros.sim.robot import SimulatedRobot
from creps_ros.sim.terrain import PALLET_HEIGHT, Terrain, as_built, pallet_boxes


def test_the_shipped_real_world_is_outside_the_gates_family() -> None:
    base = obstacle_config("pallet", load_config())
    world = load_real_world()
    cfg = real_world_config(base, world, seed=7)
    unc = base.uncertainty
    # not a corner of the ranges the gate simulates, and another physics and perception
    assert cfg.physics.rate_hz != base.physics.rate_hz
    assert cfg.terrain.tolerance > 0 and cfg.terrain.warp > 0
    m = world.model
    corners = [(unc.terrain_friction, m.terrain_friction), (unc.mass_scale, m.mass_scale),
               (unc.com_x, m.com_x), (unc.com_z, m.com_z)]
    assert not all(v in r for r, v in corners)
    # the gate's own thresholds and task are untouched
    assert cfg.safety == base.safety and cfg.episode.speed == base.episode.speed


def test_the_pallet_as_built_is_seeded_and_close_to_the_drawing() -> None:
    exact = pallet_boxes()
    a = as_built(exact, 0.004, 0.004, np.random.default_rng(1))
    b = as_built(exact, 0.004, 0.004, np.random.default_rng(1))
    c = as_built(exact, 0.004, 0.004, np.random.default_rng(2))
    assert a == b and a != c
    deck = [box for box in a if box.top > PALLET_HEIGHT - 0.015]
    assert len(deck) == 10  # 5 deck boards, each in two halves
    tops = np.array([box.top for box in deck])
    assert np.all(np.abs(tops - PALLET_HEIGHT) <= 0.004 + 0.004 + 0.002 + 1e-9)
    assert np.ptp(tops) > 0.001  # warped: not one plane
    # nothing floats: every part under the deck keeps its base
    for before, after in zip([x for x in exact if x.top < PALLET_HEIGHT - 1e-9],
                             [x for x in a if x.top < PALLET_HEIGHT - 0.015], strict=True):
        assert after.center[2] - after.half[2] == pytest.approx(
            before.center[2] - before.half[2], abs=1e-12)


def test_a_terrain_without_tolerance_is_the_drawing() -> None:
    cfg = SimConfig().terrain
    assert Terrain.from_config(cfg).boxes == Terrain.from_config(
        cfg.__class__(**{**cfg.__dict__, "tolerance_seed": 5})).boxes


def test_unknown_keys_and_bad_values_are_errors(tmp_path) -> None:
    good = (load_real_world().source)
    text = open(good).read()
    for bad, match in ((text + "wind: {speed: 3}\n", "unknown sections"),
                       (text.replace("rate_hz: 480.0", "rate_hz: fast"), "rate_hz"),
                       (text.replace("  mass_scale: 1.15\n", ""), "missing"),
                       (text.replace("warp: 0.004", "wrap: 0.004"), "wrap")):
        path = tmp_path / "world.yaml"
        path.write_text(bad)
        with pytest.raises(ConfigError, match=match):
            load_real_world(path)


def test_the_robot_names_its_world() -> None:
    with pytest.raises(ValueError, match="unknown world"):
        SimulatedRobot(world="moon")
    robot = SimulatedRobot(world="real", seed=3)
    try:
        assert robot.world == "real" and "real world" in robot.description
        assert robot.env.config.physics.rate_hz == 480.0
        assert robot.env.config.terrain.tolerance_seed == 3
    finally:
        robot.close()


def test_the_robots_laser_takes_the_worlds_range_noise(tmp_path) -> None:
    text = open(load_real_world().source).read()
    noisy = tmp_path / "noisy.yaml"
    noisy.write_text(text.replace("laser_range_noise: 0.0", "laser_range_noise: 0.01"))
    scans = {}
    for name, path in (("exact", None), ("noisy", noisy)):
        robot = SimulatedRobot(world="real", world_config=path, seed=3)
        try:
            scans[name] = (robot.scan(), robot.scan())
        finally:
            robot.close()
    a, b = scans["exact"]
    assert np.array_equal(a, b, equal_nan=True)
    a, b = scans["noisy"]
    ok = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
    assert ok.sum() > 100 and not np.allclose(a[ok], b[ok])
