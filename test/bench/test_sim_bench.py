"""The simulator benchmark's own measurements run in child processes from a string of
code; these run its cheapest parts end to end, so a broken child fails here, not in the
middle of an hour of benchmarking.  No figure is compared with a threshold."""

from __future__ import annotations

import pytest

from creps_ros.bench.sim import ROOT, measure


def test_the_step_profile_reports_every_moment_of_the_episode():
    r = measure({"kind": "step", "steps": 5}, ROOT)
    for moment in ("flat ground", "at the face", "on the deck"):
        row = r[moment]
        assert row["contacts"] > 0, moment  # the robot stands on something
        assert set(row) == {"contacts", "step", "step_1_iteration", "collision", "recentre"}
        assert all(v > 0.0 for v in row.values())
    assert 0.0 < r["rollout_share"] < 1.0


@pytest.mark.slow  # eight simulated episodes
def test_the_solver_comparison_rolls_out_every_variant_of_each_policy():
    r = measure({"kind": "solver", "policies": 1, "iterations": 20, "seed": 1}, ROOT)
    rows = r["rows"]
    assert len(rows) == 8  # one policy x the gate's ff8 variants
    for safe, _event, _ending, reward, sim_time, wall in rows:
        assert isinstance(safe, bool)
        assert 0.0 <= reward <= 1.5 and 0.0 < sim_time <= 30.0 and wall > 0.0
