"""bag_record and bag_replay as real processes on Fast DDS (isolated domains)."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import time

import numpy as np
import pytest
import yaml
from mcap_ros2.writer import Writer as Ros2McapWriter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu
from std_msgs.msg import String

from creps_ros.bag import msgdefs
from creps_ros.bag.qos import make_profile
from creps_ros.bag.writer import BagWriter
from test.bag.helpers import (
    T0,
    chatter,
    cloud,
    equal_fields,
    imu,
    run_cli,
    start,
)
from test.nodes.harness import RosDriver, next_domain_id

pytestmark = pytest.mark.slow
RECORD = "creps_ros.nodes.bag_record"
REPLAY = "creps_ros.nodes.bag_replay"


def stop(proc: subprocess.Popen, sig=signal.SIGINT, timeout: float = 20.0) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise


def wait_for(pred, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_recorded_bag_reads_back_equal_with_anyreader(tmp_path):
    domain = next_domain_id()
    n_imu, n_cloud = 400, 5
    bag_dir = tmp_path / "rec"
    pub = start("test.bag.publisher", [n_imu, n_cloud], domain, tmp_path / "pub.log")
    time.sleep(1.0)      # the latched String exists before the recorder does
    rec = start(RECORD, ["-o", bag_dir, "/imu", "/points", "/chatter"], domain,
                tmp_path / "rec.log")
    try:
        assert pub.wait(90) == 0, (tmp_path / "pub.log").read_text()
        assert f"published {n_imu} {n_cloud}" in (tmp_path / "pub.log").read_text()
        time.sleep(0.5)
    finally:
        code = stop(rec)
    log = (tmp_path / "rec.log").read_text()
    assert code == 0 and "Traceback" not in log, log

    got: dict[str, list] = {"/imu": [], "/points": [], "/chatter": []}
    with AnyReader([bag_dir]) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert conns["/chatter"].ext.offered_qos_profiles[0].durability == \
            QosDurability.TRANSIENT_LOCAL
        assert conns["/imu"].digest == msgdefs.type_hash("sensor_msgs/msg/Imu")
        for conn, _, raw in reader.messages():
            got[conn.topic].append(reader.deserialize(raw, conn.msgtype))
    assert len(got["/imu"]) == n_imu, log
    assert len(got["/points"]) == n_cloud and len(got["/chatter"]) == 1
    for i, m in enumerate(got["/imu"]):
        equal_fields(imu(i), m)
    for k, m in enumerate(got["/points"]):
        equal_fields(cloud(k), m)
    equal_fields(chatter(), got["/chatter"][0])
    meta = yaml.safe_load((bag_dir / "metadata.yaml").read_text())
    assert meta["rosbag2_bagfile_information"]["message_count"] == n_imu + n_cloud + 1


def imu_count_and_stamp(meta_path) -> tuple[int, tuple[int, int]]:
    """/imu message count in metadata.yaml and the file's identity (inode, mtime)."""
    try:
        st = meta_path.stat()
        meta = yaml.safe_load(meta_path.read_text()) or {}
    except (FileNotFoundError, yaml.YAMLError):
        return -1, (0, 0)
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in
              meta.get("rosbag2_bagfile_information", {}).get("topics_with_message_count", [])}
    return counts.get("/imu", 0), (st.st_ino, st.st_mtime_ns)


def topic_count(meta_path, topic: str) -> int:
    """``topic``'s message count in metadata.yaml (-1 while there is none to read)."""
    try:
        meta = yaml.safe_load(meta_path.read_text()) or {}
    except (FileNotFoundError, yaml.YAMLError):
        return -1
    return {t["topic_metadata"]["name"]: t["message_count"] for t in meta.get(
        "rosbag2_bagfile_information", {}).get("topics_with_message_count", [])}.get(topic, 0)


def test_a_stop_signal_still_records_what_was_delivered_before_it(tmp_path):
    """Messages published while the recorder could not take them (here: it was stopped,
    SIGSTOP, while they came) go into the bag when SIGINT closes it. The middleware may
    have them already, or their first delivery was lost and the writer sends them again
    at its next heartbeat (every 3 s in Fast DDS: seen 2.5 s into the drain on a loaded
    machine, when the drain stopped after 1 s without a message and the bag held none of
    them); the drain's ``drain_idle`` of 4 s covers that repair."""
    domain = next_domain_id()
    bag_dir = tmp_path / "rec"
    rec = start(RECORD, ["-o", bag_dir, "/words", "--ros-args", "-p", "metadata_period:=0.2"],
                domain, tmp_path / "rec.log")
    driver = RosDriver(domain)
    reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    try:
        pub = driver.node.create_publisher(String, "/words", reliable)
        # matched both ways: the first word is in the bag
        assert driver.pump(60, every=lambda: pub.publish(String(data="first")), period=0.5,
                           until=lambda: topic_count(bag_dir / "metadata.yaml", "/words") > 0)
        rec.send_signal(signal.SIGSTOP)
        for i in range(50):
            pub.publish(String(data=f"w{i}"))
        driver.pump(0.5)
        rec.send_signal(signal.SIGINT)          # pending until it runs again
        rec.send_signal(signal.SIGCONT)
        code = rec.wait(60)
    finally:
        driver.close()
        if rec.poll() is None:
            rec.send_signal(signal.SIGCONT)
            stop(rec)
    log = (tmp_path / "rec.log").read_text()
    assert code == 0 and "Traceback" not in log, log
    with AnyReader([bag_dir]) as reader:
        words = [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages()]
    assert [w for w in words if w != "first"] == [f"w{i}" for i in range(50)], words


def test_a_stop_signal_in_a_live_graph_leaves_out_what_is_published_after_it(tmp_path):
    """The drain takes what was published before SIGINT, not the graph's next seconds."""
    from mcap.reader import make_reader

    domain = next_domain_id()
    bag_dir = tmp_path / "rec"
    rec = start(RECORD, ["-o", bag_dir, "/words"], domain, tmp_path / "rec.log")
    driver = RosDriver(domain)
    k = [0]

    def publish():
        pub.publish(String(data=f"w{k[0]}"))
        k[0] += 1

    try:
        pub = driver.node.create_publisher(String, "/words", 10)
        assert driver.pump(60, until=lambda: pub.get_subscription_count() > 0)
        driver.pump(1.0, publish, period=0.02)
        signalled = time.time_ns()
        rec.send_signal(signal.SIGINT)
        assert driver.pump(60, publish, period=0.02, until=lambda: rec.poll() is not None)
        code = rec.wait(10)
    finally:
        driver.close()
        stop(rec)
    assert code == 0, (tmp_path / "rec.log").read_text()
    published = []
    for path in sorted(bag_dir.glob("*.mcap")):
        with open(path, "rb") as f:
            published += [m.publish_time for _, _, m in make_reader(f).iter_messages()]
    assert published, "nothing recorded"
    # nothing published after the recorder's own stop time, which it logs; without the
    # filter the drain (4 s without a message, 4.5 s at most) would take the graph's next
    # seconds, published every 20 ms
    log = (tmp_path / "rec.log").read_text()
    stop_ns = int(re.search(r"published up to (\d+) ns", log).group(1))
    assert stop_ns >= signalled, log
    assert max(published) <= stop_ns, (max(published) - stop_ns) / 1e9


def test_sigkill_then_reindex_loses_at_most_the_last_chunk(tmp_path):
    """Everything the recorder has written out survives a SIGKILL, whatever the load.

    When metadata.yaml shows every message sent and is then refreshed once more, more
    than flush_period of the recorder's own clock has passed with those messages in the
    writer, so (BagWriter.tick: the flush check runs before the refresh) they are in the
    file. A second burst is then cut by the kill mid-flight: the bag must hold a gap-free
    prefix of all messages sent that contains at least the first burst. How much of the
    second burst is lost depends on the machine's load and is only printed.
    """
    domain = next_domain_id()
    bag_dir = tmp_path / "k"
    flush = 0.5
    rec = start(RECORD, ["-o", bag_dir, "/imu", "--ros-args", "-p", f"flush_period:={flush}",
                         "-p", "metadata_period:=1.0"], domain, tmp_path / "rec.log")
    driver = RosDriver(domain)
    meta_path = bag_dir / "metadata.yaml"
    try:
        pub = driver.node.create_publisher(Imu, "/imu", 1000)
        assert driver.pump(30, until=lambda: pub.get_subscription_count() > 0)
        driver.pump(1.0)
        sent = [0]

        def publish():
            pub.publish(imu(sent[0]))
            sent[0] += 1

        driver.pump(3.0, publish, period=0.005)
        first_burst = sent[0]
        assert driver.pump(120, until=lambda: imu_count_and_stamp(meta_path)[0]
                           >= first_burst), "the recorder never reported the first burst"
        seen = imu_count_and_stamp(meta_path)[1]
        assert driver.pump(120, until=lambda: imu_count_and_stamp(meta_path)[1] != seen), \
            "metadata.yaml was not refreshed"
        driver.pump(0.3, publish, period=0.005)
        rec.kill()                                 # SIGKILL: no cleanup at all
        rec.wait(10)
        at_kill = sent[0]
    finally:
        driver.close()
    assert rec.returncode == -signal.SIGKILL

    res = run_cli("creps_ros.cli.bag_tool", "reindex", bag_dir)
    assert res.returncode == 0, res.stderr
    with AnyReader([bag_dir]) as reader:
        frames = [reader.deserialize(raw, c.msgtype).header.frame_id
                  for c, _, raw in reader.messages()]
    assert frames == [f"imu_{i}" for i in range(len(frames))]      # a gap-free prefix
    assert first_burst <= len(frames) <= at_kill, (first_burst, len(frames), at_kill)
    print(f"SIGKILL {at_kill - first_burst} messages into the second burst: "
          f"{at_kill - len(frames)} of {at_kill} lost")


def rosbags_bag(path):
    store = get_typestore(Stores.ROS2_JAZZY)
    StringT, ImuT = store.types["std_msgs/msg/String"], store.types["sensor_msgs/msg/Imu"]
    HeaderT, TimeT = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    QuatT, Vec3T = store.types["geometry_msgs/msg/Quaternion"], store.types[
        "geometry_msgs/msg/Vector3"]
    words, imus = [], []
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_s = w.add_connection("/words", "std_msgs/msg/String", typestore=store)
        c_i = w.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=store)
        for i in range(50):
            t = T0 + i * 20_000_000
            m = ImuT(header=HeaderT(stamp=TimeT(sec=i, nanosec=7), frame_id=f"f{i}"),
                     orientation=QuatT(x=0.0, y=0.0, z=0.1 * i, w=1.0),
                     orientation_covariance=np.arange(9, dtype=np.float64) + i,
                     angular_velocity=Vec3T(x=1.0, y=2.0, z=3.0),
                     angular_velocity_covariance=np.zeros(9),
                     linear_acceleration=Vec3T(x=0.0, y=0.0, z=9.81),
                     linear_acceleration_covariance=np.ones(9))
            w.write(c_i, t, store.serialize_cdr(m, m.__msgtype__))
            imus.append(m)
            if i % 5 == 0:
                s = StringT(data=f"word {i}")
                w.write(c_s, t + 1, store.serialize_cdr(s, s.__msgtype__))
                words.append(s)
    return words, imus


def test_replay_of_a_bag_written_by_rosbags(tmp_path):
    words, imus = rosbags_bag(tmp_path / "rb")
    domain = next_domain_id()
    driver = RosDriver(domain)
    got_w, got_i = [], []
    n = driver.node
    n.create_subscription(String, "/words", got_w.append, 100)
    n.create_subscription(Imu, "/replayed/imu", got_i.append, 100)
    # --qos-depth 60, the whole bag: at --rate 5 the 50 IMU messages go out 4 ms apart, and
    # a reliable keep-last history of the default 10 overwrites samples a loaded subscriber
    # has not acknowledged yet (DDS keeps no more than the history holds)
    rep = start(REPLAY, [tmp_path / "rb", "--rate", "5", "--remap", "/imu:=/replayed/imu",
                         "--wait-for-subscribers", "30", "--qos-depth", "60"], domain,
                tmp_path / "rep.log")
    try:
        ok = driver.pump(60, until=lambda: rep.poll() is not None
                         and len(got_w) >= len(words) and len(got_i) >= len(imus))
        driver.pump(0.5)
    finally:
        driver.close()
        code = stop(rep)
    log = (tmp_path / "rep.log").read_text()
    assert ok and code == 0, log
    assert "played 60 messages on 2 topics" in log
    assert [m.data for m in got_w] == [w.data for w in words]
    assert len(got_i) == len(imus)
    for src, m in zip(imus, got_i, strict=True):
        equal_fields(m, src)


def test_replay_skips_a_type_the_environment_lacks(tmp_path):
    bag_dir = tmp_path / "foreign"
    bag_dir.mkdir()
    with open(bag_dir / "foreign_0.mcap", "wb") as fh:     # no metadata.yaml at all
        w = Ros2McapWriter(fh)
        foo = w.register_msgdef("nonexistent_msgs/msg/Foo", "int32 x\nstring label\n")
        s = w.register_msgdef("std_msgs/msg/String", "string data\n")
        for i in range(20):
            w.write_message("/foo", foo, {"x": i, "label": "?"}, log_time=T0 + i * 10_000_000)
            w.write_message("/words", s, {"data": f"w{i}"}, log_time=T0 + i * 10_000_000 + 1)
        w.finish()
    domain = next_domain_id()
    driver = RosDriver(domain)
    got = []
    reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    driver.node.create_subscription(String, "/words", got.append, reliable)
    # --qos-depth 20: the 20 messages go out within ~50 ms, and a keep-last history of the
    # default 10 can drop the oldest before the subscriber's side of discovery has caught up
    rep = start(REPLAY, [bag_dir, "--wait-for-subscribers", "30", "--rate", "4",
                         "--qos-depth", "20"], domain, tmp_path / "rep.log")
    try:
        ok = driver.pump(60, until=lambda: rep.poll() is not None and len(got) >= 20)
    finally:
        driver.close()
        code = stop(rep)
    log = (tmp_path / "rep.log").read_text()
    assert ok and code == 0, log
    assert "skipping /foo: type nonexistent_msgs/msg/Foo is not available" in log
    assert "Traceback" not in log
    assert [m.data for m in got] == [f"w{i}" for i in range(20)]


def test_record_all_with_exclude_and_late_topics_then_split(tmp_path):
    domain = next_domain_id()
    bag_dir = tmp_path / "all"
    rec = start(RECORD, ["-o", bag_dir, "--all", "--exclude", "^/(rosout|parameter_events)$",
                         "--max-bag-duration", "1.0", "--ros-args", "-p",
                         "discovery_period:=0.2"], domain, tmp_path / "rec.log")
    driver = RosDriver(domain)
    try:
        n = driver.node
        a = n.create_publisher(String, "/early", 10)
        assert driver.pump(30, until=lambda: a.get_subscription_count() > 0)
        driver.pump(0.5)
        k = [0]

        def pub_a():
            a.publish(String(data=f"a{k[0]}"))
            k[0] += 1

        driver.pump(1.5, pub_a, period=0.02)
        b = n.create_publisher(String, "/late", 10)         # appears while recording
        assert driver.pump(30, until=lambda: b.get_subscription_count() > 0)
        driver.pump(0.5)
        for i in range(10):
            b.publish(String(data=f"b{i}"))
            driver.pump(0.05)
        driver.pump(1.0)
    finally:
        driver.close()
        code = stop(rec, signal.SIGTERM)
    log = (tmp_path / "rec.log").read_text()
    assert code == 0 and "Traceback" not in log, log
    info = run_cli("creps_ros.cli.bag_tool", "info", bag_dir, "--json")
    assert info.returncode == 0, info.stderr
    doc = json.loads(info.stdout)
    counts = {t["name"]: t["count"] for t in doc["topics"]}
    assert set(counts) == {"/early", "/late"}, counts
    assert counts["/early"] == k[0] and counts["/late"] == 10
    assert len(doc["files"]) >= 2 and all(f["finished"] for f in doc["files"])
    with AnyReader([bag_dir]) as reader:
        assert sum(1 for _ in reader.messages()) == k[0] + 10


def test_replay_start_offset_loop_and_clock(tmp_path):
    bag = BagWriter(tmp_path / "w")
    h = bag.add_topic("/words", "std_msgs/msg/String", [make_profile()])
    for i in range(40):                                   # 0.8 s of bag time
        bag.write(h, serialize_message(String(data=f"w{i}")), T0 + i * 20_000_000)
    bag.close()
    domain = next_domain_id()
    driver = RosDriver(domain)
    words, clock = [], []
    driver.node.create_subscription(String, "/words", lambda m: words.append(m.data), 100)
    driver.node.create_subscription(Clock, "/clock", lambda m: clock.append(
        m.clock.sec * 10**9 + m.clock.nanosec), 100)
    rep = start(REPLAY, [tmp_path / "w", "--start-offset", "0.4", "--loop", "--clock", "50",
                         "--rate", "2", "--wait-for-subscribers", "30", "--qos-depth", "100",
                         "--delay", "1"],
                domain, tmp_path / "rep.log")
    try:
        ok = driver.pump(60, until=lambda: words.count("w25") >= 2)
    finally:
        driver.close()
        code = stop(rep)
    log = (tmp_path / "rep.log").read_text()
    assert ok and code == 0 and "Traceback" not in log, log
    assert words[0] == "w20"                                  # the first 0.4 s skipped
    first_loop = words[:words.index("w39") + 1]
    assert first_loop == [f"w{i}" for i in range(20, 40)]
    assert words[len(first_loop)] == "w20"                    # and round again
    assert len(clock) > 5
    assert all(T0 + 400_000_000 - 1 <= c <= T0 + 900_000_000 for c in clock), clock[:5]
