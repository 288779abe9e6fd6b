"""Simulator benchmark: ``python -m creps_ros.bench.sim [--baseline DIR]``.

What the simulation phase costs, in parts (each can be skipped with ``--skip``):

* ``rollouts``: one 30 s rollout with early termination of the reference policies
  (climb, stall, tip_over), one core, median wall time;
* ``verdict``: one gate verdict (every variant, stop at the first unsafe event) of the
  climbing policy on a warm 2-worker process pool;
* ``phase``: the simulation phase as the learner runs it (``CautiousEvaluator``'s
  ``evaluate_batch``) on ``--samples`` policies drawn from the default initial policy
  (mean 0, std 1 / 0.5, config/creps.yaml ``demo``), 2 workers: mean wall time per
  cautious sample, how the variant rollouts ended, and where the stalls' time goes;
* ``scaling``: wall time of that batch against batch size and executor / workers;
* ``step``: where one physics step's time goes (contacts, collision detection, the
  solver's iterations, the belt reset) on flat ground, at the pallet face and on the deck,
  and the share of a rollout spent in ``stepSimulation`` (this checkout only);
* ``floor``: the cost of a physics step against its contact points over a mix of
  rollouts (a linear fit), and what the speed targets would leave for one step, given the
  rollouts' and the phase's figures of the same run (this checkout only);
* ``solver``: fewer solver iterations on a mix of policies x the gate's variants: wall
  and simulated time, and every outcome that changes (this checkout only).

Every measurement runs in a fresh Python process that imports ``creps_ros`` from this
checkout, or with ``--baseline DIR`` (e.g. a git worktree of an older commit) also from
DIR, alternating new / baseline, so both see the same machine load; ratios are new /
baseline.  ``--json FILE`` keeps every figure.  Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

#: Measured in a child process with ``python -c``: only API that older checkouts have
#: too (``rollout``, ``evaluate_cautious``, ``make_executor``, ``CautiousEvaluator``).
WORKER = r'''
import json, statistics, sys, time
import numpy as np
from creps_ros.sim.config import load_config
from creps_ros.sim.episode import rollout
case = json.loads(sys.argv[1])
POLICIES = {"climb": [0.0, 3.0, 0.5, 0.0, 0.0, 0.0], "stall": [0.0] * 6,
            "tip_over": [-3.0, 0.0, 0.6, -3.0, 0.0, 0.0]}
out = {}
if case["kind"] == "rollout":
    cfg = load_config()
    omega = np.array(POLICIES[case["policy"]])
    rollout(omega, seed=0, config=cfg)  # first world build of this process
    walls = []
    for _ in range(case["repeat"]):
        w0 = time.perf_counter()
        res = rollout(omega, seed=0, config=cfg)
        walls.append(time.perf_counter() - w0)
    out = {"walls": walls, "sim_time": res.sim_time, "reward": res.reward,
           "safe": bool(res.safe), "terminated": None if res.terminated is None
           else str(res.terminated)}
elif case["kind"] == "verdict":
    from creps_ros.sim.cautious import evaluate_cautious
    from creps_ros.sim.executors import make_executor
    cfg = load_config()
    with make_executor("process", workers=2) as pool:
        pool.map(abs, [0, 1])  # workers up: a gate keeps its pool
        evaluate_cautious(POLICIES["climb"], pool, seed=0, config=cfg, stop_on_unsafe=True)
        walls = []
        for _ in range(case["repeat"]):
            w0 = time.perf_counter()
            v = evaluate_cautious(POLICIES["climb"], pool, seed=0, config=cfg,
                                  stop_on_unsafe=True)
            walls.append(time.perf_counter() - w0)
    out = {"walls": walls, "safe": bool(v.safe), "reward": v.reward}
elif case["kind"] == "phase":
    from creps_ros.safety.evaluator import CautiousEvaluator
    rng = np.random.default_rng(case["seed"])
    std = np.array([1.0, 1.0, 0.5, 1.0, 1.0, 0.5])
    omegas = list(rng.standard_normal((case["pool"], 6)) * std)[:case["samples"]]
    with CautiousEvaluator(obstacle="pallet", executor=case["executor"],
                           workers=case["workers"]) as ev:
        ev._executor.map(json.dumps, [0, 1])  # workers up (a Python function: Ray needs one)
        w0 = time.perf_counter()
        screen = {"screen_stalls": True} if case.get("screen") else {}
        rewards, cons = ev.evaluate_batch(omegas, **screen)
        wall = time.perf_counter() - w0
        rows = []
        for v in getattr(ev, "last_verdicts", None) or []:
            for var, r in zip(v.variants, v.results):
                rows.append([var.name, None if r.terminated is None else str(r.terminated),
                             r.sim_time, r.wall_time])
    out = {"wall": wall, "samples": len(omegas), "mean_reward": float(np.mean(rewards)),
           "safe_fraction": float(np.mean(cons[:, 0])), "rollouts": rows}
elif case["kind"] == "step":
    # Where the time of one physics step goes, at three moments of one episode.
    from creps_ros.core.flipper_policy import LinearFlipperPolicy
    from creps_ros.sim.episode import SafeTraversalEpisode
    cfg = load_config()
    limits = {"front_limits": cfg.rover.flipper_limits, "rear_limits": cfg.rover.flipper_limits}
    env = SafeTraversalEpisode(cfg.replace(episode={"early_termination": False}))
    n = case["steps"]

    def per_step(fn):
        runs = []
        for _ in range(5):
            state = env.client.saveState()
            w0 = time.perf_counter()
            for _ in range(n):
                fn()
            runs.append((time.perf_counter() - w0) / n * 1e6)
            env.client.restoreState(state)
            env.client.removeState(state)
        return statistics.median(runs)

    def full():
        env.client.stepSimulation()
        env.rover.recentre_belts()

    for label, name, t_at in (("flat ground", "stall", 1.0), ("at the face", "stall", 5.0),
                              ("on the deck", "climb", 7.0)):
        pol = LinearFlipperPolicy(np.array(POLICIES[name]), **limits)
        obs = env.reset(seed=0)
        while env.time < t_at:
            cmd = pol.command(obs.pitch, obs.height_ahead)
            obs, _ = env.step(cmd.front, cmd.rear)
        c = env.client
        row = {"contacts": len(c.getContactPoints(bodyA=env.rover.body_id)),
               "step": per_step(full), "collision": per_step(c.performCollisionDetection),
               "recentre": per_step(env.rover.recentre_belts)}
        c.setPhysicsEngineParameter(numSolverIterations=1)
        row["step_1_iteration"] = per_step(full)
        c.setPhysicsEngineParameter(numSolverIterations=cfg.physics.solver_iterations)
        out[label] = row

    class Timed(SafeTraversalEpisode):
        """Adds up the wall time spent inside stepSimulation."""
        inside = 0.0

        def reset(self, *a, **k):
            o = super().reset(*a, **k)
            raw = self._step_sim

            def step_sim():
                w0 = time.perf_counter()
                raw()
                Timed.inside += time.perf_counter() - w0
            self._step_sim = step_sim
            return o

    timed = Timed(cfg)
    pol = LinearFlipperPolicy(np.array(POLICIES["climb"]), **limits)
    timed.run_policy(pol, seed=0)
    Timed.inside = 0.0
    w0 = time.perf_counter()
    timed.run_policy(pol, seed=0)
    out["rollout_share"] = Timed.inside / (time.perf_counter() - w0)
elif case["kind"] == "floor":
    # Every physics step of a mix of rollouts: its wall time inside stepSimulation and the
    # contact points it left, for a fit of step cost against contact count.
    import pybullet as pb
    from creps_ros.core.flipper_policy import LinearFlipperPolicy
    from creps_ros.sim.episode import SafeTraversalEpisode
    cfg = load_config()
    limits = {"front_limits": cfg.rover.flipper_limits, "rear_limits": cfg.rover.flipper_limits}
    rng = np.random.default_rng(case["seed"])
    std = np.array([1.0, 1.0, 0.5, 1.0, 1.0, 0.5])
    mix = [("climb", np.array(POLICIES["climb"]))] + [
        (f"draw {i}", rng.standard_normal(6) * std) for i in range(case["policies"])]
    steps = []

    class Counted(SafeTraversalEpisode):
        def reset(self, *a, **k):
            o = super().reset(*a, **k)
            raw, body, cid = self._step_sim, self.rover.body_id, self.client._client

            def step_sim():
                w0 = time.perf_counter()
                raw()
                w = time.perf_counter() - w0
                steps.append((len(pb.getContactPoints(body, physicsClientId=cid)), w))
            self._step_sim = step_sim
            return o

    env = Counted(cfg)
    env.run_policy(LinearFlipperPolicy(mix[0][1], **limits), seed=0)  # warm-up
    per_policy = {}
    n_contacts, walls = [], []
    for name, omega in mix:
        steps.clear()
        w0 = time.perf_counter()
        res = env.run_policy(LinearFlipperPolicy(omega, **limits), seed=0)
        wall = time.perf_counter() - w0
        inside = sum(w for _, w in steps)
        per_policy[name] = {"wall": wall, "inside": inside, "steps": len(steps),
                            "sim_time": res.sim_time}
        n_contacts += [n for n, _ in steps]
        walls += [w for _, w in steps]
    out = {"contacts": n_contacts, "step_us": [1e6 * w for w in walls],
           "policies": per_policy, "rate_hz": cfg.physics.rate_hz}
elif case["kind"] == "solver":
    # Solver iterations on a mix of policies x the gate's variants: wall, simulated time,
    # and whether any outcome changes (fewer iterations is a model change).
    from creps_ros.sim.cautious import variant_design, variant_seed
    cfg = load_config()
    rng = np.random.default_rng(case["seed"])
    std = np.array([1.0, 1.0, 0.5, 1.0, 1.0, 0.5])
    rows = []
    for i in range(case["policies"]):
        omega = rng.standard_normal(6) * std
        for vi, v in enumerate(variant_design(cfg)):
            c = v.apply(cfg).replace(physics={"solver_iterations": case["iterations"]})
            w0 = time.perf_counter()
            r = rollout(omega, seed=variant_seed(i, vi), config=c)
            rows.append([bool(r.safe), None if r.first_unsafe is None else r.first_unsafe.cause,
                         None if r.terminated is None else str(r.terminated), r.reward,
                         r.sim_time, time.perf_counter() - w0])
    out = {"rows": rows}
print("RESULT " + json.dumps(out))
'''

ROOT = Path(__file__).resolve().parents[2]


def measure(case: dict, root: Path) -> dict:
    """Run one case in a child process importing ``creps_ros`` from ``root``."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(root), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    proc = subprocess.run([sys.executable, "-c", WORKER, json.dumps(case)], env=env,
                          capture_output=True, text=True, cwd=root)
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[len("RESULT "):])
    raise RuntimeError(f"benchmark child failed for {case} in {root}:\n{proc.stderr[-2000:]}")


def paired(case: dict, roots: dict[str, Path], rounds: int) -> dict[str, list[dict]]:
    """``rounds`` child runs per checkout, alternating (new, baseline, new, ...)."""
    got: dict[str, list[dict]] = {k: [] for k in roots}
    for _ in range(rounds):
        for label, root in roots.items():
            got[label].append(measure(case, root))
    return got


def _ratio(new: float, base: float | None) -> str:
    return f"{new / base:6.2f}" if base else "     -"


def _fmt(x: float | None, spec: str = "8.3f") -> str:
    return format(x, spec) if x is not None else " " * (int(spec.split(".")[0]) - 1) + "-"


def bench_rollouts(roots: dict[str, Path], rounds: int, repeat: int, report: dict) -> None:
    print(f"\none 30 s rollout with early termination, one core, median of {rounds} x "
          f"{repeat} [s]")
    print(f"{'policy':10s} {'new':>8s} {'baseline':>8s} {'ratio':>6s}  outcome (new | baseline)")
    for name in ("climb", "stall", "tip_over"):
        got = paired({"kind": "rollout", "policy": name, "repeat": repeat}, roots, rounds)
        med = {k: statistics.median(w for r in v for w in r["walls"]) for k, v in got.items()}
        desc = {k: f"{v[0]['terminated']} at {v[0]['sim_time']:.1f} s, R {v[0]['reward']:.3f}"
                f"{'' if v[0]['safe'] else ' unsafe'}" for k, v in got.items()}
        base = med.get("baseline")
        print(f"{name:10s} {med['new']:8.3f} {_fmt(base)} {_ratio(med['new'], base)}  "
              f"{desc['new']} | {desc.get('baseline', '-')}")
        report.setdefault("rollouts", {})[name] = {"median": med, "outcome": desc}


def bench_verdict(roots: dict[str, Path], rounds: int, repeat: int, report: dict) -> None:
    print(f"\ngate verdict of the climbing policy, every variant, 2 workers, median of "
          f"{rounds} x {repeat} [s]")
    got = paired({"kind": "verdict", "repeat": repeat}, roots, rounds)
    med = {k: statistics.median(w for r in v for w in r["walls"]) for k, v in got.items()}
    base = med.get("baseline")
    print(f"{'new':>8s} {'baseline':>8s} {'ratio':>6s}")
    print(f"{med['new']:8.3f} {_fmt(base)} {_ratio(med['new'], base)}   "
          f"safe {got['new'][0]['safe']}, reward {got['new'][0]['reward']:.3f}")
    report["verdict"] = {"median": med}


def _breakdown(rows: list[list]) -> None:
    """How the variant rollouts of a batch ended, and what the stalls cost, per variant."""
    if not rows:
        return
    print(f"\n{'variant':14s} {'rollouts':>8s} {'clear':>6s} {'stall':>6s} {'unsafe':>6s} "
          f"{'full':>5s} {'stall stop [s]':>15s} {'stall wall [s]':>15s} {'CPU share':>9s}")
    total_cpu = sum(r[3] for r in rows) or 1.0
    for name in sorted({r[0] for r in rows}, key=[r[0] for r in rows].index):
        mine = [r for r in rows if r[0] == name]
        stalls = [r for r in mine if r[1] == "stall"]
        count = {k: sum(1 for r in mine if r[1] == k) for k in ("clear", "stall", "unsafe")}
        full = sum(1 for r in mine if r[1] is None)
        stop = statistics.mean(r[2] for r in stalls) if stalls else None
        wall = statistics.mean(r[3] for r in stalls) if stalls else None
        share = sum(r[3] for r in mine) / total_cpu
        print(f"{name:14s} {len(mine):8d} {count['clear']:6d} {count['stall']:6d} "
              f"{count['unsafe']:6d} {full:5d} {_fmt(stop, '15.2f')} {_fmt(wall, '15.3f')} "
              f"{share:9.0%}")
    stalls = [r for r in rows if r[1] == "stall"]
    if stalls:
        stops = sorted(r[2] for r in stalls)
        share = sum(r[3] for r in stalls) / total_cpu
        print(f"stalls: {len(stalls)} of {len(rows)} rollouts, {share:.0%} of "
              f"the rollout CPU time; stop at {stops[0]:.1f} / "
              f"{statistics.median(stops):.1f} / {stops[-1]:.1f} s (min / median / max)")


def bench_phase(roots: dict[str, Path], samples: int, base_samples: int, seed: int,
                report: dict, screen: bool = False) -> None:
    print(f"\nsimulation phase as the learner runs it: {samples} samples of the default "
          f"initial policy (seed {seed}), 2 workers")
    rows = {}
    case = {"kind": "phase", "pool": samples, "seed": seed, "executor": "process",
            "workers": 2}
    for label, root in roots.items():
        n = samples if label == "new" else min(samples, base_samples)
        rows[label] = measure({**case, "samples": n}, root)
    if screen:
        rows["new, screen"] = measure({**case, "samples": samples, "screen": True}, ROOT)
    print(f"{'':12s} {'samples':>7s} {'wall [s]':>9s} {'per sample [s]':>15s} "
          f"{'mean reward':>11s} {'safe':>5s}")
    for label, r in rows.items():
        extra = "" if r["samples"] == samples else f"  (the first {r['samples']} of them)"
        print(f"{label:12s} {r['samples']:7d} {r['wall']:9.1f} {r['wall'] / r['samples']:15.3f} "
              f"{r['mean_reward']:11.3f} {r['safe_fraction']:5.2f}{extra}")
    if "baseline" in rows:
        a, b = (rows[k]["wall"] / rows[k]["samples"] for k in ("new", "baseline"))
        print(f"ratio per sample: {a / b:.3f} (baseline / new = {b / a:.1f}x)")
    if screen:
        a, b = (rows[k]["wall"] / rows[k]["samples"] for k in ("new, screen", "new"))
        print(f"with the stall screen (cautious.screen_stalls; a stalled sample counts as not "
              f"safe): {a / b:.3f} of the time per sample")
    _breakdown(rows["new"]["rollouts"])
    if screen:
        print("\nwith the stall screen:")
        _breakdown(rows["new, screen"]["rollouts"])
    report["phase"] = {k: {kk: vv for kk, vv in v.items() if kk != "rollouts"}
                       for k, v in rows.items()}
    report["phase"]["new"]["sim_seconds"] = sum(r[2] for r in rows["new"]["rollouts"])
    report["phase"]["new"]["rollout_cpu"] = sum(r[3] for r in rows["new"]["rollouts"])


def bench_scaling(sizes: list[int], executors: list[str], seed: int, report: dict) -> None:
    print("\nwall time of one simulation-phase batch [s] (per sample in brackets)")
    print(f"{'samples':>7s} " + " ".join(f"{e:>16s}" for e in executors))
    table: dict[str, dict[str, float]] = {}
    pool = max(sizes)
    for n in sizes:
        cells = []
        for spec in executors:
            kind, _, workers = spec.partition(":")
            r = measure({"kind": "phase", "samples": n, "pool": pool, "seed": seed,
                         "executor": kind, "workers": int(workers or 2)}, ROOT)
            table.setdefault(spec, {})[str(n)] = r["wall"]
            cells.append(f"{r['wall']:8.1f} ({r['wall'] / n:5.2f})")
        print(f"{n:7d} " + " ".join(f"{c:>16s}" for c in cells), flush=True)
    report["scaling"] = table


def bench_step(steps: int, report: dict) -> None:
    r = measure({"kind": "step", "steps": steps}, ROOT)
    print(f"\nwhere a physics step goes (this checkout), median of 5 x {steps} steps [us]")
    print(f"{'moment':12s} {'contacts':>8s} {'step':>7s} {'1 iteration':>11s} "
          f"{'collision':>9s} {'belt reset':>10s}")
    for label in ("flat ground", "at the face", "on the deck"):
        row = r[label]
        print(f"{label:12s} {row['contacts']:8d} {row['step']:7.0f} "
              f"{row['step_1_iteration']:11.0f} {row['collision']:9.0f} {row['recentre']:10.1f}")
    print(f"share of a crossing rollout's wall time inside stepSimulation: "
          f"{r['rollout_share']:.0%}")
    report["step"] = r


def fit_step_cost(contacts: list[int], step_us: list[float]) -> tuple[float, float]:
    """Least-squares fit step_us = floor + per_contact * contacts: (floor, per_contact)."""
    import numpy as np

    n = np.asarray(contacts, dtype=float)
    a = np.column_stack([np.ones_like(n), n])
    (floor, per_contact), *_ = np.linalg.lstsq(a, np.asarray(step_us, dtype=float), rcond=None)
    return float(floor), float(per_contact)


def step_budget(target_cpu: float, current_cpu: float, inside_share: float, steps: int,
                floor_us: float, per_contact_us: float) -> tuple[float, float]:
    """What a target of ``target_cpu`` seconds leaves for one physics step, and the contact
    points that buys under the fit: (step budget [us], contact points).  The time outside
    ``stepSimulation`` (``current_cpu`` x (1 - ``inside_share``)) is taken as it is today,
    so the budget is what the physics may cost if nothing else changes."""
    outside = current_cpu * (1.0 - inside_share)
    budget_us = 1e6 * (target_cpu - outside) / steps
    return budget_us, (budget_us - floor_us) / per_contact_us


def bench_floor(policies: int, seed: int, report: dict) -> None:
    """Step cost against contact points over a mix of rollouts, and what the speed targets
    (0.4x the baseline's crossing rollout, 1.0 s per cautious sample) would leave for a
    physics step: the evidence of where PyBullet's floor is."""
    import numpy as np

    r = measure({"kind": "floor", "policies": policies, "seed": seed}, ROOT)
    floor, per_contact = fit_step_cost(r["contacts"], r["step_us"])
    n = np.asarray(r["contacts"])
    us = np.asarray(r["step_us"])
    print(f"\nphysics step cost against contact points (this checkout): the climb and "
          f"{policies} draws of the default initial policy (seed {seed}), "
          f"{len(n)} steps, one core")
    print(f"fit: step = {floor:.1f} us + {per_contact:.2f} us x contact points; contact "
          f"points min / median / max {n.min()} / {np.median(n):.0f} / {n.max()}")
    print(f"{'contact points':>14s} {'steps':>6s} {'median step [us]':>16s}")
    for lo, hi in ((0, 3), (4, 7), (8, 11), (12, 15), (16, 19), (20, 99)):
        m = (n >= lo) & (n <= hi)
        if m.any():
            label = f"{lo}-{hi}" if hi < 99 else f">= {lo}"
            print(f"{label:>14s} {int(m.sum()):6d} {np.median(us[m]):16.0f}")
    pol = r["policies"]
    share = {k: v["inside"] / v["wall"] for k, v in pol.items()}
    mix_share = sum(v["inside"] for v in pol.values()) / sum(v["wall"] for v in pol.values())
    print(f"share inside stepSimulation: climb {share['climb']:.0%}, the whole mix "
          f"{mix_share:.0%}")
    out = {"floor_us": floor, "per_contact_us": per_contact,
           "median_contacts": float(np.median(n)), "climb_share": share["climb"],
           "mix_share": mix_share, "budgets": {}}
    base = report.get("rollouts", {}).get("climb", {}).get("median", {}).get("baseline")
    if base:
        new = report["rollouts"]["climb"]["median"]["new"]
        args = (0.4 * base, new, share["climb"], pol["climb"]["steps"], floor, per_contact)
        budget, k = step_budget(*args)
        bare, k_bare = step_budget(*args[:2], 1.0, *args[3:])
        print(f"crossing rollout at 0.4x the baseline ({0.4 * base:.3f} s of {new:.3f} s): "
              f"{budget:.0f} us per physics step, i.e. {k:.1f} contact points; with nothing "
              f"outside stepSimulation {bare:.0f} us, {k_bare:.1f} contact points")
        out["budgets"]["rollout"] = {"target_s": 0.4 * base, "step_us": budget, "contacts": k,
                                     "bare_step_us": bare, "bare_contacts": k_bare}
    phase = report.get("phase", {}).get("new")
    if phase and phase.get("sim_seconds"):
        steps = round(phase["sim_seconds"] * r["rate_hz"])
        args = (2.0 * phase["samples"], phase["rollout_cpu"], mix_share, steps, floor,
                per_contact)
        budget, k = step_budget(*args)
        bare, k_bare = step_budget(*args[:2], 1.0, *args[3:])
        print(f"simulation phase at 1.0 s per sample on 2 workers ({2.0 * phase['samples']:.0f}"
              f" CPU s of {phase['rollout_cpu']:.0f}, {steps} steps): {budget:.0f} us per "
              f"physics step, i.e. {k:.1f} contact points; with nothing outside "
              f"stepSimulation {bare:.0f} us, {k_bare:.1f} contact points")
        out["budgets"]["phase"] = {"steps": steps, "step_us": budget, "contacts": k,
                                   "bare_step_us": bare, "bare_contacts": k_bare}
    report["floor"] = out


def bench_solver(policies: int, iterations: list[int], seed: int, report: dict) -> None:
    """The same policies, seeds and variants at each solver iteration count, each count in
    its own child process, one after the other."""
    print(f"\nsolver iterations on {policies} policies of the default initial policy x the "
          f"gate's variants (seed {seed}), one core")
    got = {}
    for it in iterations:
        got[it] = measure({"kind": "solver", "policies": policies, "iterations": it,
                           "seed": seed}, ROOT)["rows"]
    ref = got[iterations[0]]
    print(f"{'iterations':>10s} {'wall [s]':>9s} {'sim [s]':>8s} {'ms per sim s':>12s} "
          f"{'safety flips':>12s} {'event changes':>13s} {'ending changes':>14s} "
          f"{'max |dR|':>8s}")
    for it, rows in got.items():
        wall = sum(x[5] for x in rows)
        sim = sum(x[4] for x in rows)
        flips = sum(a[0] != b[0] for a, b in zip(ref, rows, strict=True))
        events = sum(a[1] != b[1] for a, b in zip(ref, rows, strict=True))
        ends = sum(a[2] != b[2] for a, b in zip(ref, rows, strict=True))
        d_r = max(abs(a[3] - b[3]) for a, b in zip(ref, rows, strict=True))
        print(f"{it:10d} {wall:9.1f} {sim:8.0f} {1e3 * wall / sim:12.1f} {flips:12d} "
              f"{events:13d} {ends:14d} {d_r:8.3f}")
    report["solver"] = {str(k): v for k, v in got.items()}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", type=Path, help="an older checkout to compare with")
    ap.add_argument("--rounds", type=int, default=3, help="child processes per checkout")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per child")
    ap.add_argument("--samples", type=int, default=150, help="simulation-phase batch")
    ap.add_argument("--baseline-samples", type=int, default=150,
                    help="the baseline runs the first this many of the batch")
    ap.add_argument("--seed", type=int, default=1, help="seed of the sample draws")
    ap.add_argument("--phase-screen", action="store_true",
                    help="also measure the phase with the stall screen (this checkout)")
    ap.add_argument("--scaling", default="16,32,64,128,256,512", help="batch sizes")
    ap.add_argument("--scaling-executors", default="process:1,process:2,ray:2",
                    help="executor:workers list")
    ap.add_argument("--steps", type=int, default=480, help="physics steps per step timing")
    ap.add_argument("--floor-policies", type=int, default=12,
                    help="draws of the default initial policy in the step-cost fit")
    ap.add_argument("--solver-policies", type=int, default=12,
                    help="policies of the solver-iteration comparison (x 8 variants)")
    ap.add_argument("--solver-iterations", default="20,10",
                    help="solver iteration counts to compare (the first is the reference)")
    ap.add_argument("--skip", default="",
                    help="comma list of rollouts,verdict,phase,scaling,step,floor,solver")
    ap.add_argument("--json", type=Path, help="write every figure here")
    args = ap.parse_args(argv)
    skip = set(filter(None, args.skip.split(",")))
    roots = {"new": ROOT}
    if args.baseline is not None:
        roots["baseline"] = args.baseline.resolve()
    print(f"checkouts: new {ROOT}" + (f", baseline {roots['baseline']}"
                                      if "baseline" in roots else ""))
    report: dict = {"argv": sys.argv[1:]}
    if "rollouts" not in skip:
        bench_rollouts(roots, args.rounds, args.repeat, report)
    if "verdict" not in skip:
        bench_verdict(roots, args.rounds, args.repeat, report)
    if "phase" not in skip:
        bench_phase(roots, args.samples, args.baseline_samples, args.seed, report,
                    args.phase_screen)
    if "scaling" not in skip:
        bench_scaling([int(s) for s in args.scaling.split(",")],
                      args.scaling_executors.split(","), args.seed, report)
    if "step" not in skip:
        bench_step(args.steps, report)
    if "floor" not in skip:
        bench_floor(args.floor_policies, args.seed, report)
    if "solver" not in skip:
        bench_solver(args.solver_policies,
                     [int(x) for x in args.solver_iterations.split(",")], args.seed, report)
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
