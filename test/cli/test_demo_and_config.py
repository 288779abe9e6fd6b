"""The demo command and the learning-settings YAML (one source of truth)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from creps_ros.core.policy_io import load_policy
from creps_ros.core.settings_io import ConfigError, load_learning_config
from creps_ros.resources import config_path


def test_shipped_config_is_valid():
    cfg = load_learning_config(config_path("creps.yaml"))
    assert cfg.settings.min_expected == (0.8, 0.9)
    assert cfg.policy in ("gaussian", "importance_sampling")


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
        [sys.executable, "-m", "creps_ros", "demo", "--out", str(out), "--iterations", "4",
         "--samples", "60", "--policy", policy],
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
    proc = subprocess.run([sys.executable, "-m", "creps_ros", "demo", "--config", str(bad),
                           "--out", str(tmp_path / "o")], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2
    assert "missing keys" in proc.stdout and "Traceback" not in proc.stderr
