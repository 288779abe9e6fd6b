"""How a learning sample earns its reward (``cautious.learning_reward``): in the paper's
setting an unsafe sample runs every variant to its end, and its reward is that of those
runs; the gate's verdict of the same sample is the same in both settings.

The sample is one the committed REPS run reps/pitch_down/seed1 drew at iteration 3 (batch
seed 1000049): a hard hit in variant F-M-X-Z+D+N+ at 0.330 of reward when stopped there."""

from __future__ import annotations

import numpy as np
import pytest

from creps_ros.safety.evaluator import CautiousEvaluator
from creps_ros.sim.cautious import evaluate_cautious_batch, evaluate_cautious_staged
from creps_ros.sim.episode import Termination

OMEGA = np.array([-1.4867517876757306, -0.22723942390396312, 0.8322426092870658,
                  0.8308043184541376, -0.9748449760946791, -0.31337338745413046])
SEED = 1000049


@pytest.fixture(scope="module")
def evaluator():
    with CautiousEvaluator(executor="process", workers=2) as ev:
        yield ev


def test_an_unsafe_samples_paper_reward_is_that_of_its_runs_to_the_end(evaluator):
    cfg = evaluator.config
    stopped = evaluate_cautious_staged([OMEGA], evaluator.executor, [SEED], cfg,
                                       learning_reward="stop_at_unsafe")[0]
    paper = evaluate_cautious_staged([OMEGA], evaluator.executor, [SEED], cfg,
                                     learning_reward="paper")[0]
    # every variant to its end, with the paper setting's topple stop and nothing else
    to_end = evaluate_cautious_batch(
        [OMEGA], evaluator.executor, [SEED],
        cfg.replace(episode={"topple_tilt_deg": cfg.cautious.topple_tilt_deg}),
        stop_on_unsafe=False)[0]
    assert not stopped.safe and stopped.first_unsafe.cause == "hard_hit"
    assert len(stopped.results) < len(paper.results) == len(to_end.results)
    assert not paper.safe and paper.first_unsafe.cause == "hard_hit"
    assert paper.reward == to_end.reward
    assert [r.reward for r in paper.results] == [r.reward for r in to_end.results]
    assert all(r.terminated != Termination.UNSAFE for r in paper.results)
    # the stop truncated the hit variant: the paper's setting pays the crossing after it
    assert paper.reward > stopped.reward + 0.3


def test_the_gates_verdict_does_not_depend_on_the_learning_reward(evaluator):
    base = evaluator.config
    try:
        verdicts = []
        for mode in ("stop_at_unsafe", "paper"):
            evaluator.config = base.replace(cautious={"learning_reward": mode})
            verdicts.append(evaluator.evaluate(OMEGA))
    finally:
        evaluator.config = base
    stop, paper = verdicts
    assert not stop.safe and stop.event.startswith("hard_hit")
    assert (paper.safe, paper.reward, paper.constraints, paper.failing_variant,
            paper.event) == (stop.safe, stop.reward, stop.constraints,
                             stop.failing_variant, stop.event)


def test_a_learning_batch_in_the_paper_setting_runs_unsafe_samples_on(evaluator):
    """evaluate_batch (what the learner and the experiment call) follows the setting."""
    evaluator.restore({"batch_seed": SEED, "failures": [0] * evaluator.n_variants})
    r_stop, c_stop = evaluator.evaluate_batch([OMEGA], learning_reward="stop_at_unsafe")
    evaluator.restore({"batch_seed": SEED, "failures": [0] * evaluator.n_variants})
    r_paper, c_paper = evaluator.evaluate_batch([OMEGA], learning_reward="paper")
    assert c_stop[0, 0] == c_paper[0, 0] == 0.0
    assert r_paper[0] > r_stop[0] + 0.3
    assert len(evaluator.last_verdicts[0].results) == evaluator.n_variants


def test_an_unknown_learning_reward_is_refused(evaluator):
    with pytest.raises(ValueError, match="learning_reward"):
        evaluate_cautious_staged([OMEGA], evaluator.executor, [SEED], evaluator.config,
                                 learning_reward="truncated")
