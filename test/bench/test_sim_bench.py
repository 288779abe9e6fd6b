"""The simulator benchmark's own measurements run in child processes from a string of
code; these run its cheapest parts end to end, so a broken child fails here, not in the
middle of an hour of benchmarking.  No figure is compared with a threshold."""

from __future__ import annotations

import pytest

from creps_ros.bench.sim import ROOT, fit_step_cost, measure, step_budget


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


def test_the_step_cost_fit_recovers_a_known_line():
    contacts = [0, 4, 8, 12, 16, 4, 8]
    step_us = [30.0 + 10.0 * n for n in contacts]
    floor, per_contact = fit_step_cost(contacts, step_us)
    assert floor == pytest.approx(30.0) and per_contact == pytest.approx(10.0)


def test_the_step_budget_keeps_the_time_outside_the_physics():
    # 1.0 s today, 70% of it in 2,500 steps; a target of 0.5 s leaves 0.2 s for them:
    # 80 us per step, which buys (80 - 30) / 10 = 5 contact points.
    budget, contacts = step_budget(0.5, 1.0, 0.7, 2500, 30.0, 10.0)
    assert budget == pytest.approx(80.0) and contacts == pytest.approx(5.0)
    # A target below the time outside the physics leaves a negative budget, not a clamp.
    assert step_budget(0.2, 1.0, 0.7, 2500, 30.0, 10.0)[0] < 0.0


def test_the_floor_profile_times_every_step_of_its_rollouts():
    r = measure({"kind": "floor", "policies": 1, "seed": 1}, ROOT)
    steps = sum(p["steps"] for p in r["policies"].values())
    assert set(r["policies"]) == {"climb", "draw 0"}
    assert len(r["contacts"]) == len(r["step_us"]) == steps > 0
    assert all(p["sim_time"] * r["rate_hz"] == pytest.approx(p["steps"])
               for p in r["policies"].values())
    assert all(0.0 < p["inside"] < p["wall"] for p in r["policies"].values())
