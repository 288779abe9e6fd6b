"""BagWriter output is a rosbag2 Jazzy MCAP bag other tools read; BagReader reads theirs."""

from __future__ import annotations

import os

import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from creps_ros.bag import msgdefs
from creps_ros.bag.errors import BagError
from creps_ros.bag.qos import make_profile
from creps_ros.bag.reader import BagReader
from creps_ros.bag.writer import BagWriter
from test.bag.helpers import T0, chatter, cloud, equal_fields, imu, write_sample_bag

SEP = "=" * 80 + "\n"


def test_layout_metadata_and_mcap_records_match_rosbag2_jazzy(tmp_path):
    bag_dir = tmp_path / "run1"
    write_sample_bag(bag_dir).close()
    assert sorted(p.name for p in bag_dir.iterdir()) == ["metadata.yaml", "run1_0.mcap"]
    # shared files, as rosbag2 writes them (metadata.yaml was 0600, a temporary file's)
    umask = os.umask(0)
    os.umask(umask)
    assert {p.name: p.stat().st_mode & 0o777 for p in bag_dir.iterdir()} == {
        "metadata.yaml": 0o644, "run1_0.mcap": 0o644 & ~umask}

    info = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["run1_0.mcap"]
    assert info["message_count"] == 1 + 400 + 5
    assert info["starting_time"]["nanoseconds_since_epoch"] == T0
    assert info["duration"]["nanoseconds"] == 1 + 399 * 5_000_000
    assert info["files"][0]["path"] == "run1_0.mcap" and info["files"][0]["message_count"] == 406
    assert info["compression_format"] == "" and info["compression_mode"] == ""
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert {n: t["message_count"] for n, t in topics.items()} == {
        "/imu": 400, "/points": 5, "/chatter": 1}
    chat = topics["/chatter"]["topic_metadata"]
    assert chat["type"] == "std_msgs/msg/String" and chat["serialization_format"] == "cdr"
    assert chat["type_description_hash"] == msgdefs.type_hash("std_msgs/msg/String")
    assert chat["type_description_hash"].startswith("RIHS01_")
    assert chat["offered_qos_profiles"][0]["durability"] == "transient_local"
    assert chat["offered_qos_profiles"][0]["deadline"] == {"sec": 9223372036,
                                                          "nsec": 854775807}

    with open(bag_dir / "run1_0.mcap", "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {"sensor_msgs/msg/Imu", "sensor_msgs/msg/PointCloud2",
                                "std_msgs/msg/String"}
        assert all(s.encoding == "ros2msg" for s in schemas.values())
        pc2 = schemas["sensor_msgs/msg/PointCloud2"].data.decode()
        assert pc2.startswith(msgdefs.msg_text("sensor_msgs/msg/PointCloud2"))
        sections = [part.split("\n", 1)[0] for part in pc2.split(SEP)[1:]]
        # rosbag2's order: dependencies sorted by name, each followed by its own (depth first)
        assert sections == ["MSG: sensor_msgs/PointField", "MSG: std_msgs/Header",
                            "MSG: builtin_interfaces/Time"]
        for ch in summary.channels.values():
            assert ch.message_encoding == "cdr"
            assert set(ch.metadata) == {"offered_qos_profiles", "topic_type_hash"}
            assert ch.metadata["topic_type_hash"] == topics[ch.topic]["topic_metadata"][
                "type_description_hash"]
            assert yaml.safe_load(ch.metadata["offered_qos_profiles"]) == topics[ch.topic][
                "topic_metadata"]["offered_qos_profiles"]
        assert summary.statistics.message_count == 406
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        assert "rosbag2" in {m.name for m in reader.iter_metadata()}
        # and mcap-ros2-support decodes the data with the stored definitions
        fh.seek(0)
        decoded = list(make_reader(fh, decoder_factories=[DecoderFactory()])
                       .iter_decoded_messages(topics=["/imu"]))
        assert decoded[7].decoded_message.header.frame_id == "imu_7"
        assert decoded[7].message.log_time == T0 + 1 + 7 * 5_000_000


def test_anyreader_reads_every_message_back_equal(tmp_path):
    write_sample_bag(tmp_path / "b").close()
    got: dict[str, list] = {"/imu": [], "/points": [], "/chatter": []}
    with AnyReader([tmp_path / "b"]) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert conns["/chatter"].ext.offered_qos_profiles[0].durability == \
            QosDurability.TRANSIENT_LOCAL
        assert conns["/imu"].digest == msgdefs.type_hash("sensor_msgs/msg/Imu")
        for conn, t, raw in reader.messages():
            got[conn.topic].append((t, reader.deserialize(raw, conn.msgtype)))
    assert len(got["/imu"]) == 400 and len(got["/points"]) == 5
    for i, (t, m) in enumerate(got["/imu"]):
        assert t == T0 + 1 + i * 5_000_000
        equal_fields(imu(i), m)
    for k, (_, m) in enumerate(got["/points"]):
        equal_fields(cloud(k), m)
    equal_fields(chatter(), got["/chatter"][0][1])


def test_split_by_size_and_by_duration(tmp_path):
    by_size = write_sample_bag(tmp_path / "size", n_imu=400, n_cloud=40, chunk_size=16_000,
                               max_bag_size=100_000)
    meta = by_size.close()
    names = [f.path for f in meta.files]
    assert len(names) >= 4 and names == [f"size_{i}.mcap" for i in range(len(names))]
    assert sum(f.message_count for f in meta.files) == meta.message_count == 441
    by_dur = write_sample_bag(tmp_path / "dur", n_imu=400, n_cloud=4,
                              max_bag_duration=0.5)
    meta_d = by_dur.close()
    assert len(meta_d.files) == 4
    assert all(f.duration < 500_000_000 for f in meta_d.files)
    for d, total in ((tmp_path / "size", 441), (tmp_path / "dur", 405)):
        with AnyReader([d]) as reader:
            times = [t for _, t, _ in reader.messages()]
        assert len(times) == total and times == sorted(times)
        assert sum(1 for _ in BagReader(d).messages()) == total


def test_lz4_and_uncompressed_chunks(tmp_path):
    for comp, field in (("lz4", "lz4"), ("none", "")):
        write_sample_bag(tmp_path / comp, n_imu=50, n_cloud=2, compression=comp).close()
        with open(tmp_path / comp / f"{comp}_0.mcap", "rb") as fh:
            assert {c.compression for c in make_reader(fh).get_summary().chunk_indexes} == {
                field}
        with AnyReader([tmp_path / comp]) as reader:
            assert sum(1 for _ in reader.messages()) == 53


def test_reader_reads_a_bag_written_by_rosbags(tmp_path):
    store = get_typestore(Stores.ROS2_JAZZY)
    String = store.types["std_msgs/msg/String"]
    with Writer(tmp_path / "rb", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/words", "std_msgs/msg/String", typestore=store)
        for i in range(20):
            w.write(conn, T0 + i, store.serialize_cdr(String(data=f"w{i}"), conn.msgtype))
    bag = BagReader(tmp_path / "rb")
    assert bag.topics["/words"].type == "std_msgs/msg/String"
    msgs = list(bag.messages())
    assert [m.log_time for m in msgs] == [T0 + i for i in range(20)]
    assert msgs[3].data == bytes(serialize_message(chatter("w3")))


def test_metadata_at_start_and_periodic_chunk_flush(tmp_path):
    now = [0.0]
    bag = BagWriter(tmp_path / "p", flush_period=1.0, metadata_period=2.0,
                    clock=lambda: now[0])
    meta = yaml.safe_load((tmp_path / "p" / "metadata.yaml").read_text())
    assert meta["rosbag2_bagfile_information"]["relative_file_paths"] == ["p_0.mcap"]
    h = bag.add_topic("/imu", "sensor_msgs/msg/Imu", [make_profile()])
    mcap = tmp_path / "p" / "p_0.mcap"
    size0 = mcap.stat().st_size
    for i in range(10):
        bag.write(h, serialize_message(imu(i)), T0 + i)
    assert mcap.stat().st_size == size0            # still in the open chunk
    now[0] = 1.5
    bag.tick()
    assert mcap.stat().st_size > size0             # chunk written by age
    now[0] = 2.5
    bag.tick()
    meta = yaml.safe_load((tmp_path / "p" / "metadata.yaml").read_text())
    assert meta["rosbag2_bagfile_information"]["message_count"] == 10
    bag.close()
    assert BagReader(tmp_path / "p").metadata.message_count == 10


def test_writer_refuses_an_existing_bag(tmp_path):
    write_sample_bag(tmp_path / "x", n_imu=1, n_cloud=0).close()
    try:
        BagWriter(tmp_path / "x")
    except BagError as exc:
        assert "already exists" in str(exc)
    else:
        raise AssertionError("expected BagError")
