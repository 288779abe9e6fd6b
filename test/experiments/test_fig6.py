"""Fig. 6 is the paper's comparison of two policies, the learned CREPS mean and the climbing
reference, 10 seeded rollouts each, and the report's caption quotes its data (3 s episodes
and a hard-hit limit of 3 m/s^2 here, so that a few control steps cross it)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.experiments.design import load_experiment
from creps_ros.experiments.fig6 import (
    DATA,
    FIGURE,
    caption,
    fig6_data,
    learned_run,
    make_fig6,
)
from creps_ros.experiments.report import SAFE_ENOUGH, write_report
from creps_ros.sim.config import load_config
from creps_ros.sim.motion import sample_motion
from creps_ros.sim.references import CLIMB
from test.experiments.test_report import final, history

#: a learned mean that climbs (the shipped starting policy's, config/policies/)
OMEGA = [-0.261, -0.826, 0.483, 1.643, 1.265, 0.531]


@pytest.fixture(scope="module")
def short():
    return load_config().replace(episode={"duration": 3.0}, safety={"hit_limit": 3.0})


def test_fig6_holds_two_policies_of_ten_rollouts_reproducible_from_the_seed(short):
    doc = fig6_data("creps_gauss/flat seed 0", OMEGA, seed=7, config=short)
    learned, ref = doc["policies"]
    assert [p["name"] for p in doc["policies"]] == [
        "learned CREPS mean (creps_gauss/flat seed 0)", "climbing reference"]
    assert learned["omega"] == pytest.approx(OMEGA) and ref["omega"] == list(CLIMB)
    assert doc["rollouts"] == learned["rollouts"] == ref["rollouts"] == 10
    assert doc["episode_seeds"] == [7, 16]
    # the same bins for both, every control step in one of them, and the limit inside
    for key, edges in (("accel_fraction", "accel_edges"), ("pitch_fraction", "pitch_edges")):
        for p in (learned, ref):
            assert len(p[key]) == len(doc[edges]) - 1
            assert sum(p[key]) == pytest.approx(1.0)
    assert doc["accel_edges"][-1] >= doc["hit_limit"]
    # same seed, same histograms and figures; other seeds, other rollouts
    assert fig6_data("creps_gauss/flat seed 0", OMEGA, seed=7, config=short) == doc
    other = fig6_data("creps_gauss/flat seed 0", OMEGA, seed=17, config=short)
    assert other["policies"][0] != learned

    # every figure of the caption from those very rollouts
    text = caption(doc)
    for p, omega in ((learned, OMEGA), (ref, CLIMB)):
        raw = sample_motion(p["name"], [omega], 10, short, seed=7)
        accel = raw.base_accel
        above = int(np.sum(accel > short.safety.hit_limit))
        assert p["steps"] == accel.size and p["above_hit_limit"] == above
        assert p["accel_max"] == accel.max()
        assert p["accel_p99"] == np.quantile(accel, 0.99)
        assert p["pitch_max"] == np.abs(raw.pitch_deg).max()
        assert p["safe"] == raw.safe and p["crossed"] == raw.crossed
        assert f"{above} of {accel.size} ({100 * above / accel.size:.2f}%)" in text
    assert 0 < learned["above_hit_limit"] + ref["above_hit_limit"]
    assert (f"max {learned['accel_max']:.1f} and {ref['accel_max']:.1f} m/s^2" in text)
    assert (f"p99 {learned['pitch_p99']:.1f} and {ref['pitch_p99']:.1f} deg" in text)
    assert "hard-hit limit of 3 m/s^2" in text and "cautious verdict's 2.55 m/s^2" in text


def test_the_report_draws_fig6_of_the_chosen_run_and_captions_it_from_fig6_json(
        tmp_path, short):
    exp = load_experiment("quick")
    runs = {k: history([0.3, 0.9], [1.0, 1.0]) for k in (
        ("creps_gauss", "flat", 0), ("creps_gauss", "pitch_down", 0),
        ("creps_gauss", "flat", 1), ("reps", "flat", 0))}
    finals = {("creps_gauss", "flat", 0): final(0.90, 0.85),
              ("creps_gauss", "pitch_down", 0): final(0.95, 0.50),   # best, not safe
              ("creps_gauss", "flat", 1): final(0.80, 1.00),
              ("reps", "flat", 0): final(0.99, 1.00)}                # not CREPS
    assert learned_run(finals, SAFE_ENOUGH) == ("creps_gauss", "flat", 0)
    assert learned_run({k: v for k, v in finals.items() if k[0] == "reps"},
                       SAFE_ENOUGH) is None
    finals[("creps_gauss", "flat", 0)]["policy"] = "policies/creps_gauss_flat_seed0.json"
    (tmp_path / "policies").mkdir()
    LinearGaussianPolicy(np.array(OMEGA), np.eye(6)).save(
        tmp_path / "policies" / "creps_gauss_flat_seed0.json")

    doc = make_fig6(tmp_path, finals, SAFE_ENOUGH, config=short)
    assert json.loads((tmp_path / DATA).read_text()) == doc
    assert (tmp_path / FIGURE).stat().st_size > 0
    assert doc["policies"][0]["omega"] == pytest.approx(OMEGA)
    write_report(tmp_path, exp, runs, finals, wall=None)
    report = (tmp_path / "report.md").read_text()
    section = report.split("## Motion (Fig. 6)")[1]
    assert section.lstrip().startswith(caption(doc))
    assert "learned CREPS policy's mean (creps_gauss/flat seed 0: of the creps_gauss runs " \
        "safe in at least 0.8 of their fresh samples, the highest fresh reward)" in section
    assert "fig6_histograms" not in report and f"`{FIGURE}`" in report
