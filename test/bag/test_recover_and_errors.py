"""A killed recorder's bag is recovered; damaged files are one-line errors, not tracebacks."""

from __future__ import annotations

import shutil

import pytest
import yaml
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader

from creps_ros.bag.errors import BagError
from creps_ros.bag.mcapio import read_summary
from creps_ros.bag.qos import make_profile
from creps_ros.bag.reader import BagReader
from creps_ros.bag.recover import reindex
from creps_ros.bag.writer import BagWriter
from test.bag.helpers import T0, imu, one_line_error, run_cli, write_sample_bag


def killed_bag(tmp_path, complete_chunks: int = 3, per_chunk: int = 50):
    """What SIGKILL leaves: chunks written so far, the last one cut in half, no footer,
    metadata.yaml from the start. Returns (bag dir, messages in complete chunks)."""
    live = tmp_path / "live"
    bag = BagWriter(live, flush_period=1e9, metadata_period=1e9)
    h = bag.add_topic("/imu", "sensor_msgs/msg/Imu", [make_profile()])
    i = 0
    for _ in range(complete_chunks):
        for _ in range(per_chunk):
            bag.write(h, serialize_message(imu(i)), T0 + i * 5_000_000)
            i += 1
        bag.flush()
    good_size = (live / "live_0.mcap").stat().st_size
    for _ in range(per_chunk):
        bag.write(h, serialize_message(imu(i)), T0 + i * 5_000_000)
        i += 1
    bag.flush()
    full_size = (live / "live_0.mcap").stat().st_size
    dead = tmp_path / "dead"
    shutil.copytree(live, dead)
    (dead / "live_0.mcap").rename(dead / "dead_0.mcap")
    meta = (dead / "metadata.yaml").read_text().replace("live_0.mcap", "dead_0.mcap")
    (dead / "metadata.yaml").write_text(meta)
    with open(dead / "dead_0.mcap", "r+b") as fh:
        fh.truncate(good_size + (full_size - good_size) // 2)
    bag.close()
    return dead, complete_chunks * per_chunk


def test_reindex_recovers_all_complete_chunks(tmp_path):
    dead, n_good = killed_bag(tmp_path)
    # the unrecovered bag is described (metadata.yaml from the start) but not readable
    info = yaml.safe_load((dead / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["relative_file_paths"] == ["dead_0.mcap"]
    with pytest.raises(BagError, match="reindex"):
        BagReader(dead)
    meta, reports = reindex(dead)
    assert reports[0].action == "rewritten" and reports[0].dropped_bytes > 0
    assert meta.message_count == n_good and meta.topics[0].message_count == n_good
    assert meta.topics[0].offered_qos_profiles[0]["reliability"] == "reliable"
    with AnyReader([dead]) as reader:
        frames = [reader.deserialize(raw, c.msgtype).header.frame_id
                  for c, _, raw in reader.messages()]
    assert frames == [f"imu_{i}" for i in range(n_good)]
    # idempotent: a second run finds nothing to do
    _, again = reindex(dead)
    assert again[0].action == "ok" and again[0].messages == n_good


def test_bag_tool_reindex_and_info_on_a_killed_bag(tmp_path):
    dead, n_good = killed_bag(tmp_path)
    info = run_cli("creps_ros.cli.bag_tool", "info", dead)
    assert info.returncode == 0 and "unfinished" in info.stdout, info.stderr
    res = run_cli("creps_ros.cli.bag_tool", "reindex", dead)
    assert res.returncode == 0, res.stderr
    assert "rewritten" in res.stdout and f"{n_good} messages" in res.stdout
    check = run_cli("creps_ros.cli.bag_tool", "check", dead)
    assert check.returncode == 0 and f"ok: {n_good} messages" in check.stdout


@pytest.fixture
def sample(tmp_path):
    d = tmp_path / "s"
    write_sample_bag(d, n_imu=400, n_cloud=20, chunk_size=50_000).close()
    return d, d / "s_0.mcap"


def test_truncated_file_is_a_one_line_error(sample):
    d, f = sample
    size = f.stat().st_size
    with open(f, "r+b") as fh:
        fh.truncate(size // 2)
    for module, args in (("creps_ros.cli.bag_tool", ["check", d]),
                         ("creps_ros.nodes.bag_replay", [d])):
        line = one_line_error(run_cli(module, *args))
        assert "s_0.mcap" in line and f"offset {size // 2}" in line and "truncated" in line
        assert "reindex" in line


def test_corrupt_chunk_is_a_one_line_error_and_reindex_skips_it(sample):
    d, f = sample
    chunks = read_summary(f).chunk_indexes
    assert len(chunks) >= 3
    bad = chunks[1]
    with open(f, "r+b") as fh:
        fh.seek(bad.chunk_start_offset + 9 + 40 + 4 + bad.compressed_size // 2)
        fh.write(b"\xde\xad\xbe\xef" * 8)
    for module, args in (("creps_ros.cli.bag_tool", ["check", d]),
                         ("creps_ros.nodes.bag_replay", [d, "--rate", "1000"])):
        line = one_line_error(run_cli(module, *args))
        assert "s_0.mcap" in line and f"offset {bad.chunk_start_offset}" in line
        assert "corrupt chunk" in line
    meta, reports = reindex(d)
    assert reports[0].action == "rewritten"
    assert [off for off, _ in reports[0].problems] == [bad.chunk_start_offset]
    with AnyReader([d]) as reader:
        n = sum(1 for _ in reader.messages())
    assert 0 < n == meta.message_count < 1 + 400 + 20


@pytest.mark.parametrize("damage", ["garbage", "empty", "bad_yaml", "missing_file",
                                    "no_dir", "sqlite"])
def test_unreadable_bags_are_one_line_errors(sample, damage):
    d, f = sample
    target = d
    if damage == "garbage":
        f.write_bytes(b"this is not an mcap file at all" * 10)
        expect = "bad magic"
    elif damage == "empty":
        f.write_bytes(b"")
        expect = "empty file"
    elif damage == "bad_yaml":
        (d / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
        expect = "not valid YAML"
    elif damage == "missing_file":
        f.unlink()
        expect = "missing"
    elif damage == "no_dir":
        target = d / "nope"
        expect = "no such file"
    else:
        text = (d / "metadata.yaml").read_text().replace("storage_identifier: mcap",
                                                         "storage_identifier: sqlite3")
        (d / "metadata.yaml").write_text(text)
        expect = "sqlite3"
    for module, args in (("creps_ros.cli.bag_tool", ["info", target]),
                         ("creps_ros.nodes.bag_replay", [target])):
        line = one_line_error(run_cli(module, *args))
        assert expect in line, line

