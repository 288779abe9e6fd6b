"""The operator's client stops every wait once its graph check fails (the demo: a node
exited), so a lock-step demo can wait for a slow machine without a deadline and still end
when the graph is gone."""

from __future__ import annotations

from creps_ros.bringup.client import GraphClient
from test.nodes.harness import next_domain_id


def test_a_wait_ends_as_unanswered_once_the_graph_is_gone():
    client = GraphClient(next_domain_id(), "alive_test")
    checks = []

    def alive() -> bool:
        checks.append(1)
        return len(checks) < 3

    try:
        client.alive = alive
        assert client.spin(24 * 3600.0, until=lambda: False) is False
        assert len(checks) == 3
    finally:
        client.close()
