"""The demo's batch loop reads the RunEpisode result: a refused goal is counted and
replaced, a recorded one is found by its id (no ROS: the graph's client is stood in for
by one that answers as the learner would)."""

from __future__ import annotations

import argparse

from creps_ros_interfaces.action import RunEpisode
from creps_ros_interfaces.msg import EpisodeRecord
from creps_ros_interfaces.srv import RequestPolicy

from creps_ros.bringup.demo import _run_batch
from creps_ros.nodes.fields import constraint_msgs


class Client:
    """Answers request_policy with success and run_episode goals with ``results``; the
    recorded episodes appear on ``episodes`` as the learner publishes them."""

    def __init__(self, results: list[RunEpisode.Result],
                 records: list[EpisodeRecord]) -> None:
        self.verdicts: list = []
        self.episodes: list[EpisodeRecord] = []
        self.results, self.records = results, records

    def call(self, name: str, timeout: float = 0.0):
        assert name == "/learner/request_policy"
        assert timeout >= 24 * 3600.0      # lock-step: no deadline decides the outcome
        return RequestPolicy.Response(success=True, message="activated")

    def run(self, name: str, goal=None, timeout: float = 0.0):
        assert name == "/learner/run_episode"
        assert timeout >= 24 * 3600.0
        result = self.results.pop(0)
        self.episodes += [r for r in self.records if r.episode_id == result.episode_id
                          and (result.success or result.aborted)]
        return result

    def spin(self, seconds: float, until=None) -> bool:
        return True


class Procs:
    def dead(self) -> list[str]:
        return []


def record(eid: int, reward: float, n_events: int = 0) -> EpisodeRecord:
    return EpisodeRecord(episode_id=eid, candidate_id=f"it0-c{eid}-x", reward=reward,
                         constraints=constraint_msgs([1.0 if n_events == 0 else 0.0, 1.0]),
                         n_events=n_events)


def test_refused_and_aborted_episodes_are_counted_and_replaced():
    """Was: the episode id was parsed from the result's message, and a refusal that
    begins "episode refused: ..." raised ValueError in the demo."""
    client = Client([
        RunEpisode.Result(success=False, message="episode refused: it0-c0-x already has an "
                                                 "episode (one per candidate)"),
        RunEpisode.Result(success=False, message="episode 4 aborted (operator: ...)",
                          episode_id=4, aborted=True, abort_reason="operator: ..."),
        RunEpisode.Result(success=True, message="episode 5: reward 0.800", episode_id=5,
                          reward=0.8, safe=True, within_limits=1.0),
    ], [record(4, 0.1, n_events=2), record(5, 0.8)])
    args = argparse.Namespace(episodes=1, max_candidates=10, free_running=False)
    batch = _run_batch(client, Procs(), args, 0, "sim")
    assert batch["error"] is None
    assert batch["rewards"] == [0.8] and batch["safe"] == [1.0]
    assert batch["aborted"] == 2 and batch["aborted_unsafe"] == 1
    assert batch["sampled"] == 3 and client.results == []


def test_shielded_episodes_are_counted_apart_from_aborted_and_unsafe_ones():
    """An episode the tilt shield stopped is counted as shielded (neither aborted for
    another reason nor unsafe), unless an unsafe event came too: then it is unsafe."""
    shield = "shielded: the controller's tilt shield latched 12.00 s into the episode"
    client = Client([
        RunEpisode.Result(success=False, message="episode 4 aborted", episode_id=4,
                          aborted=True, abort_reason=shield),
        RunEpisode.Result(success=False, message="episode 5 aborted", episode_id=5,
                          aborted=True, abort_reason=shield),
        RunEpisode.Result(success=False, message="episode 6 aborted", episode_id=6,
                          aborted=True, abort_reason="operator: ..."),
        RunEpisode.Result(success=True, message="episode 7: reward 0.900", episode_id=7,
                          reward=0.9, safe=True, within_limits=1.0),
    ], [record(4, 0.2), record(5, 0.1, n_events=1), record(6, 0.3), record(7, 0.9)])
    args = argparse.Namespace(episodes=1, max_candidates=10, free_running=False)
    batch = _run_batch(client, Procs(), args, 0, "real")
    assert batch["error"] is None and batch["rewards"] == [0.9]
    assert batch["shielded"] == 1 and batch["aborted"] == 1
    assert batch["aborted_unsafe"] == 1
