"""Typed messages <-> the pure fields: exact round trips through CDR (the MACs still
verify on the other side) and hostile field values refused by the readers, never by
the conversions."""

from __future__ import annotations

import math

import pytest
from creps_ros_interfaces.msg import Certificate, EpisodeRecord, GateVerdict, PolicyCandidate
from hypothesis import given
from rclpy.serialization import deserialize_message, serialize_message

from creps_ros.common.wire import InputError
from creps_ros.learning.learner_state import EpisodeRecord as Record
from creps_ros.nodes.fields import constraint_vector
from creps_ros.nodes.safety_messages import (
    candidate_from_msg,
    candidate_to_msg,
    certificate_from_msg,
    certificate_to_msg,
    episode_to_msg,
    verdict_fields,
    verdict_to_msg,
)
from creps_ros.safety.certificate import CertificateError, CertificateVerifier, issue_certificate
from creps_ros.safety.gate import Evaluation, signed_verdict
from creps_ros.safety.gate import GateVerdict as Verdict
from creps_ros.safety.signing import parse_signed_candidate, sign_candidate, verify_verdict
from test.fuzz import FUZZ
from test.fuzz.typed import hostile_floats, hostile_strings

KEY = bytes(range(32))
#: values whose decimal forms are long: only an exact float64 copy keeps the MAC valid
OMEGA = [0.1, 2.0000000000000004, -0.3, 5e-324, -0.0, 1.7976931348623157e308 / 1e300]


def through_cdr(msg):
    return deserialize_message(serialize_message(msg), type(msg))


def test_a_candidate_round_trips_exactly_and_its_mac_verifies():
    signed = sign_candidate(KEY, "it2-c3-0123456789abcdef", OMEGA, iteration=2)
    msg = through_cdr(candidate_to_msg(signed))
    assert isinstance(msg, PolicyCandidate) and msg.iteration == 2
    cid, omega = parse_signed_candidate(candidate_from_msg(msg), KEY)
    assert cid == signed.candidate_id and omega.tolist() == OMEGA


def test_a_certificate_round_trips_exactly_and_verifies():
    signed = issue_certificate(KEY, OMEGA, candidate_id="c1", now=1e9 + 0.123456789,
                               validity_s=120.0, model_id="cautious:abc")
    msg = through_cdr(certificate_to_msg(signed))
    assert isinstance(msg, Certificate) and msg.format == Certificate.FORMAT
    back = certificate_from_msg(msg)
    assert back.issued_at == signed.issued_at and list(back.omega) == OMEGA
    cert = CertificateVerifier(KEY).verify(back, now=1e9 + 1.0)
    assert list(cert.omega) == OMEGA and cert.candidate_id == "c1"


def test_a_verdict_carries_its_figures_and_a_mac_over_id_and_status():
    ev = Evaluation(False, 0.25, (0.0, 1.0), "friction_low", "tip_over", {"tilt": 0.1})
    msg = through_cdr(verdict_to_msg(signed_verdict(Verdict("c1", "unsafe", "unsafe: tip_over",
                                             tuple(OMEGA), ev, 2.5), KEY)))
    assert isinstance(msg, GateVerdict) and msg.status == GateVerdict.STATUS_UNSAFE
    assert not msg.safe and list(msg.omega) == OMEGA and msg.reward == 0.25
    assert constraint_vector(msg.constraints) == [0.0, 1.0]
    assert msg.failing_variant == "friction_low"
    assert [(m.name, m.value) for m in msg.margins] == [("tilt", 0.1)]
    assert verify_verdict(KEY, verdict_fields(msg)).status == "unsafe"
    rejected = verdict_to_msg(signed_verdict(
        Verdict("unknown", "rejected", "malformed", None, None, 0.0), KEY))
    assert list(rejected.omega) == [] and math.isnan(rejected.reward)


@FUZZ
@given(hostile_strings, hostile_floats)
def test_hostile_typed_candidates_and_certificates_are_refused_by_the_readers(text, x):
    """What arrives on the topic is converted as it is; refusals come from the readers."""
    cand = PolicyCandidate(candidate_id=text, omega=[x] * 6, mac=text)
    try:
        parse_signed_candidate(candidate_from_msg(cand), KEY)
    except InputError:
        pass
    else:
        raise AssertionError("a candidate without the learner's MAC was accepted")
    cert = Certificate(format=text, omega=[x] * 6, verdict=text, candidate_id=text,
                       issued_at=x, expires_at=x, nonce=text, model_id=text, mac=text)
    with pytest.raises(CertificateError):
        CertificateVerifier(KEY).verify(certificate_from_msg(cert), now=0.0)


def test_an_episode_record_goes_to_its_fields_and_extra_to_the_named_ones():
    rec = Record(7, "it1-c2-x", OMEGA, 0.8, [1.0, 0.5], "real", 1, 1.7e9,
                 extra={"distance": 2.5, "n_events": 12, "safe_pose_fraction": 0.1,
                        "events": [{"cause": "tip_over", "time": 3.0, "value": 41.0},
                                   {"cause": "unreadable", "reason": "x" * 500}]})
    msg = through_cdr(episode_to_msg(rec))
    assert isinstance(msg, EpisodeRecord)
    assert (msg.episode_id, msg.candidate_id, list(msg.omega), msg.reward) == (
        7, "it1-c2-x", OMEGA, 0.8)
    assert [c.name for c in msg.constraints] == ["safety", "within_limits"]
    assert constraint_vector(msg.constraints) == [1.0, 0.5]
    assert msg.source == EpisodeRecord.SOURCE_REAL
    assert (msg.iteration, msg.wall_time.sec, msg.wall_time.nanosec, msg.aborted,
            msg.abort_reason) == (1, 1_700_000_000, 0, False, "")
    assert (msg.distance, msg.n_events, msg.safe_pose_fraction) == (2.5, 12, 0.1)
    assert [(e.cause, e.header.stamp.sec, e.value) for e in msg.events[:1]] == [
        ("tip_over", 3, 41.0)]
    assert msg.events[0].header.frame_id == "base_link"
    assert msg.events[1].cause == "unreadable" and msg.events[1].header.stamp.sec == 0
    aborted = episode_to_msg(Record(8, "c", OMEGA, 0.0, [0.0, 0.0], "real", 1, 1.0,
                                    extra={}, aborted="operator: abort_episode was called"))
    assert aborted.aborted and aborted.abort_reason.startswith("operator")
    assert math.isnan(aborted.distance) and aborted.n_events == 0 and aborted.events == []


def test_a_stamped_episode_round_trips_through_a_bag_exactly(tmp_path):
    """A real episode's wall time (time.time()) survives the stamp bit for bit; the named
    constraints come back in CREPS's order; the events in SI units."""
    from rclpy.serialization import serialize_message

    from creps_ros.bag.qos import make_profile
    from creps_ros.bag.writer import BagWriter
    from creps_ros.learning.bag_episodes import extract_episodes
    from test.bag.helpers import T0

    rec = Record(5, "it1-c0-aa", [0.1] * 6, 0.7, [1.0, 0.85], "real", 1, 1_766_000_000.987654,
                 extra={"distance": 2.0, "n_events": 1, "safe_pose_fraction": 0.0,
                        "events": [{"time": 20.25, "episode_time": 4.5, "cause": "tip_over",
                                    "value": 1.6}]})
    bag = BagWriter(tmp_path / "bag")
    h = bag.add_topic("/learner/episodes", "creps_ros_interfaces/msg/EpisodeRecord",
                      [make_profile(depth=50)])
    bag.write(h, serialize_message(episode_to_msg(rec)), T0)
    bag.close()
    (ep,) = extract_episodes(tmp_path / "bag").episodes
    assert ep["wall_time"] == rec.wall_time and ep["constraints"] == [1.0, 0.85]
    assert ep["extra"]["events"] == rec.extra["events"]
