"""The same seed gives the same episodes on an idle and on a busy machine (lock-step).

Two short ``demo`` runs with the same seeds, the second with two busy loops on the CPUs
(plain, not nice-d: they take the cores from the graph's nodes): every episode's reward must
be equal bit for bit. In lock-step simulated time advances only when the controller and the
learner have answered the last tick (creps_ros.sim.lockstep), so nothing the machine's load
changes (how long a node takes to answer) reaches an outcome. Free-running
(``--free-running``) the controller's latency in simulated time is its wall-clock latency
times the real-time factor reached, and the rewards differ between such runs.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from test.nodes.harness import next_domain_id

BUSY = "while True: pass"


def _demo(out, *extra: str) -> list[tuple]:
    """Run the demo; every recorded episode as (candidate, omega, reward, distance)."""
    cmd = [sys.executable, "-m", "creps_ros", "demo", "--seed", "7", "--iterations", "0",
           "--episodes", "2", "--episode-duration", "4", "--no-bag", "--no-render",
           "--domain-id", str(next_domain_id()), "--out", str(out), *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    table = json.loads((out / "table1.json").read_text())
    assert table["time"] == ("free-running" if "--free-running" in extra else "lock-step")
    lines = (out / "learner_state" / "episodes.jsonl").read_text().splitlines()
    # a candidate id ends in a random suffix (creps_ros.learning.binding): compare the rest
    return [(d["candidate_id"].rsplit("-", 1)[0], d["omega"], d["reward"],
             d["extra"]["distance"]) for d in map(json.loads, filter(str.strip, lines))]


@pytest.mark.slow
@pytest.mark.timeout(1900)   # two demos of up to 900 s each (the second one under load)
def test_the_same_seed_gives_the_same_rewards_idle_and_busy(tmp_path):
    idle = _demo(tmp_path / "idle")
    loops = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(2)]
    try:
        busy = _demo(tmp_path / "busy")
    finally:
        for p in loops:
            p.kill()
            p.wait()
    assert len(idle) == 2 and busy == idle
