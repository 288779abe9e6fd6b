"""The learner's long requests without ROS: one at a time, and a full disk refused with
the reason, survived, and recovered from with the committed state."""

from __future__ import annotations

import errno
import threading

import numpy as np
import pytest

from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.search import CrepsSettings
from creps_ros.learning.episode_session import EpisodeSession
from creps_ros.learning.learner_service import BUSY, LearnerService, Refused
from creps_ros.learning.learner_state import Learner
from creps_ros.learning.store import LearnerStore

SETTINGS = CrepsSettings(epsilon=0.5, min_expected=(0.8, 0.9), n_samples=20)


class Log:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def info(self, text: str) -> None:
        self.lines.append(("info", text))

    def error(self, text: str) -> None:
        self.lines.append(("error", text))


@pytest.fixture
def service(tmp_path) -> LearnerService:
    def load() -> Learner:
        return Learner(LearnerStore(tmp_path / "state"), SETTINGS,
                       LinearGaussianPolicy(np.zeros(6), 0.36 * np.eye(6)), 0)

    return LearnerService(load, EpisodeSession(lambda speed: None, lambda: 0.0, 10),
                          str(tmp_path / "state"), Log())


def test_a_second_long_request_while_one_runs_is_refused_busy(service):
    inside, release = threading.Event(), threading.Event()

    def long(learner):
        inside.set()
        release.wait(5.0)
        return "done"

    out: list = []
    thread = threading.Thread(target=lambda: out.append(service.run(long)))
    thread.start()
    assert inside.wait(5.0)
    assert service.run(lambda learner: "never") == Refused(BUSY)
    release.set()
    thread.join(5.0)
    assert out == ["done"] and not service.lock.locked()
    assert service.run(lambda learner: learner.iteration) == 0      # free again


def test_a_full_disk_refuses_the_request_and_the_committed_state_comes_back(service,
                                                                          monkeypatch):
    first = service.run(lambda learner: learner.propose())
    assert first.index == 0
    stopped = []

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    with monkeypatch.context() as m:
        m.setattr("creps_ros.learning.store.atomic_write_text", full)
        out = service.run(lambda learner: learner.propose(),
                          on_write_failure=lambda: stopped.append(True))
        assert isinstance(out, Refused) and out.write_failed and stopped == [True]
        assert "could not be written" in out.reason and "No space left" in out.reason
        assert service.learner.failed is not None
        # still full: loading the state again (which commits it) fails, and says so
        again = service.run(lambda learner: learner.propose())
        assert isinstance(again, Refused) and "cannot be loaded again" in again.reason
    after = service.run(lambda learner: learner.propose())   # space is back
    assert not isinstance(after, Refused), after
    assert service.learner.failed is None
    assert after.index == 1                    # the refused draws were never committed
    assert ("error", out.reason) in service._log.lines
    assert any("reloaded" in text for kind, text in service._log.lines if kind == "info")
