"""The demo command (builtin problem and rover simulator) and the learning-settings YAML
(one source of truth)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from creps_ros.common.resources import config_path
from creps_ros.core.policies import load_policy
from creps_ros.learning.creps_config import ConfigError, load_demo_config, load_learning_config


def test_shipped_config_is_valid():
    cfg = load_learning_config(config_path("creps.yaml"))
    assert cfg.settings.min_expected == (0.8, 0.9)
    assert cfg.settings.solver.priority == (0, 1)  # safety first
    assert cfg.settings.limit_policy_kl is False
    assert cfg.policy in ("gaussian", "importance_sampling")
    demo = load_demo_config(config_path("creps.yaml"))
    assert demo.executor == "process" and demo.workers == 2
    assert len(demo.initial_mean) == len(demo.initial_std) == 6
    # the learn run must stay a few minutes on two cores (docs/demo.md)
    assert demo.n_iterations * demo.n_samples <= 200


def test_shipped_demo_obstacle_is_a_preset():
    from creps_ros.sim.obstacles import OBSTACLES

    assert load_demo_config(config_path("creps.yaml")).obstacle in OBSTACLES


def test_constraint_priority_reaches_the_solver(tmp_path):
    text = config_path("creps.yaml").read_text().replace(
        "constraint_priority: [safety, within_limits]",
        "constraint_priority: [within_limits, safety]").replace(
        "limit_policy_kl: false", "limit_policy_kl: true")
    path = tmp_path / "c.yaml"
    path.write_text(text)
    settings = load_learning_config(path).settings
    assert settings.solver.priority == (1, 0) and settings.limit_policy_kl


def _with_demo(text: str) -> str:
    """The shipped file with its demo: section replaced by ``text``."""
    head = config_path("creps.yaml").read_text().split("\ndemo:")[0]
    return head + "\n" + text


GOOD_DEMO = ("demo:\n  n_iterations: 1\n  n_samples: 4\n  executor: serial\n  workers: 1\n"
             "  obstacle: pallet\n  initial_mean: [0, 0, 0, 0, 0, 0]\n"
             "  initial_std: [1, 1, 0.5, 1, 1, 0.5]\n  seed: 1\n")


@pytest.mark.parametrize("demo_text, match", [
    ("", "demo"),
    ("demo: [1]", "demo"),
    (GOOD_DEMO + "  n_workers: 2\n", "unknown keys in 'demo'"),
    (GOOD_DEMO.replace("  seed: 1\n", ""), "missing keys in 'demo'"),
    (GOOD_DEMO.replace("executor: serial", "executor: threads"), "demo.executor"),
    (GOOD_DEMO.replace("n_samples: 4", "n_samples: 0"), "demo.n_samples"),
    (GOOD_DEMO.replace("n_samples: 4", "n_samples: 4.5"), "demo.n_samples"),
    (GOOD_DEMO.replace("[0, 0, 0, 0, 0, 0]", "[0, 0, 0]"), "demo.initial_mean"),
    (GOOD_DEMO.replace("[1, 1, 0.5, 1, 1, 0.5]", "[1, 1, 0, 1, 1, 0.5]"), "initial_std"),
    (GOOD_DEMO.replace("[1, 1, 0.5, 1, 1, 0.5]", "[1, 1, .nan, 1, 1, 0.5]"), "initial_std"),
])
def test_broken_demo_section_is_a_clear_error(tmp_path, demo_text, match):
    path = tmp_path / "bad.yaml"
    path.write_text(_with_demo(demo_text))
    with pytest.raises(ConfigError, match=match):
        load_demo_config(path)
    load_learning_config(path)  # the creps: section is unaffected


@pytest.mark.parametrize("text, match", [
    ("creps: [1, 2]", "creps"),
    ("not: yaml: at: all: [", "YAML"),
    ("creps:\n  epsilon: 0.5\n", "missing"),
    ("creps:\n  epsilno: 0.5\n", "unknown"),
])
def test_broken_config_is_a_clear_error(tmp_path, text, match):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_learning_config(path)


@pytest.mark.parametrize("key, value, match", [
    ("epsilon", "-1", "epsilon"),
    ("n_samples", "1.5", "n_samples"),
    ("policy", "neural", "policy"),
    ("seed", "true", "seed"),
    ("constraint_priority", "[safety]", "constraint_priority"),
    ("constraint_priority", "[safety, safety]", "constraint_priority"),
    ("constraint_priority", "[within_limits, speed]", "constraint_priority"),
    ("limit_policy_kl", "1", "limit_policy_kl"),
])
def test_invalid_values_are_named(tmp_path, key, value, match):
    text = config_path("creps.yaml").read_text()
    lines = [f"  {key}: {value}" if line.strip().startswith(f"{key}:") else line
             for line in text.splitlines()]
    path = tmp_path / "bad.yaml"
    path.write_text("\n".join(lines))
    with pytest.raises(ConfigError, match=match):
        load_learning_config(path)


@pytest.mark.parametrize("policy", ["gaussian", "importance_sampling"])
def test_demo_runs_and_writes_its_outputs(tmp_path, policy):
    out = tmp_path / "demo"
    proc = subprocess.run(
        [sys.executable, "-m", "creps_ros", "learn", "--problem", "builtin", "--out", str(out),
         "--iterations", "4", "--samples", "60", "--policy", policy],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert any(line.split()[:1] == ["3"] for line in lines)  # the last iteration row
    png = (out / "learning_curve.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    history = json.loads((out / "history.json").read_text())
    assert [h["iteration"] for h in history] == [0, 1, 2, 3]
    assert all(h["kl"] <= 0.5 + 1e-6 for h in history)
    policy_obj = load_policy(out / "policy.json")
    assert policy_obj.n_params == 6
    assert np.all(np.isfinite(policy_obj.sample(np.random.default_rng(0), n=5)))


def test_demo_reports_a_broken_config_without_traceback(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("creps: {epsilon: 0.5}")
    proc = subprocess.run([sys.executable, "-m", "creps_ros", "learn", "--config", str(bad),
                           "--out", str(tmp_path / "o")], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2
    assert "missing keys" in proc.stdout and "Traceback" not in proc.stderr


def _run_rover_demo(out, *extra: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "creps_ros", "learn", "--out", str(out), *extra],
        capture_output=True, text=True, timeout=timeout)


def _check_rover_outputs(out, n_iterations: int, n_samples: int) -> dict:
    png = (out / "learning_curve.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    history = json.loads((out / "history.json").read_text())
    assert [h["iteration"] for h in history] == list(range(n_iterations))
    for h in history:
        assert h["kl"] <= 0.5 + 1e-6
        assert len(h["samples"]) == n_samples
        assert sum(h["outcomes"].values()) == n_samples
        assert np.mean([s["reward"] for s in h["samples"]]) == pytest.approx(h["mean_reward"])
    assert load_policy(out / "policy.json").n_params == 6
    final = json.loads((out / "final_rollout.json").read_text())
    assert len(final["policy"]) == 6 and isinstance(final["safe"], bool)
    return final


def test_rover_demo_with_tiny_settings(tmp_path):
    """The default problem is the simulator; 1 iteration x 4 rollouts, serial, seconds."""
    out = tmp_path / "rover"
    proc = _run_rover_demo(out, "--iterations", "1", "--samples", "4", "--executor", "serial",
                           "--no-render")
    assert proc.returncode == 0, proc.stderr
    assert "rover simulator" in proc.stdout and "final policy mean" in proc.stdout
    assert "argv[0]" not in proc.stdout  # PyBullet's C prints stay out of the table
    assert any(line.split()[:1] == ["0"] for line in proc.stdout.splitlines())
    _check_rover_outputs(out, 1, 4)
    assert not (out / "final_rollout.png").exists()


@pytest.mark.slow
def test_rover_demo_with_the_process_pool_and_the_final_render(tmp_path):
    out = tmp_path / "rover"
    proc = _run_rover_demo(out, "--iterations", "2", "--samples", "4", "--executor", "process",
                           "--workers", "2")
    assert proc.returncode == 0, proc.stderr
    _check_rover_outputs(out, 2, 4)
    assert (out / "final_rollout.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_rover_demo_rejects_an_unknown_obstacle(tmp_path):
    proc = _run_rover_demo(tmp_path / "o", "--obstacle", "moon", timeout=120)
    assert proc.returncode == 2
    assert "unknown obstacle" in proc.stdout and "Traceback" not in proc.stderr


def test_a_screened_sample_is_counted_as_the_stall_it_was_not_as_unsafe():
    from creps_ros.cli.learn import _outcome_counts

    outcomes = [{"safe": False, "screened": True, "terminated": "stall"},
                {"safe": False, "screened": False, "terminated": "unsafe"},
                {"safe": True, "screened": False, "terminated": "clear"},
                {"safe": True, "terminated": None}]       # an outcome without the field
    assert _outcome_counts(outcomes) == {"clear": 1, "stall": 1, "unsafe": 1, "full": 1}


@pytest.mark.parametrize("phases", ["none", "real", "both"])
def test_small_batch_update_reaches_the_phases_it_names(tmp_path, phases):
    text = config_path("creps.yaml").read_text().replace(
        "small_batch_update: real", f"small_batch_update: {phases}")
    path = tmp_path / "c.yaml"
    path.write_text(text)
    cfg = load_learning_config(path)
    assert cfg.settings.relative_refit == (phases == "both")
    assert cfg.real_settings.relative_refit == (phases != "none")
    assert cfg.noise_from_crossings == (phases != "none")


@pytest.mark.parametrize("key, value, match", [
    ("small_batch_update", "sim", "small_batch_update"),
    ("reward_noise", "-0.01", "reward_noise"),
    ("reward_noise", "crossings", "reward_noise"),
    ("noise_shift", "0", "noise_shift"),
])
def test_invalid_small_batch_settings_are_named(tmp_path, key, value, match):
    lines = [f"  {key}: {value}" if line.strip().startswith(f"{key}:") else line
             for line in config_path("creps.yaml").read_text().splitlines()]
    path = tmp_path / "bad.yaml"
    path.write_text("\n".join(lines))
    with pytest.raises(ConfigError, match=match):
        load_learning_config(path)


def test_a_configured_reward_noise_replaces_the_crossing_estimate(tmp_path):
    text = config_path("creps.yaml").read_text().replace("reward_noise: 0.0",
                                                         "reward_noise: 0.004")
    path = tmp_path / "c.yaml"
    path.write_text(text)
    cfg = load_learning_config(path)
    assert cfg.real_settings.reward_noise == 0.004 and not cfg.noise_from_crossings
    assert cfg.settings.reward_noise == 0.0
