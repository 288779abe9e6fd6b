"""The rounding stand-in (creps_ros.bench.rounding): its draws change gravity alone, the
first draw is the unperturbed episode.  No figure is compared with a threshold."""

from __future__ import annotations

import pytest

from creps_ros.bench import rounding
from creps_ros.sim.config import load_config
from creps_ros.sim.episode import rollout
from creps_ros.sim.references import FLAT


def test_a_draw_scales_gravity_and_changes_nothing_else():
    cfg = load_config()
    other = rounding.perturbed(cfg, 1e-13)
    assert other.physics.gravity == pytest.approx(cfg.physics.gravity, rel=2e-13)
    assert other.physics.gravity != cfg.physics.gravity
    assert other.replace(physics={"gravity": cfg.physics.gravity}) == cfg


def test_the_first_draw_is_the_plain_episode(capsys):
    out = rounding.main(["--policies", "flat", "--seeds", "0", "--draws", "2",
                         "--workers", "1"])
    rows = out[("flat", 0)]
    assert len(rows) == 2
    plain = rollout(FLAT, seed=0, config=load_config())
    assert rows[0]["reward"] == plain.reward and rows[0]["hit"] == plain.peaks["hit"]
    assert "flat seed 0, 2 draws: outcomes" in capsys.readouterr().out
    assert (rounding.policy("learned").shape, rounding.policy("1/2/3/4/5/6")[5]) == ((6,), 6.0)
