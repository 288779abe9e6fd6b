"""bag_replay's player loop, without a graph: shutting down mid-publish, a late wake-up."""

from __future__ import annotations

import pytest


def test_replay_stopped_while_publishing_the_clock_ends_quietly():
    # SIGINT can invalidate the context between the ok() check and /clock's publish; the
    # player then ends instead of raising (seen under load: "publisher's context is
    # invalid" in the replay test).
    import argparse
    import time

    from creps_ros.nodes.bag_replay import Player

    class ShutDownPublisher:
        def publish(self, msg):
            state["up"] = False
            raise RuntimeError("Failed to publish: publisher's context is invalid")

    state = {"up": True}
    player = object.__new__(Player)
    player.args = argparse.Namespace(clock=50.0)
    player.clock_pub = ShutDownPublisher()
    player.clock_cls = __import__("rosgraph_msgs.msg", fromlist=["Clock"]).Clock
    player.ok = lambda: state["up"]
    player._next_clock = time.monotonic()
    assert player.sleep_until(time.monotonic() + 5.0, lambda wall: 0, 0) is False
    # while the context is up, a failing publish is still an error
    state["up"], player._next_clock = True, time.monotonic()
    player.clock_pub = type("Broken", (), {"publish": lambda self, m: 1 / 0})()
    with pytest.raises(ZeroDivisionError):
        player.sleep_until(time.monotonic() + 5.0, lambda wall: 0, 0)


def test_a_late_wake_up_never_shows_a_clock_ahead_of_the_next_message():
    # a player woken late (a loaded machine) finds the wall clock past the message's time;
    # the /clock it publishes then stops at that message's bag time instead of running on
    import argparse
    import time

    from creps_ros.nodes.bag_replay import Player

    published = []
    player = object.__new__(Player)
    player.args = argparse.Namespace(clock=50.0)
    player.clock_pub = type("Pub", (), {"publish": lambda self, m: published.append(
        m.clock.sec * 10**9 + m.clock.nanosec)})()
    player.clock_cls = __import__("rosgraph_msgs.msg", fromlist=["Clock"]).Clock
    player.ok = lambda: True
    now = time.monotonic()
    player._next_clock = now
    # the message was due 0.2 s ago at bag time 5 s; the bag time now would be 5.2 s
    assert player.sleep_until(now - 0.2, lambda wall: 5_200_000_000, 5_000_000_000) is True
    assert published == [5_000_000_000]


def test_a_topic_recorded_with_another_definition_is_not_replayed(tmp_path, capsys):
    """An EpisodeRecord recorded before the interfaces were stamped has another type hash:
    its bytes follow the old definition, which today's subscribers would misread, so the
    player leaves it out and says why; the topics of today's definitions play."""
    import argparse

    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from creps_ros.bag import msgdefs
    from creps_ros.bag.qos import make_profile
    from creps_ros.bag.reader import BagReader
    from creps_ros.bag.writer import BagWriter
    from creps_ros.nodes.bag_replay import select_topics

    bag = BagWriter(tmp_path / "bag")
    old = bag.add_topic("/learner/episodes", "creps_ros_interfaces/msg/EpisodeRecord",
                        [make_profile()], type_hash="RIHS01_" + "0" * 64)
    new = bag.add_topic("/chatter", "std_msgs/msg/String", [make_profile()])
    bag.write(old, b"\x00\x01\x00\x00", 1)
    bag.write(new, serialize_message(String(data="x")), 2)
    bag.close()
    reader = BagReader(tmp_path / "bag")
    assert reader.topics["/chatter"].type_description_hash == msgdefs.type_hash(
        "std_msgs/msg/String")
    chosen = select_topics(reader, argparse.Namespace(topics=None, remaps={}))
    assert list(chosen) == ["/chatter"]
    err = capsys.readouterr().err
    assert "skipping /learner/episodes: recorded with another definition" in err
