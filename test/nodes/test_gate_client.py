"""The learner's gate client: resends of a goal whose acceptance is lost wait longer and
longer, so a flood of goals from others does not keep the gate's request history full."""

from __future__ import annotations

import rclpy
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.context import Context

from creps_ros.learning.candidate import Candidate
from creps_ros.nodes import gate_client
from creps_ros.nodes.gate_client import (
    GOAL_RESPONSE_TIMEOUT,
    MAX_GOAL_RESPONSE_TIMEOUT,
    GateClient,
    goal_response_timeout,
)
from test.nodes.harness import next_domain_id


def test_the_wait_for_a_goal_response_doubles_up_to_its_cap_with_jitter():
    for token in ("it1-c0-ab", "burst-7", ""):
        waits = [goal_response_timeout(n, token) for n in range(1, 9)]
        bases = [min(GOAL_RESPONSE_TIMEOUT * 2**k, MAX_GOAL_RESPONSE_TIMEOUT)
                 for k in range(8)]
        assert all(b <= w <= 1.5 * b for w, b in zip(waits, bases, strict=True))
        assert waits == [goal_response_timeout(n, token) for n in range(1, 9)]  # no draw
    # goals lost together are not sent again together
    firsts = {round(goal_response_timeout(1, f"burst-{i}"), 3) for i in range(100)}
    assert len(firsts) > 90 and max(firsts) - min(firsts) > 2.0


class _LostGoals:
    """The action client's middleware, isolated: the first ``lost`` goal requests are
    never answered, the next one is refused."""

    def __init__(self, lost: int) -> None:
        self.lost, self.sent = lost, 0

    def server_is_ready(self) -> bool:
        return True

    def send_goal_async(self, goal, feedback_callback=None):
        self.sent += 1
        return self.sent


class _Refused:
    accepted = False


def test_judge_sends_a_lost_goal_again_after_ever_longer_waits(monkeypatch):
    ctx = Context()
    rclpy.init(context=ctx, domain_id=next_domain_id())
    node = rclpy.create_node("gate_client_test", context=ctx)
    try:
        client = GateClient(node, bytes(range(32)), now=lambda: 0.0,
                            callback_group=ReentrantCallbackGroup())
        client._client = lost = _LostGoals(lost=4)
        waits: list[float] = []

        def wait(future, timeout):
            waits.append(timeout)
            return None if future <= lost.lost else _Refused()

        monkeypatch.setattr(gate_client, "_wait", wait)
        answer = client.judge(Candidate(iteration=1, index=0, omega=(0.0,) * 6), 1e6)
        assert "refused the goal" in answer
        assert client.sends == 5
        cid = "it1-c0"
        assert waits == [goal_response_timeout(n, cid) for n in range(1, 6)]
        assert all(b <= w <= 1.5 * b for w, b in zip(waits, (5, 10, 20, 40, 60),
                                                      strict=True))
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
