"""The Ray-cluster benchmark in its smallest form: a head and a second node started with
``ray start`` on this machine, one experiment on the process pool and one on the cluster
with the same seeds, and their histories compared.  No figure is compared with a
threshold: only the cluster's size, the comparison and the report's shape are checked."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from creps_ros.bench.ray_cluster import (
    NO_CLUSTER,
    compare_trees,
    predict,
    predict_schedule,
    predict_waves,
)

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow  # a two-node cluster and two experiments: minutes on two cores
@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="Ray is not installed")
def test_a_two_node_cluster_gives_the_process_pools_histories(tmp_path):
    report = tmp_path / "report.json"
    proc = subprocess.run(
        [sys.executable, "-m", "creps_ros.bench.ray_cluster", "--iterations", "1",
         "--samples", "2", "--learning-reward", "stop_at_unsafe", "--tasks", "2",
         "--rounds", "1", "--echo-tasks", "2", "--json", str(report),
         "--markdown", str(tmp_path / "report.md")],
        cwd=REPO, capture_output=True, text=True, timeout=540)
    if proc.returncode == NO_CLUSTER:
        reason = [line for line in proc.stdout.splitlines() if line.startswith("no two-node")]
        pytest.skip(f"a two-node Ray cluster cannot be started here ({reason[0]})")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    rep = json.loads(report.read_text())
    assert len(rep["nodes"]) == 2 and len({n["node_id"] for n in rep["nodes"]}) == 2
    assert rep["cores"] == 2
    h = rep["histories"]
    assert h["identical"] and h["differences"] == []
    assert h["files"] == 2            # one run's history and its final policy
    exp = rep["experiments"]
    assert exp["process"]["rollouts"] == exp["ray"]["rollouts"] > 0
    assert exp["process"]["waves"] == exp["ray"]["waves"]
    assert rep["timing"]["same_outcomes"] and rep["timing"]["tasks"] == 2
    assert set(rep["overhead"]) == {"per_rollout", "process", "ray"}
    assert all("echo_per_task" in rep["overhead"][k] for k in ("process", "ray"))
    sp = rep["serial_pass"]      # the experiment's rollouts, rebuilt from its history
    assert sp["rollouts"] == exp["process"]["rollouts"]
    assert sp["reproduced"] == sp["checked"]
    assert sorted(i for wave in sp["waves"] for i in wave) == list(range(sp["rollouts"]))
    assert [len(w) for w in sp["waves"]] == exp["process"]["waves"]
    assert set(rep["cost_model"]) == {"process", "ray"}
    assert [r["cores"] for r in rep["projection"]["rows"]] == [2, 16, 32, 64, 150]
    assert "**identical**" in (tmp_path / "report.md").read_text()
    assert "2 nodes" in proc.stdout


def _experiment_dir(root: Path, history: str, policy: str) -> Path:
    (root / "history").mkdir(parents=True)
    (root / "policies").mkdir()
    (root / "history" / "a_flat_seed0.jsonl").write_text(history)
    (root / "policies" / "a_flat_seed0.json").write_text(policy)
    (root / "summary.json").write_text(f'{{"wall": "{root.name}"}}')  # not compared
    return root


def test_the_comparison_names_the_file_and_line_that_differ(tmp_path):
    a = _experiment_dir(tmp_path / "a", '{"r": 1}\n{"r": 2}\n', "{}")
    b = _experiment_dir(tmp_path / "b", '{"r": 1}\n{"r": 3}\n', "{}")
    assert compare_trees(a, a) == {"files": 2, "identical": True, "differences": []}
    got = compare_trees(a, b)
    assert not got["identical"]
    assert got["differences"] == ["history/a_flat_seed0.jsonl: differs from line 2 "
                                  "(2 / 2 lines)"]
    (b / "policies" / "a_flat_seed0.json").unlink()
    assert "policies/a_flat_seed0.json: only in the first" in compare_trees(a, b)["differences"]
    assert not compare_trees(tmp_path / "none", tmp_path / "neither")["identical"]


def test_the_cost_model_and_its_wave_barrier():
    # 100 rollouts of 1.0 s with 0.1 s of overhead each on 4 cores: 27.5 s
    assert predict(100, 1.0, 0.1, 4) == pytest.approx(27.5)
    # waves of 5 and 3 tasks on 4 cores: 2 + 1 rollouts one after another
    assert predict_waves([5, 3], 1.0, 0.1, 4) == pytest.approx(3.3)
    # each task to the first free worker: 3 + 1 on one worker, 2 + 2 on the other; the
    # second wave waits for the first
    durations = [3.0, 2.0, 2.0, 1.0, 5.0]
    assert predict_schedule([[0, 1, 2, 3], [4]], durations, 0.0, 2) == pytest.approx(4 + 5)
    assert predict_schedule([[0, 1, 2, 3]], durations, 0.5, 2) == pytest.approx(5.0)
