"""The safety gate with the real cautious simulator (no stand-in): a policy unsafe in one
variant only is refused naming that variant, a safe one is certified.

A policy that fails in every variant would pass a gate that ran only some of them (or
only the nominal model); one that fails in exactly one variant does not."""

from __future__ import annotations

import threading
import time

import pytest

from creps_ros.safety.certificate import CertificateVerifier
from creps_ros.safety.evaluator import CautiousEvaluator
from creps_ros.safety.gate import GateVerdict, SafetyGate
from creps_ros.safety.signing import sign_candidate
from creps_ros.sim.references import CLIMB

pytestmark = pytest.mark.slow

KEY = bytes(range(32))

#: Unsafe in exactly one of the eight ff8 variants, F+M+X-Z+D-N- (high grip, heavy, COM
#: forward and high: a hard hit of ~1.09 x the cautious limit), safe in the other seven,
#: with the gate's settings (config/sim.yaml, pallet, seed 0). Found offline with the real
#: simulator by evaluate_cautious over omega = CLIMB + t (AGGRESSIVE - CLIMB), the
#: references of creps_ros.sim.references: t <= 0.13 is safe in every variant, t = 0.14-0.19
#: unsafe in F+M+X-Z+D-N- only (this is t = 0.17), t >= 0.2 in several. A hard-hit peak is
#: a figure a last-bit change of the arithmetic moves by several per cent (docs/simulator.md,
#: "Reference policies"); this one held in 8 draws of python -m creps_ros.bench.rounding
#: --cautious: peak hit 1.07-1.11 of the cautious limit in that variant, at most 0.94 in the
#: others.
ONE_VARIANT_UNSAFE = [-0.51, 2.49, 0.517, -0.51, 0.0, 0.0]
ONE_VARIANT = "F+M+X-Z+D-N-"
#: The CLIMB reference policy: crosses the pallet, safe in every variant.
SAFE = CLIMB.tolist()


def test_real_gate_refuses_a_policy_unsafe_in_one_variant_and_certifies_a_safe_one():
    verdicts: dict[str, GateVerdict] = {}
    both = threading.Event()

    def on_verdict(v: GateVerdict) -> None:
        verdicts[v.candidate_id] = v
        if len(verdicts) == 2:
            both.set()

    with CautiousEvaluator(executor="process", workers=2, seed=0) as evaluator:
        assert evaluator.n_variants == 8
        gate = SafetyGate(evaluator.evaluate, KEY, model_id=evaluator.model_id,
                          clock=time.time, on_verdict=on_verdict)
        try:
            for cid, omega in (("one_variant", ONE_VARIANT_UNSAFE), ("safe", SAFE)):
                gate.submit(sign_candidate(KEY, cid, omega))
            assert both.wait(600), verdicts  # no timing asserted: only that both came back
        finally:
            gate.close()

    bad = verdicts["one_variant"]
    assert bad.status == "unsafe", bad.reason
    assert bad.certificate is None
    assert bad.evaluation.failing_variant == ONE_VARIANT
    assert ONE_VARIANT in bad.reason and "hard_hit" in bad.evaluation.event

    good = verdicts["safe"]
    assert good.status == "safe", good.reason
    assert good.evaluation.failing_variant is None
    cert = CertificateVerifier(KEY).verify(good.certificate, now=time.time())
    assert list(cert.omega) == SAFE and cert.candidate_id == "safe"
    assert cert.model_id == evaluator.model_id
