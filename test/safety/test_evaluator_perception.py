"""The gate's perception check (``cautious.gate_perception``): a policy the exact-height
variants call safe is refused when the robot's own perception path (octomap from the
simulated laser) makes it unsafe in a variant."""

from __future__ import annotations

import pytest

from creps_ros.safety.evaluator import CautiousEvaluator

#: Random policy #50 of the cautiousness measurement (docs/simulator.md, "How cautious"):
#: safe in the 8 exact-height variants (tilt at 0.94 of the limit), tipped over at the
#: pallet face in 3 of 4 model-error draws through the octomap height. The measurement's
#: only such policy, and a narrow one: over 6 draws of python -m creps_ros.bench.rounding
#: --cautious (another CPU's rounding) its exact-height peaks stay at 0.93-0.94 (tilt) and
#: 0.89-0.98 (hard hit) of the cautious limits; should they cross on some machine, the
#: first assertion below (the exact verdict is a false safe) is the one that fails.
PERCEPTION_FALSE_SAFE = [3.194028606941302, 1.5808347880778109, -0.44624476491446374,
                         -0.7239190905379556, -0.3868886804908101, -1.0309901032539002]


@pytest.fixture(scope="module")
def perception_config(tmp_path_factory):
    path = tmp_path_factory.mktemp("sim") / "sim.yaml"
    path.write_text("cautious:\n  gate_perception: true\n")
    return str(path)


@pytest.mark.slow  # 16 simulated episodes, 8 of them with the simulated laser
def test_the_perception_check_refuses_what_only_the_octomap_height_makes_unsafe(
        perception_config):
    with CautiousEvaluator(executor="process", workers=2) as plain:
        exact = plain.evaluate(PERCEPTION_FALSE_SAFE)
    assert exact.safe, (exact.failing_variant, exact.event)  # the exact verdict: a false safe
    with CautiousEvaluator(perception_config, executor="process", workers=2) as checked:
        both = checked.evaluate(PERCEPTION_FALSE_SAFE)
        assert checked.model_id != plain.model_id  # certificates name the stricter model
    assert not both.safe
    assert both.failing_variant.endswith(" (octomap)") and "tip_over" in both.event
    assert both.margins["tilt"] >= exact.margins["tilt"]
