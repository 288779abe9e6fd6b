"""The fault campaign's Fuzzer draws everything from its Generator: one seed, one campaign
(a failure it finds is found again with the same seed)."""

from __future__ import annotations

import numpy as np

from creps_ros.nodes.safety_messages import candidate_to_msg
from creps_ros.safety.signing import sign_candidate
from test.fuzz.seeded import Fuzzer

KEY = bytes(range(32))


def draws(seed: int) -> list[str]:
    fz = Fuzzer(np.random.default_rng(seed))
    base = candidate_to_msg(sign_candidate(KEY, "fuzz-base", [0.0, 2.0, 0.3, 0.0, 0.0, 0.0]))
    out = []
    for _ in range(30):
        out += [repr(fz.candidate(base)), fz.mac("ab" * 32), repr(fz.imu()),
                repr(fz.verdict(KEY, "c1", [0.0] * 6, 100.0))]
    return out


def test_the_same_seed_draws_the_same_messages_and_another_seed_others():
    assert draws(5) == draws(5)
    assert draws(5) != draws(6)
