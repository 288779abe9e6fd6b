"""Replay determinism: record the controller on sim_rover, replay its inputs into a fresh
controller, and get the same flipper commands."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from creps_ros_interfaces.msg import Certificate, ControllerState
from geometry_msgs.msg import Twist
from rosbags.highlevel import AnyReader

from creps_ros.common.yaml_config import node_parameters
from creps_ros.core.flipper_policy import LinearFlipperPolicy
from creps_ros.nodes.safety_messages import certificate_to_msg
from creps_ros.safety.certificate import generate_key_file, issue_certificate, load_key
from test.nodes.harness import REPO, NodeProcess, RosDriver, next_domain_id, node_env

pytestmark = pytest.mark.slow

INPUTS = ["/imu", "/odom", "/points", "/certified_policy"]
OUTPUTS = ["/flipper_controller/state", "/flipper_position_controller/commands"]
OMEGA = [0.4, 3.0, 0.5, 0.0, 0.0, 0.0]  # climbs: the height input matters


def controller(domain: int, tmp: Path, key: Path, name: str) -> NodeProcess:
    log_dir = tmp / name
    log_dir.mkdir()
    return NodeProcess("creps_ros.nodes.flipper_controller", domain, log_dir, [
        "--params-file", str(REPO / "config/flipper_controller.yaml"),
        "-p", f"key_file:={key}", "-p", "imu_timeout:=1.0", "-p", "points_timeout:=5.0",
        # system time here (the certificate is issued on it) against sim_rover's simulated
        # IMU stamps, live and replayed: the stamp check would refuse every sample
        "-p", "max_imu_stamp_offset:=0.0"])


def recorder(domain: int, out: Path, topics: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "creps_ros.nodes.bag_record", "-o",
                             str(out), *topics], env=node_env(domain), cwd=REPO,
                            stdout=open(log, "w"), stderr=subprocess.STDOUT)


def stop(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGINT)
    proc.wait(30)


def policy_states(bag: Path) -> dict[float, tuple[float, float, float, float]]:
    """First controller state per IMU pitch while the policy ran: pitch -> (bag time [s],
    height, front, rear). Read with rosbags, independently of the package's own reader."""
    out: dict[float, tuple[float, float, float, float]] = {}
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/flipper_controller/state"]
        for conn, t, raw in reader.messages(connections=conns):
            d = reader.deserialize(raw, conn.msgtype)  # creps_ros_interfaces/ControllerState
            if d.mode == 1 and d.pitch not in out:  # MODE_POLICY
                out[float(d.pitch)] = (t * 1e-9, float(d.height_ahead), float(d.front),
                                       float(d.rear))
    return out


def live_pitches(bag: Path) -> set[float]:
    """Every pitch the live controller received on /imu (REP-103)."""
    out = set()
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/imu"]
        for conn, _t, raw in reader.messages(connections=conns):
            o = reader.deserialize(raw, conn.msgtype).orientation
            s = 2.0 * (o.w * o.y - o.z * o.x)
            out.add(math.asin(max(-1.0, min(1.0, s))))
    return out


def live_height_envelope(states: dict, window: float) -> dict[float, tuple[float, float]]:
    """pitch -> (min, max) of the heights the live controller used within +-window s."""
    rows = sorted(states.values())
    times = np.array([r[0] for r in rows])
    heights = np.array([r[1] for r in rows])
    out = {}
    for pitch, (t, *_rest) in states.items():
        sel = heights[(times >= t - window) & (times <= t + window)]
        out[pitch] = (float(sel.min()), float(sel.max()))
    return out


def test_replayed_inputs_give_the_same_commands(tmp_path):
    key = generate_key_file(tmp_path / "gate.key")
    # ---- live run: sim_rover drives over the pallet, the controller acts, all recorded
    dom = next_domain_id()
    rover = NodeProcess("creps_ros.nodes.sim_rover", dom, tmp_path, [
        "--params-file", str(REPO / "config/sim_rover.yaml"), "-p", "world:=nominal",
        "-p", "real_time_factor:=1.0"])
    live = controller(dom, tmp_path, key, "live")
    bag1 = tmp_path / "live_bag"
    rec = recorder(dom, bag1, INPUTS + OUTPUTS, tmp_path / "rec1.log")
    driver = RosDriver(dom)
    try:
        cert_pub = driver.node.create_publisher(Certificate, "certified_policy", 10)
        cmd_pub = driver.node.create_publisher(Twist, "cmd_vel", 10)
        states: list[ControllerState] = []
        driver.node.create_subscription(ControllerState, "flipper_controller/state",
                                        states.append, 100)
        # controller and recorder both listening before the certificate goes out, and the
        # rover (slowest to start) listening before it is driven
        assert driver.pump(60, until=lambda: cert_pub.get_subscription_count() >= 2
                           and cmd_pub.get_subscription_count() > 0), live.log()
        driver.pump(3.0)
        now = time.time()
        cert_pub.publish(certificate_to_msg(issue_certificate(
            load_key(key), OMEGA, candidate_id="replay", now=now, validity_s=600,
            model_id="test")))
        twist = Twist()
        twist.linear.x = 0.3
        driver.pump(12.0, lambda: cmd_pub.publish(twist), period=0.05)
        # a loaded machine simulates slower: drive on until the policy has seen the pallet
        driver.pump(78.0, lambda: cmd_pub.publish(twist), period=0.05, until=lambda: any(
            s.mode == ControllerState.MODE_POLICY and s.height_ahead > 0.05 for s in states))
        driver.pump(1.0, lambda: cmd_pub.publish(twist), period=0.05)
    finally:
        driver.close()
        stop(rec)
        live.stop()
        rover.stop()
    recorded = policy_states(bag1)
    assert len(recorded) > 100, (tmp_path / "rec1.log").read_text()
    heights = np.array([v[1] for v in recorded.values()])
    assert heights.max() > 0.05  # the policy saw the pallet, not only flat ground

    # ---- replay the inputs into a fresh controller on another domain
    dom2 = next_domain_id()
    fresh = controller(dom2, tmp_path, key, "fresh")
    bag2 = tmp_path / "replay_bag"
    rec2 = recorder(dom2, bag2, OUTPUTS, tmp_path / "rec2.log")
    try:
        time.sleep(3.0)
        play = subprocess.run(
            [sys.executable, "-m", "creps_ros.nodes.bag_replay", str(bag1), "--topics",
             *INPUTS, "--wait-for-subscribers", "30"],
            env=node_env(dom2), cwd=REPO, capture_output=True, text=True, timeout=180)
        assert play.returncode == 0, play.stdout + play.stderr
        time.sleep(2.0)
    finally:
        stop(rec2)
        fresh.stop()
    replayed = policy_states(bag2)
    # What holds under any scheduling. Each IMU message gives the command from its own
    # pitch and the height the controller holds at that moment; *which* height that is
    # depends on how the scan, odometry and IMU topics interleave on arrival (a race
    # between topics that grows with the machine's load), so commands are compared
    # through the policy and the terrain, not bit by bit. (How many are bit-identical
    # is a figure of the machine's load: python -m creps_ros.bench.replay.)
    assert len(replayed) > 100, fresh.log()
    # 1. replay makes no input of its own: every pitch the fresh controller acted on was
    #    one the live controller received
    received = np.array(sorted(live_pitches(bag1)))
    nearest = np.abs(received[np.clip(np.searchsorted(received, list(replayed)), 0,
                                      received.size - 1)] - np.array(list(replayed)))
    nearest = np.minimum(nearest, np.abs(received[np.clip(
        np.searchsorted(received, list(replayed)) - 1, 0, received.size - 1)]
        - np.array(list(replayed))))
    assert nearest.max() <= 1e-12  # (the loop normalises the quaternion: last-bit changes)
    # 2. every command is the certified policy applied to that pitch and height, exactly
    params = yaml.safe_load((REPO / "config/flipper_controller.yaml").read_text())
    limits = tuple(node_parameters(params, "flipper_controller")["flipper_limits"])
    policy = LinearFlipperPolicy(OMEGA, limits, limits)
    for pitch, (_t, height, front, rear) in replayed.items():
        cmd = policy.command(pitch, height)
        assert (front, rear) == (cmd.front, cmd.rear), (pitch, height, front, rear)
    # 3. every height is one the same terrain gave the live controller around the same
    #    moment: within the range of the live heights over +-1 s (the controller only acts
    #    on a height measured within max_probe_offset of its pose, 0.17 s of driving),
    #    give or take one map voxel (each scan goes into the map at the odometry pose of
    #    its arrival, which the same race shifts by up to one odometry period)
    voxel = node_parameters(params, "flipper_controller")["map_resolution"]
    envelope = live_height_envelope(recorded, window=1.0)
    outside = [(p, replayed[p][1], envelope[p]) for p in set(replayed) & set(recorded)
               if not envelope[p][0] - voxel <= replayed[p][1] <= envelope[p][1] + voxel]
    assert not outside, outside[:5]
