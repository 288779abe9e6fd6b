"""One candidate type from the draw to the episode: fields, wire id, issue, comparison."""

from __future__ import annotations

import numpy as np
import pytest

from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.search import CrepsSettings
from creps_ros.learning.candidate import Candidate, parse_candidate_id
from creps_ros.learning.learner_state import Learner
from creps_ros.learning.store import LearnerStore

OMEGA = (0.1, 2.0, 0.3, 0.0, 0.0, -0.2)


def test_the_wire_id_is_the_candidates_string_form():
    drawn = Candidate(3, 7, OMEGA)
    assert drawn.id == "it3-c7"
    sent = drawn.issued("0123456789abcdef")
    assert sent.id == "it3-c7-0123456789abcdef" and sent.iteration == 3 and sent.index == 7
    assert parse_candidate_id(sent.id) == (3, 7, "0123456789abcdef")
    assert sent.matches(sent.id, list(OMEGA)) and not sent.matches(drawn.id, OMEGA)
    assert not sent.matches(sent.id, (*OMEGA[:5], -0.2000000001))


@pytest.mark.parametrize("text", ["it1-c0x", "it1-c", "it01-c0", "it1-c0-", "it1-c0-x.y",
                                  "x-it1-c0", "it1-c0-ab-cd", ""])
def test_ids_of_another_form_do_not_parse(text):
    assert parse_candidate_id(text) is None


def test_a_learner_draws_candidates_and_checks_them_by_their_fields(tmp_path):
    learner = Learner(LearnerStore(tmp_path),
                      CrepsSettings(epsilon=0.5, min_expected=(0.8, 0.9), n_samples=20),
                      LinearGaussianPolicy(np.zeros(6), 0.36 * np.eye(6)), 0)
    a, b = learner.propose(), learner.propose()
    assert (a.iteration, a.index, b.index) == (0, 0, 1) and a.nonce == ""
    assert all(isinstance(w, float) for w in a.omega)
    learner.check_candidate(a.issued("ab12"))
    learner.check_candidate("it0-c1-ab12")              # a wire id from a dataset
    # was: a prefix test let any text after "it0-c" through
    with pytest.raises(ValueError, match="not drawn from the current policy"):
        learner.check_candidate("it0-cX-forged")
    with pytest.raises(ValueError, match="not drawn from the current policy"):
        learner.check_candidate(Candidate(1, 0, OMEGA))


def test_the_real_phase_asks_the_same_search_as_the_simulation_phase(tmp_path):
    """propose() is the search's ask on the learner's policy and random stream: the same
    draws as a ConstrainedREPS made from them, one after another."""
    import copy

    from creps_ros.core.search import ConstrainedREPS

    settings = CrepsSettings(epsilon=0.5, min_expected=(0.8, 0.9), n_samples=20)
    learner = Learner(LearnerStore(tmp_path), settings,
                      LinearGaussianPolicy(np.zeros(6), 0.36 * np.eye(6)), 4)
    search = ConstrainedREPS(learner.policy, settings, copy.deepcopy(learner.rng))
    asked = [c.omega for c in search.ask(1) + search.ask(1)]
    drawn = [learner.propose().omega, learner.propose().omega]
    assert drawn == [tuple(float(w) for w in a) for a in asked]
