"""``python -m creps_ros experiment``: config checks, and a killed run resumes exactly."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from creps_ros.common.yaml_config import ConfigError
from creps_ros.experiments.design import load_experiment

REPO = Path(__file__).resolve().parents[2]

TINY = """
profiles:
  tiny:
    iterations: 2
    samples: 2
    seeds: 1
    arms: [creps_is, cmaes]
    initial_policies: [flat]
initial_policies:
  flat:
    mean: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    std: [1.0, 1.0, 0.5, 1.0, 1.0, 0.5]
arms:
  creps_is: {method: creps, policy: importance_sampling, min_safety: 0.8}
  cmaes: {method: cmaes, policy: gaussian, min_safety: 0.8}
"""


def test_the_shipped_profiles_load():
    for profile in ("quick", "paper", "paper_stop", "full"):
        exp = load_experiment(profile)
        assert {a.name for a in exp.arms} == {"creps_gauss", "creps_is", "reps", "cmaes"}
        assert len(exp.initial_policies) == 2 and exp.seeds >= 1
    assert {a.name: a.min_safety for a in load_experiment("paper").arms}["reps"] == 0.0
    assert load_experiment("paper").seeds >= 5
    # the paper's reward (a sample's whole episode) in its profiles, the stop as a second row
    assert [load_experiment(p).learning_reward for p in ("paper", "full", "paper_stop")] == [
        "paper", "paper", "stop_at_unsafe"]
    assert load_experiment("paper").key("m")["learning_reward"] == "paper"
    assert load_experiment("quick").learning_reward is None
    full = load_experiment("full")      # the paper's own size
    assert (full.iterations, full.samples, full.seeds) == (15, 150, 3)
    phase = load_experiment("phase")   # one learner's simulation phase at the paper's size
    assert (phase.iterations, phase.samples, [a.name for a in phase.arms]) == (
        15, 150, ["creps_gauss"])
    assert phase.settings.reuse_batches == 0
    reuse = load_experiment("phase_reuse")   # the same update size, a third of it new
    assert (reuse.iterations, reuse.samples, reuse.settings.reuse_batches) == (15, 50, 2)
    assert reuse.key("m")["settings"]["reuse_batches"] == 2     # resumes only its own runs
    assert phase.screen_stalls is None and "screen_stalls" not in phase.key("m")
    screen = load_experiment("phase_screen")   # the learning batches screen stalls
    assert (screen.iterations, screen.samples, screen.screen_stalls) == (15, 150, True)
    assert screen.key("m")["screen_stalls"] is True


@pytest.mark.parametrize("edit, match", [
    (("samples: 2", "samples: 2\n    colour: red"), "unknown keys"),
    (("samples: 2", "samples: 2\n    reuse_batches: -1"), "reuse_batches must be an integer"),
    (("samples: 2", "samples: 2\n    reuse_batches: two"), "reuse_batches must be an integer"),
    (("samples: 2", "samples: 2\n    screen_stalls: 1"), "screen_stalls must be true or false"),
    (("samples: 2", "samples: 2\n    learning_reward: truncated"),
     "learning_reward must be one of stop_at_unsafe, paper"),
    (("arms: [creps_is, cmaes]", "arms: [creps_is, nope]"), "nope"),
    (("method: cmaes, policy: gaussian", "method: cmaes, policy: importance_sampling"),
     "does not fit"),
    (("std: [1.0, 1.0, 0.5, 1.0, 1.0, 0.5]", "std: [1.0, 1.0]"), "6 values"),
    (("min_safety: 0.8}\n  cmaes", "min_safety: 1.8}\n  cmaes"), r"\[0, 1\]"),
    (("arms: [creps_is, cmaes]", "arms: [creps_is, creps_is]"), "twice"),
    (("arms: [creps_is, cmaes]", "arms: []"), "empty"),
    (("  cmaes: {", "  unused: {method: creps, policy: gaussian, min_safety: 0.8, x: 1}\n"
                   "  cmaes: {"), "unknown keys in 'unused'"),
])
def test_a_broken_experiment_config_names_the_problem(tmp_path, edit, match):
    path = tmp_path / "experiment.yaml"
    assert edit[0] in TINY
    path.write_text(TINY.replace(*edit, 1))
    with pytest.raises(ConfigError, match=match):
        load_experiment("tiny", path)


def test_a_mistyped_arm_or_a_bad_seed_count_names_the_choices(tmp_path):
    path = tmp_path / "experiment.yaml"
    path.write_text(TINY)
    with pytest.raises(ConfigError, match="unknown profile 'nonexistent'; profiles: tiny"):
        load_experiment("nonexistent", path)
    with pytest.raises(ConfigError, match=r"--arms: unknown \['crpes_is'\]; known: creps_is"):
        load_experiment("tiny", path, arms=["crpes_is"])
    with pytest.raises(ConfigError, match="--seeds must be >= 1"):
        load_experiment("tiny", path, seeds=0)


def _run(out: Path, config: Path, *extra: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen(
        [sys.executable, "-m", "creps_ros", "experiment", "--profile", "tiny", "--config",
         str(config), "--out", str(out), *extra], cwd=REPO, env=env,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


@pytest.mark.slow
def test_a_killed_experiment_resumes_with_the_results_of_an_uninterrupted_one(tmp_path):
    """Process pool with 2 workers uninterrupted, against a serial run killed once its
    first iteration was checkpointed and started again: the same histories."""
    config = tmp_path / "experiment.yaml"
    config.write_text(TINY)
    whole = _run(tmp_path / "whole", config, "--workers", "2", "--motion", "2")
    out, _ = whole.communicate(timeout=900)
    assert whole.returncode == 0, out

    # killed once in each arm, each time after its first iteration was checkpointed; the
    # directory starts with creps_is alone and grows by cmaes, as one holding both
    for arm in ("creps_is", "cmaes"):
        first = tmp_path / "cut" / arm / "flat" / "seed0" / "state.pkl"
        cut = _run(tmp_path / "cut", config, "--executor", "serial", "--arms", arm)
        deadline = time.monotonic() + 900
        while not first.exists() and cut.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert first.exists(), cut.communicate()[0]
        os.kill(cut.pid, signal.SIGKILL)
        cut.communicate()
    again = _run(tmp_path / "cut", config, "--executor", "serial", "--motion", "2")
    out2, _ = again.communicate(timeout=900)
    assert again.returncode == 0, out2
    a, b = ({e["arm"]: e for e in json.loads((tmp_path / d / "summary.json").read_text())[
        "arms"]} for d in ("whole", "cut"))
    assert set(a) == set(b) == {"creps_is", "cmaes"}
    for arm in a:
        a[arm].pop("wall_s"), b[arm].pop("wall_s")
        assert len(a[arm]["iterations"]) == 2 and a[arm] == b[arm], arm
        # every sample of every iteration, the same on both executors
        ha, hb = ((tmp_path / d / "history" / f"{arm}_flat_seed0.jsonl").read_text()
                  for d in ("whole", "cut"))
        assert ha == hb and len(ha.splitlines()) == 2 * 2
        # the final policy, judged on fresh samples, saved in the package's format
        assert a[arm]["final"]["fresh_samples"] == 2
        assert (tmp_path / "cut" / a[arm]["final"]["policy"]).is_file()
    for name in ("fig4_safety.png", "fig5_reward.png"):
        assert (tmp_path / "cut" / name).stat().st_size > 0
    report = (tmp_path / "cut" / "report.md").read_text()
    assert all(f"**Claim {n}**" in report for n in range(1, 6))
    assert "Claim 2** (without the safety constraint, REPS reaches a higher reward and a " \
        "lower safety): not tested: the experiment lacks the creps_gauss or the reps arm" \
        in report
    # the motion comparison of the final policies: the same on both executors
    ma, mb = (json.loads((tmp_path / d / "motion.json").read_text()) for d in ("whole", "cut"))
    assert ma == mb
    assert [r["policy"] for r in ma["rows"]] == ["climbing reference", "creps_is/flat",
                                                 "cmaes/flat"]
    assert ma["rows"][0]["crossed"] == 2   # the reference crosses
    assert "Motion of the final policies" in (tmp_path / "cut" / "summary.md").read_text()
    # Fig. 6 shows a creps_gauss run's final policy: this experiment has none
    assert not (tmp_path / "cut" / "fig6_acceleration_pitch.png").exists()
    assert not (tmp_path / "cut" / "fig6_histograms.png").exists()

    # the report alone, rewritten from the saved states: the same figures
    before = json.loads((tmp_path / "cut" / "summary.json").read_text())["arms"]
    alone = _run(tmp_path / "cut", config, "--report")
    out4, _ = alone.communicate(timeout=300)
    assert alone.returncode == 0, out4
    assert json.loads((tmp_path / "cut" / "summary.json").read_text())["arms"] == before

    # an arm of the directory defined otherwise: another experiment, nothing run
    changed = tmp_path / "changed.yaml"
    changed.write_text(TINY.replace("cmaes: {method: cmaes, policy: gaussian, min_safety: "
                                    "0.8}", "cmaes: {method: cmaes, policy: gaussian, "
                                    "min_safety: 0.5}"))
    other = _run(tmp_path / "cut", changed, "--arms", "cmaes")
    out3, _ = other.communicate(timeout=120)
    assert other.returncode == 2 and "another experiment" in out3
    assert json.loads((tmp_path / "cut" / "summary.json").read_text())["arms"] == before


def test_the_arms_of_one_seed_share_their_first_samples():
    """Common random numbers: CREPS and REPS of one seed and initial policy ask the same
    first batch, so their first updates differ by the safety bound alone."""
    import numpy as np

    from creps_ros.experiments.run import new_state

    exp = load_experiment("quick")
    arms = {a.name: a for a in exp.arms}
    first = {name: np.array([c.omega for c in new_state(exp, arms[name], "flat", 0)
                             ["search"].ask()]) for name in ("creps_gauss", "reps")}
    np.testing.assert_array_equal(first["creps_gauss"], first["reps"])
    other = np.array([c.omega for c in new_state(exp, arms["reps"], "flat", 1)
                      ["search"].ask()])
    assert not np.allclose(other, first["reps"])


def test_a_corrupt_run_state_is_a_clear_error_naming_the_file(tmp_path):
    from creps_ros.experiments.run import load_state

    bad = tmp_path / "state.pkl"
    bad.write_bytes(b"\x80\x04garbage")
    with pytest.raises(SystemExit, match=r"state\.pkl: unreadable run state"):
        load_state(bad)
    assert load_state(tmp_path / "absent.pkl") is None


def test_the_cmaes_arm_writes_no_log_files_into_the_working_directory(tmp_path, monkeypatch):
    """pycma's augmented Lagrangian logs to ./outcmaes unless told not to."""
    import numpy as np

    from creps_ros.core.cmaes import CmaesSearch

    monkeypatch.chdir(tmp_path)
    search = CmaesSearch(np.zeros(6), np.ones(6), samples=4, seed=0, min_safety=0.8,
                          min_within=0.9)
    for _ in range(3):
        xs = search.ask()
        search.tell(xs, -np.sum(xs**2, axis=1), np.tile([1.0, 1.0], (len(xs), 1)))
    assert list(tmp_path.iterdir()) == []


def test_states_written_before_the_experiments_package_still_load():
    """The committed runs' states pickled their CMA-ES search and the contextual part's
    features under the modules of creps_ros/cli/; they load into today's classes, and
    the search goes on drawing (a report and a resume read them)."""
    from creps_ros.core.cmaes import CmaesSearch, NormalDraws
    from creps_ros.experiments.context import StepFeatures
    from creps_ros.experiments.run import load_state

    results = REPO / "docs" / "results" / "experiment"
    raw = (results / "cmaes" / "flat" / "seed0" / "state.pkl").read_bytes()
    assert b"creps_ros.cli.experiment" in raw   # written by the old layout
    state = load_state(results / "cmaes" / "flat" / "seed0" / "state.pkl")
    assert isinstance(state["search"], CmaesSearch)
    assert isinstance(state["search"].es.opts["randn"], NormalDraws)
    assert state["search"].ask().shape[1] == 6
    ctx = load_state(results / "context" / "contextual" / "seed0" / "state.pkl")
    assert b"creps_ros.cli.experiment_context" in (
        results / "context" / "contextual" / "seed0" / "state.pkl").read_bytes()
    assert isinstance(ctx["search"].features, StepFeatures)


def test_a_directory_grows_by_arms_and_refuses_an_arm_defined_otherwise(tmp_path):
    from creps_ros.experiments.campaign import same_key, with_stored_arms

    config = tmp_path / "experiment.yaml"
    config.write_text(TINY)
    stored = load_experiment("tiny", config, arms=["cmaes"]).key("model")
    grown = with_stored_arms(stored, load_experiment("tiny", config, arms=["creps_is"]))
    assert [a.name for a in grown.arms] == ["cmaes", "creps_is"]   # the stored ones first
    assert same_key(stored, grown.key("model"))
    assert not same_key(stored, grown.key("another model"))
    assert with_stored_arms(stored, load_experiment("tiny", config)).arms == grown.arms
    config.write_text(TINY.replace("gaussian, min_safety: 0.8", "gaussian, min_safety: 0.5"))
    assert with_stored_arms(stored, load_experiment("tiny", config)) is None
    assert with_stored_arms({**stored, "arms": [{"name": "cmaes"}]},
                            load_experiment("tiny", config)) is None
