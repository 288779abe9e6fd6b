"""Benchmark: octomap scan insertion and height-ahead queries on the pallet scene.

    python -m creps_ros.bench.octomap_update [--scans 100] [--seed 0] [--drive-scans 600]

A robot drives at 0.4 m/s towards a EUR pallet (near edge at x = 1 m; the base goes from
x = -1 to 0.76 m, so the probe ends 0.21 m onto the pallet, then starts over), taking a 10 Hz
scan: a 125 x 80 fan (azimuth +-60 deg, elevation -60..-5 deg) from a sensor 0.4 m
above the ground, i.e. 10,000 returns per scan, every sweep shifted by a random sub-step.
Each scan arrives in the sensor frame and is transformed and inserted (the time reported
covers both); after each scan the height ahead is queried. Figures only, no thresholds:
timing depends on the machine and on what else runs on it.

A long drive follows (``--drive-scans``; 0 skips it; its own fixed scans and voxel size,
whatever ``--points`` and ``--resolution`` say): the default map on a robot driving
straight on along a row of pallets, a 1,500-ray scan every 3 cm, so the local box moves and
the map prunes every ~0.25 m. It prints the time of the scans that pruned and of those that
did not, the nodes in the tree against the nodes octomap counts as allocated
(``OcTree.size()``: the two differ by what pruning dropped without freeing), and the
process's resident memory from the first pruning scan to the end.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from dataclasses import dataclass

import numpy as np

from creps_ros.perception import Pose, TerrainMap, TerrainMapConfig, compose_poses
from creps_ros.perception.synthetic_scan import (
    EUR_PALLET_LENGTH,
    Scene,
    eur_pallet,
    fan_directions,
    simulate_scan,
)

SENSOR_MOUNT = Pose((0.0, 0.0, 0.4))
N_AZIMUTH = 125


@dataclass
class Result:
    name: str
    insert_ms: np.ndarray
    query_ms: np.ndarray
    points_in: float
    nodes: int
    ok_fraction: float


def run(name: str, config: TerrainMapConfig, n_scans: int, n_el: int, seed: int) -> Result:
    """Drive towards the pallet inserting one scan per 4 cm; time inserts and queries."""
    rng = np.random.default_rng(seed)
    scene = Scene((eur_pallet((1.0 + 0.5 * EUR_PALLET_LENGTH, 0.0)),))
    tmap = TerrainMap(config)
    insert, query, points_in, n_ok = [], [], [], 0
    for k in range(n_scans):
        # Approach from 2 m before the pallet until the probe is 0.25 m onto it, repeatedly.
        base = Pose.from_xyz_rpy(-1.0 + 0.04 * (k % 45), 0.0, 0.0)
        sensor = compose_poses(base, SENSOR_MOUNT)
        dirs = fan_directions(
            N_AZIMUTH, n_el, elevation_range=(-math.radians(60), -math.radians(5)), rng=rng
        )
        points_sensor = simulate_scan(scene, sensor, dirs)
        t0 = time.perf_counter()
        stats = tmap.insert_scan_sensor_frame(points_sensor, sensor)
        t1 = time.perf_counter()
        q = tmap.height_ahead(base)
        t2 = time.perf_counter()
        insert.append(t1 - t0)
        query.append(t2 - t1)
        points_in.append(stats.n_inserted)
        n_ok += q.ok
    warm = min(3, n_scans - 1)  # the very first scans fill an empty tree
    return Result(
        name=name,
        insert_ms=1e3 * np.asarray(insert[warm:]),
        query_ms=1e3 * np.asarray(query[warm:]),
        points_in=float(np.mean(points_in)),
        nodes=tmap.num_nodes(),
        ok_fraction=n_ok / n_scans,
    )


def resident_mb() -> float:
    """This process's resident set size [MB] (Linux /proc; NaN elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6
    except (OSError, ValueError, IndexError):
        return float("nan")


def drive(n_scans: int, seed: int) -> None:
    """Drive straight on past a row of pallets with the default map; print pruning's cost
    and whether the memory it drops is freed."""
    rng = np.random.default_rng(seed)
    scene = Scene(tuple(eur_pallet((1.0 + 2.5 * k + 0.5 * EUR_PALLET_LENGTH, 0.0))
                        for k in range(int(0.03 * n_scans / 2.5) + 2)))
    tmap = TerrainMap(TerrainMapConfig())
    pruning, plain, rss = [], [], []
    for k in range(n_scans):
        sensor = compose_poses(Pose.from_xyz_rpy(-1.0 + 0.03 * k, 0.0, 0.0), SENSOR_MOUNT)
        dirs = fan_directions(50, 30, elevation_range=(-math.radians(60), -math.radians(5)),
                              rng=rng)
        stats = tmap.insert_scan_sensor_frame(simulate_scan(scene, sensor, dirs), sensor)
        (pruning if stats.pruned else plain).append(1e3 * stats.seconds)
        if stats.pruned and not rss:
            rss.append(resident_mb())
    rss.append(resident_mb())
    print(f"\nlong drive: {n_scans} scans of 1,500 rays, 3 cm apart ({0.03 * n_scans:.0f} m), "
          f"default map, seed {seed}")
    print(f"scans that pruned: {len(pruning)}, median {np.median(pruning):.1f} ms; "
          f"the others: median {np.median(plain):.1f} ms" if pruning and plain
          else "no scan pruned")
    memory = (f"; resident memory {rss[0]:.0f} -> {rss[-1]:.0f} MB from the first pruning "
              "scan to the last scan" if pruning else "")
    print(f"nodes in the tree {tmap.num_nodes()}, allocated as octomap counts them "
          f"{tmap.octree.size()}{memory}")


def main(argv: list[str] | None = None) -> None:
    """Print median / p95 insertion time and median query time for a few map settings."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=100, help="scans per configuration")
    parser.add_argument("--points", type=int, default=10_000, help="rays per scan (approx.)")
    parser.add_argument("--resolution", type=float, default=0.02, help="voxel size [m]")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--drive-scans", type=int, default=600,
                        help="scans of the long drive (0: skip it)")
    args = parser.parse_args(argv)
    n_el = max(1, round(args.points / N_AZIMUTH))
    res = args.resolution
    default_box = TerrainMapConfig().local_box_half_extents
    configs = [
        (f"default: local box +-{default_box[0]:g} m", TerrainMapConfig(resolution=res)),
        (
            "local box +-0.8 m",
            TerrainMapConfig(resolution=res, local_box_half_extents=(0.8, 0.8, 0.75)),
        ),
        (
            "no local box (whole scan)",
            TerrainMapConfig(resolution=res, local_box_half_extents=None),
        ),
    ]
    print(
        f"octomap update: {N_AZIMUTH * n_el} rays per scan, sensor 0.4 m above ground, EUR pallet "
        f"scene, {args.scans} scans per setting, resolution {res:g} m, max range "
        f"{TerrainMapConfig().max_range:g} m, seed {args.seed}"
    )
    header = (
        f"{'setting':32s} {'insert median':>14s} {'p95':>8s} {'points in':>10s} "
        f"{'nodes':>8s} {'query median':>13s} {'p95':>8s} {'ok':>5s}"
    )
    print(header)
    print("-" * len(header))
    for name, cfg in configs:
        r = run(name, cfg, args.scans, n_el, args.seed)
        ins_med, ins_p95 = np.median(r.insert_ms), np.percentile(r.insert_ms, 95)
        q_med, q_p95 = np.median(r.query_ms), np.percentile(r.query_ms, 95)
        print(
            f"{r.name:32s} {ins_med:11.1f} ms {ins_p95:5.1f} ms {r.points_in:10.0f} "
            f"{r.nodes:8d} {q_med:10.2f} ms {q_p95:5.2f} ms {r.ok_fraction:5.0%}"
        )
    print(
        "insert = sensor->world transform + filtering + octomap insertPointCloud (lazy eval); "
        "query = height_ahead (footprint r = 4 cm, window -0.30..+0.40 m)."
    )
    if args.drive_scans > 0:
        drive(args.drive_scans, args.seed)


if __name__ == "__main__":
    main()
