"""sim_rover's frames in a recorded bag: the real node and the package's recorder as
processes on Fast DDS, the bag read back with the independent mcap reader (mcap +
mcap-ros2-support, from the definitions stored in the file)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.typesys import Stores, get_typestore

from test.nodes.harness import REPO, NodeProcess, next_domain_id, node_env

pytestmark = pytest.mark.slow
TOPICS = ("/tf", "/tf_static", "/odom")


def counts(meta_path) -> dict[str, int]:
    """Message count per topic in the bag's metadata.yaml (empty while there is none)."""
    try:
        meta = yaml.safe_load(meta_path.read_text()) or {}
    except (FileNotFoundError, yaml.YAMLError):
        return {}
    return {t["topic_metadata"]["name"]: t["message_count"] for t in meta.get(
        "rosbag2_bagfile_information", {}).get("topics_with_message_count", [])}


def wait_for(pred, timeout: float, what: str, *procs: NodeProcess) -> None:
    end = time.monotonic() + timeout
    while not pred():
        for p in procs:
            assert p.alive(), p.log()
        assert time.monotonic() < end, f"timed out waiting for {what}"
        time.sleep(0.1)


def read_bag(bag_dir) -> tuple[dict, dict[str, list]]:
    """(channel by topic, decoded messages by topic) of every file of the bag."""
    channels, got = {}, {t: [] for t in TOPICS}
    for path in sorted(bag_dir.glob("*.mcap")):
        with open(path, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for _schema, channel, _message, decoded in reader.iter_decoded_messages():
                channels[channel.topic] = channel
                got[channel.topic].append(decoded)
    return channels, got


def stamp(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def test_a_recorded_bag_holds_the_laser_mount_on_tf_static_and_the_odometry_on_tf(tmp_path):
    domain = next_domain_id()
    rover = NodeProcess("creps_ros.nodes.sim_rover", domain, tmp_path, [
        "--params-file", "config/sim_rover.yaml", "-p", "world:=nominal"])
    rec = None
    bag_dir = tmp_path / "bag"
    try:
        # the static transform goes out before the recorder exists: only a transient-local
        # subscription gets it
        wait_for(lambda: "sim rover up" in rover.log(), 120, "sim_rover to start", rover)
        log = open(tmp_path / "bag_record.log", "w")  # the child owns it; closed at exit
        rec = subprocess.Popen(
            [sys.executable, "-m", "creps_ros.nodes.bag_record", "-o", str(bag_dir), *TOPICS,
             "--ros-args", "-p", "metadata_period:=0.2"],
            cwd=REPO, env=node_env(domain), stdout=log, stderr=subprocess.STDOUT)
        wait_for(lambda: (counts(bag_dir / "metadata.yaml").get("/tf_static", 0) >= 1
                          and min(counts(bag_dir / "metadata.yaml").get(t, 0)
                                  for t in ("/tf", "/odom")) >= 40),
                 180, "/tf_static and 40 /tf and /odom messages in the bag", rover)
    finally:
        if rec is not None:
            rec.send_signal(signal.SIGINT)
            try:
                code = rec.wait(30)
            except subprocess.TimeoutExpired:
                rec.kill()
                code = rec.wait()
        rover.stop()
    rec_log = (tmp_path / "bag_record.log").read_text()
    assert code == 0 and "Traceback" not in rec_log, rec_log

    channels, got = read_bag(bag_dir)
    upstream = get_typestore(Stores.ROS2_JAZZY).hash_rihs01("tf2_msgs/msg/TFMessage")
    for topic in ("/tf", "/tf_static"):
        # the real tf2_msgs's type: RViz and Foxglove match it
        assert channels[topic].metadata["topic_type_hash"] == upstream
    # offered latched (discovery does not carry the history depth)
    static_qos = yaml.safe_load(channels["/tf_static"].metadata["offered_qos_profiles"])
    assert [(q["durability"], q["reliability"]) for q in static_qos] == [
        ("transient_local", "reliable")]

    # /tf_static: base_link -> laser at the simulator's mount (config/sim.yaml), no rotation
    sim = yaml.safe_load((REPO / "config" / "sim.yaml").read_text())
    mount = sim["perception"]["laser_mount"]
    assert len(got["/tf_static"]) == 1
    (laser,) = got["/tf_static"][0].transforms
    assert (laser.header.frame_id, laser.child_frame_id) == ("base_link", "laser")
    t, r = laser.transform.translation, laser.transform.rotation
    assert [t.x, t.y, t.z] == mount and (r.x, r.y, r.z, r.w) == (0.0, 0.0, 0.0, 1.0)

    # /tf: odom -> base_link, for each odometry message the same stamp and the same pose
    tf = {}
    for m in got["/tf"]:
        (edge,) = m.transforms
        assert (edge.header.frame_id, edge.child_frame_id) == ("odom", "base_link")
        assert stamp(edge.header) not in tf, "a stamp twice on /tf"
        tr, rot = edge.transform.translation, edge.transform.rotation
        tf[stamp(edge.header)] = (tr.x, tr.y, tr.z, rot.x, rot.y, rot.z, rot.w)
    odom = {}
    for m in got["/odom"]:
        p, o = m.pose.pose.position, m.pose.pose.orientation
        odom[stamp(m.header)] = (p.x, p.y, p.z, o.x, o.y, o.z, o.w)
    both = sorted(set(tf) & set(odom))
    assert len(both) >= 20, (len(tf), len(odom))
    assert all(tf[s] == odom[s] for s in both)
    # the robot stands on its tracks: base_link a wheel radius (+ belt) above the ground
    rover_cfg = sim["rover"]
    z = [tf[s][2] for s in both]
    assert all(abs(v - rover_cfg["wheel_radius"]) < 0.02 for v in z), z[:5]
