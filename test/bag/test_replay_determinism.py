"""Replay determinism: record the controller on sim_rover, replay its inputs into a fresh
controller, and get the same flipper commands."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import Twist
from rosbags.highlevel import AnyReader
from std_msgs.msg import String

from creps_ros.safety.certificate import generate_key_file, issue, load_key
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
        "-p", f"key_file:={key}", "-p", "imu_timeout:=1.0", "-p", "points_timeout:=5.0"])


def recorder(domain: int, out: Path, topics: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "creps_ros.nodes.bag_record", "-o",
                             str(out), *topics], env=node_env(domain), cwd=REPO,
                            stdout=open(log, "w"), stderr=subprocess.STDOUT)  # noqa: SIM115


def stop(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGINT)
    proc.wait(30)


def policy_states(bag: Path) -> dict[float, tuple[float, float, float]]:
    """First controller state per IMU pitch while the policy ran: pitch -> (height, front,
    rear). Read with rosbags, independently of the package's own reader."""
    out: dict[float, tuple[float, float, float]] = {}
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/flipper_controller/state"]
        for conn, _t, raw in reader.messages(connections=conns):
            d = reader.deserialize(raw, conn.msgtype).data
            if d[4] == 1.0 and d[0] not in out:
                out[float(d[0])] = (float(d[1]), float(d[2]), float(d[3]))
    return out


def test_replayed_inputs_give_the_same_commands(tmp_path):
    key = generate_key_file(tmp_path / "gate.key")
    # ---- live run: sim_rover drives over the pallet, the controller acts, all recorded
    dom = next_domain_id()
    rover = NodeProcess("creps_ros.nodes.sim_rover", dom, tmp_path, [
        "--params-file", str(REPO / "config/sim_rover.yaml"), "-p", "nominal:=true",
        "-p", "real_time_factor:=1.0"])
    live = controller(dom, tmp_path, key, "live")
    bag1 = tmp_path / "live_bag"
    rec = recorder(dom, bag1, INPUTS + OUTPUTS, tmp_path / "rec1.log")
    driver = RosDriver(dom)
    try:
        cert_pub = driver.node.create_publisher(String, "certified_policy", 10)
        cmd_pub = driver.node.create_publisher(Twist, "cmd_vel", 10)
        # controller and recorder both listening before the certificate goes out
        assert driver.pump(60, until=lambda: cert_pub.get_subscription_count() >= 2), \
            live.log()
        driver.pump(3.0)
        now = time.time()
        cert_pub.publish(String(data=issue(load_key(key), OMEGA, candidate_id="replay",
                                           now=now, validity_s=600, model_id="test")))
        twist = Twist()
        twist.linear.x = 0.3
        driver.pump(12.0, lambda: cmd_pub.publish(twist), period=0.05)
    finally:
        driver.close()
        stop(rec)
        live.stop()
        rover.stop()
    recorded = policy_states(bag1)
    assert len(recorded) > 100, (tmp_path / "rec1.log").read_text()
    heights = np.array([v[0] for v in recorded.values()])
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
    common = sorted(set(recorded) & set(replayed))
    assert len(common) >= 0.95 * len(recorded), (len(common), len(recorded), fresh.log())
    same = [recorded[p] == replayed[p] for p in common]
    # each IMU message gives the command from its pitch and the latest height; the height
    # only differs where a scan and an IMU message arrive in a different order (a ~1 ms
    # race between topics), so nearly all commands are bit-identical
    assert np.mean(same) >= 0.97, f"{np.mean(same):.3f} identical of {len(common)}"
    diff = np.array([abs(recorded[p][1] - replayed[p][1]) for p in common])
    assert np.percentile(diff, 99) < 0.05
