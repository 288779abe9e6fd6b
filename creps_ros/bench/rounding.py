"""How far the simulator's figures move when its arithmetic changes in the last bit.

    python -m creps_ros.bench.rounding [--policies climb,flat,aggressive] [--seeds 0,1]
        [--draws 8] [--cautious] [--workers 2]

A stand-in for another CPU's rounding: the same episodes with gravity scaled by
1 + d for tiny d (+-1e-13, +-3e-13, +-1e-12, ... : far below anything the physics can
feel, but a different rounding from the first step on, which the contacts amplify). On one
machine an episode is bit-identical for the same seed (test/sim/test_determinism.py);
across machines only what holds over such draws can be pinned by a test. Prints, per policy
and seed, the outcomes seen and the range of reward, peak tilt and peak hit; with
``--cautious`` the cautious verdict (the gate's variants) and the worst variant's margins
(peak / cautious limit) instead. Policies: the references of ``creps_ros.sim.references``,
``learned`` (the mean of config/policies/pallet_sim.json) or six comma-free numbers joined
by ``/``.
"""

from __future__ import annotations

import argparse

import numpy as np

from creps_ros.sim.config import SimConfig, load_config

#: the relative changes of gravity, in the order they are drawn (d = 0 first)
DELTAS = (0.0, 1e-13, -1e-13, 3e-13, -3e-13, 1e-12, -1e-12, 4e-12, -4e-12, 1.6e-11, -1.6e-11)


def policy(name: str) -> np.ndarray:
    """A reference policy by name, ``learned``, or ``a/b/c/d/e/f``."""
    from creps_ros.sim import references

    if name == "learned":
        from creps_ros.common.resources import config_path
        from creps_ros.core.policies import load_policy

        return np.asarray(load_policy(config_path("policies/pallet_sim.json")).mean())
    if "/" in name:
        return np.array([float(x) for x in name.split("/")])
    return np.asarray(getattr(references, name.upper()), dtype=float)


def perturbed(config: SimConfig, delta: float) -> SimConfig:
    """``config`` with gravity scaled by ``1 + delta``."""
    return config.replace(physics={"gravity": config.physics.gravity * (1.0 + delta)})


def rollout_task(task: tuple[tuple[float, ...], int, float]) -> dict:
    """One episode of (omega, seed, delta): its outcome and figures."""
    from creps_ros.sim.episode import rollout

    omega, seed, delta = task
    r = rollout(np.array(omega), seed=seed, config=perturbed(load_config(), delta))
    return {"safe": r.safe, "terminated": r.terminated, "reward": r.reward,
            "cause": None if r.first_unsafe is None else r.first_unsafe.cause,
            "tilt_deg": r.peaks["tilt_deg"], "hit": r.peaks["hit"]}


def cautious_task(omega: tuple[float, ...], seed: int, delta: float,
                  executor: object | None = None) -> dict:
    """The cautious verdict of (omega, seed) with gravity scaled by 1 + delta."""
    from creps_ros.sim.cautious import evaluate_cautious

    v = evaluate_cautious(np.array(omega), executor, seed, perturbed(load_config(), delta))
    return {"safe": v.safe, "failing_variant": v.failing_variant,
            "tilt": v.margins["tilt"], "hit": v.margins["hit"]}


def spread(rows: list[dict], keys: tuple[str, ...]) -> str:
    """``key lo-hi`` for each key over the rows."""
    return ", ".join(f"{k} {min(r[k] for r in rows):.4g}-{max(r[k] for r in rows):.4g}"
                     for k in keys)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policies", default="climb,flat,aggressive")
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--draws", type=int, default=8, help=f"at most {len(DELTAS)}")
    ap.add_argument("--cautious", action="store_true")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    from creps_ros.sim.executors import make_executor

    deltas = DELTAS[:max(1, min(args.draws, len(DELTAS)))]
    out: dict = {}
    with make_executor("process" if args.workers > 1 else "serial", args.workers) as ex:
        for name in args.policies.split(","):
            omega = tuple(policy(name).tolist())
            for seed in (int(s) for s in args.seeds.split(",")):
                if args.cautious:
                    rows = [cautious_task(omega, seed, d, ex) for d in deltas]
                    seen = sorted({(r["safe"], r["failing_variant"]) for r in rows},
                                  key=repr)
                    keys: tuple[str, ...] = ("tilt", "hit")
                else:
                    rows = ex.map(rollout_task, [(omega, seed, d) for d in deltas])
                    seen = sorted({(r["safe"], r["terminated"], r["cause"]) for r in rows},
                                  key=repr)
                    keys = ("reward", "tilt_deg", "hit")
                out[(name, seed)] = rows
                print(f"{name} seed {seed}, {len(rows)} draws: outcomes {seen}; "
                      f"{spread(rows, keys)}", flush=True)
    return out


if __name__ == "__main__":
    main()
