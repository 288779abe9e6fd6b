"""bag_replay's player loop, without a graph: shutting down mid-publish."""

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
    assert player.sleep_until(time.monotonic() + 5.0, lambda wall: 0) is False
    # while the context is up, a failing publish is still an error
    state["up"], player._next_clock = True, time.monotonic()
    player.clock_pub = type("Broken", (), {"publish": lambda self, m: 1 / 0})()
    with pytest.raises(ZeroDivisionError):
        player.sleep_until(time.monotonic() + 5.0, lambda wall: 0)
