"""Terrain map: octomap from synthetic scans -> height ahead of the body.

Scans are cast analytically (creps_ros.perception.synthetic_scan) from a sensor 0.4 m above
the ground, over a flat floor and a EUR pallet (1.2 x 0.8 x 0.144 m), so the true height
under every probe point is known.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from creps_ros.perception import (
    ExactHeightSource,
    HeightSource,
    HeightStatus,
    Pose,
    ProbeConfig,
    TerrainMap,
    TerrainMapConfig,
    compose_poses,
    inverse_transform_points,
    points_in_box,
    probe_point,
    quaternion_from_euler,
    quaternion_multiply,
    quaternion_to_matrix,
    transform_points,
    yaw_from_quaternion,
)
from creps_ros.perception.synthetic_scan import (
    EUR_PALLET_HEIGHT,
    EUR_PALLET_LENGTH,
    Scene,
    eur_pallet,
    fan_directions,
    simulate_scan,
)

RES = 0.02
SENSOR_MOUNT = Pose((0.0, 0.0, 0.4))  # sensor 0.4 m above base_footprint, looking forward
PROBE_DIST = 0.25 + 0.20  # default front_offset + lookahead
PALLET_NEAR_EDGE = 1.0
PALLET_SCENE = Scene((eur_pallet((PALLET_NEAR_EDGE + 0.5 * EUR_PALLET_LENGTH, 0.0)),))
FLAT_SCENE = Scene(())


def scan_into(
    tmap: TerrainMap,
    scene: Scene,
    base_pose: Pose,
    n_az: int = 125,
    n_el: int = 80,
) -> None:
    """One 10k-ray fan scan from the sensor on a robot at ``base_pose``, in the sensor frame."""
    sensor_pose = compose_poses(base_pose, SENSOR_MOUNT)
    points = simulate_scan(scene, sensor_pose, fan_directions(n_az, n_el))
    tmap.insert_scan_sensor_frame(points, sensor_pose)


def mapped(
    scene: Scene, base_xs: list[float], config: TerrainMapConfig | None = None
) -> TerrainMap:
    tmap = TerrainMap(config)
    for x in base_xs:
        scan_into(tmap, scene, Pose.from_xyz_rpy(x, 0.0, 0.0))
    return tmap


@pytest.fixture(scope="module")
def pallet_map() -> TerrainMap:
    """Pallet scene scanned while approaching: base at x = 0.0 and 0.3 (near edge at 1.0)."""
    return mapped(PALLET_SCENE, [0.0, 0.3])


# --- geometry helpers -------------------------------------------------------------------


def test_quaternion_matrix_matches_euler_composition() -> None:
    roll, pitch, yaw = 0.3, -0.4, 2.0
    rx = np.array(
        [[1, 0, 0], [0, math.cos(roll), -math.sin(roll)], [0, math.sin(roll), math.cos(roll)]]
    )
    ry = np.array(
        [[math.cos(pitch), 0, math.sin(pitch)], [0, 1, 0], [-math.sin(pitch), 0, math.cos(pitch)]]
    )
    rz = np.array(
        [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
    )
    q = quaternion_from_euler(roll, pitch, yaw)
    np.testing.assert_allclose(quaternion_to_matrix(q), rz @ ry @ rx, atol=1e-12)
    assert yaw_from_quaternion(q) == pytest.approx(yaw)
    # (x, y, z, w) order: a pure yaw has only z and w.
    np.testing.assert_allclose(quaternion_from_euler(0, 0, math.pi / 2), [0, 0, 2**-0.5, 2**-0.5])


def test_transform_points_vectorised_matches_loop_and_inverts() -> None:
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(50, 3))
    pose = Pose((1.0, -2.0, 0.5), quaternion_from_euler(0.1, 0.2, -1.0))
    out = transform_points(pts, pose)
    rot = quaternion_to_matrix(pose.orientation)
    expected = np.array([rot @ p + np.asarray(pose.position) for p in pts])
    np.testing.assert_allclose(out, expected, atol=1e-12)
    np.testing.assert_allclose(inverse_transform_points(out, pose), pts, atol=1e-12)
    # NaN rows stay NaN and do not contaminate the others.
    pts[3] = np.nan
    out = transform_points(pts, pose)
    assert np.isnan(out[3]).all() and np.isfinite(np.delete(out, 3, axis=0)).all()


def test_compose_poses_is_transform_composition() -> None:
    a = Pose((1.0, 2.0, 0.0), quaternion_from_euler(0.0, 0.3, 1.2))
    b = Pose((0.1, 0.0, 0.4), quaternion_from_euler(0.2, 0.0, 0.0))
    p = np.array([[0.5, -0.2, 0.3]])
    np.testing.assert_allclose(
        transform_points(p, compose_poses(a, b)), transform_points(transform_points(p, b), a)
    )
    q = quaternion_multiply(a.orientation, b.orientation)
    assert np.linalg.norm(q) == pytest.approx(1.0)


def test_probe_point_uses_yaw_only() -> None:
    """Pitching or rolling the body must not move the probe point."""
    flat = Pose.from_xyz_rpy(1.0, 2.0, 0.0, yaw=0.7)
    pitched = Pose.from_xyz_rpy(1.0, 2.0, 0.0, roll=0.2, pitch=-0.5, yaw=0.7)
    expected = np.array([1.0 + 0.45 * math.cos(0.7), 2.0 + 0.45 * math.sin(0.7)])
    np.testing.assert_allclose(probe_point(flat, 0.25, 0.20), expected, atol=1e-12)
    np.testing.assert_allclose(probe_point(pitched, 0.25, 0.20), expected, atol=1e-12)


def test_points_in_box_oriented() -> None:
    box = Pose((1.0, 0.0, 0.0), quaternion_from_euler(0, 0, math.pi / 4))
    pts = np.array([[1.0, 0.0, 0.0], [1.0 + 0.3, 0.3, 0.0], [1.3, 0.0, 0.0], [np.nan, 0, 0]])
    np.testing.assert_array_equal(
        points_in_box(pts, box, (0.5, 0.1, 0.1)), [True, True, False, False]
    )


@pytest.mark.parametrize(
    "bad", [np.zeros((5, 2)), np.zeros((3, 5)), np.zeros(3), np.zeros((2, 3, 1)), [[1.0, 2.0]]]
)
def test_wrong_point_shapes_raise(bad: np.ndarray) -> None:
    tmap = TerrainMap()
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        tmap.insert_scan(bad, np.zeros(3))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        transform_points(bad, Pose((0, 0, 0)))


@pytest.mark.parametrize("origin", [np.zeros(2), np.zeros((1, 3)), [0.0, np.nan, 0.0]])
def test_bad_sensor_origin_raises(origin: np.ndarray) -> None:
    with pytest.raises(ValueError, match="sensor_origin_world"):
        TerrainMap().insert_scan(np.zeros((4, 3)), origin)


def test_bad_quaternion_raises() -> None:
    with pytest.raises(ValueError, match="quaternion"):
        transform_points(np.zeros((2, 3)), Pose((0, 0, 0), (0, 0, 0, 0)))
    with pytest.raises(ValueError, match="quaternion"):
        transform_points(np.zeros((2, 3)), Pose((0, 0, 0), (0, 0, 1)))


def test_synthetic_scan_hits_lie_on_the_scene() -> None:
    """The reference ray caster itself: every return is on the floor or the pallet surface."""
    sensor = compose_poses(Pose.from_xyz_rpy(0.3, 0.1, 0.0, yaw=0.2), SENSOR_MOUNT)
    pts = transform_points(simulate_scan(PALLET_SCENE, sensor, fan_directions(50, 40)), sensor)
    pts = pts[np.isfinite(pts).all(axis=1)]
    on_floor = np.abs(pts[:, 2]) < 1e-9
    on_top = np.abs(pts[:, 2] - EUR_PALLET_HEIGHT) < 1e-9
    on_face = np.abs(pts[:, 0] - PALLET_NEAR_EDGE) < 1e-9
    assert np.all(on_floor | on_top | on_face)
    assert on_top.sum() > 100 and on_face.sum() > 10
    # Floor hits never lie under the pallet, top hits always over it.
    pallet = PALLET_SCENE.boxes[0]
    assert not pallet.covers_xy(pts[on_floor, 0], pts[on_floor, 1]).any()
    assert pallet.covers_xy(pts[on_top, 0], pts[on_top, 1]).all()


# --- heights ----------------------------------------------------------------------------


def test_flat_floor_height_is_zero_within_a_voxel() -> None:
    tmap = mapped(FLAT_SCENE, [0.0])
    for base_x in (0.0, 0.2, 0.5):  # probe 0.45-0.95 m ahead of the sensor
        q = tmap.height_ahead(Pose.from_xyz_rpy(base_x, 0.0, 0.0))
        assert q.status is HeightStatus.OK
        assert abs(q.height) <= RES
        assert not q.clipped
        if base_x == 0.0:  # close to the sensor the fan is dense: every column saw the floor
            assert q.n_columns_hit == q.n_columns == 12


def test_height_over_pallet(pallet_map: TerrainMap) -> None:
    # Probe 0.25 m onto the pallet: base at 1.0 + 0.25 - 0.45.
    q = pallet_map.height_ahead(Pose.from_xyz_rpy(PALLET_NEAR_EDGE + 0.25 - PROBE_DIST, 0, 0))
    assert q.status is HeightStatus.OK
    assert q.height == pytest.approx(EUR_PALLET_HEIGHT, abs=RES)
    assert q.x == pytest.approx(PALLET_NEAR_EDGE + 0.25)
    # And on the floor 0.2 m before the pallet.
    q = pallet_map.height_ahead(Pose.from_xyz_rpy(PALLET_NEAR_EDGE - 0.2 - PROBE_DIST, 0, 0))
    assert q.ok and abs(q.height) <= RES


def first_step_position(heights: np.ndarray, xs: np.ndarray) -> float:
    above = np.nonzero(heights > 0.5 * EUR_PALLET_HEIGHT)[0]
    assert above.size, "the step was never seen"
    return float(xs[above[0]])


def test_transition_at_the_right_distance(pallet_map: TerrainMap) -> None:
    """With the max over a 4 cm footprint, the step shows up 4 cm before the edge."""
    base_xs = np.arange(0.2, 0.8, 0.005)
    heights = np.array(
        [pallet_map.height_ahead(Pose.from_xyz_rpy(x, 0, 0)).height for x in base_xs]
    )
    assert np.all(np.isfinite(heights))
    expected_base_x = PALLET_NEAR_EDGE - 0.04 - PROBE_DIST
    x_step = first_step_position(heights, base_xs)
    assert abs(x_step - expected_base_x) <= 1.5 * RES
    # Flat before, step after, nothing in between (a clean transition).
    assert np.all(np.abs(heights[base_xs < x_step - RES]) <= RES)
    over = base_xs > x_step + RES
    np.testing.assert_allclose(heights[over], EUR_PALLET_HEIGHT, atol=RES)
    # A longer look-ahead moves the transition back by exactly the difference.
    heights_long = np.array(
        [
            pallet_map.height_ahead(Pose.from_xyz_rpy(x, 0, 0), lookahead=0.35).height
            for x in base_xs
        ]
    )
    assert first_step_position(heights_long, base_xs) == pytest.approx(x_step - 0.15, abs=0.006)


def test_median_footprint_places_the_edge_at_the_edge() -> None:
    probe = ProbeConfig(reduce="median")
    tmap = mapped(PALLET_SCENE, [0.0, 0.3], TerrainMapConfig(probe=probe))
    xs = np.arange(0.8, 1.2, 0.005)
    heights = np.array([tmap.height_at(x, 0.0, 0.0).height for x in xs])
    assert abs(first_step_position(heights, xs) - PALLET_NEAR_EDGE) <= RES


def test_reference_height_is_subtracted(pallet_map: TerrainMap) -> None:
    x = PALLET_NEAR_EDGE + 0.25
    base = Pose.from_xyz_rpy(x - PROBE_DIST, 0, 0)
    h0 = pallet_map.height_ahead(base).height
    assert pallet_map.height_ahead(base, reference_z=0.05).height == pytest.approx(h0 - 0.05)
    assert pallet_map.height_at(x, 0.0, -0.1).height == pytest.approx(h0 + 0.1)
    # A base_link pose 0.3 m above base_footprint with base_height=0.3 reads the same.
    cfg = TerrainMapConfig(probe=ProbeConfig(base_height=0.3))
    raised = TerrainMap(cfg)
    scan_into(raised, PALLET_SCENE, Pose.from_xyz_rpy(0.0, 0, 0))
    scan_into(raised, PALLET_SCENE, Pose.from_xyz_rpy(0.3, 0, 0))
    q = raised.height_ahead(Pose.from_xyz_rpy(x - PROBE_DIST, 0, 0.3))
    assert q.reference_z == pytest.approx(0.0)
    assert q.height == pytest.approx(h0)


def test_drop_off_the_far_edge_is_negative() -> None:
    """On top of the pallet (ground under the robot = 0.144) the floor beyond reads -0.144."""
    top = EUR_PALLET_HEIGHT
    tmap = TerrainMap()
    base = Pose.from_xyz_rpy(2.0, 0.0, top)  # far edge at 2.2, probe at 2.45 (not occluded)
    scan_into(tmap, PALLET_SCENE, base)
    q = tmap.height_ahead(base)
    assert q.ok
    assert q.height == pytest.approx(-top, abs=RES)


def test_unknown_terrain_is_nan_with_status(pallet_map: TerrainMap) -> None:
    q = TerrainMap().height_ahead(Pose.from_xyz_rpy(0, 0, 0))
    assert q.status is HeightStatus.UNKNOWN and math.isnan(q.height) and q.n_known == 0
    assert q.value_or(-1.0) == -1.0
    # Behind the robot (the fan looks forward): never observed.
    q = pallet_map.height_ahead(Pose.from_xyz_rpy(0.0, 0, 0, yaw=math.pi))
    assert q.status is HeightStatus.UNKNOWN and math.isnan(q.height)
    # Observed, but only free space in the window (floor below the window): NO_SURFACE.
    q = pallet_map.height_at(0.6, 0.0, 0.2, max_drop=0.1)
    assert q.status is HeightStatus.NO_SURFACE and math.isnan(q.height) and q.n_known > 0


def test_window_top_is_reported_as_clipped(pallet_map: TerrainMap) -> None:
    # The pallet top (0.144) is above a 0.1 m window: at the front face the face cells fill
    # the window up to its top layer, so the result is flagged as clipped.
    q = pallet_map.height_at(PALLET_NEAR_EDGE - 0.01, 0.0, 0.0, max_rise=0.1)
    assert q.ok and q.clipped
    assert q.height == pytest.approx(0.11)  # centre of the layer containing z = 0.1
    assert not pallet_map.height_at(PALLET_NEAR_EDGE - 0.01, 0.0, 0.0).clipped
    # Inside the pallet's footprint the window only holds the (unseen) solid interior.
    q = pallet_map.height_at(PALLET_NEAR_EDGE + 0.25, 0.0, 0.0, max_rise=0.1)
    assert q.status is HeightStatus.UNKNOWN


def test_nonfinite_points_are_dropped_and_counted() -> None:
    sensor = compose_poses(Pose.from_xyz_rpy(0, 0, 0), SENSOR_MOUNT)
    # Fan reaching above the horizon: the upper rays get no return (NaN rows).
    dirs = fan_directions(40, 30, elevation_range=(math.radians(-50), math.radians(20)))
    pts = transform_points(simulate_scan(PALLET_SCENE, sensor, dirs), sensor)
    n_nan = int(np.count_nonzero(np.isnan(pts).any(axis=1)))
    assert n_nan > 0
    pts[0] = [np.inf, 0.0, 0.0]
    pts[1] = [0.0, -np.inf, np.nan]
    n_bad = int(np.count_nonzero(~np.isfinite(pts).all(axis=1)))
    good = pts[np.isfinite(pts).all(axis=1)]

    tmap = TerrainMap()
    stats = tmap.insert_scan(pts, sensor.position)
    assert stats.n_nonfinite == n_bad
    assert stats.n_points == len(pts)
    assert stats.n_inserted + stats.n_outside_box == len(good)
    assert tmap.total_nonfinite_dropped == n_bad
    tmap.insert_scan(pts, sensor.position)
    assert tmap.total_nonfinite_dropped == 2 * n_bad

    clean = TerrainMap()
    clean.insert_scan(good, sensor.position)
    clean.insert_scan(good, sensor.position)
    np.testing.assert_array_equal(
        np.sort(tmap.occupied_voxels(), axis=0), np.sort(clean.occupied_voxels(), axis=0)
    )
    # All-NaN scans are harmless too.
    stats = tmap.insert_scan(np.full((5, 3), np.nan), sensor.position)
    assert stats.n_inserted == 0 and stats.n_nonfinite == 5


def test_points_outside_the_octree_range_are_dropped_not_crashing() -> None:
    tmap = TerrainMap(TerrainMapConfig(local_box_half_extents=None, max_range=None))
    pts = np.array([[0.5, 0.0, 0.0], [1e6, 0.0, 0.0], [0.0, -1e9, 0.0], [np.nan, 1e9, 0.0]])
    stats = tmap.insert_scan(pts, np.array([0.0, 0.0, 0.4]))
    assert (stats.n_nonfinite, stats.n_out_of_bounds, stats.n_inserted) == (1, 2, 1)
    assert len(tmap.occupied_voxels()) == 1
    with pytest.raises(ValueError, match="outside the octree"):
        tmap.insert_scan(pts[:1], np.array([1e6, 0.0, 0.0]))


def test_repeated_insertion_of_the_same_scan_is_stable() -> None:
    base = Pose.from_xyz_rpy(0.3, 0, 0)
    tmap = TerrainMap()
    for _ in range(3):
        scan_into(tmap, PALLET_SCENE, base)
    occ3 = {tuple(v) for v in np.round(tmap.occupied_voxels() / RES).astype(int)}
    xs = np.arange(0.5, 1.6, 0.05)
    h3 = [tmap.height_at(x, 0.0, 0.0).height for x in xs]
    for _ in range(27):
        scan_into(tmap, PALLET_SCENE, base)
    occ30 = {tuple(v) for v in np.round(tmap.occupied_voxels() / RES).astype(int)}
    h30 = [tmap.height_at(x, 0.0, 0.0).height for x in xs]
    assert occ30 == occ3
    np.testing.assert_array_equal(h30, h3)
    assert tmap.n_scans == 30


def test_reset_clears_the_map(pallet_map: TerrainMap) -> None:
    tmap = mapped(PALLET_SCENE, [0.0])
    assert tmap.height_ahead(Pose.from_xyz_rpy(0, 0, 0)).ok
    tmap.reset()
    assert tmap.occupied_voxels().shape == (0, 3)
    assert tmap.num_nodes() == 0 and tmap.n_scans == 0
    assert tmap.height_ahead(Pose.from_xyz_rpy(0, 0, 0)).status is HeightStatus.UNKNOWN
    scan_into(tmap, PALLET_SCENE, Pose.from_xyz_rpy(0.0, 0, 0))
    assert tmap.height_ahead(Pose.from_xyz_rpy(0, 0, 0)).ok


def test_max_range_cuts_beams_without_a_hit() -> None:
    cfg = TerrainMapConfig(max_range=1.0, local_box_half_extents=None)
    tmap = TerrainMap(cfg)
    origin = np.array([0.0, 0.0, 0.4])
    tmap.insert_scan(np.array([[0.5, 0.0, 0.0], [3.0, 0.0, 0.0]]), origin)
    assert tmap.height_at(0.5, 0.0, 0.0, footprint_radius=0.0).ok
    far = tmap.height_at(3.0, 0.0, 0.0, footprint_radius=0.0)
    assert far.status is HeightStatus.UNKNOWN  # beyond the cut: never reached
    occ = tmap.occupied_voxels()
    assert len(occ) == 1 and occ[0][0] == pytest.approx(0.51)


def test_local_box_bounds_the_map_on_long_runs() -> None:
    scene = Scene(())
    box_cfg = TerrainMapConfig(local_box_half_extents=(1.0, 1.0, 0.75), prune_distance=0.25)
    boxed = TerrainMap(box_cfg)
    stats = []
    for x in np.arange(0.0, 6.0, 0.25):
        sensor = compose_poses(Pose.from_xyz_rpy(float(x), 0, 0), SENSOR_MOUNT)
        pts = simulate_scan(scene, sensor, fan_directions(60, 40))
        stats.append(boxed.insert_scan_sensor_frame(pts, sensor))
    assert any(s.pruned for s in stats)
    assert all(s.n_outside_box > 0 for s in stats)  # far floor hits lie outside the box
    occ = boxed.occupied_voxels()
    assert occ[:, 0].min() > 5.75 - 1.0 - 0.32 - 1e-6  # box + one prune block of margin
    assert boxed.height_at(0.5, 0.0, 0.0).status is HeightStatus.UNKNOWN  # forgotten
    assert boxed.height_ahead(Pose.from_xyz_rpy(5.75, 0, 0)).ok  # the present is kept
    unbounded = TerrainMap(TerrainMapConfig(local_box_half_extents=None))
    for x in np.arange(0.0, 6.0, 0.25):
        sensor = compose_poses(Pose.from_xyz_rpy(float(x), 0, 0), SENSOR_MOUNT)
        unbounded.insert_scan_sensor_frame(
            simulate_scan(scene, sensor, fan_directions(60, 40)), sensor
        )
    assert unbounded.height_at(0.5, 0.0, 0.0).ok
    assert boxed.num_nodes() < 0.5 * unbounded.num_nodes()


def deleting_prune(tmap: TerrainMap, lo: np.ndarray, hi: np.ndarray) -> None:
    """The reference: octomap's ``deleteNode`` on every depth <= 12 node wholly outside the
    box, shallowest first (right leaves, but it frees no descendants)."""
    nodes = [(it.getDepth(), it.getSize(), *it.getCoordinate())
             for it in tmap.octree.begin_tree(maxDepth=12)]
    table = np.asarray(nodes, dtype=float).reshape(-1, 5)
    half, centres = 0.5 * table[:, 1:2], table[:, 2:5]
    doomed = np.any(centres + half <= lo, axis=1) | np.any(centres - half >= hi, axis=1)
    for i in np.nonzero(doomed)[0][np.argsort(table[doomed, 0], kind="stable")]:
        tmap.octree.deleteNode(np.ascontiguousarray(centres[i]), int(table[i, 0]))


def leaves(tmap: TerrainMap) -> list[tuple]:
    return sorted((tuple(np.round(it.getCoordinate(), 6)), it.getDepth(), it.getOccupancy())
                  for it in tmap.octree.begin_leafs())


def test_pruning_frees_what_it_drops_and_keeps_the_same_leaves(monkeypatch) -> None:
    scene = Scene(tuple(eur_pallet((1.0 + 2.0 * k + 0.5 * EUR_PALLET_LENGTH, 0.0))
                        for k in range(3)))
    cfg = TerrainMapConfig(local_box_half_extents=(1.0, 1.0, 0.75), prune_distance=0.25)
    ours = TerrainMap(cfg)
    reference = TerrainMap(cfg)
    monkeypatch.setattr(reference, "_prune_outside",
                        lambda lo, hi: deleting_prune(reference, lo, hi))
    rng = np.random.default_rng(3)
    for k in range(120):                      # 6 m, a prune every ~0.25 m
        sensor = compose_poses(Pose.from_xyz_rpy(-1.0 + 0.05 * k, 0.02 * k, 0.0), SENSOR_MOUNT)
        pts = simulate_scan(scene, sensor, fan_directions(40, 25, rng=rng))
        assert ours.insert_scan_sensor_frame(pts, sensor).pruned == \
            reference.insert_scan_sensor_frame(pts, sensor).pruned
    assert leaves(ours) == leaves(reference)
    # octomap counts a node in size() from its creation to its deletion; a subtree dropped
    # without freeing stays counted but is no longer reachable from the root
    assert ours.octree.size() == ours.num_nodes()
    assert reference.octree.size() > 2 * reference.num_nodes()   # the leak this avoids


def test_a_jump_past_everything_mapped_leaves_the_map_unknown(monkeypatch) -> None:
    # the learner's reset carries the robot back ~3 m after a crossing: the new box holds
    # no node of the map, so pruning drops them all. The deleteNode pruning (before
    # 3bd134d) left octomap's root without children, which search() returns for every key
    # with log-odds 0 (p = 0.5 >= the 0.5 threshold: occupied), so every cell everywhere
    # read occupied and the height ahead was the top of the window (docs/oldmap_findings.md)
    cfg = TerrainMapConfig(local_box_half_extents=(0.8, 0.8, 0.75), prune_distance=0.25)
    ours = TerrainMap(cfg)
    reference = TerrainMap(cfg)
    monkeypatch.setattr(reference, "_prune_outside",
                        lambda lo, hi: deleting_prune(reference, lo, hi))
    for tmap in (ours, reference):
        scan_into(tmap, PALLET_SCENE, Pose.from_xyz_rpy(2.0, 0.0, 0.0))
        stats = tmap.insert_scan(np.empty((0, 3)), np.array([-1.0, 0.0, 0.4]))  # sensor
        assert stats.pruned
    base = Pose.from_xyz_rpy(-1.0, 0.0, 0.0)
    assert ours.num_nodes() == ours.octree.size() == 0
    assert ours.height_ahead(base).status is HeightStatus.UNKNOWN
    old = reference.height_ahead(base)
    assert reference.num_nodes() == 1 and not reference.octree.getRoot().hasChildren()
    assert old.ok and old.clipped and old.n_known == old.n_cells   # a phantom +0.4 m wall
    assert old.height >= reference.probe.max_rise


def test_a_prune_of_an_empty_map_is_harmless_and_later_scans_go_in() -> None:
    # the robot moves past prune_distance before any point lands in the box (NaN scans, a
    # lidar seeing only far returns): pruning finds an empty tree
    tmap = TerrainMap(TerrainMapConfig(local_box_half_extents=(1.0, 1.0, 0.75),
                                       prune_distance=0.25))
    origin = np.array([0.0, 0.0, 0.4])
    assert tmap.insert_scan(np.full((5, 3), np.nan), origin).n_inserted == 0
    stats = tmap.insert_scan(np.array([[0.8, 0.0, 0.0], [0.9, 0.1, 0.0]]), origin + [0.3, 0, 0])
    assert stats.pruned and stats.n_inserted == 2
    assert tmap.num_nodes() > 0 and tmap.octree.size() == tmap.num_nodes()


# --- the HeightSource protocol ----------------------------------------------------------


def test_both_sources_implement_the_protocol(pallet_map: TerrainMap) -> None:
    exact = ExactHeightSource(PALLET_SCENE.height_at)
    assert isinstance(pallet_map, HeightSource)
    assert isinstance(exact, HeightSource)
    for base_x in (0.2, 0.3, 0.5, 0.6):
        base = Pose.from_xyz_rpy(base_x, 0, 0)
        q_map, q_exact = pallet_map.height_ahead(base), exact.height_ahead(base)
        assert q_exact.ok and q_map.ok
        assert q_map.height == pytest.approx(q_exact.height, abs=RES)


def test_exact_source_statuses() -> None:
    exact = ExactHeightSource(lambda x, y: np.where(x > 1.0, np.nan, np.where(x > 0.5, -1.0, 0.6)))
    q = exact.height_at(2.0, 0.0, 0.0)
    assert q.status is HeightStatus.UNKNOWN and math.isnan(q.height)
    q = exact.height_at(0.75, 0.0, 0.0)  # -1 m: below the 0.3 m window
    assert q.status is HeightStatus.NO_SURFACE and math.isnan(q.height)
    q = exact.height_at(0.2, 0.0, 0.0)  # 0.6 m: above the 0.4 m window
    assert q.ok and q.clipped and q.height == pytest.approx(0.4)
    with pytest.raises(ValueError):
        ProbeConfig(reduce="mean")


# --- property: random step heights and robot poses --------------------------------------


@settings(
    max_examples=30,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    step=st.floats(0.03, 0.25),
    yaw=st.floats(-math.pi, math.pi),
    pitch=st.floats(-0.15, 0.15),
    roll=st.floats(-0.1, 0.1),
    x=st.floats(-3.0, 3.0),
    y=st.floats(-3.0, 3.0),
)
def test_random_steps_and_poses(
    step: float, yaw: float, pitch: float, roll: float, x: float, y: float
) -> None:
    base = Pose.from_xyz_rpy(x, y, 0.0, roll=roll, pitch=pitch, yaw=yaw)
    heading = np.array([math.cos(yaw), math.sin(yaw)])
    probe = np.array([x, y]) + PROBE_DIST * heading
    on_step = probe - 0.30 * heading  # near edge 0.30 m before the probe point
    centre = on_step + 0.5 * EUR_PALLET_LENGTH * heading
    scene = Scene((eur_pallet((centre[0], centre[1]), yaw=yaw, height=step),))
    tmap = TerrainMap()
    scan_into(tmap, scene, base, n_az=80, n_el=60)
    q = tmap.height_ahead(base)
    assert q.ok, q
    assert q.height == pytest.approx(step, abs=RES)
    # The same robot 0.45 m further back has the probe 0.15 m before the step, on the floor.
    back = Pose(np.append(np.array([x, y]) - 0.45 * heading, 0.0), base.orientation)
    scan_into(tmap, scene, back, n_az=80, n_el=60)
    q = tmap.height_ahead(back)
    assert q.ok, q
    assert abs(q.height) <= RES
