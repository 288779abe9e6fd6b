"""The execution campaign: its seeds, its counts and bound, and its resume."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from creps_ros.bench import executions as bench


def table(means: list[float], unsafe: int = 0, shielded: int = 0, executed: int = 30,
          aborted: int = 0, sampled: int = 31, rejected: int = 1) -> dict:
    """A run's table1.json as the demo writes it (the fields the campaign reads)."""
    return {"rows": [{"mean_reward": m} for m in means], "unsafe_executions": unsafe,
            "shielded_episodes": shielded, "aborted_episodes": aborted, "wall_s": 400.0,
            "candidates": {"sampled": sampled, "rejected": rejected, "executed": executed}}


def test_seed_lists_take_ranges_and_refuse_repeats():
    assert bench.seed_list("7-9,12") == [7, 8, 9, 12]
    assert bench.seed_list("3") == [3]
    for bad in ("", "9-7", "1,1", "a"):
        with pytest.raises(ValueError):
            bench.seed_list(bad)


def test_pairings():
    cross = bench.Options([7, 8], [1, 2], 2, 10, [])
    assert cross.pairs() == [(7, 1), (7, 2), (8, 1), (8, 2)]
    zipped = bench.Options([7, 8, 9], [1, 2], 2, 10, [], "zip")
    assert zipped.pairs() == [(7, 1), (8, 2), (9, 1)]


def test_summary_counts_every_driven_episode_and_bounds_the_unsafe_rate():
    opts = bench.Options([7, 8], [1], 2, 10, [])
    tables = {(7, 1): table([0.4, 0.9, 0.95], aborted=1),
              (8, 1): table([0.5, 0.8, 0.97], unsafe=1, shielded=2)}
    s = bench.summarise(opts, tables)
    assert s["episodes_driven"] == 61 and s["episodes_executed"] == 60
    assert s["unsafe"] == 1 and s["shielded"] == 2 and s["rejected_by_gate"] == 2
    assert s["unsafe_rate_upper_95"] == pytest.approx(bench.upper_bound(1, 61))
    first = s["table1_spread"][0]
    assert (first["runs"], first["min"], first["max"]) == (2, 0.4, 0.5)
    assert first["std_ddof1"] == pytest.approx(0.0707107, rel=1e-5)   # ddof 1
    md = bench.markdown(s)
    assert "2 of 2 runs" in md and "**1 unsafe**" in md and "0.500 -> 0.800 -> 0.970" in md


def test_a_campaign_resumes_from_the_runs_it_has(tmp_path: Path, capsys):
    out = tmp_path / "campaign"
    args = ["--out", str(out), "--robot-seeds", "7-8", "--learner-seeds", "1",
            "--iterations", "1", "--episodes", "5"]
    for robot in (7, 8):
        run = bench.run_dir(out, robot, 1)
        run.mkdir(parents=True)
        (run / "table1.json").write_text(json.dumps(table([0.4, 0.9], executed=10)))
    # every run has its table: nothing is run again, the summary covers both
    assert bench.main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs_completed"] == 2 and summary["episodes_driven"] == 20
    assert "0 to run" in capsys.readouterr().out
    # the same directory with other options is refused, not mixed
    with pytest.raises(SystemExit):
        bench.main([*args[:-1], "10"])
    # a torn table is reported and its run counted as not done
    (bench.run_dir(out, 8, 1) / "table1.json").write_text("{")
    assert bench.main([*args, "--max-runs", "0"]) == 3
    printed = capsys.readouterr().out
    assert "unreadable" in printed and "1 to run" in printed


def test_runs_cover_every_robot_seed_before_a_second_learner_seed():
    opts = bench.Options([7, 8, 9], [1, 2], 1, 2, [])
    assert bench.run_order(opts, {(7, 1), (8, 2)}) == [(8, 1), (9, 1), (7, 2), (9, 2)]
