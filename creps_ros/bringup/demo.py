"""``make demo``: the paper's real phase (Table I) on the embedded robot, recorded to a bag.

Starts sim_rover (the stated real world of config/real_world.yaml: outside the gate's
model family), flipper_controller, safety_gate and learner as real processes on their own
ROS domain, plus bag_record on every topic; sim_rover and the controller run in lock-step
(:mod:`creps_ros.sim.lockstep`: the same seed gives the same episodes however busy the
machine is; ``--free-running``: sim_rover's wall-clock timer). The learner starts from the
policy converged in the cautious simulator (``config/policies/pallet_sim.json``;
``--sim-phase`` learns one in the graph first instead). Then, as an operator would:

1. batch 0: ``~/request_policy`` (sample, gate, resample while unsafe, activate) and a
   ``~/run_episode`` goal (30 s over the pallet on sim_rover) until ``--episodes`` certified
   candidates have run: the simulator's policy on the robot;
2. ``~/update`` on those real episodes only; a new batch from the new policy; ``--iterations``
   times;
3. Table I: one row per batch (kind, converged, mean reward +- std, episodes), the
   candidates sampled / rejected by the gate / executed, unsafe executions on the robot,
   and the audit: how many executed episodes carried a certificate that verifies, counted
   from the bag. Written to ``table1.md`` and ``table1.json``, with ``learning_curve.png``
   and before/after contact sheets of the starting and final policy means on the robot.
   Each real update's record (eta, the KL of the weights and of the policy, the mean shift
   in old-policy standard deviations, the reward noise used, whether the step was cut and
   why) is in ``table1.json``; the policy after each update is saved in the policy format
   as ``policies/update_<k>.json`` (``--initial-policy`` runs it again).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from creps_ros_interfaces.action import LearnInSim
from creps_ros_interfaces.msg import EpisodeRecord as EpisodeRecordMsg

from creps_ros.bringup.client import GraphClient
from creps_ros.bringup.graph import graph
from creps_ros.bringup.runner import GraphProcesses, prepare_key
from creps_ros.common.resources import resolve_path, share_directory
from creps_ros.learning.real_episode import is_shielded
from creps_ros.nodes.fields import constraint_vector

#: sim_rover's scans per simulated second: enough for the map at 0.3 m/s, and the octomap
#: updates are the controller's main cost when the simulator runs faster than real time
SCAN_RATE = 5.0
#: after a reset sim_rover settles this long and the learner waits as long [sim s] (lock-step
#: holds time there until the learner's first drive command: both must be equal)
SETTLE_TIME = 0.5
#: lock-step: the controller's sensor-to-actuation latency sim_rover applies [sim s] (one
#: control step; the world's own actuation delay comes on top)
COMMAND_LATENCY = 0.025

#: the demo's ROS domain: below the tests' 20..169 (test/nodes/harness.py) and the benches'
#: 170..232, so that a test suite run at the same time never shares its graph
DEMO_DOMAIN = 15

#: lock-step: how long the demo waits for a verdict, an activation, an episode or an
#: update [wall s]. Only the machine's speed decides how long those take, so no wall-clock
#: deadline may decide the outcome: the waits end early only when a node of the graph exits
#: (the operator's client stops waiting at once). Free-running keeps the defaults.
LOCKSTEP_WAIT = 24 * 3600.0

#: A batch's update counts as converged when it moves the policy mean by less than this
#: many of the policy's standard deviations in every parameter.
CONVERGED_STEP = 0.5


def _wait(args: argparse.Namespace, free_running: float) -> float:
    """How long to wait for an answer of the graph [wall s] (see LOCKSTEP_WAIT)."""
    return free_running if args.free_running else LOCKSTEP_WAIT


def _stop_recorder(recorder: subprocess.Popen | None) -> None:
    if recorder is None:
        return
    recorder.send_signal(signal.SIGINT)
    try:
        recorder.wait(30)
    except subprocess.TimeoutExpired:
        recorder.kill()


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="creps_ros demo", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/demo"))
    ap.add_argument("--initial-policy", default="policies/pallet_sim.json",
                    help="starting policy file (a path or relative to the package's config/)")
    ap.add_argument("--iterations", type=int, default=2, help="real-phase CREPS updates")
    ap.add_argument("--episodes", type=int, default=10,
                    help="certified episodes per batch (the paper: 10)")
    ap.add_argument("--max-candidates", type=int, default=60,
                    help="give up a batch after this many candidates")
    ap.add_argument("--sim-phase", action="store_true",
                    help="learn the starting policy in the graph first (learn_in_sim from "
                         "the learner's initial_mean / initial_std) instead of the file")
    ap.add_argument("--sim-iterations", type=int, default=10)
    ap.add_argument("--sim-samples", type=int, default=150)
    ap.add_argument("--episode-duration", type=float, default=30.0,
                    help="sim seconds per episode (the paper: 30)")
    ap.add_argument("--full-episodes", action="store_true",
                    help="run every episode for its whole duration (default: an episode "
                         "ends once the robot has crossed, the rest counted at its speed)")
    ap.add_argument("--real-time-factor", type=float, default=3.0,
                    help="simulated seconds per wall second (lock-step: at most)")
    ap.add_argument("--free-running", action="store_true",
                    help="sim_rover on a wall-clock timer instead of lock-step: the "
                         "controller's latency is then its wall-clock latency x the real-time "
                         "factor reached, and the outcome depends on the machine's load")
    ap.add_argument("--world", choices=("real", "draw", "nominal"), default="real",
                    help="what sim_rover is (config/real_world.yaml by default)")
    ap.add_argument("--seed", type=int, default=7, help="sim_rover's seed (its pallet, starts)")
    ap.add_argument("--learner-seed", type=int, default=1)
    ap.add_argument("--domain-id", type=int, default=DEMO_DOMAIN,
                    help=f"ROS domain of the graph (default {DEMO_DOMAIN}: outside the 20..169 "
                         f"the tests use, so a test run never joins a demo)")
    ap.add_argument("--no-bag", action="store_true")
    ap.add_argument("--no-render", action="store_true", help="skip the contact sheets")
    return ap


def _terminated(signum: int, _frame: object) -> None:
    """SIGTERM (a supervisor, ``kill``): leave through the clean-up, as Ctrl-C does."""
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _terminated)
    for name in ("iterations", "episodes", "max_candidates"):
        if getattr(args, name) < (0 if name == "iterations" else 1):
            _parser().error(f"--{name.replace('_', '-')} is too small")
    out = args.out.resolve()
    state = out / "learner_state"
    if state.exists():  # a demo starts from scratch; real runs resume (state_dir)
        shutil.rmtree(state)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()
    start_policy = None
    if not args.sim_phase:
        from creps_ros.core.policies import context_free, load_policy

        policy_file = resolve_path(args.initial_policy)
        try:
            start_policy = context_free(load_policy(policy_file), f"--initial-policy "
                                                                  f"{policy_file}")
        except ValueError as exc:
            _parser().error(str(exc))
        print(f"starting policy: {policy_file}\n  mean {_fmt(start_policy.mean())}"
              + _std_text(start_policy))
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    learner = {"state_dir": str(state), "duration": args.episode_duration,
               "sim_iterations": args.sim_iterations, "sim_samples": args.sim_samples,
               "seed": args.learner_seed, "min_update_episodes": 2}
    if not args.full_episodes:
        # the simulator's clear stop on the robot: the course is the simulator's pallet (the
        # worlds differ from it by millimetres; the line is clear_margin past the far edge)
        from creps_ros.sim.config import load_config
        from creps_ros.sim.episode import clear_distance

        learner["clear_distance"] = round(clear_distance(load_config()), 3)
    if start_policy is not None:
        learner["initial_policy"] = str(policy_file)
    else:  # start near flat flippers (they stall): the simulation phase has work to do
        learner.update(initial_mean="[0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
                       initial_std="[1.0, 1.0, 0.5, 1.0, 1.0, 0.5]")
    extra = {
        "sim_rover": {"real_time_factor": args.real_time_factor, "scan_rate": SCAN_RATE,
                      "world": args.world, "seed": args.seed,
                      "lockstep": not args.free_running, "settle_time": SETTLE_TIME,
                      "command_latency": COMMAND_LATENCY},
        "flipper_controller": {"nonce_file": str(out / "controller_nonces.json"),
                               "lockstep": not args.free_running},
        # lock-step: a slow tick, verdict or activation is a busy machine, never a reason
        # to end an episode or a request
        "learner": dict(learner, reset_settle_time=SETTLE_TIME,
                        **({} if args.free_running else {
                            "tick_timeout": 0.0, "verdict_timeout": 3600.0,
                            "activation_timeout": 600.0})),
    }
    print(f"starting the demo graph on ROS domain {args.domain_id}: "
          f"{', '.join(s.name for s in graph('demo'))}; logs in {out / 'logs'}")
    key_file = prepare_key(None, out)
    procs = GraphProcesses(graph("demo"), share_directory() / "config", key_file, extra,
                           env=env, log_dir=out / "logs", echo=False)
    bag_dir = out / "bag"
    recorder = None
    if not args.no_bag:
        if bag_dir.exists():
            shutil.rmtree(bag_dir)
        recorder = subprocess.Popen(
            [sys.executable, "-m", "creps_ros.nodes.bag_record", "-o", str(bag_dir), "--all",
             "--all-actions", "--exclude", "^/(parameter_events|rosout)$"],
            env=env, stdout=open(out / "logs" / "bag_record.log", "w"),
            stderr=subprocess.STDOUT)
    client = GraphClient(args.domain_id, "demo_operator")
    client.alive = lambda: not procs.dead()   # a node that exits ends every wait
    batches: list[dict[str, Any]] = []
    code = 0
    try:
        missing = client.wait_for_services(
            ["/learner/learn_in_sim", "/learner/request_policy", "/learner/run_episode",
             "/learner/update", "/sim_rover/reset"], timeout=120)
        if missing:
            print(f"error: services did not come up: {missing}; see {out / 'logs'}")
            return 1
        client.spin(2.0)
        world = _world_line(out / "logs" / "sim_rover.log")
        if world:
            print(f"the robot: {world}")
        if args.sim_phase and not _sim_phase(client, procs, args):
            return 1
        for k in range(args.iterations + 1):
            kind = "sim" if k == 0 else "real"
            print(f"\n[batch {k}] {args.episodes} certified episodes of the "
                  f"{'simulator' if k == 0 else f'update {k}'} policy on sim_rover "
                  f"({args.episode_duration:g} s each at 0.3 m/s"
                  f"{'' if args.full_episodes else '; a crossing ends once clear'})")
            batch = _run_batch(client, procs, args, k, kind)
            batches.append(batch)
            if batch["error"]:
                print(f"error: {batch['error']}")
                return 1
            if k < args.iterations:
                up = client.call("/learner/update", timeout=_wait(args, 120.0))
                print(f"  update: {up.message}")
                if not up.success:
                    return 1
                saved = _save_policy(state, out / "policies" / f"update_{k + 1}.json")
                print(f"  policy after update {k + 1}: {saved}")
    except KeyboardInterrupt:
        print("\ninterrupted: stopping the graph")
        code = 130
    finally:
        # each step on its own, so a second Ctrl-C or a failing close never leaves nodes
        for step in (client.close, lambda: _stop_recorder(recorder), procs.stop):
            try:
                step()
            except BaseException as exc:  # cleanup must go on
                print(f"(cleanup: {exc!r})")
    if not batches:
        return code or 1
    report = _report(args, out, state, batches, start_policy, key_file, bag_dir,
                     time.monotonic() - t_start)
    print("\n" + report["markdown"])
    print(f"done in {time.monotonic() - t_start:.0f} s. Written to {out}: table1.md, "
          f"table1.json, learning_curve.png"
          + ("" if args.no_render else ", start_policy.png, final_policy.png"))
    if recorder is not None:
        print(f"bag of the whole run: {bag_dir}\n"
              f"  inspect:  .venv/bin/python -m creps_ros.cli.bag_tool info {bag_dir}\n"
              f"  episodes: .venv/bin/python -m creps_ros.cli.bag_tool episodes {bag_dir} "
              f"--out episodes.jsonl --key {key_file}\n"
              f"  replay:   .venv/bin/python -m creps_ros.nodes.bag_replay {bag_dir} --clock")
    return code


# ---------------------------------------------------------------------- steps


def _sim_phase(client: GraphClient, procs: GraphProcesses, args: argparse.Namespace) -> bool:
    print(f"\n[sim] learn_in_sim: {args.sim_iterations} CREPS iterations x "
          f"{args.sim_samples} samples, each judged in the cautious simulator")
    last_report = [0.0]

    def report(fb: LearnInSim.Feedback) -> None:
        if fb.rollouts_done == 0 and fb.has_batch:  # one finished
            print(f"  iteration {fb.iteration - 1}: batch mean reward "
                  f"{fb.batch_mean_reward:.3f}, safety {fb.batch_mean_safety:.2f}")
        elif time.monotonic() - last_report[0] > 15:
            last_report[0] = time.monotonic()
            print(f"  ... {fb.rollouts_done}/{fb.rollouts_total} variant rollouts")

    goal = client.send_goal("/learner/learn_in_sim", LearnInSim.Goal(
        iterations=args.sim_iterations, samples=args.sim_samples), on_feedback=report)
    while not goal.done():
        client.spin(1.0)
        if procs.dead():
            print(f"error: node exited: {procs.dead()}")
            return False
    result = goal.result()
    print(f"  {result.message}")
    if not result.success:
        print(f"error: simulation phase failed: {result.message}")
        return False
    return True


def _run_batch(client: GraphClient, procs: GraphProcesses, args: argparse.Namespace,
               index: int, kind: str) -> dict[str, Any]:
    """Certified episodes until ``args.episodes`` have run (unsafe candidates resampled,
    aborted episodes counted and replaced)."""
    batch: dict[str, Any] = {"iteration": index, "kind": kind, "rewards": [], "safe": [],
                             "within": [], "sampled": 0, "rejected": 0, "aborted": 0,
                             "aborted_unsafe": 0, "shielded": 0,
                             "unsafe_events": 0, "error": None}
    while len(batch["rewards"]) < args.episodes:
        if batch["sampled"] >= args.max_candidates:
            batch["error"] = f"batch {index}: {args.max_candidates} candidates sampled, " \
                             f"only {len(batch['rewards'])} certified episodes"
            return batch
        n_verdicts = len(client.verdicts)
        resp = client.call("/learner/request_policy", timeout=_wait(args, 900.0))
        verdicts = client.verdicts[n_verdicts:]
        client.spin(0.2)
        verdicts = client.verdicts[n_verdicts:]
        batch["sampled"] += max(len(verdicts), 1 if resp.success else 0)
        batch["rejected"] += sum(1 for v in verdicts if not v.safe)
        if not resp.success:
            if "no safe candidate" in resp.message:
                continue
            batch["error"] = f"request_policy failed: {resp.message}"
            return batch
        ep = client.run("/learner/run_episode", timeout=_wait(args, 900.0))
        if not ep.success:
            shielded = ep.aborted and is_shielded(ep.abort_reason)
            batch["shielded" if shielded else "aborted"] += 1
            print(f"  {'shielded' if shielded else 'aborted'} (not used): {ep.message}")
            if ep.aborted:  # recorded as aborted: the rover drove
                rec = _episode_record(client, ep.episode_id)
                unsafe = int(rec.n_events > 0)   # an unsafe event despite the shield: unsafe
                batch["aborted_unsafe"] += unsafe
                batch["shielded"] -= unsafe if shielded else 0
            if procs.dead():
                batch["error"] = f"node exited: {procs.dead()}"
                return batch
            continue
        rec = _episode_record(client, ep.episode_id)
        safe, within = constraint_vector(rec.constraints)
        batch["rewards"].append(rec.reward)
        batch["safe"].append(safe)
        batch["within"].append(within)
        batch["unsafe_events"] += int(rec.n_events)
        print(f"  {len(batch['rewards']):2d}/{args.episodes}: {rec.candidate_id[:12]} "
              f"reward {rec.reward:.3f}, {'safe' if safe else 'UNSAFE'}"
              f" (candidates so far {batch['sampled']}, rejected {batch['rejected']})")
    return batch


def _save_policy(state: Path, path: Path) -> Path:
    """The learner's committed policy (its ``state_dir``) saved in the policy format."""
    from creps_ros.learning.store import LearnerStore

    saved, _legacy = LearnerStore(state).read_state()
    if saved is None:
        raise RuntimeError(f"{state}: no committed learner state after an update")
    path.parent.mkdir(parents=True, exist_ok=True)
    saved.policy.save(path)
    return path


#: the fields of a real update's record that Table I keeps (learning.learner
#: ``real_update_record``)
UPDATE_RECORD_KEYS = ("eta", "weight_kl", "policy_kl", "mean_shift", "reward_noise",
                      "noise_source", "eta_floor", "step_cut", "refit", "status", "why")


def _episode_record(client: GraphClient, eid: int) -> EpisodeRecordMsg:
    """The learner's record of the episode ``eid`` just run (its ``~/episodes`` message)."""
    for _ in range(50):
        for rec in reversed(client.episodes):
            if rec.episode_id == eid:
                return rec
        client.spin(0.1)
    raise RuntimeError(f"episode {eid} was recorded but not published on ~/episodes")


def _world_line(log: Path) -> str | None:
    try:
        for line in log.read_text().splitlines():
            if "sim rover up" in line:
                return line.split("sim rover up ", 1)[1]
    except OSError:
        return None
    return None


# ---------------------------------------------------------------------- report


def _fmt(v: Any) -> str:
    return "[" + " ".join(f"{x:+.2f}" for x in np.asarray(v, dtype=float)) + "]"


def _std_text(policy: Any) -> str:
    cov = getattr(policy, "cov", None)
    return "" if cov is None else f"  std {_fmt(np.sqrt(np.diag(cov)))}"


def _converged(update: dict[str, Any] | None) -> bool | None:
    """Did the update on a batch move the mean by < CONVERGED_STEP std in every parameter?"""
    if not update or not update.get("old_std"):
        return None
    step = np.abs(np.subtract(update["new_mean"], update["old_mean"]))
    return bool(np.all(step < CONVERGED_STEP * np.asarray(update["old_std"])))


def _report(args: argparse.Namespace, out: Path, state: Path, batches: list[dict[str, Any]],
            start_policy: Any, key_file: Path, bag_dir: Path, wall: float) -> dict[str, Any]:
    from creps_ros.learning.plots import plot_real_phase

    updates = []
    upath = state / "updates.jsonl"
    if upath.exists():
        updates = [json.loads(x) for x in upath.read_text().splitlines() if x.strip()]
    real_updates = [u for u in updates if u.get("kind") == "real"]
    rows = []
    for b in batches:
        r = np.asarray(b["rewards"], dtype=float)
        upd = real_updates[b["iteration"]] if b["iteration"] < len(real_updates) else None
        rows.append({"iteration": b["iteration"], "kind": b["kind"],
                     "converged": _converged(upd),
                     "mean_reward": float(r.mean()) if len(r) else math.nan,
                     "std_reward": float(r.std()) if len(r) else math.nan,
                     "episodes": len(r), "safe_episodes": int(sum(b["safe"])),
                     "candidates": b["sampled"], "rejected": b["rejected"],
                     "aborted": b["aborted"], "shielded": b["shielded"]})
    sim_cautious = _cautious_reward(start_policy) if start_policy is not None else None
    audit = _audit(bag_dir, key_file) if bag_dir.exists() else None
    table = {
        "rows": rows,
        "sim_policy_on_robot": {k: rows[0][k] for k in ("mean_reward", "std_reward",
                                                         "episodes")},
        "sim_policy_in_cautious_simulator": sim_cautious,
        "candidates": {"sampled": sum(b["sampled"] for b in batches),
                       "rejected": sum(b["rejected"] for b in batches),
                       "executed": sum(len(b["rewards"]) for b in batches)},
        "aborted_episodes": sum(b["aborted"] for b in batches),
        # stopped by the controller's tilt shield, no unsafe event: neither crossings nor
        # unsafe, never in an update
        "shielded_episodes": sum(b["shielded"] for b in batches),
        # every episode the rover drove, aborted ones included
        "unsafe_executions": sum(int(len(b["safe"]) - sum(b["safe"])) + b["aborted_unsafe"]
                                 for b in batches),
        "certified_executions": None if audit is None else audit["certified"],
        "audited_episodes": None if audit is None else audit["episodes"],
        "audit_problems": None if audit is None else audit["problems"],
        "world": args.world, "seed": args.seed, "real_time_factor": args.real_time_factor,
        "time": "free-running" if args.free_running else "lock-step",
        "reality_gap": _reality_gap(args),
        "real_time_factor_reached": _pace(out / "logs" / "sim_rover.log"),
        "episode_duration": args.episode_duration, "wall_s": round(wall, 1),
        "converged_rule": f"the update on the batch moves every parameter of the policy "
                          f"mean by less than {CONVERGED_STEP} of its std",
        "updates": [{"update": k + 1, "after_batch": k,
                     **{key: u.get(key) for key in UPDATE_RECORD_KEYS},
                     "policy_file": f"policies/update_{k + 1}.json"}
                    for k, u in enumerate(real_updates)],
    }
    (out / "table1.json").write_text(json.dumps(table, indent=1))
    md = _markdown(table)
    (out / "table1.md").write_text(md + "\n")
    plot_real_phase([{"label": f"{r['kind']} {r['iteration']}", "rewards": b["rewards"],
                      "safe": b["safe"]} for r, b in zip(rows, batches, strict=True)],
                    0.8, out / "learning_curve.png",
                    title="Real phase on sim_rover: every candidate gated")
    if not args.no_render:
        _render(args, out, start_policy, state)
    return {**table, "markdown": md}


def _markdown(t: dict[str, Any]) -> str:
    def conv(c: bool | None) -> str:
        return "-" if c is None else ("yes" if c else "no")

    lines = ["Table I (this run): the real phase on sim_rover "
             f"(world {t['world']}, seed {t['seed']})", "",
             "| iteration | kind | converged | reward on the robot | episodes | candidates "
             "| rejected by the gate | aborted | shielded |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in t["rows"]:
        lines.append(f"| {r['iteration']} | {r['kind']} | {conv(r['converged'])} | "
                     f"{r['mean_reward']:.3f} +- {r['std_reward']:.3f} | {r['episodes']} | "
                     f"{r['candidates']} | {r['rejected']} | {r['aborted']} | "
                     f"{r.get('shielded', 0)} |")
    lines.append("")
    sc = t["sim_policy_in_cautious_simulator"]
    if sc is not None:
        lines.append(f"Starting policy mean in the cautious simulator: reward "
                     f"{sc['worst']:.3f} (worst of {sc['variants']} variants), "
                     f"{sc['nominal']:.3f} (nominal model), safe {sc['safe']}; "
                     f"on the robot (batch 0): {t['rows'][0]['mean_reward']:.3f} +- "
                     f"{t['rows'][0]['std_reward']:.3f}.")
    c = t["candidates"]
    lines.append(f"Candidates: {c['sampled']} sampled, {c['rejected']} rejected by the gate, "
                 f"{c['executed']} executed; {t['aborted_episodes']} episodes aborted and "
                 f"{t.get('shielded_episodes', 0)} stopped by the tilt shield (neither used). "
                 f"Unsafe executions on the robot: {t['unsafe_executions']}.")
    if t["certified_executions"] is not None:
        lines.append(f"Audit from the bag: {t['certified_executions']} of "
                     f"{t['audited_episodes']} episodes run (aborted ones included) carried "
                     f"a certificate that "
                     f"verifies" + (f"; problems: {t['audit_problems']}"
                                    if t["audit_problems"] else "."))
    pace = t.get("real_time_factor_reached")
    if pace:
        lines.append(f"sim_rover ran at x{pace['median']:.2f} real time (median of "
                     f"{pace['windows']} windows, lowest x{pace['lowest']:.2f}; asked "
                     f"x{t['real_time_factor']:g}).")
    for u in t.get("updates", []):
        lines.append(f"Update {u['update']} (on batch {u['after_batch']}): {u['why']} "
                     f"({u['policy_file']}).")
    if t.get("reality_gap"):
        lines += ["", "The reality gap (sim_rover against the gate's model):", "",
                  "| difference | robot | gate | modelled by the gate |", "|---|---|---|---|"]
        for g in t["reality_gap"]:
            lines.append(f"| {g['name']} | {_values(g['robot'])} | {_values(g['gate'])} | "
                         f"{'yes' if g['modelled'] else 'no'} |")
        lines.append("")
    lines.append(f"Time: {t.get('time', 'free-running')}. Converged: {t['converged_rule']}. "
                 f"Wall time {t['wall_s']:.0f} s.")
    return "\n".join(lines)


def _reality_gap(args: argparse.Namespace) -> list[dict[str, Any]] | None:
    """The named differences between sim_rover and the gate's model (world real only)."""
    if args.world != "real":
        return None
    from creps_ros.sim.config import load_config
    from creps_ros.sim.obstacles import obstacle_config
    from creps_ros.sim.real_world import load_real_world, reality_gap

    return reality_gap(obstacle_config("pallet", load_config()), load_real_world(), args.seed,
                       scan_rate=SCAN_RATE, lockstep=not args.free_running,
                       command_latency=COMMAND_LATENCY)


def _values(d: dict[str, Any]) -> str:
    return ", ".join(f"{k} {v}" for k, v in d.items())


def _pace(log: Path) -> dict[str, float] | None:
    """The real-time factor sim_rover reached, from the lines it logs every
    ``pace_period`` (30 s)."""
    try:
        text = log.read_text()
    except OSError:
        return None
    factors = [float(m) for m in re.findall(r": x([0-9.]+) real time \(asked", text)]
    if not factors:
        return None
    return {"median": float(np.median(factors)), "lowest": min(factors),
            "windows": len(factors)}


def _cautious_reward(policy: Any) -> dict[str, Any]:
    """The starting policy mean as the gate judges it, and its nominal-model reward."""
    from creps_ros.sim.cautious import evaluate_cautious
    from creps_ros.sim.config import load_config
    from creps_ros.sim.episode import rollout
    from creps_ros.sim.executors import make_executor
    from creps_ros.sim.obstacles import obstacle_config
    from creps_ros.sim.quiet import c_stdout_redirected

    cfg = obstacle_config("pallet", load_config())
    mean = np.asarray(policy.mean(), dtype=float)
    with c_stdout_redirected(), make_executor("process", workers=2) as ex:
        v = evaluate_cautious(mean, ex, seed=0, config=cfg)
        nominal = rollout(mean, seed=0, config=cfg)
    return {"worst": float(v.reward), "nominal": float(nominal.reward), "safe": bool(v.safe),
            "variants": len(v.variants)}


def _audit(bag_dir: Path, key_file: Path) -> dict[str, Any]:
    from creps_ros.cli.bag_tool import audit_certificates
    from creps_ros.learning.bag_episodes import extract_episodes
    from creps_ros.safety.certificate import load_key

    res = extract_episodes(bag_dir, source="real")
    certified, problems = audit_certificates(res.episodes, load_key(key_file))
    return {"episodes": len(res.episodes), "certified": certified, "problems": problems}


def _render(args: argparse.Namespace, out: Path, start_policy: Any, state: Path) -> None:
    """Contact sheets of the starting and the final policy mean on the robot's world."""
    from creps_ros.learning.store import LearnerStore
    from creps_ros.sim.camera import render_rollout, save_png
    from creps_ros.sim.cautious import draw_variant
    from creps_ros.sim.config import load_config
    from creps_ros.sim.obstacles import obstacle_config
    from creps_ros.sim.quiet import c_stdout_redirected
    from creps_ros.sim.real_world import load_real_world, real_world_config

    cfg = obstacle_config("pallet", load_config())
    if args.world == "real":
        cfg = real_world_config(cfg, load_real_world(), args.seed)
    elif args.world == "draw":  # the same draw as SimulatedRobot's
        cfg = draw_variant(cfg, np.random.default_rng(args.seed), name="sim_rover").apply(cfg)
    saved, _legacy = LearnerStore(state).read_state()
    final = None if saved is None else saved.policy
    for name, policy in (("start_policy", start_policy), ("final_policy", final)):
        if policy is None:
            continue
        with c_stdout_redirected():
            frames, res = render_rollout(np.asarray(policy.mean(), dtype=float), seed=0,
                                         config=cfg, height_source="octomap")
        save_png(frames, str(out / f"{name}.png"))
        print(f"{name}.png: mean {_fmt(policy.mean())}: reward {res.reward:.3f}, "
              f"safe {res.safe}, ended {res.terminated or 'full 30 s'}")


if __name__ == "__main__":
    raise SystemExit(main())
