"""The demo's audit: executed episodes against the certificates the gate signed."""

from __future__ import annotations

import json

from creps_ros.bringup.demo import _converged
from creps_ros.cli.bag_tool import audit_certificates
from creps_ros.safety.certificate import issue

KEY = b"k" * 32
OMEGA = [0.1, 2.0, 0.3, 0.0, -0.5, 0.2]


def _episode(eid: int, cid: str, omega: list[float], cert: str | None) -> dict:
    verdict = None if cert is None else {"certificate": cert, "candidate_id": cid}
    return {"episode_id": eid, "candidate_id": cid, "omega": omega, "verdict": verdict}


def test_only_genuine_certificates_for_the_exact_candidate_count() -> None:
    good = issue(KEY, OMEGA, candidate_id="it0-c0-a", now=100.0, validity_s=60.0,
                 model_id="m")
    forged = issue(b"x" * 32, OMEGA, candidate_id="it0-c1-b", now=100.0, validity_s=60.0,
                   model_id="m")
    other = issue(KEY, OMEGA, candidate_id="it0-c9-z", now=100.0, validity_s=60.0,
                  model_id="m")
    tampered = json.loads(good)
    tampered["payload"]["omega"][0] = (0.2).hex()
    episodes = [
        _episode(0, "it0-c0-a", OMEGA, good),
        _episode(1, "it0-c1-b", OMEGA, forged),
        _episode(2, "it0-c2-c", OMEGA, other),                      # another candidate's
        _episode(3, "it0-c0-a", [0.2, *OMEGA[1:]], good),           # another omega
        _episode(4, "it0-c3-d", OMEGA, None),
        _episode(5, "it0-c0-a", OMEGA, json.dumps(tampered)),
        _episode(6, "it0-c0-a", OMEGA, json.loads(good)),           # reused (as a dict)
        _episode(7, "it0-c4-e", OMEGA, json.loads(issue(
            KEY, OMEGA, candidate_id="it0-c4-e", now=101.0, validity_s=60.0, model_id="m"))),
    ]
    certified, problems = audit_certificates(episodes, KEY)
    assert certified == 2          # episodes 0 and 7
    assert len(problems) == 6
    assert any("replayed" in p for p in problems)
    assert any("no certificate" in p for p in problems)
    assert sum("does not verify" in p for p in problems) == 4   # forged, tampered, 2 reused


def test_an_update_converged_when_every_step_is_under_half_a_std() -> None:
    upd = {"old_mean": [0.0, 1.0], "new_mean": [0.1, 1.2], "old_std": [1.0, 0.5]}
    assert _converged(upd) is True
    assert _converged({**upd, "new_mean": [0.1, 1.3]}) is False
    assert _converged(None) is None and _converged({**upd, "old_std": None}) is None


def test_certificates_as_message_fields_are_audited_and_tried_in_turn() -> None:
    """The typed bags carry a certificate's fields (creps_ros_interfaces/Certificate);
    anyone may publish one for a candidate, so every one logged for it is tried."""
    import dataclasses

    from creps_ros.safety.certificate import issue_certificate

    def fields(cid: str, key: bytes = KEY, **change) -> dict:
        c = issue_certificate(key, OMEGA, candidate_id=cid, now=100.0, validity_s=60.0,
                              model_id="m")
        return dataclasses.replace(c, **change).as_dict()

    def episode(eid, cid, *certs) -> dict:
        return {"episode_id": eid, "candidate_id": cid, "omega": OMEGA,
                "verdict": {"status": "safe", "certificate": certs[0],
                            "other_certificates": list(certs[1:])}}

    good = fields("it0-c0-a")
    episodes = [
        episode(0, "it0-c0-a", fields("it0-c0-a", key=b"x" * 32), good),  # forged first
        episode(1, "it0-c1-b", fields("it0-c1-b", issued_at=float("nan"))),
        episode(2, "it0-c2-c", {**fields("it0-c2-c"), "issued_at": "soon"}),
        episode(3, "it0-c3-d", fields("it0-c3-d", nonce="n" * 10_000)),
        episode(4, "it0-c0-a", good),                                        # reused
    ]
    certified, problems = audit_certificates(episodes, KEY)
    assert certified == 1 and len(problems) == 4
    assert "malformed" in problems[0] and "issued_at" in problems[1]
    assert "malformed" in problems[2] and "replayed" in problems[3]
