"""A full disk stops a bag cleanly: one BagError naming it, a file that reads without
repair, and metadata.yaml listing exactly the messages in it."""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

import creps_ros.bag.writer as writer_mod
from creps_ros.bag.errors import BagError
from creps_ros.bag.metadata import BagMetadata
from creps_ros.bag.qos import make_profile
from creps_ros.bag.reader import BagReader
from creps_ros.bag.recover import reindex
from creps_ros.bag.writer import BagWriter
from test.bag.helpers import T0, start
from test.nodes.harness import next_domain_id

ENOSPC = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def payload(i: int, size: int = 1000) -> bytes:
    return np.random.default_rng(i).bytes(size)


def read_back(bag_dir: Path) -> list[tuple[str, bytes]]:
    bag = BagReader(bag_dir)                         # strict: no reindex needed
    return [(m.topic, bytes(m.data)) for m in bag.messages()]


def assert_metadata_matches(bag_dir: Path, msgs: list[tuple[str, bytes]]) -> BagMetadata:
    meta = BagMetadata.load(bag_dir / "metadata.yaml")
    assert meta.message_count == len(msgs) == sum(f.message_count for f in meta.files)
    for t in meta.topics:
        assert t.message_count == sum(1 for name, _ in msgs if name == t.name), t.name
    return meta


class FullAfter:
    """A disk with ``limit`` bytes free for the bag's files: the write that does not fit
    writes what does, then fails with ENOSPC; truncating a file gives its space back."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, limit: int) -> None:
        self.left = limit
        self.failures = 0
        real = writer_mod._BagFile.write
        real_truncate = writer_mod._BagFile.truncate

        def truncate(fh, size: int) -> None:
            self.left += max(0, os.fstat(fh._fd).st_size - size)
            real_truncate(fh, size)

        monkeypatch.setattr(writer_mod._BagFile, "truncate", truncate)

        def write(fh, data) -> int:
            view = memoryview(data).cast("B")
            if len(view) <= self.left:
                self.left -= len(view)
                return real(fh, view)
            if self.left:
                real(fh, view[: self.left])
                self.left = 0
            self.failures += 1
            raise ENOSPC

        monkeypatch.setattr(writer_mod._BagFile, "write", write)


def fill(bag: BagWriter, topics: list[int], n: int) -> tuple[int, BagError | None]:
    """Write up to ``n`` messages round-robin; (how many were accepted, the error)."""
    for i in range(n):
        try:
            bag.write(topics[i % len(topics)], payload(i), T0 + i * 1000)
        except BagError as exc:
            return i, exc
    return n, None


def new_bag(path: Path, **kw) -> tuple[BagWriter, list[int]]:
    bag = BagWriter(path, compression="none", chunk_size=8192, **kw)
    return bag, [bag.add_topic(name, "std_msgs/msg/String", [make_profile()])
                 for name in ("/a", "/b")]


def test_disk_full_in_a_write_stops_the_bag_with_one_error(tmp_path, monkeypatch):
    faults = FullAfter(monkeypatch, 60_000)
    bag_dir = tmp_path / "bag"
    bag, topics = new_bag(bag_dir)
    accepted, err = fill(bag, topics, 500)
    assert err is not None and 0 < accepted < 500
    assert str(err).startswith(f"{bag_dir}: No space left on device while writing bag_0.mcap")
    assert "recording stopped" in str(err) and "\n" not in str(err)
    assert faults.failures == 1                      # no retry into a full disk
    with pytest.raises(BagError) as again:
        bag.write(topics[0], b"x", T0)
    assert again.value is err                        # the same one, not a second story
    with pytest.raises(BagError):
        bag.tick()
    meta = bag.close()                               # idempotent, no second error
    assert bag.close() == meta
    msgs = read_back(bag_dir)
    assert_metadata_matches(bag_dir, msgs)
    assert meta.message_count == len(msgs)
    assert f"{len(msgs)} messages on 2 topics kept, listed in metadata.yaml" in str(err)
    # what was kept is the first messages, whole and in order (the lost ones: the chunk
    # being filled)
    assert 0 < len(msgs) < accepted
    assert [d for _, d in msgs] == [payload(i) for i in range(len(msgs))]


@pytest.mark.parametrize("free", [3000, 0])
def test_disk_full_at_close_still_leaves_a_readable_bag(tmp_path, monkeypatch, free):
    bag_dir = tmp_path / "bag"
    bag, topics = new_bag(bag_dir)
    accepted, err = fill(bag, topics, 30)            # ~3 chunks out, one being filled
    assert err is None
    FullAfter(monkeypatch, free)
    with pytest.raises(BagError, match="No space left on device while writing bag_0.mcap") \
            as info:
        bag.close()
    assert bag.close().message_count == bag.message_count
    if free:        # the cut-back chunk freed room for the file's end
        assert "reindex" not in str(info.value)
    else:           # not one byte: the file is whole up to its last chunk, without an end
        assert "the last file has no end (run 'bag_tool reindex'" in str(info.value)
        reindex(bag_dir)
    msgs = read_back(bag_dir)
    assert 0 < len(msgs) < 30 and len(msgs) == bag.message_count
    assert_metadata_matches(bag_dir, msgs)


def test_disk_full_while_a_split_opens_the_next_file(tmp_path, monkeypatch):
    bag_dir = tmp_path / "bag"
    bag, topics = new_bag(bag_dir, max_bag_size=20_000)
    real_init = writer_mod._BagFile.__init__

    def no_second_file(fh, path):
        if path.name.endswith("_1.mcap"):
            raise ENOSPC
        real_init(fh, path)

    monkeypatch.setattr(writer_mod._BagFile, "__init__", no_second_file)
    accepted, err = fill(bag, topics, 200)
    assert err is not None and "recording stopped" in str(err)
    bag.close()
    msgs = read_back(bag_dir)
    # the first file was finished whole, with the message whose write started the split
    assert len(msgs) == accepted + 1 and f"{accepted + 1} messages" in str(err)
    assert "bag_1.mcap: cannot create (No space left on device)" in str(err)
    assert_metadata_matches(bag_dir, msgs)


def test_metadata_is_rewritten_in_place_when_no_new_file_fits(tmp_path, monkeypatch):
    bag_dir = tmp_path / "bag"
    bag, topics = new_bag(bag_dir, metadata_period=0.0)   # refreshed on every write
    assert fill(bag, topics, 100) == (100, None)

    def no_new_files(path, text):
        raise ENOSPC

    monkeypatch.setattr("creps_ros.bag.metadata.atomic_write_text", no_new_files)
    accepted, err = fill(bag, topics, 500)
    assert err is not None and "listed in metadata.yaml" in str(err)
    bag.close()
    msgs = read_back(bag_dir)
    assert len(msgs) > 50
    assert_metadata_matches(bag_dir, msgs)


# ---------------------------------------------------------------------- a real full disk

@pytest.fixture
def tiny_disk(tmp_path) -> Iterator[Path]:
    """A 1 MiB tmpfs (needs root and mount; skipped where that is not allowed)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    if shutil.which("mount") is None or os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root and mount(8)")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(disk)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    try:
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)


def test_a_real_full_disk(tiny_disk):
    bag_dir = tiny_disk / "bag"
    bag, topics = new_bag(bag_dir)
    accepted, err = fill(bag, topics, 5000)          # 5 MB into 1 MiB
    assert err is not None and "No space left on device" in str(err), err
    bag.close()
    msgs = read_back(bag_dir)
    assert len(msgs) > 500
    assert_metadata_matches(bag_dir, msgs)
    assert [d for _, d in msgs] == [payload(i) for i in range(len(msgs))]


@pytest.mark.slow
def test_bag_record_on_a_full_disk_exits_with_one_line(tiny_disk, tmp_path):
    domain = next_domain_id()
    bag_dir = tiny_disk / "rec"
    pub = start("test.bag.publisher", [3000, 150], domain, tmp_path / "pub.log")
    rec = start("creps_ros.nodes.bag_record",
                ["-o", bag_dir, "/imu", "/points", "--compression", "none", "--ros-args",
                 "-p", "chunk_size:=65536", "-p", "flush_period:=0.2"],
                domain, tmp_path / "rec.log")
    try:
        code = rec.wait(90)                          # it stops by itself
    finally:
        for proc in (rec, pub):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        time.sleep(0.1)
    log = (tmp_path / "rec.log").read_text()
    assert code == 1 and "Traceback" not in log, log
    errors = [ln for ln in log.splitlines() if "error" in ln.lower()]
    assert len(errors) == 1, log
    assert errors[0].startswith(f"bag_record: error: {bag_dir}: No space left on device"), log
    msgs = read_back(bag_dir)
    assert msgs and all(topic in ("/imu", "/points") for topic, _ in msgs)
    assert_metadata_matches(bag_dir, msgs)
