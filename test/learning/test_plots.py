"""Learning curves drawn from update summaries (the learn command and make demo alike)."""

from __future__ import annotations

from creps_ros.learning.plots import plot_learning_curves


def test_curves_from_update_summaries(tmp_path):
    rows = [{"iteration": i, "mean_reward": 0.1 * i, "expected_reward": 0.1 * i + 0.05,
             "mean_constraints": [0.5 + 0.1 * i, 1.0],
             "expected_constraints": [0.6 + 0.1 * i, 1.0], "feasible": i != 1}
            for i in range(4)]
    out = tmp_path / "curve.png"
    plot_learning_curves(rows, 0.8, out, title="test")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
