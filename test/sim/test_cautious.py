"""The cautious verdict: variant design, combination rules, executor independence, and the
uncertainty hooks of the episode (noise, delay, centre of mass)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from creps_ros.common.resources import config_path
from creps_ros.core.policies import load_policy
from creps_ros.sim.cautious import (
    FACTORS,
    Variant,
    _verdict,
    cautious_config,
    draw_variant,
    evaluate_cautious,
    evaluate_cautious_batch,
    evaluate_cautious_staged,
    nominal_variant,
    plan_verdict,
    variant_design,
)
from creps_ros.sim.config import SimConfig
from creps_ros.sim.detectors import UnsafeEvent
from creps_ros.sim.episode import RolloutResult, SafeTraversalEpisode, rollout
from creps_ros.sim.executors import make_executor

from .conftest import AGGRESSIVE, CLIMB, FLAT

#: Short episodes: AGGRESSIVE tips over at ~4.5 s, so 6 s shows safe and unsafe variants.
SHORT = {"duration": 6.0}


def _levels(v: Variant, cfg: SimConfig) -> tuple[int, ...]:
    unc = cfg.uncertainty
    vals = (v.terrain_friction, v.mass_scale, v.com_x, v.com_z, v.actuation_delay,
            v.pitch_noise)
    ranges = (unc.terrain_friction, unc.mass_scale, unc.com_x, unc.com_z,
              unc.actuation_delay, unc.pitch_noise)
    return tuple(1 if x == r[1] else -1 for x, r in zip(vals, ranges, strict=True))


def test_ff8_is_a_balanced_resolution_three_fraction(config) -> None:
    vs = variant_design(config, "ff8")
    assert len(vs) == 8 and len({v.name for v in vs}) == 8
    lv = np.array([_levels(v, config) for v in vs])
    assert lv.shape == (8, len(FACTORS))
    assert np.all(lv.sum(axis=0) == 0)  # every factor 4 x low, 4 x high
    a, b, c, d, e, f = lv.T
    assert np.array_equal(d, a * b) and np.array_equal(e, a * c) and np.array_equal(f, b * c)
    # Main effects are mutually orthogonal.
    assert np.allclose(lv.T @ lv, 8 * np.eye(6))
    assert len(variant_design(config, "nominal+ff8")) == 9
    assert len(variant_design(config, "full")) == 64
    with pytest.raises(ValueError, match="unknown variant design"):
        variant_design(config, "lhs")


def test_nominal_variant_is_the_nominal_model(config) -> None:
    assert nominal_variant(config).apply(config) == config


def test_variant_changes_the_model_not_the_thresholds(config) -> None:
    v = variant_design(config)[-1]
    cfg = v.apply(config)
    assert cfg.terrain.friction == v.terrain_friction
    assert cfg.rover.body_mass == pytest.approx(config.rover.body_mass * v.mass_scale)
    assert cfg.rover.com_offset == (v.com_x, 0.0, v.com_z)
    assert cfg.episode.actuation_delay == v.actuation_delay
    assert cfg.safety == config.safety
    strict = cautious_config(config, 0.85, True)
    assert strict.safety.tilt_limit_deg == pytest.approx(0.85 * 45.0)
    assert strict.safety.hit_limit == pytest.approx(0.85 * 40.0)
    assert strict.episode.stop_on_unsafe
    assert strict.episode.start_yaw_jitter == config.episode.start_yaw_jitter
    assert cautious_config(config, 0.85, True, square_on=True).episode.start_yaw_jitter == 0.0


def test_draws_stay_inside_the_ranges(config) -> None:
    rng = np.random.default_rng(0)
    unc = config.uncertainty
    for _ in range(50):
        v = draw_variant(config, rng)
        for name, val in (("terrain_friction", v.terrain_friction), ("com_z", v.com_z),
                          ("actuation_delay", v.actuation_delay), ("height_noise",
                                                                   v.height_noise)):
            lo, hi = getattr(unc, name)
            assert lo <= val <= hi


def _fake(reward: float, safe: bool, event: UnsafeEvent | None, within: float,
          tilt: float, hit: float) -> RolloutResult:
    return RolloutResult(reward=reward, distance=9 * reward, safe=safe,
                         constraints=np.array([float(safe), within]), first_unsafe=event,
                         peaks={"tilt_deg": tilt, "hit": hit}, terminated=None,
                         sim_time=30.0, traces={}, wall_time=0.5)


def test_verdict_is_the_worst_case(config) -> None:
    vs = (nominal_variant(config), Variant("a", 0.9), Variant("b", 1.1))
    late, early = UnsafeEvent(6.0, "hard_hit", 35.0), UnsafeEvent(4.0, "tip_over", 40.0)
    results = [_fake(0.9, True, None, 1.0, 20.0, 10.0),
               _fake(0.5, False, late, 0.9, 30.0, 35.0),
               _fake(0.7, False, early, 0.95, 40.0, 12.0)]
    v = _verdict(vs, results, config, "worst", 0.85, 1.0)
    assert not v.safe and v.reward == 0.5
    assert list(v.constraints) == [0.0, 0.9]
    assert v.failing_variant == "b" and v.first_unsafe == early  # the earliest event
    assert v.margins["tilt"] == pytest.approx(40.0 / (0.85 * 45.0))
    assert v.margins["hit"] == pytest.approx(35.0 / (0.85 * 40.0))
    assert v.rollout_time == pytest.approx(1.5)
    assert _verdict(vs, results, config, "mean", 0.85, 1.0).reward == pytest.approx(0.7)
    assert _verdict(vs, results, config, "nominal", 0.85, 1.0).reward == 0.9
    safe = _verdict(vs[:1], results[:1], config, "worst", 0.85, 1.0)
    assert safe.safe and safe.failing_variant is None and "safe" in safe.summary()


def test_nominal_reward_adds_the_nominal_variant(config) -> None:
    plan = plan_verdict(FLAT, config=config, reward="nominal")
    assert plan.variants[0].name == "nominal" and len(plan.tasks) == 9
    with pytest.raises(ValueError, match="reward mode"):
        plan_verdict(FLAT, config=config, reward="best")
    with pytest.raises(ValueError, match="threshold_scale"):
        plan_verdict(FLAT, config=config, threshold_scale=1.5)


def test_nominal_variant_reproduces_the_plain_rollout(config) -> None:
    cfg = config.replace(episode=SHORT)
    v = evaluate_cautious(CLIMB, seed=4, config=cfg, variants=[nominal_variant(cfg)],
                          threshold_scale=1.0)
    # Square on: the plain rollout without the start-yaw jitter (same x jitter and noise).
    square = cfg.replace(episode={"start_yaw_jitter": 0.0})
    assert v.results[0].same_outcome(rollout(CLIMB, seed=4, config=square))
    assert not v.results[0].same_outcome(rollout(CLIMB, seed=4, config=cfg))


def test_serial_and_process_pool_give_bit_identical_verdicts(config) -> None:
    cfg = config.replace(episode=SHORT)
    seen: list[tuple[int, int]] = []
    serial = evaluate_cautious(AGGRESSIVE, seed=1, config=cfg)
    with make_executor("process", workers=2) as ex:
        pooled = evaluate_cautious(AGGRESSIVE, ex, seed=1, config=cfg,
                                   progress=lambda d, t: seen.append((d, t)))
    assert serial.same_outcome(pooled)
    assert seen[-1] == (8, 8)
    # Short AGGRESSIVE episodes: the verdict is unsafe, with a named variant and event.
    assert not serial.safe and serial.failing_variant is not None
    assert serial.first_unsafe.cause == "tip_over"


def test_ray_gives_the_same_verdict(config) -> None:
    pytest.importorskip("ray")
    cfg = config.replace(episode={"duration": 2.0})
    vs = variant_design(cfg)[:2]
    serial = evaluate_cautious(CLIMB, seed=0, config=cfg, variants=vs)
    with make_executor("ray", workers=2) as ex:
        remote = evaluate_cautious(CLIMB, ex, seed=0, config=cfg, variants=vs)
    assert serial.same_outcome(remote)


def test_stop_on_unsafe_leaves_safe_variants_untouched(config) -> None:
    cfg = config.replace(episode=SHORT)
    full = evaluate_cautious(AGGRESSIVE, seed=2, config=cfg, stop_on_unsafe=False)
    gate = evaluate_cautious(AGGRESSIVE, seed=2, config=cfg, stop_on_unsafe=True)
    assert gate.safe == full.safe and gate.failing_variant == full.failing_variant
    assert gate.first_unsafe == full.first_unsafe
    for a, b in zip(full.results, gate.results, strict=True):
        if a.safe:
            assert a.same_outcome(b)
        else:
            assert b.terminated == "unsafe" and b.first_unsafe == a.first_unsafe
            assert b.sim_time <= a.sim_time


def test_staged_waves_drop_unsafe_policies_and_keep_safe_verdicts(config) -> None:
    # Short episodes: FLAT is safe in every variant, AGGRESSIVE tips over in some.
    cfg = config.replace(episode=SHORT)
    omegas, seeds = [FLAT, AGGRESSIVE], [3, 4]
    full = evaluate_cautious_batch(omegas, None, seeds, cfg, stop_on_unsafe=True)
    seen: list[tuple[int, int]] = []
    order = [7, 6, 5, 4, 3, 2, 1, 0]
    with make_executor("process", workers=2) as ex:
        staged = evaluate_cautious_staged(omegas, ex, seeds, cfg, order=order,
                                          progress=lambda d, t: seen.append((d, t)))
    serial = evaluate_cautious_staged(omegas, None, seeds, cfg, order=order)
    # The safe policy ran every variant and its verdict is the full one.
    assert staged[0].safe and staged[0].same_outcome(full[0])
    # The unsafe one stopped at the first wave that found it unsafe, in ``order``.
    unsafe_waves = [k for k in order if not full[1].results[k].safe]
    assert not full[1].safe and unsafe_waves
    assert not staged[1].safe
    ran = order[:order.index(unsafe_waves[0]) + 1]
    assert [v.name for v in staged[1].variants] == [full[1].variants[k].name
                                                    for k in sorted(ran)]
    for v, res in zip(staged[1].variants, staged[1].results, strict=True):
        k = [w.name for w in full[1].variants].index(v.name)
        assert res.same_outcome(full[1].results[k])
    assert staged[1].reward == min(r.reward for r in staged[1].results)
    # Workers do not change anything, and progress ends at the full count.
    assert all(a.same_outcome(b) for a, b in zip(serial, staged, strict=True))
    assert seen[-1] == (16, 16) and len(seen) == len(order)


def test_the_stall_screen_only_rejects_and_leaves_other_verdicts_as_they_were(config) -> None:
    # Full episodes: FLAT stalls at the pallet face in every variant (safe); the mean of
    # the shipped simulation-phase policy crosses in every variant.
    learned = load_policy(config_path("policies/pallet_sim.json")).mean()
    omegas, seeds = [FLAT, learned], [5, 6]
    order = [3, 0, 1, 2, 4, 5, 6, 7]
    with make_executor("process", workers=2) as ex:
        plain = evaluate_cautious_staged(omegas, ex, seeds, config, order=order)
        screened = evaluate_cautious_staged(omegas, ex, seeds, config, order=order,
                                            screen_stalls=True)
    assert plain[0].safe and not plain[0].screened and len(plain[0].results) == 8
    stalled = screened[0]
    # FLAT stopped after the first wave's stall: not safe, safety constraint 0, no event
    assert stalled.screened and not stalled.safe and stalled.first_unsafe is None
    assert [v.name for v in stalled.variants] == [plain[0].variants[3].name]
    assert stalled.results[0].terminated == "stall"
    assert stalled.results[0].same_outcome(plain[0].results[3])
    assert stalled.constraints[0] == 0.0
    assert stalled.constraints[1] == plain[0].results[3].constraints[1]
    assert stalled.reward == plain[0].results[3].reward
    assert stalled.summary().startswith(f"screened: stalled in variant "
                                        f"{plain[0].variants[3].name}")
    # the learned mean never stalls (it crosses in every variant): the screen leaves its
    # verdict as it was. That the verdict is safe is not asserted: its worst hard-hit peak
    # is 0.94 of the cautious limit, and 0.86-0.98 when the episode's arithmetic changes in
    # its last bit (python -m creps_ros.bench.rounding --policies learned --seeds 6
    # --cautious, a stand-in for another CPU's rounding), too close to the limit for a
    # verdict pinned across machines.
    assert not any(r.terminated == "stall" for r in plain[1].results)
    assert not screened[1].screened
    assert screened[1].same_outcome(plain[1])


def test_staged_order_must_be_a_permutation(config) -> None:
    with pytest.raises(ValueError, match="permutation"):
        evaluate_cautious_staged([FLAT], None, [0], config, order=[0, 0, 1, 2, 3, 4, 5, 6])


# ------------------------------------------------------------------ episode hooks

def _flat(**episode) -> SimConfig:
    return SimConfig().replace(terrain={"kind": "flat"},
                               episode={"duration": 1.0, "early_termination": False,
                                        **episode})


def test_noise_is_seeded_and_leaves_the_start_pose_alone() -> None:
    poses, seen = [], []
    for cfg in (_flat(), _flat(pitch_noise=0.01, height_noise=0.01),
                _flat(pitch_noise=0.01, height_noise=0.01)):
        env = SafeTraversalEpisode(cfg)
        try:
            env.reset(seed=5)
            poses.append(env.rover.origin_pose()[0])
            done = False
            while not done:
                _obs, done = env.step(0.0, 0.0)
            seen.append(env.result().traces)
        finally:
            env.close()
    assert np.array_equal(poses[0], poses[1])
    assert np.array_equal(seen[0]["pitch_seen"], seen[0]["pitch"])  # no noise: seen = true
    dp = seen[1]["pitch_seen"] - seen[1]["pitch"]
    assert 0.005 < np.std(dp) < 0.015
    dh = seen[1]["height_seen"] - seen[1]["height_ahead"]
    assert np.all(dh[:4] == dh[0]) and dh[4] != dh[0]  # held for one scan period (4 steps)
    assert np.array_equal(seen[1]["pitch_seen"], seen[2]["pitch_seen"])


def test_actuation_delay_shifts_the_flipper_response() -> None:
    angles = {}
    for delay in (0.0, 0.1):
        env = SafeTraversalEpisode(_flat(actuation_delay=delay))
        try:
            env.reset(seed=0)
            done = False
            while not done:
                _obs, done = env.step(0.5, 0.0)
            angles[delay] = env.result().traces["flipper_angles"][:, 0]
        finally:
            env.close()
    assert angles[0.0][1] > 0.01
    assert np.all(np.abs(angles[0.1][:4]) < 1e-3)  # 4 control steps of 25 ms
    np.testing.assert_allclose(angles[0.1][4:20], angles[0.0][:16], atol=0.01)


def test_base_link_pose_not_the_centre_of_mass_under_a_com_offset() -> None:
    # getBasePositionAndOrientation reports the COM (PyBullet); the episode must not.
    env = SafeTraversalEpisode(_flat().replace(rover={"com_offset": (0.03, 0.0, 0.04)}))
    try:
        env.reset(seed=0)
        origin = env.rover.origin_pose()[0]
        com = np.array(env.client.getBasePositionAndOrientation(env.rover.body_id)[0])
        placed = env.config.rover.wheel_radius + env.config.rover.belt_protrusion + 0.0005
    finally:
        env.close()
    assert origin[2] == pytest.approx(placed, abs=1e-9)
    assert com[0] - origin[0] == pytest.approx(0.03, abs=1e-3)
    assert com[2] - origin[2] == pytest.approx(0.02 + 0.04, abs=1e-3)


@pytest.mark.parametrize("omega, ending", [(FLAT, "stall"), (CLIMB, "clear")])
def test_early_termination_still_works_with_noise_and_delay(config, omega, ending) -> None:
    cfg = config.replace(episode={"pitch_noise": 0.0087, "height_noise": 0.01,
                                  "actuation_delay": 0.05})
    res = rollout(omega, seed=0, config=cfg)
    assert res.terminated == ending and res.sim_time < 15.0
    assert math.isfinite(res.reward)
