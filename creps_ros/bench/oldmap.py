"""The demo's robot episodes without ROS, with the map pruning of today or of 3bfc5e2.

    python -m creps_ros.bench.oldmap --seed 7 --omegas FILE [--prune new|old|both] [--out DIR]

The graph's parts without DDS, in one process: :class:`SimulatedRobot` (the ``sim_rover``
world, ``real``) steps its control period; every IMU period (40 Hz) its orientation and
odometry go to a :class:`FlipperLoop` with the node's map settings (±0.8 m box, 2 cm,
config/flipper_controller.yaml), a scan every 0.1 s goes into its octomap (in this
process: every answer is fresh), and its command goes back to the robot. The drive is the
learner's: reset, 0.5 s standing, then 0.3 m/s for 30 s or until the robot has been
``clear_distance`` along its start heading for 0.5 s. As in the demo's graph, **one
controller (one map) serves all episodes of a robot in order**: the learner resets the
robot, never the controller's map.

``--prune old`` replaces the map's pruning by the algorithm before commit 3bd134d
(:class:`DeleteNodePruneMap`: octomap ``deleteNode`` on each depth-12 node wholly outside
the box). Per control step the trace holds the height ahead the controller used, the
exact one at the same pose (the terrain's heightfield through the same probe,
:class:`~creps_ros.perception.terrain_map.ExactHeightSource`), the mode and reasons, the
commands and the flipper angles the robot reached, the body tilt, the map's node count and
whether its root had lost all its children. ``--omegas`` is a JSON list of
``[candidate_id, [6 numbers]]`` or a learner log (its ``activated ... omega [...]`` lines).

``--gate`` runs the candidates in the gate's model instead (a nominal rollout and the
cautious verdict, seed 0) with the height ahead replaced by the old map's phantom wall
(:class:`PhantomWall`): ``max_rise`` (clipped) until the body is ``--clear-deg`` nose-up;
from then on the exact height, or with ``--flicker-steps N`` alternately N control steps
of the exact height and N of the wall (how the wall broke up on the robot).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from creps_ros.common.rotations import pitch_of
from creps_ros.control.flipper_loop import FlipperLoop, configured_loop_config
from creps_ros.core.flipper_policy import LinearFlipperPolicy
from creps_ros.perception.frames import Pose
from creps_ros.perception.terrain_map import (
    _PRUNE_LEVELS,
    _TREE_DEPTH,
    ExactHeightSource,
    HeightQuery,
    HeightStatus,
    ProbeConfig,
    TerrainMap,
)
from creps_ros.safety.certificate import CertificateVerifier
from creps_ros.sim.cautious import evaluate_cautious
from creps_ros.sim.config import load_config
from creps_ros.sim.episode import clear_distance, rollout
from creps_ros.sim.height_sources import ExactHeightAhead, HeightContext
from creps_ros.sim.robot import SimulatedRobot


class DeleteNodePruneMap(TerrainMap):
    """TerrainMap with the pruning of commit 3bfc5e2 (before 3bd134d), for comparison.

    Each node down to depth 12 lying wholly outside the box is removed with octomap's
    ``deleteNode``, shallow first. octomap deletes the parents that lose their last child
    on the way up, but never the root: a prune that drops every node leaves a root
    without children, which octomap's search returns for every key (a leaf covering the
    whole octree) with the root's last occupancy (the maximum of its children's, i.e.
    occupied), and which its update expands into eight such leaves on the next scan."""

    def _prune_outside(self, lo: np.ndarray, hi: np.ndarray) -> None:
        depth = _TREE_DEPTH - _PRUNE_LEVELS
        nodes = [(it.getDepth(), it.getSize(), *it.getCoordinate())
                 for it in self._tree.begin_tree(maxDepth=depth)]
        if not nodes:
            return
        table = np.asarray(nodes, dtype=float)
        half = 0.5 * table[:, 1:2]
        centres = table[:, 2:5]
        doomed = np.any(centres + half <= lo, axis=1) | np.any(centres - half >= hi, axis=1)
        for i in np.nonzero(doomed)[0][np.argsort(table[doomed, 0], kind="stable")]:
            self._tree.deleteNode(np.ascontiguousarray(centres[i]), int(table[i, 0]))


class PhantomWall(ExactHeightAhead):
    """The exact height, replaced by ``max_rise`` (clipped) as the corrupted old map read it:
    until the body has pitched ``clear_deg`` nose-up, then exact, or (``flicker_steps`` > 0)
    alternately ``flicker_steps`` queries exact and as many the wall."""

    def __init__(self, terrain: Any, probe: ProbeConfig, clear_deg: float,
                 flicker_steps: int) -> None:
        super().__init__(terrain, probe)
        self.clear_deg = float(clear_deg)
        self.flicker_steps = int(flicker_steps)
        self._since: int | None = None

    def height_ahead(self, base_pose: Any, **kw: Any) -> HeightQuery:
        q = super().height_ahead(base_pose, **kw)
        if self._since is None and -math.degrees(pitch_of(base_pose[1])) > self.clear_deg:
            self._since = 0
        if self._since is not None:
            self._since += 1
            if self.flicker_steps <= 0 or (self._since // self.flicker_steps) % 2 == 1:
                return q
        return HeightQuery(self.probe.max_rise, HeightStatus.OK, 1, 1, 1, 1, True, q.x, q.y,
                           q.reference_z)


@dataclass(frozen=True)
class PhantomWallFactory:
    """Picklable height-source factory of :class:`PhantomWall` for the simulator."""

    clear_deg: float = 90.0
    flicker_steps: int = 0

    def __call__(self, ctx: HeightContext) -> PhantomWall:
        base = ExactHeightAhead.from_context(ctx)
        return PhantomWall(ctx.terrain, base.probe, self.clear_deg, self.flicker_steps)


def gate_check(omega: Sequence[float], factory: PhantomWallFactory) -> dict[str, Any]:
    """A nominal rollout and the cautious verdict (seed 0) of ``omega`` with ``factory``."""
    cfg = load_config()
    w = np.asarray(omega, float)
    nominal = rollout(w, seed=0, config=cfg, height_source=factory)
    verdict = evaluate_cautious(w, seed=0, config=cfg, height_source=factory)
    return {
        "nominal": {"reward": nominal.reward, "safe": nominal.safe,
                    "terminated": str(nominal.terminated), "distance": nominal.distance,
                    "peak_tilt": nominal.peaks.get("tilt_deg"),
                    "unsafe": None if nominal.first_unsafe is None else
                    [nominal.first_unsafe.cause, nominal.first_unsafe.time,
                     nominal.first_unsafe.value]},
        "cautious": {"safe": verdict.safe, "reward": verdict.reward,
                     "failing_variant": verdict.failing_variant,
                     "variants": [[v.name, str(r.terminated), r.safe, r.peaks.get("tilt_deg")]
                                  for v, r in zip(verdict.variants, verdict.results,
                                                  strict=True)]}}


def root_is_leaf(tmap: TerrainMap) -> bool:
    """Whether the map's octree is a root without children (reads as one huge leaf)."""
    tree = tmap.octree
    return tree.size() > 0 and not tree.getRoot().hasChildren()


def make_loop(prune: str) -> FlipperLoop:
    """A FlipperLoop as the node builds it, its map in this process with ``prune``."""
    cfg = configured_loop_config()
    loop = FlipperLoop(cfg, CertificateVerifier(bytes(32)))
    if prune == "old":
        loop.map.terrain = DeleteNodePruneMap(cfg.map)
    return loop


def tilt_deg(q: Sequence[float]) -> float:
    """Angle between the body z axis and the world vertical [deg]."""
    x, y, _z, _w = q
    return math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y)))))


def run_episode(robot: SimulatedRobot, loop: FlipperLoop, omega: Sequence[float], *,
                speed: float = 0.3, duration: float = 30.0, wait: float = 0.5,
                clear: float = 0.0, settle: float = 0.5,
                exact: ExactHeightSource | None = None) -> dict[str, Any]:
    """One learner episode; returns its outcome and per-step trace."""
    loop.policy = LinearFlipperPolicy(np.asarray(omega, float), loop.config.front_limits,
                                      loop.config.rear_limits)
    robot.reset()
    exact = exact or ExactHeightSource(robot.env.terrain.exact_height,
                                       loop.config.map.probe)
    dt = robot.control_dt
    imu_every = max(1, round(1.0 / (40.0 * dt)))
    scan_every = max(1, round(1.0 / (10.0 * dt)))
    n_wait, n_drive = round(wait / dt), round(duration / dt)
    keys = ("t", "x", "tilt", "pitch", "h_used", "h_exact", "mode", "front", "rear",
            "front_at", "rear_at", "nodes", "root_leaf", "query_ms")
    tr: dict[str, list] = {k: [] for k in keys}
    reasons_seen: dict[str, int] = {}
    start = None
    past_since = None
    outcome = "stalled"
    unsafe = None
    step = 0
    tmap = loop.map.terrain
    while step < n_wait + n_drive:
        robot.command_speed(speed if step >= n_wait else 0.0)
        robot.step()
        t = robot.time
        if step % imu_every == 0:
            r = robot.imu()
            t0 = time.perf_counter()
            loop.on_odom(t, r.position, r.orientation)
            loop.on_imu(t, r.orientation)
            q_ms = 1e3 * (time.perf_counter() - t0)
        else:
            q_ms = 0.0
        if step % scan_every == 0:
            # a scan the loop refuses (no finite point) counts as no scan, as in the
            # node: the map ages and the loop's watchdog acts on its age
            with contextlib.suppress(ValueError):
                loop.on_points(t, robot.scan())
        out = loop.step(t)
        robot.command_flippers(out.front, out.rear)
        pos, quat = robot.env.rover.origin_pose()
        if step == n_wait:
            start = (float(pos[0]), float(pos[1]))
        ev = robot.new_unsafe_event()
        if ev is not None and step >= n_wait and unsafe is None:
            unsafe = {"cause": ev["cause"], "value": ev["value"],
                      "time": (step - n_wait) * dt}
        if step >= n_wait:
            ground = float(pos[2]) - loop.config.base_height
            he = exact.height_ahead(Pose(np.asarray(pos, float), np.asarray(quat, float)),
                                    reference_z=ground)
            ang = robot.joint_angles()
            fr = [v for k, v in ang.items() if "front" in k]
            re_ = [v for k, v in ang.items() if "rear" in k]
            for k, v in (("t", (step - n_wait) * dt), ("x", float(pos[0])),
                         ("tilt", tilt_deg(quat)), ("pitch", math.degrees(pitch_of(quat))),
                         ("h_used", out.height_ahead), ("h_exact", he.value_or(math.nan)),
                         ("mode", out.mode.value), ("front", out.front), ("rear", out.rear),
                         ("front_at", float(np.mean(fr))), ("rear_at", float(np.mean(re_))),
                         ("nodes", tmap.octree.size()), ("root_leaf", root_is_leaf(tmap)),
                         ("query_ms", q_ms)):
                tr[k].append(v)
            for why in out.reasons:
                key = re.sub(r"[0-9.]+", "#", why)
                reasons_seen[key] = reasons_seen.get(key, 0) + 1
            dist = float(pos[0]) - start[0]
            if clear > 0 and dist >= clear:
                past_since = past_since if past_since is not None else step
                if (step - past_since) * dt >= settle:
                    outcome = "crossed"
                    break
        step += 1
    if unsafe is not None:
        outcome = "unsafe"
    h_used, h_ex = np.asarray(tr["h_used"], float), np.asarray(tr["h_exact"], float)
    both = np.isfinite(h_used) & np.isfinite(h_ex)
    err = h_used[both] - h_ex[both]
    return {
        "outcome": outcome, "unsafe": unsafe,
        "distance": float(tr["x"][-1] - start[0]) if start else 0.0,
        "peak_tilt": float(max(tr["tilt"])) if tr["tilt"] else 0.0,
        "drive_time": float(tr["t"][-1]) if tr["t"] else 0.0,
        "root_leaf_steps": int(sum(tr["root_leaf"])),
        "root_leaf_at_start": bool(tr["root_leaf"][0]) if tr["root_leaf"] else False,
        "height_error_mm": {
            "bias": float(1e3 * np.mean(err)) if err.size else math.nan,
            "p50_abs": float(1e3 * np.median(np.abs(err))) if err.size else math.nan,
            "max": float(1e3 * np.max(err)) if err.size else math.nan,
            "steps": int(err.size)},
        "h_used_first_2s": [round(float(v), 3) for v in tr["h_used"][:int(2 / dt):8]],
        "h_exact_first_2s": [round(float(v), 3) for v in tr["h_exact"][:int(2 / dt):8]],
        "safe_steps": int(sum(m == "safe" for m in tr["mode"])),
        "reasons": reasons_seen,
        "nodes_start_end": [int(tr["nodes"][0]), int(tr["nodes"][-1])] if tr["nodes"] else [],
        "traces": tr,
    }


def read_omegas(path: Path) -> list[tuple[str, list[float]]]:
    """Candidates from a JSON list or a learner log's ``activated`` lines."""
    text = path.read_text()
    try:
        return [(str(c), [float(v) for v in w]) for c, w in json.loads(text)]
    except json.JSONDecodeError:
        pat = re.compile(r"activated (\S+) after .*?omega \[([^\]]+)\]")
        return [(m.group(1).split("-")[0] + "-" + m.group(1).split("-")[1],
                 [float(v) for v in m.group(2).split(",")]) for m in pat.finditer(text)]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=7, help="sim_rover's seed")
    ap.add_argument("--omegas", type=Path, required=True)
    ap.add_argument("--prune", choices=("new", "old", "both"), default="both")
    ap.add_argument("--out", type=Path, default=None, help="JSON of the results and traces")
    ap.add_argument("--gate", action="store_true",
                    help="the gate's model with the phantom wall instead of the robot")
    ap.add_argument("--clear-deg", type=float, default=90.0,
                    help="--gate: nose-up pitch [deg] that ends the wall (or starts the flicker)")
    ap.add_argument("--flicker-steps", type=int, default=0,
                    help="--gate: control steps per half-period of the flicker (0: none)")
    args = ap.parse_args(argv)
    cands = read_omegas(args.omegas)
    if args.gate:
        factory = PhantomWallFactory(args.clear_deg, args.flicker_steps)
        out = {}
        for cid, w in cands:
            out[cid] = res = gate_check(w, factory)
            n, c = res["nominal"], res["cautious"]
            print(f"gate model, {factory}: {cid}: nominal reward {n['reward']:.3f}, "
                  f"{n['terminated']}, safe {n['safe']}, peak tilt {n['peak_tilt']:.1f} deg, "
                  f"unsafe {n['unsafe']}; cautious safe {c['safe']}, reward {c['reward']:.3f},"
                  f" failing {c['failing_variant']}", flush=True)
        if args.out:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(out, default=float))
        return
    clear = round(clear_distance(load_config()), 3)
    results: dict[str, Any] = {"seed": args.seed, "clear_distance": clear, "runs": {}}
    for prune in (("new", "old") if args.prune == "both" else (args.prune,)):
        robot = SimulatedRobot(seed=args.seed)
        loop = make_loop(prune)
        rows = []
        try:
            for cid, w in cands:
                ep = run_episode(robot, loop, w, clear=clear)
                ep.update(candidate=cid, omega=w)
                rows.append(ep)
                e = ep["height_error_mm"]
                print(f"{prune} seed {args.seed} {cid}: {ep['outcome']:8s} "
                      f"{ep['distance']:.2f} m in {ep['drive_time']:.1f} s, peak tilt "
                      f"{ep['peak_tilt']:.1f} deg; root leaf at start {ep['root_leaf_at_start']}"
                      f" ({ep['root_leaf_steps']} steps); height error bias {e['bias']:+.0f} mm"
                      f" |p50| {e['p50_abs']:.0f} mm max {e['max']:+.0f} mm; safe steps "
                      f"{ep['safe_steps']}; h_used first s {ep['h_used_first_2s'][:6]}",
                      flush=True)
        finally:
            loop.close()
            robot.close()
        results["runs"][prune] = rows
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, default=float))


if __name__ == "__main__":
    main()
