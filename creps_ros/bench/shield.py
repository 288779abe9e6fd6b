"""The tilt shield on the embedded robot without ROS: what it costs crossings, what it buys.

    python -m creps_ros.bench.shield [--samples 12] [--seeds 7,10] [--out DIR]

One closed loop per episode, the graph's parts without DDS: :class:`SimulatedRobot` (the
``sim_rover`` world, ``real`` by default) steps its control period; every step its IMU
orientation and odometry go to a :class:`FlipperLoop` with the node's map settings
(config/flipper_controller.yaml), a scan every 0.1 s (sim_rover's ``scan_rate``) goes into
its octomap, and its command goes back to the robot; the drive is the learner's: reset,
0.5 s standing, then ``speed`` for ``duration`` or until the robot is past the obstacle
(``clear_distance``). The episode's outcome is what the learner records
(:func:`run_episode`): a latched shield stops the tracks and ends the episode as
``shielded`` after ``hold`` more seconds in the recovery pose (so the recovery itself is
measured).

Five measurements:

* ``crossings``: ``--samples`` policies drawn (seeded) from config/policies/pallet_sim.json
  per robot seed, run with the shield watching but never latching (latch at 89 deg): the
  peak tilt of every crossing, and how many of them each latch threshold would have
  stopped;
* ``rear_up``: the climbs that rear up (:data:`REAR_UPS`), run with the shield off
  (how high they go, and when: the ground truth's 45 deg tip-over limit) and on, once per
  recovery pose and once with the case's own pose held (only the stop acts): the peak tilt
  after the latch, whether the tilt comes back below the release threshold, how long that
  takes, the tilt at the end;
* ``stall_probes``: policies that stall at the face and it0-c5 with a misreading map
  (:data:`STALL_PROBES`, shield off, robot seed 10): does anything rear up slowly;
* ``old_map`` (only with ``--only old_map``): the demo's seed-10 runaway of it0-c5 on the
  map before 3bd134d, replayed with the shield on (:func:`old_map_runaway`);
* ``latency``: the flipper slew limit and actuation delay the robot applies, read from its
  configuration (what a pose change can do in the time of a fast event).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from creps_ros.common.resources import config_path
from creps_ros.common.rotations import tilt_of
from creps_ros.common.yaml_config import read_yaml
from creps_ros.control.flipper_loop import (
    FlipperLoop,
    Mode,
    configured_loop_config,
)
from creps_ros.control.map_worker import LocalMap, MapAnswer
from creps_ros.core.flipper_policy import LinearFlipperPolicy
from creps_ros.core.policies import load_policy
from creps_ros.learning.real_episode import EpisodeMeter, shield_abort_reason
from creps_ros.perception.terrain_map import TerrainMapConfig
from creps_ros.safety.certificate import CertificateVerifier
from creps_ros.sim.config import load_config
from creps_ros.sim.episode import clear_distance
from creps_ros.sim.robot import SimulatedRobot

#: the candidate of the demo's one unsafe episode (sim_rover seed 10, batch 0, it0-c5)
IT0_C5 = (1.86, -1.90, 0.57, 2.59, 2.37, 0.78)
#: fixed flipper poses that rear up while climbing onto the pallet on sim_rover seed 10
#: (front 0.4 rad, the rear tips raised): without the shield the body reaches 41.3 deg
#: (rear 0.6) or tips over (rear 1.0: 45 deg at 4.25 s) within ~0.5 s of passing 25 deg
REAR_UPS: dict[str, tuple[float, ...]] = {
    "climb_rear_0.6": (0.0, 0.0, 0.4, 0.0, 0.0, 0.6),
    "climb_rear_1.0": (0.0, 0.0, 0.4, 0.0, 0.0, 1.0)}
#: stalling or faulty cases probed for a slow rear-up at the face (shield off): fixed poses
#: that stall at the pallet (front tips pressed down), pitch feedback that lowers the front
#: tips and raises the rear ones as the nose rises, and it0-c5 with its height ahead
#: wrong (gain, bias [m]: a map that over- or under-reads, or reads flat)
STALL_PROBES: dict[str, tuple[tuple[float, ...], float, float]] = {
    "front_-1.0_rear_0.0": ((0.0, 0.0, -1.0, 0.0, 0.0, 0.0), 1.0, 0.0),
    "front_-1.0_rear_1.0": ((0.0, 0.0, -1.0, 0.0, 0.0, 1.0), 1.0, 0.0),
    "front_-1.0_rear_1.57": ((0.0, 0.0, -1.0, 0.0, 0.0, 1.57), 1.0, 0.0),
    "front_-0.8_rear_0.6": ((0.0, 0.0, -0.8, 0.0, 0.0, 0.6), 1.0, 0.0),
    "feedback_2_-2": ((2.0, 0.0, -0.6, -2.0, 0.0, 0.6), 1.0, 0.0),
    "feedback_0_-3": ((0.0, 0.0, -1.0, -3.0, 0.0, 0.6), 1.0, 0.0),
    "it0-c5_bias_+0.15": (IT0_C5, 1.0, 0.15),
    "it0-c5_bias_-0.05": (IT0_C5, 1.0, -0.05),
    "it0-c5_gain_1.6": (IT0_C5, 1.6, 0.0),
    "it0-c5_reads_flat": (IT0_C5, 0.0, 0.0)}
#: recovery poses tried after a latch (front, rear) [rad]
RECOVERY_POSES: dict[str, tuple[float, float]] = {
    "flat": (0.0, 0.0), "front_up": (1.0, 0.0), "rear_down": (0.0, -0.6),
    "front_up_rear_down": (1.0, -0.6), "front_down": (-0.6, 0.0)}
#: latch thresholds whose cost on crossings is counted [deg]
LATCH_CANDIDATES = (26.0, 28.0, 30.0, 32.0, 34.0, 35.0, 36.0, 38.0)


@dataclass(frozen=True)
class Drive:
    """The learner's episode: speed [m/s], duration [s], the standing wait after the reset
    [s], the distance that ends it as a crossing [m] (0: never), and how long a latched
    shield is watched with the tracks stopped before the episode ends [s]."""

    speed: float = 0.3
    duration: float = 30.0
    wait: float = 0.5
    clear_distance: float = 0.0
    hold: float = 5.0
    #: stop the tracks when the shield latches (the learner's abort); False: drive on
    stop_on_latch: bool = True
    imu_rate: float = 40.0
    scan_rate: float = 10.0


@dataclass
class EpisodeTrace:
    """One closed-loop episode: outcome, peaks, shield events, and per-step traces."""

    #: crossed | stalled | shielded | unsafe (an unsafe event, shield latched or not)
    outcome: str
    distance: float
    peak_tilt: float                   # [deg], whole episode
    peak_tilt_time: float              # [s] since the drive began
    latch_time: float | None = None    # [s] since the drive began
    latch_tilt: float | None = None
    peak_after_latch: float | None = None
    release_time: float | None = None  # [s] since the latch
    unsafe: dict[str, Any] | None = None
    abort_reason: str | None = None
    #: the tilt when the episode ended [deg] (a shielded one: ``hold`` after the latch)
    end_tilt: float = math.nan
    traces: dict[str, list[float]] = field(default_factory=dict, repr=False)

    def summary(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("traces")
        return d


def run_episode(robot: SimulatedRobot, loop: FlipperLoop, omega: Sequence[float],
                drive: Drive, meter: EpisodeMeter | None = None,
                keep_traces: bool = False) -> EpisodeTrace:
    """One episode of the learner on ``robot`` with ``loop`` running ``omega`` (see the
    module docstring). ``meter`` (optional) is fed what the learner's meter is fed (the
    controller's states and the robot's unsafe events), so the caller can record the
    episode as the learner would."""
    loop.policy = LinearFlipperPolicy(np.asarray(omega, float), loop.config.front_limits,
                                      loop.config.rear_limits)
    robot.reset()
    dt = robot.control_dt
    imu_every = max(1, round(1.0 / (drive.imu_rate * dt)))
    scan_every = max(1, round(1.0 / (drive.scan_rate * dt)))
    n_wait, n_drive = round(drive.wait / dt), round(drive.duration / dt)
    n_hold = round(drive.hold / dt)
    start: tuple[float, float, float] | None = None
    heading = (1.0, 0.0)
    tr: dict[str, list[float]] = {k: [] for k in ("time", "tilt", "front", "rear", "mode",
                                                   "x")}
    peak, peak_t, latch_at, latch_tilt, after, release = -1.0, 0.0, None, None, -1.0, None
    unsafe, outcome, reason = None, "stalled", None
    step = 0
    stop_at: int | None = None
    while True:
        driving = n_wait <= step < n_wait + n_drive and (
            stop_at is None or not drive.stop_on_latch)
        robot.command_speed(drive.speed if driving else 0.0)
        robot.step()
        t = robot.time
        if step % imu_every == 0:
            r = robot.imu()
            loop.on_odom(t, r.position, r.orientation)
            loop.on_imu(t, r.orientation)
        if step % scan_every == 0:
            # a scan the loop refuses (no finite point) counts as no scan, as in the
            # node: the map ages and the loop's watchdog acts on its age
            with contextlib.suppress(ValueError):
                loop.on_points(t, robot.scan())
        out = loop.step(t)
        robot.command_flippers(out.front, out.rear)
        pos, quat = robot.env.rover.origin_pose()
        tilt = math.degrees(tilt_of(quat))
        if step == n_wait:
            start = (float(pos[0]), float(pos[1]), 0.0)
        t_drive = (step - n_wait) * dt
        if meter is not None and step == n_wait:
            meter.start((float(pos[0]), float(pos[1]), 0.0), time=t_drive)
        if step >= n_wait:
            if meter is not None:
                meter.on_pitch(out.pitch)
                meter.on_saturation(1.0 if out.saturated else 0.0,
                                    policy_ran=out.mode is Mode.POLICY, time=t_drive)
            if tilt > peak:
                peak, peak_t = tilt, t_drive
            if latch_at is not None and tilt > after:
                after = tilt
        event = robot.new_unsafe_event()
        if event is not None and step >= n_wait and unsafe is None:
            unsafe = {"cause": event["cause"], "value": event["value"], "time": t_drive}
            if meter is not None:
                meter.on_unsafe_event(event)
        if out.mode is Mode.SHIELD and latch_at is None and step >= n_wait:
            latch_at, latch_tilt, after = t_drive, out.tilt, tilt
            reason = shield_abort_reason(out.reasons[0])
            if meter is not None:
                meter.on_shield(out.reasons[0], t_drive)
            stop_at = step
        if latch_at is not None and release is None and out.mode is not Mode.SHIELD:
            release = t_drive - latch_at
        if keep_traces:
            for k, v in (("time", t_drive), ("tilt", tilt), ("front", out.front),
                         ("rear", out.rear), ("mode", float(out.mode is Mode.SHIELD)),
                         ("x", float(pos[0]))):
                tr[k].append(v)
        step += 1
        distance = 0.0 if start is None else (
            (pos[0] - start[0]) * heading[0] + (pos[1] - start[1]) * heading[1])
        if stop_at is not None:
            if step - stop_at >= n_hold:
                outcome = "shielded"
                break
            continue
        if drive.clear_distance > 0 and distance >= drive.clear_distance:
            outcome = "crossed"
            break
        if step >= n_wait + n_drive:
            break
    if unsafe is not None:   # an unsafe event despite the shield is unsafe
        outcome = "unsafe"
    return EpisodeTrace(outcome, float(distance), float(peak), float(peak_t), latch_at,
                        latch_tilt, None if latch_at is None else float(after), release,
                        unsafe, reason, float(tilt), tr if keep_traces else {})


class MisreadMap(LocalMap):
    """The controller's map, its known heights read as ``gain * height + bias`` [m]."""

    def __init__(self, config: TerrainMapConfig, gain: float, bias: float) -> None:
        super().__init__(config)
        self.gain, self.bias = gain, bias

    def latest(self) -> MapAnswer | None:
        a = super().latest()
        if a is None or not a.height.ok:
            return a
        h = dataclasses.replace(a.height, height=self.gain * a.height.height + self.bias)
        return dataclasses.replace(a, height=h)


def make_loop(gain: float = 1.0, bias: float = 0.0, **changes: Any) -> FlipperLoop:
    """A FlipperLoop as the node builds it (its map in this process; with ``gain`` /
    ``bias`` other than 1 / 0, a map that misreads)."""
    cfg = configured_loop_config(**changes)
    backend = None if (gain, bias) == (1.0, 0.0) else MisreadMap(cfg.map, gain, bias)
    return FlipperLoop(cfg, CertificateVerifier(bytes(32)), map_backend=backend)


def stall_probes(seed: int, drive: Drive,
                 progress: Callable[[str], None]) -> list[dict[str, Any]]:
    """Each of :data:`STALL_PROBES` once, shield off: does anything rear up slowly?"""
    rows = []
    for name, (omega, gain, bias) in STALL_PROBES.items():
        robot = SimulatedRobot(seed=seed)
        loop = make_loop(gain, bias, shield=False)
        try:
            ep = run_episode(robot, loop, omega, drive)
        finally:
            loop.close()
            robot.close()
        rows.append({"case": name, "omega": list(omega), "gain": gain, "bias": bias,
                     "seed": seed, **ep.summary()})
        progress(f"stall probe {name}: {ep.outcome}, distance {ep.distance:.2f} m, peak "
                 f"{ep.peak_tilt:.1f} deg at {ep.peak_tilt_time:.1f} s")
    return rows


def crossings(seeds: Sequence[int], samples: int, sample_seed: int, drive: Drive,
              progress: Callable[[str], None]) -> list[dict[str, Any]]:
    """Peak tilts of learned-policy samples, the shield watching but never latching."""
    policy = load_policy(config_path("policies/pallet_sim.json"))
    omegas = policy.sample(np.random.default_rng(sample_seed), n=samples)
    rows = []
    for seed in seeds:
        robot = SimulatedRobot(seed=seed)
        loop = make_loop(shield_latch_deg=89.0, shield_release_deg=88.0)
        try:
            for i, w in enumerate(omegas):
                ep = run_episode(robot, loop, w, drive)
                rows.append({"seed": seed, "sample": i, "omega": [float(v) for v in w],
                             **ep.summary()})
                progress(f"crossings seed {seed} sample {i}: {ep.outcome}, peak "
                         f"{ep.peak_tilt:.1f} deg at {ep.peak_tilt_time:.1f} s")
        finally:
            loop.close()
            robot.close()
    return rows


def rear_ups(cases: Sequence[tuple[str, Sequence[float], int]], drive: Drive,
             poses: dict[str, tuple[float, float]], latch: float, release: float,
             progress: Callable[[str], None], hold_pose: bool = True
             ) -> list[dict[str, Any]]:
    """Each (name, omega, robot seed) with the shield off, then on with each pose and
    with the case's own pose held (``hold_pose``; the cases are constant poses)."""
    rows = []
    for name, omega, seed in cases:
        # "hold": the case's own (constant) pose kept after the latch, so only the stop of
        # the tracks acts: what the recovery pose adds to the stop
        hold = {"hold": (float(omega[2]), float(omega[5]))} if hold_pose else {}
        for pose_name, pose in [("off", None), *poses.items(), *hold.items()]:
            robot = SimulatedRobot(seed=seed)
            loop = make_loop(shield=pose is not None, shield_latch_deg=latch,
                             shield_release_deg=release,
                             recovery_pose=pose if pose is not None else (0.0, 0.0))
            try:
                ep = run_episode(robot, loop, omega, drive)
            finally:
                loop.close()
                robot.close()
            rows.append({"case": name, "omega": [float(v) for v in omega], "seed": seed,
                         "recovery": pose_name, "pose": pose, **ep.summary()})
            progress(f"rear-up {name} seed {seed} {pose_name}: {ep.outcome}, peak "
                     f"{ep.peak_tilt:.1f} at {ep.peak_tilt_time:.1f} s, latch "
                     f"{ep.latch_time}, after {ep.peak_after_latch}, release "
                     f"{ep.release_time}, end {ep.end_tilt:.1f}")
    return rows


def old_map_runaway(omegas_file: Path, progress: Callable[[str], None]) -> dict[str, Any]:
    """The demo's seed-10 batch 0 (c0-c5 in order, ``omegas_file``) on one controller with
    the map pruning before 3bd134d (:mod:`creps_ros.bench.oldmap`), the shield on: c0-c4
    as that module drives them, the last through :func:`run_episode` (the learner's stop
    at the latch)."""
    from creps_ros.bench import oldmap

    cands = oldmap.read_omegas(omegas_file)
    robot = SimulatedRobot(seed=10)
    loop = oldmap.make_loop("old")
    rows = []
    try:
        clear = round(clear_distance(load_config()), 3)
        for cid, w in cands[:-1]:
            r = oldmap.run_episode(robot, loop, w, clear=clear)
            rows.append({"candidate": cid, "outcome": r["outcome"],
                         "peak_tilt": r["peak_tilt"]})
            progress(f"old map {cid}: {r['outcome']}, peak {r['peak_tilt']:.1f} deg")
        cid, w = cands[-1]
        ep = run_episode(robot, loop, w, Drive())
        rows.append({"candidate": cid, **ep.summary()})
        progress(f"old map {cid}: {ep.outcome}, peak {ep.peak_tilt:.1f} deg, latch "
                 f"{ep.latch_time}")
    finally:
        loop.close()
        robot.close()
    return {"seed": 10, "episodes": rows}


def latency() -> dict[str, float]:
    """What the embedded robot's flippers can do: slew limit and actuation delay."""
    cfg = load_config()
    real = read_yaml(config_path("real_world.yaml"))["model"]
    return {"flipper_speed_rad_s": cfg.rover.flipper_speed,
            "actuation_delay_s": float(real["actuation_delay"]),
            "control_hz": cfg.episode.control_hz}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m creps_ros.bench.shield",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=12, help="policy samples per seed")
    ap.add_argument("--seeds", default="7,10", help="sim_rover seeds, comma separated")
    ap.add_argument("--sample-seed", type=int, default=0)
    ap.add_argument("--latch", type=float, default=None, help="latch threshold [deg] for "
                    "the rear-up runs (default: config/flipper_controller.yaml's)")
    ap.add_argument("--release", type=float, default=None)
    ap.add_argument("--only", choices=("crossings", "rear_up", "stalls", "old_map"),
                    default=None)
    ap.add_argument("--omegas", type=Path, default=Path("docs/results/shield/c0_c5.json"),
                    help="old_map: the demo's seed-10 batch-0 candidates, in order")
    ap.add_argument("--poses", default=",".join(RECOVERY_POSES))
    ap.add_argument("--rear-ups", default=",".join(REAR_UPS))
    ap.add_argument("--speed", type=float, default=None, help="rear-up runs: drive speed "
                    "[m/s] (default: the learner's 0.3)")
    ap.add_argument("--drive-on", action="store_true", help="rear-up runs: keep the tracks "
                    "driving after a latch (an operator who drives on; the learner stops)")
    ap.add_argument("--out", type=Path, default=None, help="write summary.json here")
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",") if s]
    cfg = configured_loop_config()
    latch = args.latch if args.latch is not None else cfg.shield_latch_deg
    release = args.release if args.release is not None else cfg.shield_release_deg
    drive = Drive(clear_distance=round(clear_distance(load_config()), 3))
    rear_drive = dataclasses.replace(drive, stop_on_latch=not args.drive_on,
                                     speed=args.speed or drive.speed)
    t0 = time.monotonic()

    def progress(text: str) -> None:
        print(f"[{time.monotonic() - t0:6.0f} s] {text}", file=sys.stderr, flush=True)

    result: dict[str, Any] = {"latency": latency(), "drive": asdict(drive),
                              "latch": latch, "release": release}
    if args.only in (None, "crossings"):
        rows = crossings(seeds, args.samples, args.sample_seed, drive, progress)
        peaks = [r["peak_tilt"] for r in rows if r["outcome"] == "crossed"]
        result["crossings"] = rows
        result["crossing_peaks"] = {
            "n": len(rows), "crossed": len(peaks),
            "max": max(peaks, default=math.nan),
            "p50": float(np.median(peaks)) if peaks else math.nan,
            "would_latch": {f"{c:g}": sum(p > c for p in peaks) for c in LATCH_CANDIDATES}}
        print(json.dumps(result["crossing_peaks"]))
    if args.only in (None, "rear_up"):
        poses = {k: RECOVERY_POSES[k] for k in args.poses.split(",") if k}
        cases = [(name, omega, s) for s in seeds for name, omega in REAR_UPS.items()
                 if name in args.rear_ups.split(",")]
        result["rear_up"] = rear_ups(cases, rear_drive, poses, latch, release, progress)
    if args.only in (None, "stalls"):
        result["stall_probes"] = stall_probes(10, drive, progress)
    if args.only == "old_map":
        result["old_map"] = old_map_runaway(args.omegas, progress)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "summary.json").write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
