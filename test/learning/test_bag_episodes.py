"""Logged episodes (and gate verdicts, and certificates) from a bag feed a Learner's update()
as if live: the typed messages of this version, and the JSON strings of earlier ones."""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from creps_ros_interfaces.msg import (
    Certificate,
    ConstraintValue,
    EpisodeRecord,
    GateVerdict,
    Margin,
)
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.serialization import serialize_message
from std_msgs.msg import String

from creps_ros.bag.qos import make_profile
from creps_ros.bag.writer import BagWriter
from creps_ros.common.stamps import NS_PER_S, ns_from_seconds
from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.problems import SafeRegionProblem
from creps_ros.core.search import CrepsSettings
from creps_ros.core.task import CONSTRAINT_NAMES
from creps_ros.learning.bag_episodes import extract_episodes
from creps_ros.learning.learner_state import Learner
from creps_ros.learning.store import LearnerStore
from creps_ros.safety.certificate import issue_certificate
from test.bag.helpers import T0, run_cli

SETTINGS = CrepsSettings(epsilon=0.5, min_expected=(0.8, 0.9), n_samples=20)


def new_learner(path, seed=0) -> Learner:
    return Learner(LearnerStore(path), SETTINGS,
                   LinearGaussianPolicy(np.zeros(6), 0.36 * np.eye(6)), seed)


KEY = bytes(range(32))


def constraint_msgs(values) -> list[ConstraintValue]:
    """Named constraint values as the learner publishes them."""
    return [ConstraintValue(name=n, value=float(v))
            for n, v in zip(CONSTRAINT_NAMES, values, strict=True)]


def time_msg(seconds: float) -> Time:
    ns = ns_from_seconds(seconds)
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def typed_verdict(cid: str, omega, status: str = "safe") -> GateVerdict:
    return GateVerdict(candidate_id=cid, status=status, safe=status == "safe",
                       reason=f"{status}: ok", omega=list(omega), reward=0.7,
                       constraints=constraint_msgs([1.0, 1.0]),
                       margins=[Margin(name="pitch", value=0.2)],
                       seconds=1.5, mac="0" * 64)


def certificate(cid: str, omega, t: int) -> Certificate:
    c = issue_certificate(KEY, omega, candidate_id=cid, now=t * 1e-9, validity_s=60.0,
                          model_id="m")
    return Certificate(format=c.format, version=c.version, omega=list(c.omega),
                       verdict=c.verdict, candidate_id=c.candidate_id, issued_at=c.issued_at,
                       expires_at=c.expires_at, nonce=c.nonce, model_id=c.model_id, mac=c.mac)


def typed_episode(rec) -> EpisodeRecord:
    return EpisodeRecord(episode_id=rec.episode_id, candidate_id=rec.candidate_id,
                         omega=list(rec.omega), reward=rec.reward,
                         constraints=constraint_msgs(rec.constraints), source=rec.source,
                         iteration=rec.iteration, wall_time=time_msg(rec.wall_time),
                         distance=rec.extra["distance"], n_events=rec.extra["n_events"],
                         safe_pose_fraction=rec.extra["safe_pose_fraction"])


def verdict_msg(cid: str, omega, status: str = "safe") -> DiagnosticStatus:
    d = {"candidate_id": cid, "status": status, "omega": list(omega), "reward": 0.7,
         "constraints": [1.0, 1.0], "failing_variant": None, "event": None,
         "margins": {"pitch": 0.2}, "seconds": 1.5}
    return DiagnosticStatus(level=DiagnosticStatus.OK if status == "safe" else
                            DiagnosticStatus.ERROR, name="safety_gate/verdict",
                            message=f"{status}: ok", hardware_id=cid,
                            values=[KeyValue(key=k, value=json.dumps(v)) for k, v in d.items()])


@pytest.fixture(params=["typed", "legacy"])
def live_run(tmp_path, request):
    """A live learner records 8 real episodes; the bag holds what the nodes published:
    each episode (learner/episodes), gate verdicts (a rejected try first for some), the
    certificates of the safe ones (typed only: earlier versions had them in the verdict),
    and unrelated traffic. ``typed``: the messages of this version; ``legacy``: the JSON
    strings and DiagnosticStatus verdicts of earlier versions."""
    typed = request.param == "typed"
    live = new_learner(tmp_path / "live")
    problem = SafeRegionProblem()
    rng = np.random.default_rng(1)
    bag = BagWriter(tmp_path / "bag")
    profiles = [make_profile(depth=50)]
    if typed:
        h_ep = bag.add_topic("/learner/episodes", "creps_ros_interfaces/msg/EpisodeRecord",
                             profiles)
        h_v = bag.add_topic("/safety_gate/verdicts", "creps_ros_interfaces/msg/GateVerdict",
                            profiles)
        h_c = bag.add_topic("/certified_policy", "creps_ros_interfaces/msg/Certificate",
                            profiles)
    else:
        h_ep = bag.add_topic("/learner/episodes", "std_msgs/msg/String", profiles)
        h_v = bag.add_topic("/safety_gate/verdicts", "diagnostic_msgs/msg/DiagnosticStatus",
                            profiles)
    h_x = bag.add_topic("/chatter", "std_msgs/msg/String", [make_profile()])
    verdict = typed_verdict if typed else verdict_msg
    t = T0
    for k in range(8):
        if k % 3 == 0:                    # an unsafe try, resampled
            drawn = live.propose()
            cid_bad, om_bad = drawn.id, np.array(drawn.omega)
            bag.write(h_v, serialize_message(verdict(cid_bad, om_bad, "unsafe")), t)
            t += 1000
        drawn = live.propose()
        cid, omega = drawn.id, np.array(drawn.omega)
        bag.write(h_v, serialize_message(verdict(cid, omega)), t)
        if typed:
            bag.write(h_c, serialize_message(certificate(cid, omega, t)), t + 100)
        r, c = problem.evaluate(omega[None], None, rng)
        extra = {"distance": 1.0 + k, "events": [], "n_events": 0,
                 "safe_pose_fraction": 0.01 * k}
        rec = live.record_episode(cid, omega, float(r[0]), [1.0, float(c[0, 1])],
                                  extra=extra)
        msg = typed_episode(rec) if typed else String(data=json.dumps(rec.__dict__))
        bag.write(h_ep, serialize_message(msg), t + 500)
        bag.write(h_x, serialize_message(String(data="noise")), t + 600)
        t += 10_000_000
    bag.close()
    return live, tmp_path / "bag", typed


def test_extracted_episodes_update_a_learner_like_live(live_run, tmp_path):
    live, bag_dir, typed = live_run
    res = extract_episodes(bag_dir)
    assert len(res.episodes) == 8 and res.verdicts == 11 and res.attached == 8
    assert (res.certificates, res.certificates_attached) == ((8, 8) if typed else (0, 0))
    assert not res.skipped
    for ep, rec in zip(res.episodes, live.episodes, strict=True):
        expected = asdict(rec)
        got = dict(ep)
        verdict = got.pop("verdict")
        expected.pop("verdict")
        assert got == expected
        assert verdict["candidate_id"] == rec.candidate_id and verdict["status"] == "safe"
        assert verdict["omega"] == pytest.approx(rec.omega)
        if typed:
            assert verdict["safe"] and verdict["margins"] == {"pitch": 0.2}
            cert = verdict["certificate"]
            assert cert["candidate_id"] == rec.candidate_id and cert["omega"] == rec.omega
        else:
            assert verdict["level"] == 0

    state = tmp_path / "replayed_state"
    out = run_cli("creps_ros.cli.bag_tool", "episodes", bag_dir, "--out",
                  state / "episodes.jsonl", "--source", "real")
    assert out.returncode == 0, out.stderr
    assert "8 episodes, 11 gate verdicts, 8 verdicts attached" in out.stdout
    offline = new_learner(state)
    assert len(offline.pending_real_episodes()) == 8
    summary_off = offline.update()
    summary_live = live.update()
    assert summary_off["episode_ids"] == summary_live["episode_ids"] == list(range(8))
    for key in ("mean_reward", "expected_reward", "kl", "feasible", "status"):
        assert summary_off[key] == pytest.approx(summary_live[key]), key
    np.testing.assert_allclose(summary_off["new_mean"], summary_live["new_mean"])
    assert offline.next_episode_id == 8              # new episodes continue the numbering

    again = run_cli("creps_ros.cli.bag_tool", "episodes", bag_dir, "--out",
                    state / "episodes.jsonl")
    assert again.returncode == 1 and "already exists" in again.stderr


def test_filters_and_missing_topic(live_run, tmp_path):
    _, bag_dir, _ = live_run
    assert [e["episode_id"] for e in extract_episodes(bag_dir, iteration=0).episodes] == \
        list(range(8))
    assert extract_episodes(bag_dir, source="sim").episodes == []
    res = run_cli("creps_ros.cli.bag_tool", "episodes", bag_dir, "--out", tmp_path / "x.jsonl",
                  "--topic", "/nope")
    assert res.returncode == 1 and "no topic /nope" in res.stderr
    assert "Traceback" not in res.stderr


DATA = Path(__file__).parent / "data"


def test_a_bag_of_the_first_typed_messages_still_reads(tmp_path):
    """Bags recorded before the interfaces were stamped: EpisodeRecord with float64 times,
    an unnamed float64[] of constraints and a tip-over's tilt in degrees, GateVerdict with
    float64[] constraints. The bag carries those definitions; the episodes come out in
    today's units (the tilt in radians)."""
    from mcap_ros2._dynamic import serialize_dynamic

    episode_type = "creps_ros_interfaces/msg/EpisodeRecord"
    verdict_type = "creps_ros_interfaces/msg/GateVerdict"
    episode_def = (DATA / "EpisodeRecord_float_times.msg").read_text()
    verdict_def = (DATA / "GateVerdict_float_constraints.msg").read_text()
    assert "float64 wall_time" in episode_def and "tilt [deg]" in episode_def
    encode_episode = serialize_dynamic(episode_type, episode_def)[episode_type]
    encode_verdict = serialize_dynamic(verdict_type, verdict_def)[verdict_type]
    bag = BagWriter(tmp_path / "bag")
    profiles = [make_profile(depth=50)]
    h_ep = bag.add_topic("/learner/episodes", episode_type, profiles, definition=episode_def)
    h_v = bag.add_topic("/safety_gate/verdicts", verdict_type, profiles,
                        definition=verdict_def)
    omega = [0.5, 2.0, 0.3, 0.0, 0.0, -0.2]
    bag.write(h_v, encode_verdict({
        "candidate_id": "it0-c1-ab", "status": "safe", "safe": True, "reason": "safe",
        "omega": omega, "reward": 0.9, "constraints": [1.0, 0.95], "failing_variant": "",
        "event": "", "margins": [], "seconds": 1.5, "mac": "0" * 64}), T0)
    bag.write(h_ep, encode_episode({
        "episode_id": 3, "candidate_id": "it0-c1-ab", "omega": omega, "reward": 0.4,
        "constraints": [0.0, 0.9], "source": "real", "iteration": 0,
        "wall_time": 1_700_000_000.123456, "aborted": False, "abort_reason": "",
        "distance": 3.5, "n_events": 1,
        "events": [{"time": 12.5, "episode_time": 3.25, "cause": "tip_over", "value": 95.0}],
        "safe_pose_fraction": 0.0}), T0 + 1000)
    bag.close()

    res = extract_episodes(tmp_path / "bag")
    assert not res.skipped and res.attached == 1
    (ep,) = res.episodes
    assert ep["constraints"] == [0.0, 0.9] and ep["wall_time"] == 1_700_000_000.123456
    assert ep["verdict"]["constraints"] == [1.0, 0.95]
    (event,) = ep["extra"]["events"]
    assert event == {"time": 12.5, "episode_time": 3.25, "cause": "tip_over",
                     "value": pytest.approx(math.radians(95.0))}
