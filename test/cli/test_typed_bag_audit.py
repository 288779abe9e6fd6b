"""A bag of the typed messages (PolicyCandidate, GateVerdict, Certificate, EpisodeRecord),
written by the package's writer with the nodes' own conversions: an independent reader
(mcap + mcap_ros2, from the definitions stored in the file, without creps_ros or
creps_ros_interfaces) decodes every type exactly; ``bag_tool episodes --key`` attaches
verdicts and certificates and audits them; a corrupt message is skipped and reported."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

from rclpy.serialization import serialize_message

from creps_ros.bag.qos import make_profile
from creps_ros.bag.writer import BagWriter
from creps_ros.learning.bag_episodes import extract_episodes
from creps_ros.learning.learner_state import EpisodeRecord
from creps_ros.nodes.safety_messages import (
    candidate_to_msg,
    certificate_to_msg,
    episode_to_msg,
    verdict_to_msg,
)
from creps_ros.safety.certificate import issue_certificate
from creps_ros.safety.gate import Evaluation, GateVerdict, signed_verdict
from creps_ros.safety.signing import sign_candidate
from test.bag.helpers import T0, run_cli

KEY = bytes(range(32))
OMEGA = [0.1, 2.0000000000000004, -0.3, 5e-324, -0.0, 0.30000000000000004]
TYPES = {"/safety_gate/candidates": "PolicyCandidate", "/safety_gate/verdicts": "GateVerdict",
         "/certified_policy": "Certificate", "/learner/episodes": "EpisodeRecord"}

#: the independent reader: no creps_ros, no creps_ros_interfaces (an import of either
#: fails), only the mcap file and the definitions in it
READER = r"""
import glob, json, math, sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("creps_ros", "creps_ros_interfaces"):
            raise ImportError(f"{name} must not be needed to read the bag")
sys.meta_path.insert(0, Block())
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

def plain(v):
    if hasattr(v, "__slots__"):
        return {k: plain(getattr(v, k)) for k in v.__slots__}
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if isinstance(v, float):
        return {"hex": v.hex()}
    return v

out, bad, factory, decoders = [], [], DecoderFactory(), {}
for path in sorted(glob.glob(sys.argv[1] + "/*.mcap")):
    with open(path, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            if schema.id not in decoders:   # from the definition stored in the file
                decoders[schema.id] = factory.decoder_for(channel.message_encoding, schema)
            try:
                decoded = decoders[schema.id](message.data)
            except Exception as exc:
                bad.append(f"{channel.topic}: {type(exc).__name__}")
                continue
            out.append({"topic": channel.topic, "schema": schema.name,
                        "fields": plain(decoded)})
print(json.dumps({"messages": out, "undecodable": bad}))
"""


def _hex(values):
    return [{"hex": float(v).hex()} for v in values]


def write_bag(tmp_path):
    """Two certified candidates run as episodes (one also gets a forged certificate on
    the topic first), an unsafe one, and a corrupt episode message."""
    bag = BagWriter(tmp_path / "bag")
    h = {topic: bag.add_topic(topic, f"creps_ros_interfaces/msg/{name}",
                              [make_profile(depth=50)]) for topic, name in TYPES.items()}
    t, sent = T0, {topic: [] for topic in TYPES}

    def write(topic, msg):
        nonlocal t
        bag.write(h[topic], serialize_message(msg), t)
        sent[topic].append(msg)
        t += 1_000_000

    for k, (cid, safe) in enumerate([("it0-c0-aa", True), ("it0-c1-bb", False),
                                      ("it0-c2-cc", True)]):
        omega = [*OMEGA[:5], 0.1 * k]
        write("/safety_gate/candidates", candidate_to_msg(sign_candidate(KEY, cid, omega)))
        if safe:
            cert = issue_certificate(KEY, omega, candidate_id=cid, now=100.0 + k,
                                     validity_s=60.0, model_id="cautious:x")
            ev = Evaluation(True, 0.9, (1.0, 1.0), margins={"tilt": 0.25})
            if k == 2:   # anyone's forged certificate for the same candidate, first
                write("/certified_policy", certificate_to_msg(dataclasses.replace(
                    cert, omega=(9.0,) * 6)))
            write("/safety_gate/verdicts", verdict_to_msg(signed_verdict(GateVerdict(
                cid, "safe", "safe in every variant", tuple(omega), ev, 1.25, cert), KEY)))
            write("/certified_policy", certificate_to_msg(cert))
            rec = EpisodeRecord(k, cid, omega, 0.5 + k, [1.0, 1.0], "real", 0, 1.7e9 + k,
                                extra={"distance": 1.5, "n_events": 1,
                                       "safe_pose_fraction": 0.0,
                                       "events": [{"cause": "hard_hit", "time": 3.0,
                                                   "episode_time": 1.0, "value": 2.0}]})
            write("/learner/episodes", episode_to_msg(rec))
        else:
            ev = Evaluation(False, 0.1, (0.0, 1.0), "friction_low", "tip_over")
            write("/safety_gate/verdicts", verdict_to_msg(signed_verdict(GateVerdict(
                cid, "unsafe", "unsafe: tip_over", tuple(omega), ev, 1.0), KEY)))
    bag.write(h["/learner/episodes"], b"\x00\x01\x00\x00\x05", t)   # a corrupt message
    bag.close()
    return tmp_path / "bag", sent


def test_an_independent_reader_decodes_the_typed_messages_exactly(tmp_path):
    bag_dir, sent = write_bag(tmp_path)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    res = subprocess.run([sys.executable, "-c", READER, str(bag_dir)], capture_output=True,
                         text=True, timeout=120, env=env)
    assert res.returncode == 0, res.stderr
    result = json.loads(res.stdout)
    assert result["undecodable"] == ["/learner/episodes: error"]   # the corrupt one
    decoded = result["messages"]
    by_topic: dict[str, list[dict]] = {}
    for d in decoded:
        assert d["schema"] == f"creps_ros_interfaces/msg/{TYPES[d['topic']]}"
        by_topic.setdefault(d["topic"], []).append(d["fields"])
    cands = by_topic["/safety_gate/candidates"]
    assert [c["candidate_id"] for c in cands] == [m.candidate_id for m in
                                                   sent["/safety_gate/candidates"]]
    assert cands[0]["omega"] == _hex(sent["/safety_gate/candidates"][0].omega)   # exact
    assert cands[0]["mac"] == sent["/safety_gate/candidates"][0].mac
    verdicts = by_topic["/safety_gate/verdicts"]
    assert [(v["status"], v["safe"]) for v in verdicts] == [("safe", True),
                                                            ("unsafe", False),
                                                            ("safe", True)]
    assert verdicts[0]["margins"] == [{"name": "tilt", "value": {"hex": (0.25).hex()}}]
    assert verdicts[1]["failing_variant"] == "friction_low" and len(verdicts[1]["mac"]) == 64
    certs = by_topic["/certified_policy"]
    genuine = sent["/certified_policy"][0]
    assert certs[0]["issued_at"] == {"hex": genuine.issued_at.hex()}
    assert certs[0]["omega"] == _hex(genuine.omega) and certs[0]["nonce"] == genuine.nonce
    episodes = by_topic["/learner/episodes"]
    assert [e["episode_id"] for e in episodes] == [0, 2]
    assert episodes[0]["events"][0]["cause"] == "hard_hit"
    assert episodes[0]["distance"] == {"hex": (1.5).hex()} and episodes[0]["n_events"] == 1


def test_bag_tool_attaches_and_audits_the_certificates(tmp_path):
    bag_dir, _ = write_bag(tmp_path)
    res = extract_episodes(bag_dir)
    assert [e["candidate_id"] for e in res.episodes] == ["it0-c0-aa", "it0-c2-cc"]
    assert len(res.skipped) == 1 and "/learner/episodes" in res.skipped[0]  # the corrupt
    assert res.verdicts == 3 and res.certificates == 3 and res.certificates_attached == 2
    ep = res.episodes[1]
    assert ep["verdict"]["certificate"]["omega"] == [9.0] * 6       # the forged one first
    assert ep["verdict"]["other_certificates"][0]["candidate_id"] == "it0-c2-cc"
    assert ep["extra"] == {"distance": 1.5, "n_events": 1, "safe_pose_fraction": 0.0,
                           "events": [{"cause": "hard_hit", "time": 3.0,
                                       "episode_time": 1.0, "value": 2.0}]}
    key_file = tmp_path / "gate.key"
    key_file.write_text(KEY.hex() + "\n")
    key_file.chmod(0o600)
    out = run_cli("creps_ros.cli.bag_tool", "episodes", bag_dir, "--out",
                  tmp_path / "episodes.jsonl", "--key", key_file)
    assert out.returncode == 0, out.stderr
    assert "certificates: 2 of 2 episodes carried a certificate that verifies" in out.stdout
    assert "skipped /learner/episodes" in out.stderr and "Traceback" not in out.stderr
    other = tmp_path / "other.key"
    other.write_text(bytes(range(1, 33)).hex() + "\n")
    other.chmod(0o600)
    wrong = run_cli("creps_ros.cli.bag_tool", "episodes", bag_dir, "--out",
                    tmp_path / "e2.jsonl", "--key", other)
    assert wrong.returncode == 1 and "0 of 2 episodes" in wrong.stdout
    assert "bad_mac" in wrong.stderr


def test_the_demos_audit_counts_the_certified_episodes_from_the_bag(tmp_path):
    from creps_ros.bringup.demo import _audit

    bag_dir, _ = write_bag(tmp_path)
    key_file = tmp_path / "gate.key"
    key_file.write_text(KEY.hex() + "\n")
    key_file.chmod(0o600)
    audit = _audit(bag_dir, key_file)
    assert audit == {"episodes": 2, "certified": 2, "problems": []}
