"""``CautiousEvaluator.evaluate_batch`` with a terrain per sample (the experiment's
contexts): each sample is judged on its own obstacle, as on a model of that obstacle."""

from __future__ import annotations

import numpy as np
import pytest

from creps_ros.safety.evaluator import CautiousEvaluator
from creps_ros.sim.cautious import evaluate_cautious_staged
from creps_ros.sim.references import FLAT


def _step(height: float) -> dict:
    return {"kind": "step", "step_height": height, "yaw": 0.0}


@pytest.mark.slow  # 3 x 8 variant rollouts
def test_each_sample_is_judged_on_its_own_step():
    with CautiousEvaluator(executor="process", workers=2) as mixed:
        rewards, cons = mixed.evaluate_batch([FLAT, FLAT], terrains=[_step(0.06),
                                                                     _step(0.18)])
        low, high = mixed.last_verdicts
    # flat flippers drive over 60 mm in every variant; at 180 mm the worst one stalls
    assert low.safe and rewards[0] > 0.9
    assert all(r.terminated == "clear" for r in low.results)
    assert rewards[1] < 0.2
    assert min(high.results, key=lambda r: r.reward).terminated == "stall"
    # the same verdict as an evaluator whose model is that step
    with CautiousEvaluator(obstacle="step_60", executor="serial") as alone:
        alone.evaluate_batch([FLAT])
        assert alone.last_verdicts[0].same_outcome(low)
    np.testing.assert_array_equal(cons[0], [1.0, low.constraints[1]])


def test_terrains_must_match_the_samples_and_share_the_design():
    with CautiousEvaluator(executor="serial") as ev:
        with pytest.raises(ValueError, match="one terrain per policy"):
            ev.evaluate_batch([FLAT, FLAT], terrains=[_step(0.1)])
        other = ev.config.replace(cautious={"design": "full"})
        with pytest.raises(ValueError, match="share the variant design"):
            evaluate_cautious_staged([FLAT, FLAT], None, [0, 1], ev.config,
                                     configs=[ev.config, other])
