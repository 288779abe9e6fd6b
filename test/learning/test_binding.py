"""Episodes bound to the learner's own certified candidates (was: a spoofed
``active_policy`` with omega [9]*6 became real episodes, and the next update moved the
policy mean to it)."""

from __future__ import annotations

import itertools

import pytest

from creps_ros.learning.binding import CandidateBinding
from creps_ros.learning.candidate import Candidate

OMEGA = (0.1, 2.0, 0.3, 0.0, 0.0, -0.2)
FORGED = (9.0,) * 6


@pytest.fixture
def binding():
    counter = itertools.count()
    return CandidateBinding(suffix=lambda: f"s{next(counter)}")


def certified(binding, omega=OMEGA, index=0):
    cand = binding.issue(Candidate(0, index, tuple(omega)))
    assert binding.on_certified(cand.id, cand.omega) is None
    return cand


def test_the_certified_candidate_reported_active_is_bound(binding):
    cand = certified(binding)
    assert binding.bound is None                        # certified, not yet active
    assert binding.on_active(cand.id, list(cand.omega)) is None
    assert binding.bound == cand and binding.is_bound(cand.id)
    changes = binding.changes
    assert binding.on_active(cand.id, cand.omega) is None   # reported again
    assert binding.changes == changes
    binding.on_active("x", OMEGA)
    binding.on_active(cand.id, cand.omega)
    assert binding.bound == cand and binding.changes == changes + 2  # unbound and back


def test_a_report_before_the_certificate_binds_once_it_is_in(binding):
    cand = binding.issue(Candidate(0, 0, tuple(OMEGA)))
    assert "no verified safe certificate" in binding.on_active(cand.id, OMEGA)
    assert binding.bound is None
    assert binding.on_certified(cand.id, OMEGA) is None
    assert binding.bound == cand


def test_ids_get_a_random_suffix():
    a, b = CandidateBinding(), CandidateBinding()
    ca, cb = a.issue(Candidate(0, 0, tuple(OMEGA))), b.issue(Candidate(0, 0, tuple(OMEGA)))
    assert ca.id.startswith("it0-c0-") and ca.id != cb.id
    assert len(ca.id) == len("it0-c0-") + 16


def test_a_forged_active_policy_is_refused_and_unbinds(binding):
    cand = certified(binding)
    binding.on_active(cand.id, OMEGA)
    reason = binding.on_active("it0-c0", FORGED)      # the old predictable id, omega 9s
    assert "did not issue" in reason
    assert binding.bound is None                       # nothing recorded until re-bound
    assert binding.on_active(cand.id, OMEGA) is None    # the genuine report again
    assert binding.bound == cand


def test_the_right_id_with_another_omega_is_refused(binding):
    cand = certified(binding)
    reason = binding.on_active(cand.id, FORGED)
    assert "another omega" in reason and binding.bound is None
    tiny = (*OMEGA[:5], OMEGA[5] + 1e-12)              # exact, not approximately equal
    assert "another omega" in binding.on_active(cand.id, tiny)


def test_a_candidate_never_certified_is_refused(binding):
    cand = binding.issue(Candidate(0, 0, tuple(OMEGA)))
    assert "no verified safe certificate" in binding.on_active(cand.id, OMEGA)
    assert binding.bound is None and not binding.is_certified(cand.id)


def test_a_certificate_for_another_candidate_or_omega_certifies_nothing(binding):
    cand = binding.issue(Candidate(0, 0, tuple(OMEGA)))
    assert "did not issue" in binding.on_certified("it0-c0-guess", OMEGA)
    assert "another omega" in binding.on_certified(cand.id, FORGED)
    assert not binding.is_certified(cand.id)
    assert binding.on_active(cand.id, OMEGA) is not None


def test_a_replayed_candidate_id_is_refused(binding):
    old = certified(binding, index=0)
    binding.on_active(old.id, OMEGA)
    new = certified(binding, omega=(0.2, 2.0, 0.3, 0.0, 0.0, 0.0), index=1)
    assert binding.bound == old                        # the controller still runs it
    assert binding.on_active(new.id, new.omega) is None
    reason = binding.on_active(old.id, OMEGA)   # the old report, replayed
    assert "superseded" in reason and binding.bound is None
    # and a late certificate of the old candidate certifies nothing
    assert "superseded" in binding.on_certified(old.id, OMEGA)
    assert not binding.is_certified(old.id)
    assert binding.is_certified(new.id)


def test_a_new_request_keeps_the_running_candidate_until_another_is_active(binding):
    old = certified(binding)
    binding.on_active(old.id, OMEGA)
    new = binding.issue(Candidate(0, 1, tuple(OMEGA)))
    assert binding.bound == old and binding.is_issued(new.id)
    assert not binding.is_issued(old.id)
