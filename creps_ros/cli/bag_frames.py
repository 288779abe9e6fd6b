"""``python -m creps_ros frames``: what RViz or Foxglove shows of a recorded bag, drawn with
matplotlib (no headless RViz or Foxglove is available here).

    python -m creps_ros frames --record DIR --out docs/figures/frames.png [--seconds 10]
    python -m creps_ros frames --bag out/demo/bag --out frames.png

``--record`` first records a bag into DIR: ``sim_rover`` (the nominal model, free-running)
and ``bag_record`` as processes on their own ROS domain, driven from here at ``--speed``
with the front flippers raised to ``--front`` and the rear ones at ``--rear``; ``--bag``
takes an existing one (``make demo`` writes ``out/demo/bag``). The bag is read with the
independent mcap reader (mcap + mcap-ros2-support, from the definitions stored in it), the
frames are rebuilt from ``/tf`` and ``/tf_static`` (:class:`FrameTree`, as a tf2 buffer
would), and drawn as RViz would with fixed frame ``odom``: the odom axes, the base_link and
laser axes every ``--every`` seconds along the path, the ``/points`` scans at those times
moved into ``odom`` through the laser's frame (coloured by height, as RViz's AxisColor),
and the rover's outline from its URDF at the flipper angles of ``/joint_states`` (what
RobotModel draws). Left a perspective view, right the side view (x-z).
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from creps_ros.common.resources import share_directory
from creps_ros.perception.frame_tree import BASE_LINK, LASER, ODOM, FrameTree
from creps_ros.perception.frames import (
    Pose,
    compose_poses,
    quaternion_from_euler,
    quaternion_to_matrix,
    transform_points,
)

TOPICS = ("/tf", "/tf_static", "/points", "/joint_states", "/odom")
#: below the tests' domains (20..169), beside the demo's (15) and the campaign's (16)
DOMAIN = 17
AXIS_COLOURS = ("#e41a1c", "#33a02c", "#1f78b4")    # x, y, z as RViz draws them


# ------------------------------------------------------------------- reading the bag

def read_bag(bag: Path) -> dict[str, list]:
    """Decoded messages per topic (in log-time order per file) of every file of the bag."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    files = sorted(bag.glob("*.mcap")) if bag.is_dir() else [bag]
    if not files:
        raise FileNotFoundError(f"no .mcap file in {bag}")
    got: dict[str, list] = {t: [] for t in TOPICS}
    for path in files:
        with open(path, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for _s, channel, _m, decoded in reader.iter_decoded_messages(topics=list(TOPICS)):
                got[channel.topic].append(decoded)
    return got


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def frame_tree(got: dict[str, list]) -> FrameTree:
    from creps_ros.nodes.conversions import frame_transform

    tree = FrameTree()
    for topic, static in (("/tf_static", True), ("/tf", False)):
        for msg in got[topic]:
            for t in msg.transforms:
                tree.add(frame_transform(t), static=static)
    return tree


def cloud_points(msg) -> np.ndarray:
    """x, y, z of a decoded PointCloud2 (any float32 layout with x, y, z)."""
    fields = {f.name: int(f.offset) for f in msg.fields}
    step = int(msg.point_step)
    n = int(msg.width) * int(msg.height)
    dtype = np.dtype({"names": list("xyz"), "formats": [">f4" if msg.is_bigendian else "<f4"] * 3,
                      "offsets": [fields[c] for c in "xyz"], "itemsize": step})
    rec = np.frombuffer(bytes(msg.data), dtype=np.uint8, count=n * step).view(dtype)
    pts = np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(float)
    return pts[np.all(np.isfinite(pts), axis=1)]


# ------------------------------------------------------------------- the robot model

def _xyz(el: ET.Element | None, key: str) -> list[float]:
    return [float(v) for v in el.get(key, "0 0 0").split()] if el is not None else [0.0] * 3


def _axis_rotation(axis: list[float], angle: float) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    s = math.sin(angle / 2)
    return np.array([a[0] * s, a[1] * s, a[2] * s, math.cos(angle / 2)])


def urdf_outlines(urdf: str, base: Pose, joints: dict[str, float]) -> list[np.ndarray]:
    """Every visual box and cylinder of the URDF as 3-D polylines in the fixed frame, with
    the base at ``base`` and the joints at ``joints`` [rad] (what RViz's RobotModel draws,
    as wire frames)."""
    robot = ET.fromstring(urdf)
    parent_of = {j.find("child").get("link"): j for j in robot.iter("joint")}
    poses: dict[str, Pose] = {}

    def pose_of(link: str) -> Pose:
        if link not in poses:
            j = parent_of.get(link)
            if j is None:
                poses[link] = base
            else:
                o = j.find("origin")
                origin = Pose(np.asarray(_xyz(o, "xyz")), quaternion_from_euler(*_xyz(o, "rpy")))
                q = joints.get(j.get("name"), 0.0) if j.get("type") != "fixed" else 0.0
                turn = Pose(np.zeros(3), _axis_rotation(
                    [float(v) for v in j.find("axis").get("xyz").split()], q)
                    if j.find("axis") is not None else (0.0, 0.0, 0.0, 1.0))
                poses[link] = compose_poses(compose_poses(pose_of(j.find("parent").get(
                    "link")), origin), turn)
        return poses[link]

    lines = []
    for link in robot.iter("link"):
        for visual in link.iter("visual"):
            o = visual.find("origin")
            at = compose_poses(pose_of(link.get("name")), Pose(
                np.asarray(_xyz(o, "xyz")), quaternion_from_euler(*_xyz(o, "rpy"))))
            geom = visual.find("geometry")
            box, cyl = geom.find("box"), geom.find("cylinder")
            if box is not None:
                hx, hy, hz = (0.5 * float(v) for v in box.get("size").split())
                corners = np.array([[sx * hx, sy * hy, sz * hz] for sx, sy, sz in (
                    (-1, -1, -1), (1, -1, -1), (1, 1, -1), (-1, 1, -1), (-1, -1, -1),
                    (-1, -1, 1), (1, -1, 1), (1, 1, 1), (-1, 1, 1), (-1, -1, 1))])
                lines.append(transform_points(corners, at))
                for a, b in ((1, 6), (2, 7), (3, 8)):
                    lines.append(transform_points(corners[[a, b]], at))
            elif cyl is not None:
                r, h = float(cyl.get("radius")), float(cyl.get("length"))
                t = np.linspace(0, 2 * math.pi, 25)
                for z in (-h / 2, h / 2):
                    ring = np.stack([r * np.cos(t), r * np.sin(t), np.full_like(t, z)], axis=1)
                    lines.append(transform_points(ring, at))
    return lines


# ------------------------------------------------------------------- drawing

def _triad(ax3, ax2, pose: Pose, length: float, label: str | None, width: float) -> None:
    origin = np.asarray(pose[0], float)
    rot = quaternion_to_matrix(pose[1])
    for k, colour in enumerate(AXIS_COLOURS):
        tip = origin + length * rot[:, k]
        ax3.plot(*zip(origin, tip, strict=True), color=colour, lw=width)
        ax2.plot([origin[0], tip[0]], [origin[2], tip[2]], color=colour, lw=width)
    if label:
        ax3.text(*(origin + [0.0, 0.0, 0.6 * length]), label, fontsize=8)
        ax2.annotate(label, (origin[0], origin[2]), xytext=(3, 6), textcoords="offset points",
                     fontsize=8)


def render(got: dict[str, list], urdf: str, out: Path, every: float = 2.0,
           title: str = "") -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tree = frame_tree(got)
    tf_stamps = sorted(_ns(t.header.stamp) for m in got["/tf"] for t in m.transforms
                       if t.child_frame_id == BASE_LINK)
    if not tf_stamps or not got["/tf_static"]:
        raise ValueError("the bag has no odom -> base_link on /tf or nothing on /tf_static")
    t0, t1 = tf_stamps[0], tf_stamps[-1]
    times = [t0 + k * int(every * 1e9) for k in range(int((t1 - t0) / (every * 1e9)) + 1)]
    scans = sorted(((_ns(m.header.stamp), m) for m in got["/points"]), key=lambda p: p[0])
    joint_msgs = sorted(((_ns(m.header.stamp), m) for m in got["/joint_states"]),
                        key=lambda p: p[0])

    path = np.array([tree.pose(ODOM, BASE_LINK, s)[0] for s in tf_stamps])
    # the view: the path with room ahead; matplotlib's 3-D axes do not clip, so the scans
    # are cut to it (RViz would draw the whole fan)
    lo = np.array([min(path[:, 0].min(), 0.0) - 0.5, -1.0, -0.05])
    hi = np.array([path[:, 0].max() + 1.0, 1.0, 0.75])
    fig = plt.figure(figsize=(13, 9.0))
    ax3 = fig.add_axes((-0.08, 0.30, 1.16, 0.68), projection="3d")
    ax2 = fig.add_axes((0.06, 0.06, 0.84, 0.27))
    bar = fig.add_axes((0.915, 0.08, 0.012, 0.23))
    ax3.plot(path[:, 0], path[:, 1], path[:, 2], color="0.4", lw=1, label="base_link path")
    ax2.plot(path[:, 0], path[:, 2], color="0.4", lw=1, label="base_link path (/tf)")
    _triad(ax3, ax2, Pose(np.zeros(3)), 0.3, ODOM, 2.5)
    clouds, n_points = [], 0
    for k, t in enumerate(times):
        last = k == len(times) - 1
        base = tree.pose(ODOM, BASE_LINK, t)
        _triad(ax3, ax2, base, 0.2, BASE_LINK if last else None, 1.6)
        _triad(ax3, ax2, tree.pose(ODOM, LASER, t), 0.1, LASER if last else None, 1.2)
        # the scan at or just before t, into odom through the laser frame at its stamp
        before = [p for p in scans if t0 <= p[0] <= t]
        if before:
            stamp, msg = before[-1]
            pts = transform_points(cloud_points(msg), tree.pose(ODOM, msg.header.frame_id,
                                                                stamp))
            pts = pts[np.all((pts >= lo) & (pts <= hi), axis=1)]
            clouds.append(pts)
            n_points += len(pts)
    if clouds:
        pts = np.concatenate(clouds)
        ax3.scatter(pts[:, 0], pts[:, 1], pts[:, 2], c=pts[:, 2], cmap="turbo", s=1.5,
                    depthshade=False)
        sc = ax2.scatter(pts[:, 0], pts[:, 2], c=pts[:, 2], cmap="turbo", s=1.5)
        fig.colorbar(sc, cax=bar, label="/points z in odom [m]")
    # the robot model at the first and the last time
    for t, alpha in ((times[0], 0.35), (times[-1], 1.0)):
        before = [p for p in joint_msgs if p[0] <= t] or joint_msgs[:1]
        joints = dict(zip(before[-1][1].name, before[-1][1].position, strict=True)) \
            if before else {}
        for line in urdf_outlines(urdf, tree.pose(ODOM, BASE_LINK, t), joints):
            ax3.plot(line[:, 0], line[:, 1], line[:, 2], color="k", lw=0.6, alpha=alpha)
            ax2.plot(line[:, 0], line[:, 2], color="k", lw=0.6, alpha=alpha)
    ax3.set_xlim(lo[0], hi[0])
    ax3.set_ylim(lo[1], hi[1])
    ax3.set_zlim(lo[2], hi[2])
    ax3.set_box_aspect(tuple(hi - lo), zoom=1.45)
    ax3.view_init(elev=26, azim=-60)
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    ax3.text2D(0.5, 0.9, "perspective, fixed frame odom: TF, RobotModel (the first and the "
               "last pose), PointCloud2", transform=ax3.transAxes, ha="center", fontsize=10)
    ax2.set_aspect("equal")
    ax2.set_xlim(lo[0], hi[0])
    ax2.set_ylim(lo[2], hi[2])
    ax2.set_xlabel("x in odom [m]")
    ax2.set_ylabel("z in odom [m]")
    ax2.set_title(f"side view: axes every {every:g} s (x red, y green, z blue), the scans "
                  f"of those times", fontsize=10)
    ax2.legend(loc="upper left", fontsize=8)
    ax2.grid(alpha=0.3)
    fig.suptitle(title or "What RViz shows of a recorded bag (matplotlib rendering: no "
                 "headless RViz or Foxglove here)", fontsize=11, y=0.985)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return {"tf": len(tf_stamps), "tf_static": len(got["/tf_static"]),
            "scans_drawn": len(clouds), "points_drawn": n_points,
            "seconds": (t1 - t0) * 1e-9, "frames": sorted(tree.frames)}


# ------------------------------------------------------------------- recording

def record(bag: Path, seconds: float, speed: float, front: float, rear: float,
           domain: int, log_dir: Path) -> None:
    """sim_rover and bag_record as processes on ``domain``; drive for ``seconds``."""
    import rclpy
    from geometry_msgs.msg import Twist
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from std_msgs.msg import Float64MultiArray

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    log_dir.mkdir(parents=True, exist_ok=True)
    config = share_directory() / "config" / "sim_rover.yaml"
    procs: list[subprocess.Popen] = []

    def start(name: str, argv: list[str]) -> subprocess.Popen:
        log = open(log_dir / f"{name}.log", "w")  # the child owns it; closed at exit
        procs.append(subprocess.Popen([sys.executable, "-m", *argv], env=env, stdout=log,
                                      stderr=subprocess.STDOUT))
        return procs[-1]

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("frames_driver", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)

    def spin_until(what: str, cond, timeout: float) -> None:
        end = time.monotonic() + timeout
        while not cond():
            if any(p.poll() is not None for p in procs):
                raise RuntimeError(f"a process exited while waiting for {what}; logs in "
                                   f"{log_dir}")
            if time.monotonic() > end:
                raise RuntimeError(f"timed out waiting for {what}; logs in {log_dir}")
            ex.spin_once(timeout_sec=0.05)

    try:
        cmd = node.create_publisher(Twist, "cmd_vel", 10)
        flippers = node.create_publisher(Float64MultiArray,
                                         "flipper_position_controller/commands", 10)
        start("sim_rover", ["creps_ros.nodes.sim_rover", "--ros-args", "--params-file",
                            str(config), "-p", "world:=nominal"])
        spin_until("sim_rover", lambda: cmd.get_subscription_count() >= 1, 120)
        start("bag_record", ["creps_ros.nodes.bag_record", "-o", str(bag), *TOPICS,
                             "--ros-args", "-p", "status_period:=0.0"])
        spin_until("bag_record", lambda: all(node.count_subscribers(t) >= 1 for t in (
            "/points", "/odom", "/tf", "/tf_static", "/joint_states")), 120)
        ex.spin_once(timeout_sec=1.0)
        twist = Twist()
        twist.linear.x = speed
        angles = Float64MultiArray(data=[front, front, rear, rear])
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            cmd.publish(twist)
            flippers.publish(angles)
            ex.spin_once(timeout_sec=0.05)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m creps_ros frames",
                                 description=__doc__.split("\n\n")[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--bag", type=Path, help="a recorded bag (directory or .mcap file)")
    src.add_argument("--record", type=Path, metavar="DIR",
                     help="record a bag into DIR first (sim_rover + bag_record)")
    ap.add_argument("--out", type=Path, required=True, help="the PNG to write")
    ap.add_argument("--urdf", type=Path, help="robot model (default: the package's "
                    "urdf/creps_rover.urdf)")
    ap.add_argument("--every", type=float, default=2.0, help="seconds between the frames "
                    "drawn (default 2)")
    ap.add_argument("--seconds", type=float, default=10.0, help="--record: how long to "
                    "drive [wall s] (default 10)")
    ap.add_argument("--speed", type=float, default=0.3, help="--record: track speed [m/s]")
    ap.add_argument("--front", type=float, default=0.6, help="--record: front flipper "
                    "angle [rad] (default 0.6, raised)")
    ap.add_argument("--rear", type=float, default=0.0, help="--record: rear flipper angle "
                    "[rad]")
    ap.add_argument("--domain", type=int, default=DOMAIN, help=f"--record: ROS domain "
                    f"(default {DOMAIN})")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not args.every > 0:
        build_parser().error("--every must be positive")
    bag = args.bag
    if args.record is not None:
        if args.record.exists():
            build_parser().error(f"--record: {args.record} exists")
        record(args.record, args.seconds, args.speed, args.front, args.rear, args.domain,
               args.record.parent / f"{args.record.name}_logs")
        bag = args.record
    urdf = (args.urdf or share_directory() / "urdf" / "creps_rover.urdf").read_text()
    summary = render(read_bag(bag), urdf, args.out, every=args.every)
    print(f"wrote {args.out}: {summary['tf']} odom -> base_link transforms over "
          f"{summary['seconds']:.1f} s, {summary['tf_static']} on /tf_static, "
          f"{summary['scans_drawn']} scans ({summary['points_drawn']} points), frames "
          f"{', '.join(summary['frames'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
