import hashlib
import subprocess
import sys

import numpy as np

from creps_ros.sim.episode import RolloutResult, SafeTraversalEpisode, rollout

from .conftest import CLIMB

SCRIPT = """
import hashlib, numpy as np
from creps_ros.sim.episode import rollout
r = rollout(np.array({omega}), seed=3)
h = hashlib.sha256()
h.update(np.float64(r.reward).tobytes())
h.update(repr((r.safe, r.first_unsafe, sorted(r.peaks.items()), r.terminated)).encode())
for k in sorted(r.traces):
    h.update(np.ascontiguousarray(r.traces[k]).tobytes())
print("DIGEST", h.hexdigest())
"""


def _digest(r: RolloutResult) -> str:
    h = hashlib.sha256()
    h.update(np.float64(r.reward).tobytes())
    h.update(repr((r.safe, r.first_unsafe, sorted(r.peaks.items()), r.terminated)).encode())
    for k in sorted(r.traces):
        h.update(np.ascontiguousarray(r.traces[k]).tobytes())
    return h.hexdigest()


def test_same_policy_and_seed_is_bit_identical_in_a_fresh_process() -> None:
    here = rollout(CLIMB, seed=3)
    again = rollout(CLIMB, seed=3)
    assert here.same_outcome(again)
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT.format(omega=list(CLIMB))],
        capture_output=True, text=True, check=True, timeout=120,
    ).stdout
    digest = [line.split()[1] for line in out.splitlines() if line.startswith("DIGEST")][0]
    assert digest == _digest(here)


def test_the_seed_moves_the_start_pose() -> None:
    env = SafeTraversalEpisode()
    try:
        xs = []
        for seed in (0, 1, 0):
            env.reset(seed=seed)
            xs.append(env.rover.origin_pose()[0][0])
    finally:
        env.close()
    assert xs[0] != xs[1] and xs[0] == xs[2]


def test_a_reused_client_gives_the_same_result_as_a_fresh_one(config) -> None:
    """rollout() keeps one client per thread; after other worlds (other policies, another
    variant's physics) the result must equal a run in a brand-new client."""
    from creps_ros.sim.cautious import variant_design

    variant = variant_design(config)[0].apply(config)  # delay, noise, COM, mass, friction
    env = SafeTraversalEpisode(variant)  # owns a fresh client
    try:
        fresh = env.run_policy(_policy(CLIMB, variant), seed=5)
    finally:
        env.close()
    rollout(np.zeros(6), seed=1, config=config)  # the thread's client: another world first
    # ... and other engine parameters: reset must set every one of them again.
    rollout(CLIMB, seed=2, config=config.replace(
        physics={"solver_iterations": 7, "cone_friction": False, "rate_hz": 120.0}))
    reused = rollout(CLIMB, seed=5, config=variant)
    assert reused.same_outcome(fresh)


def _policy(omega, cfg):
    from creps_ros.core.flipper_policy import LinearFlipperPolicy

    lim = cfg.rover.flipper_limits
    return LinearFlipperPolicy(omega, front_limits=lim, rear_limits=lim)
