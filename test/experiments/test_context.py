"""The experiment's contextual part: its config checks, the context and feature maps, and
a killed run that resumes with the results of an uninterrupted one."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from creps_ros.common.yaml_config import ConfigError
from creps_ros.experiments.context import (
    CONTEXTUAL,
    StepFeatures,
    UniformHeights,
    free_name,
    new_state,
    run_names,
)
from creps_ros.experiments.design import load_experiment

REPO = Path(__file__).resolve().parents[2]

TINY = """
profiles:
  tiny:
    iterations: 1
    samples: 2
    seeds: 1
    arms: [creps_gauss]
    initial_policies: [flat]
    context: tiny
initial_policies:
  flat:
    mean: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    std: [1.0, 1.0, 0.5, 1.0, 1.0, 0.5]
arms:
  creps_gauss: {method: creps, policy: gaussian, min_safety: 0.8}
  creps_is: {method: creps, policy: importance_sampling, min_safety: 0.8}
contexts:
  tiny:
    obstacle: step
    heights: [0.06, 0.20]
    eval_heights: [0.08, 0.18]
    iterations: 2
    samples: 4
    seeds: 1
    arm: creps_gauss
    initial_policy: flat
    fresh_samples: 2
"""


def _config(tmp_path: Path, text: str = TINY) -> Path:
    path = tmp_path / "experiment.yaml"
    path.write_text(text)
    return path


def test_the_shipped_profiles_name_their_contextual_parts():
    paper = load_experiment("paper").context
    assert paper is not None and paper.obstacle == "step"
    assert paper.heights == (0.06, 0.20) and paper.seeds >= 1
    # the context-free runs together get the contextual run's budget
    assert paper.free_samples * len(paper.eval_heights) == paper.samples
    assert load_experiment("quick").context is not None
    assert load_experiment("full").context is None


@pytest.mark.parametrize("edit, match", [
    (("heights: [0.06, 0.20]", "heights: [0.20, 0.06]"), "0 < low < high"),
    (("eval_heights: [0.08, 0.18]", "eval_heights: [0.08, 0.25]"), "inside heights"),
    (("samples: 4\n    seeds", "samples: 5\n    seeds"), "multiple of the 2"),
    (("samples: 4\n    seeds", "samples: 2\n    seeds"), "at least 2 per height"),
    (("arm: creps_gauss", "arm: creps_is"), "gaussian policy"),
    (("obstacle: step", "obstacle: pallet"), "obstacle must be one of"),
    (("initial_policy: flat", "initial_policy: flag"), "unknown 'flag'"),
    (("context: tiny", "context: tinny"), "unknown 'tinny'; known: tiny"),
    (("fresh_samples: 2", "fresh_samples: 2\n    colour: red"), "unknown keys"),
    (("eval_heights: [0.08, 0.18]", "eval_heights: [0.08, 0.0804]"), "at least 1 mm"),
    (("fresh_samples: 2", "fresh_samples: 1001"), "1000 fresh_samples"),
])
def test_a_broken_context_design_names_the_problem(tmp_path, edit, match):
    assert edit[0] in TINY
    with pytest.raises(ConfigError, match=match):
        load_experiment("tiny", _config(tmp_path, TINY.replace(*edit, 1)))


def test_the_context_and_its_features_span_the_height_range():
    phi = StepFeatures(0.06, 0.20)
    np.testing.assert_allclose(phi(np.array([[0.06], [0.13], [0.20]])), [[-1.0], [0.0], [1.0]])
    mu = UniformHeights(0.06, 0.20)
    a, b = mu(np.random.default_rng(3), 500), mu(np.random.default_rng(3), 500)
    np.testing.assert_array_equal(a, b)   # by seed
    assert a.shape == (500, 1) and 0.06 <= a.min() and a.max() <= 0.20
    assert a.min() < 0.07 and a.max() > 0.19


def test_the_contextual_run_samples_heights_and_the_free_runs_share_its_budget(tmp_path):
    exp = load_experiment("tiny", _config(tmp_path))
    design = exp.context
    assert [n for n, _ in run_names(design)] == [CONTEXTUAL, "free_80mm", "free_180mm"]
    assert free_name(0.13) == "free_130mm"
    cands = new_state(exp, design, CONTEXTUAL, 0)["search"].ask()
    assert len(cands) == 4
    heights = np.array([c.context[0] for c in cands])
    assert np.all((0.06 <= heights) & (heights <= 0.20))
    np.testing.assert_allclose([c.features[0] for c in cands], (heights - 0.13) / 0.07)
    free = new_state(exp, design, "free_80mm", 0)["search"].ask()
    assert len(free) == 2 and all(c.context is None for c in free)
    # every run of a seed judges its samples with its own start offsets
    seeds = {new_state(exp, design, n, 0)["evaluator"]["batch_seed"]
             for n, _ in run_names(design)}
    assert len(seeds) == 3


def _run(out: Path, config: Path, *extra: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen(
        [sys.executable, "-m", "creps_ros", "experiment", "--profile", "tiny", "--config",
         str(config), "--out", str(out), "--motion", "0", *extra], cwd=REPO, env=env,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _without_wall(doc: Any) -> Any:
    if isinstance(doc, dict):
        return {k: _without_wall(v) for k, v in doc.items() if k != "wall_s"}
    if isinstance(doc, list):
        return [_without_wall(v) for v in doc]
    return doc


@pytest.mark.slow  # ~30 cautious samples on steps, twice
def test_a_killed_contextual_part_resumes_with_the_results_of_an_uninterrupted_one(tmp_path):
    config = _config(tmp_path)
    whole = _run(tmp_path / "whole", config, "--workers", "2")
    out, _ = whole.communicate(timeout=900)
    assert whole.returncode == 0, out

    first = tmp_path / "cut" / "context" / CONTEXTUAL / "seed0" / "state.pkl"
    cut = _run(tmp_path / "cut", config, "--executor", "serial")
    deadline = time.monotonic() + 900
    while not first.exists() and cut.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert first.exists(), cut.communicate()[0]
    os.kill(cut.pid, signal.SIGKILL)   # after the contextual run's first iteration
    cut.communicate()
    again = _run(tmp_path / "cut", config, "--executor", "serial")
    out2, _ = again.communicate(timeout=900)
    assert again.returncode == 0, out2

    a, b = (json.loads((tmp_path / d / "context" / "summary.json").read_text())
            for d in ("whole", "cut"))
    assert _without_wall(a) == _without_wall(b)
    assert [(e["run"], len(e["iterations"]), e["samples"]) for e in a["runs"]] == [
        (CONTEXTUAL, 2, 8), ("free_80mm", 2, 4), ("free_180mm", 2, 4)]
    for d in ("whole", "cut"):
        base = tmp_path / d / "context"
        # every sample with its height, drawn inside the range, in the history
        rows = [json.loads(line) for line in
                (base / "history" / f"{CONTEXTUAL}_seed0.jsonl").read_text().splitlines()]
        assert len(rows) == 8 and all(0.06 <= r["height"] == r["context"][0] <= 0.20
                                      for r in rows)
        free = [json.loads(line) for line in
                (base / "history" / "free_180mm_seed0.jsonl").read_text().splitlines()]
        assert len(free) == 4 and all(r["height"] == 0.18 for r in free)
        assert (base / "policies" / f"{CONTEXTUAL}_seed0.json").is_file()
        assert (tmp_path / d / "fig_context.png").stat().st_size > 0
    # the contextual policy is judged at both heights, each free run at its own
    finals = {e["run"]: [f["height"] for f in e["final"]["heights"]] for e in a["runs"]}
    assert finals == {CONTEXTUAL: [0.08, 0.18], "free_80mm": [0.08], "free_180mm": [0.18]}
    report = (tmp_path / "cut" / "report.md").read_text()
    assert "## Context: the step height" in report and "| 180 mm |" in report

    # the report alone rewrites the contextual part from its states, unchanged
    alone = _run(tmp_path / "cut", config, "--report")
    out3, _ = alone.communicate(timeout=300)
    assert alone.returncode == 0, out3
    assert _without_wall(json.loads((tmp_path / "cut" / "context" / "summary.json")
                                    .read_text())) == _without_wall(b)


def test_a_changed_design_is_refused_before_any_rollout_and_more_seeds_are_not(tmp_path):
    from creps_ros.experiments.campaign import report_only, run_experiment

    config = _config(tmp_path)
    design = load_experiment("tiny", config).context
    stored = design.key("model")
    assert design.matches({**stored, "seeds": 5}, "model")   # seeds may be added later
    assert not design.matches(stored, "another model")
    assert design.matches(stored, None)                      # a report alone: any model
    out = tmp_path / "out"
    (out / "context").mkdir(parents=True)
    (out / "context" / "experiment.json").write_text(json.dumps({**stored, "samples": 6}))
    exp = load_experiment("tiny", config)
    assert run_experiment(out, exp, executor="serial") == 2
    assert not (out / "creps_gauss").exists()   # refused before the arms ran
    assert report_only(out, exp) == 2
