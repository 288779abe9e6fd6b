"""The learner's long requests without ROS: one at a time, and a full disk survived.

The learner node's services and actions (``request_policy``, ``update``, ``run_episode``,
``learn_in_sim``) each take a turn with :meth:`LearnerService.run`: a second one while
another runs is refused at once (:data:`BUSY`). A write that fails (a full disk) refuses the
request with a clear reason instead of escaping into the executor, and the next request
first loads the committed state again, as a restart would, so the node goes on once the
disk takes writes again and nothing committed is lost. The node converts the messages
and publishes; everything a request decides is here or below (:mod:`.policy_request`,
:mod:`.episode_session`, :mod:`.sim_phase`, :mod:`.learner_state`).
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, TypeVar

from creps_ros.common.resources import resolve_path
from creps_ros.core.policies import context_free, initial_policy, load_policy
from creps_ros.learning.creps_config import load_learning_config
from creps_ros.learning.episode_session import EpisodeSession
from creps_ros.learning.learner_state import Learner
from creps_ros.learning.policy_request import VerdictDesk
from creps_ros.learning.store import LearnerStore, StateError

__all__ = ["BUSY", "LearnerService", "Log", "Refused", "learner_loader"]

#: the answer to a long request while another one runs
BUSY = "busy with another long request"

T = TypeVar("T")


class Log(Protocol):
    """What the service logs to (an rclpy logger has these)."""

    def info(self, text: str) -> object: ...

    def error(self, text: str) -> object: ...


@dataclass(frozen=True)
class Refused:
    """A long request that did not run, or whose state could not be written, and why."""

    reason: str
    #: the state could not be written (nothing after the last commit was kept)
    write_failed: bool = False


def learner_loader(state_dir: Path, learning_config: str | Path, sim_samples: int,
                   seed: int, initial_policy_file: str | None,
                   initial: tuple[str, Sequence[float], Sequence[float]]
                   ) -> Callable[[], Learner]:
    """How the learner's state is loaded (at start-up, and again after a failed write):
    the CREPS settings of ``learning_config`` with ``sim_samples`` per simulation
    iteration; for a new state, the policy of ``initial_policy_file`` (a path, or relative
    to the package's config/) or else ``initial`` (kind, mean, std) and ``seed``. The
    config and the initial policy are read once, here (errors surface at start-up)."""
    cfg = load_learning_config(learning_config)
    settings = dataclasses.replace(cfg.settings, n_samples=sim_samples)
    if initial_policy_file:
        start = context_free(load_policy(resolve_path(initial_policy_file)),
                             f"initial_policy {initial_policy_file}")
    else:
        start = initial_policy(*initial)

    def load() -> Learner:
        return Learner(LearnerStore(Path(state_dir)), settings, start, seed,
                       real_settings=cfg.real_settings,
                       noise_from_crossings=cfg.noise_from_crossings)

    return load


class LearnerService:
    """The learner's state, the candidate being requested and the running episode, with
    the rule that one long request runs at a time (thread-safe)."""

    def __init__(self, load: Callable[[], Learner], session: EpisodeSession, state_dir: str,
                 log: Log) -> None:
        self._load = load
        self.learner = load()
        self.session = session
        self.state_dir = state_dir
        self._log = log
        #: held while a long request runs
        self.lock = threading.Lock()
        #: the candidate being requested, its certificate and the controller's reports
        self.desk = VerdictDesk()

    def run(self, work: Callable[[Learner], T],
            on_write_failure: Callable[[], None] = lambda: None) -> T | Refused:
        """``work(learner)`` in this request's turn, or why it did not run (busy, the state
        cannot be loaded again) or did not finish (its state could not be written:
        ``on_write_failure`` runs first, e.g. to stop the rover)."""
        if not self.lock.acquire(blocking=False):
            return Refused(BUSY)
        try:
            problem = self._reload_if_failed()
            if problem is not None:
                return Refused(problem)
            return work(self.learner)
        except (OSError, StateError) as exc:   # a full disk: refused, the node stays up
            on_write_failure()
            return Refused(self._write_failed(exc), write_failed=True)
        finally:
            self.lock.release()

    def _write_failed(self, exc: BaseException) -> str:
        text = (f"the learner's state in {self.state_dir} could not be written ({exc}); "
                f"nothing after the last committed change was kept, and the next request "
                f"loads the committed state again (free the disk first)")
        self._log.error(text)
        return text

    def _reload_if_failed(self) -> str | None:
        """After a failed write: the committed state loaded again from the store (what a
        restart would do); None if the learner is usable, else why not yet."""
        if self.learner.failed is None:
            return None
        try:
            fresh = self._load()   # reading; the next write says if the disk is back
        except (OSError, StateError) as exc:
            return (f"the learner's state in {self.state_dir} cannot be loaded again "
                    f"({exc}); free the disk and ask again")
        self.learner = fresh
        self._log.info(f"learner state reloaded from {self.state_dir} after a failed "
                       f"write: iteration {fresh.iteration}, {len(fresh.episodes)} episodes")
        return None
