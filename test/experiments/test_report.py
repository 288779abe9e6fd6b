"""The experiment's report re-derives every figure from the histories it is given, and
decides each claim by its stated rule (histories made up here: the report is under test,
not the learning)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from creps_ros.experiments.design import load_experiment
from creps_ros.experiments.report import converged_at, write_report


def history(rewards: list[float], safeties: list[float], samples: int = 4) -> list[dict]:
    rows, trajectories = [], 0
    for i, (r, s) in enumerate(zip(rewards, safeties, strict=True)):
        n_safe = round(s * samples)
        detail = [{"omega": [0.0] * 6, "seed": 10 * i + k, "reward": r,
                   "constraints": [1.0 if k < n_safe else 0.0, 1.0], "safe": k < n_safe,
                   "failing_variant": None, "event": None, "ended": "clear",
                   "variant_rollouts": 8} for k in range(samples)]
        trajectories += 8 * samples
        rows.append({"iteration": i, "samples": samples, "trajectories": trajectories,
                     "nominal_trajectories": (i + 1) * samples * 8, "mean_reward": r,
                     "std_reward": 0.0, "mean_safety": n_safe / samples,
                     "mean_within_limits": 1.0, "crossed": 0, "policy_mean": [0.0] * 6,
                     "policy_std": [1.0] * 6, "wall_s": 10.0, "expected_reward": r,
                     "expected_safety": 1.0, "feasible": True, "kl": 0.5,
                     "policy_kl": 0.4 + 0.1 * i,
                     "samples_detail": detail})
    return rows


def final(reward: float, safety: float) -> dict:
    return {"policy": "policies/x.json", "fresh_samples": 4, "fresh_reward": reward,
            "fresh_safety": safety, "fresh_crossed": 4, "drawn_reward": reward,
            "drawn_safety": safety}


def test_convergence_is_a_plateau_above_an_absolute_reward_level():
    h = history([0.2, 0.9, 0.96, 0.93], [1.0, 0.5, 1.0, 1.0])
    # iteration 1 is beaten by more than 0.05 later; from 2 on nothing rises further
    assert converged_at(h) == {"iteration": 2, "trajectories": 96, "trajectories_run": 96}
    # still rising at its last iteration: not converged
    assert converged_at(history([0.2, 0.8, 0.9, 0.98], [1.0] * 4)) is None
    # a plateau that never crossed (stalls earn ~0.05): not converged
    assert converged_at(history([0.05, 0.06, 0.05, 0.06], [1.0] * 4)) is None
    # one batch at the level is no plateau yet
    assert converged_at(history([0.2, 0.9], [0.5, 0.5])) is None
    assert converged_at(history([0.9, 0.92], [0.5, 0.5]))["iteration"] == 0


@pytest.mark.parametrize("reps_better", [True, False])
def test_every_figure_comes_from_the_histories_and_claim_2_follows_its_rule(
        tmp_path, reps_better):
    exp = load_experiment("quick")
    runs, finals = {}, {}
    for arm in exp.arms:
        for init in exp.initial_policies:
            for s in range(exp.seeds):
                reps = arm.name == "reps"
                last = (0.99 if reps_better else 0.85) if reps else 0.9
                runs[(arm.name, init, s)] = history([0.3, last], [0.75 if reps else 1.0] * 2)
                finals[(arm.name, init, s)] = final(last, 0.5 if reps else 1.0)
    write_report(tmp_path, exp, runs, finals, wall=1.0)
    doc = json.loads((tmp_path / "summary.json").read_text())
    assert len(doc["arms"]) == len(runs)
    for e in doc["arms"]:
        lines = [json.loads(x) for x in (tmp_path / "history" / (
            f"{e['arm']}_{e['init']}_seed{e['seed']}.jsonl")).read_text().splitlines()]
        assert e["unsafe_rollouts"] == sum(not x["safe"] for x in lines)
        assert e["samples"] == len(lines)
        by_it = {}
        for x in lines:
            by_it.setdefault(x["iteration"], []).append(x["reward"])
        assert [r["mean_reward"] for r in e["iterations"]] == pytest.approx(
            [np.mean(v) for _, v in sorted(by_it.items())])
    agg = doc["aggregate"]["reps/flat"]
    assert agg["last_batch_reward"][0] == pytest.approx(0.99 if reps_better else 0.85)
    assert agg["unsafe_rollouts"][0] == 2     # 1 of 4 per iteration, 2 iterations
    assert agg["policy_kl"][0] == pytest.approx(0.45)   # the median of 0.4 and 0.5
    report = (tmp_path / "report.md").read_text()
    claim2 = next(p for p in report.split("\n\n") if p.startswith("**Claim 2**"))
    assert ("): holds." if reps_better else "): does not hold.") in claim2
    diff = "+0.090" if reps_better else "-0.050"
    assert f"Reward difference {diff} (95% interval +-0.000, 2 paired runs)" in claim2


def test_a_claim_is_not_decided_within_the_seeds_spread_or_before_the_runs_end(tmp_path):
    exp = load_experiment("quick")
    runs, finals = {}, {}
    noise = iter([0.05, -0.04, 0.03, -0.06] * 8)
    for arm in exp.arms:
        for init in exp.initial_policies:
            r = 0.9 + (next(noise) if arm.name == "reps" else 0.0)
            runs[(arm.name, init, 0)] = history([0.3, r], [0.9, 0.9])
            if not (arm.name == "cmaes" and init == "flat"):   # one run unfinished
                finals[(arm.name, init, 0)] = final(r, 0.9)
    write_report(tmp_path, exp, runs, finals, wall=None)
    report = (tmp_path / "report.md").read_text()
    assert "(7 of 8 runs finished: provisional)" in report
    finals[("cmaes", "flat", 0)] = final(0.9, 0.9)
    write_report(tmp_path, exp, runs, finals, wall=None)
    claim2 = next(p for p in (tmp_path / "report.md").read_text().split("\n\n")
                  if p.startswith("**Claim 2**"))
    # REPS's rewards scatter around CREPS's: the interval contains 0
    assert "): not decided." in claim2 and "2 paired runs" in claim2


def _motion_row(policy: str, accel_p99: float, pitch_p99: float) -> dict:
    return {"policy": policy, "rollouts": 10, "safe": 10, "crossed": 10, "mean_reward": 0.9,
            "accel_p50": 3.0, "accel_p99": accel_p99, "accel_max": accel_p99 + 5.0,
            "pitch_p50": 5.0, "pitch_p99": pitch_p99, "pitch_max": pitch_p99 + 1.0}


@pytest.mark.parametrize("calmer", [True, False])
def test_claim_5_compares_the_creps_motion_with_the_reference_and_shows_reps(tmp_path,
                                                                           calmer):
    exp = load_experiment("quick")
    runs = {(a.name, i, 0): history([0.3, 0.9], [1.0, 1.0]) for a in exp.arms
            for i in exp.initial_policies}
    finals = {k: final(0.9, 1.0) for k in runs}
    accel = 12.0 if calmer else 18.0
    (tmp_path / "motion.json").write_text(json.dumps({
        "model": "nominal", "hit_limit": 40.0, "rows": [
            _motion_row("climbing reference", 15.0, 20.0),
            _motion_row("creps_gauss/flat", accel, 19.0),
            _motion_row("creps_gauss/pitch_down", 11.0, 18.0),
            _motion_row("reps/flat", 25.0, 30.0)]}))
    (tmp_path / "context").mkdir()
    (tmp_path / "context" / "summary.md").write_text("| 80 mm | 0.9 |\n")
    write_report(tmp_path, exp, runs, finals, wall=None)
    report = (tmp_path / "report.md").read_text()
    claim5 = next(p for p in report.split("\n\n") if p.startswith("**Claim 5**"))
    assert ("): holds." if calmer else "): does not hold.") in claim5
    assert f"creps_gauss/flat: accel p99 {accel:.1f}" in claim5
    assert "The REPS result, for comparison: reps/flat: accel p99 25.0" in claim5
    # the contextual part's table, as its module wrote it
    assert "## Context: the step height\n\n| 80 mm | 0.9 |" in report


def test_the_policy_kl_column_says_how_many_runs_recorded_it(tmp_path):
    exp = load_experiment("paper_stop")
    runs = {(a.name, i, s): history([0.3, 0.9], [1.0, 1.0]) for a in exp.arms
            for i in exp.initial_policies for s in range(exp.seeds)}
    for row in runs[("creps_gauss", "flat", 0)]:   # as written by an older version
        del row["policy_kl"]
    write_report(tmp_path, exp, runs, {}, wall=None)
    table = (tmp_path / "summary.md").read_text()
    row = next(line for line in table.splitlines() if line.startswith("| creps_gauss | flat"))
    assert "| 0.45 +- 0.00 [+-0.00] (2 of 3 runs) |" in row
    other = next(line for line in table.splitlines() if line.startswith("| reps | flat"))
    assert "| 0.45 +- 0.00 [+-0.00] |" in other


def test_claim_2_states_what_unsafe_samples_earned(tmp_path):
    from creps_ros.experiments.report import outcome_rewards

    exp = load_experiment("quick")
    runs = {(a.name, i, 0): history([0.2, 0.97], [0.5, 1.0]) for a in exp.arms
            for i in exp.initial_policies}
    out = outcome_rewards(runs)
    # per run: iteration 0 has 2 unsafe and 2 stalled samples at 0.2, iteration 1 crosses
    assert (out["unsafe"]["n"], out["stalled"]["n"], out["crossed"]["n"]) == (16, 16, 32)
    assert out["unsafe"]["max"] == pytest.approx(0.2)
    assert out["crossed"]["mean"] == pytest.approx(0.97)
    write_report(tmp_path, exp, runs, {k: final(0.97, 1.0) for k in runs}, wall=None)
    claim2 = next(p for p in (tmp_path / "report.md").read_text().split("\n\n")
                  if p.startswith("**Claim 2**"))
    assert "the 16 unsafe samples of all runs earned at most 0.200 (mean 0.200), a safe " \
        "crossing 0.970 on average (32 samples)" in claim2


def test_table_cells_are_the_mean_the_sample_std_and_the_t_interval(tmp_path):
    """Three seeds at 0.3, 0.6, 0.9: mean 0.6, sample std (ddof 1) 0.3, 95% t-interval
    half-width t(0.975, 2) * 0.3 / sqrt(3) = 0.745; a single run shows its value alone."""
    exp = load_experiment("paper_stop")
    runs = {(a.name, i, s): history([0.2, 0.3 + 0.3 * s], [1.0, 1.0]) for a in exp.arms
            for i in exp.initial_policies for s in range(exp.seeds)}
    runs = {k: v for k, v in runs.items() if k[0] != "reps" or k[2] == 0}
    write_report(tmp_path, exp, runs, {}, wall=None)
    table = (tmp_path / "summary.md").read_text()
    assert "sample standard deviation (ddof 1)" in table and "Student-t" in table
    row = next(line for line in table.splitlines() if line.startswith("| creps_gauss | flat"))
    assert "| 0.600 +- 0.300 [+-0.745] |" in row
    single = next(line for line in table.splitlines() if line.startswith("| reps | flat"))
    assert "| 0.300 | 1.00 |" in single


def test_the_claims_are_recorded_and_set_beside_another_settings(tmp_path):
    """summary.json records each claim's verdict; a report given another experiment
    directory sets those verdicts beside its own, one row per claim; claim 2's reason
    names the learning-reward setting its rewards came from."""
    import dataclasses

    base = load_experiment("quick")
    runs, finals = {}, {}
    for arm in base.arms:
        for init in base.initial_policies:
            for s in range(base.seeds):
                reps = arm.name == "reps"
                runs[(arm.name, init, s)] = history([0.3, 0.99 if reps else 0.9],
                                                    [0.75 if reps else 1.0] * 2)
                finals[(arm.name, init, s)] = final(0.99 if reps else 0.9,
                                                    0.5 if reps else 1.0)
    stop, paper = tmp_path / "stop", tmp_path / "paper"
    write_report(stop, dataclasses.replace(base, learning_reward="stop_at_unsafe"), runs,
                 finals, wall=None)
    recorded = json.loads((stop / "summary.json").read_text())["claims"]
    assert [c["number"] for c in recorded] == [1, 2, 3, 4, 5]
    assert recorded[1] == {"number": 2, "verdict": "holds"}
    text = (stop / "report.md").read_text()
    assert "up to the unsafe event" in text and "The claims in both" not in text

    write_report(paper, dataclasses.replace(base, learning_reward="paper"), runs, finals,
                 wall=None, compare=stop)
    report = (paper / "report.md").read_text()
    assert "over the whole trajectory" in report and "up to the unsafe event" not in report
    table = [line for line in report.splitlines() if line.startswith("| ")]
    header = next(line for line in table if line.startswith("| claim |"))
    assert "learning reward `paper`" in header and "learning reward `stop_at_unsafe`" in header
    assert "| 2 | holds | holds |" in table
    assert sum(line.split(" | ")[0] in {f"| {n}" for n in range(1, 6)} for line in table) == 5
