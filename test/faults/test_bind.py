"""The campaign's ``Campaign._bind``: a request_policy whose answer never comes (a reply
the middleware dropped) is made again rather than failing the case.

The learner and the gate are fakes here: what is under test is the bench's own retry,
which the short campaign (test_campaign_short.py) exercises only when the machine is
loaded enough for a reply to be lost.
"""

from __future__ import annotations

from types import SimpleNamespace

from test.faults.campaign import Campaign
from test.faults.harness import Ros


class Future:
    """A service call's future: answered (``success``) or never."""

    def __init__(self, success: bool | None) -> None:
        self._success = success

    def done(self) -> bool:
        return self._success is not None

    def result(self) -> SimpleNamespace:
        return SimpleNamespace(success=self._success, message="")


class Peer:
    """The bench's gate: each request adds a candidate; ``activate`` is recorded."""

    def __init__(self) -> None:
        self.candidates = [("c0", [0.0] * 6)]
        self.activated: list[str] = []

    def activate(self, cid: str, omega: list[float], stamp: float) -> None:
        self.activated.append(cid)

    def now(self) -> float:
        return 0.0


def bench(answers: list[bool | None], peer: Peer) -> tuple[Campaign, list[str]]:
    """A Campaign whose request_policy calls made again are answered by ``answers`` in
    turn (None: never); the calls it made."""
    campaign = Campaign.__new__(Campaign)
    calls: list[str] = []

    def call(ros: object, service: str, alive: object) -> Future:
        calls.append(service)
        peer.candidates.append((f"c{len(peer.candidates)}", [0.0] * 6))
        return Future(answers[len(calls) - 1])

    campaign._learner_call = call
    return campaign, calls


def test_a_lost_answer_is_asked_again(monkeypatch):
    monkeypatch.setattr("test.faults.campaign.time.sleep", lambda s: None)
    peer = Peer()
    campaign, calls = bench([True], peer)
    ros = SimpleNamespace(wait=Ros.wait)
    assert campaign._bind(ros, Future(None), peer, lambda: None, answer_timeout=0.05)
    assert calls == ["request_policy"]
    assert peer.activated == ["c0", "c1"]


def test_three_lost_answers_fail(monkeypatch):
    monkeypatch.setattr("test.faults.campaign.time.sleep", lambda s: None)
    peer = Peer()
    campaign, calls = bench([None, None], peer)
    ros = SimpleNamespace(wait=Ros.wait)
    assert not campaign._bind(ros, Future(None), peer, lambda: None, answer_timeout=0.05)
    assert len(calls) == 2


def test_an_answered_request_is_not_made_again(monkeypatch):
    monkeypatch.setattr("test.faults.campaign.time.sleep", lambda s: None)
    peer = Peer()
    campaign, calls = bench([], peer)
    ros = SimpleNamespace(wait=Ros.wait)
    assert campaign._bind(ros, Future(True), peer, lambda: None, answer_timeout=0.05)
    assert calls == []
