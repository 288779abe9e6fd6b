"""``make demo``: the whole ROS 2 graph on the simulated rover, recorded to a bag.

Starts sim_rover (sim time), flipper_controller, safety_gate and learner as real
processes on their own ROS domain, plus bag_record on every topic, then drives
the learner's services as an operator would:

1. ``~/learn_in_sim`` — a short simulation phase of CREPS in the cautious simulator;
2. a few times ``~/request_policy`` (sample, gate — resample while unsafe — activate)
   then ``~/run_episode`` (drive over the pallet on sim_rover, measure);
3. ``~/update`` — one CREPS update on those real (here: sim_rover) episodes.

Prints what happened at each step, writes the simulation-phase learning curves,
and tells where the bag is and how to inspect it.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from creps_ros.bringup.client import GraphClient
from creps_ros.bringup.graph import graph
from creps_ros.bringup.runner import GraphProcesses, prepare_key
from creps_ros.common.resources import share_directory
from creps_ros.learning.plots import plot_learning_curves


def _stop_recorder(recorder: subprocess.Popen | None) -> None:
    if recorder is None:
        return
    recorder.send_signal(signal.SIGINT)
    try:
        recorder.wait(30)
    except subprocess.TimeoutExpired:
        recorder.kill()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="creps_ros demo", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/demo"))
    ap.add_argument("--sim-iterations", type=int, default=3)
    ap.add_argument("--sim-samples", type=int, default=10)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--episode-duration", type=float, default=30.0,
                    help="sim seconds per episode (the paper: 30)")
    ap.add_argument("--real-time-factor", type=float, default=3.0)
    ap.add_argument("--domain-id", type=int, default=77)
    ap.add_argument("--no-bag", action="store_true")
    args = ap.parse_args(argv)

    out = args.out.resolve()
    state = out / "learner_state"
    if state.exists():  # a demo starts from scratch; real runs resume (state_dir)
        import shutil

        shutil.rmtree(state)
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    extra = {
        # 5 scans per simulated second: enough for the map at 0.3 m/s, and the octomap
        # updates are the controller's main cost when the simulator runs faster than real time
        "sim_rover": {"real_time_factor": args.real_time_factor, "scan_rate": 5.0},
        "flipper_controller": {"nonce_file": str(out / "controller_nonces.json")},
        "learner": {"state_dir": str(state), "duration": args.episode_duration,
                    "sim_iterations": args.sim_iterations, "sim_samples": args.sim_samples,
                    # start near flat flippers (they stall): learning has something to do
                    "initial_mean": "[0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
                    "initial_std": "[1.0, 1.0, 0.5, 1.0, 1.0, 0.5]"},
    }
    t_start = time.monotonic()
    print(f"starting the demo graph on ROS domain {args.domain_id}: "
          f"{', '.join(s.name for s in graph('demo'))}; logs in {out / 'logs'}")
    procs = GraphProcesses(graph("demo"), share_directory() / "config",
                           prepare_key(None, out), extra, env=env, log_dir=out / "logs",
                           echo=False)
    bag_dir = out / "bag"
    recorder = None
    if not args.no_bag:
        if bag_dir.exists():
            import shutil

            shutil.rmtree(bag_dir)
        recorder = subprocess.Popen(
            [sys.executable, "-m", "creps_ros.nodes.bag_record", "-o", str(bag_dir), "--all",
             "--exclude", "^/(parameter_events|rosout)$"],
            env=env, stdout=open(out / "logs" / "bag_record.log", "w"),
            stderr=subprocess.STDOUT)
    client = GraphClient(args.domain_id, "demo_operator")
    code = 0
    try:
        missing = client.wait_for_services(
            ["/learner/learn_in_sim", "/learner/request_policy", "/learner/run_episode",
             "/learner/update", "/sim_rover/reset"], timeout=120)
        if missing:
            print(f"error: services did not come up: {missing}; see {out / 'logs'}")
            return 1
        client.spin(2.0)

        # 1. simulation phase
        print(f"\n[1] learn_in_sim: {args.sim_iterations} CREPS iterations x "
              f"{args.sim_samples} samples, each judged over all cautious variants")
        resp = client.call("/learner/learn_in_sim", timeout=30)
        print(f"    {resp.message}")
        seen = 0
        last_report = 0.0
        while True:
            client.spin(1.0)
            for p in client.progress[seen:]:
                if p.get("finished_iteration"):
                    print(f"    iteration {p['iteration']}: batch mean reward "
                          f"{p['mean_reward']:.3f}, safety {p['mean_constraints'][0]:.2f}; "
                          f"update {p['status']}, KL {p['kl']:.3f}")
                elif "done" in p and time.monotonic() - last_report > 15:
                    last_report = time.monotonic()
                    print(f"    ... {p['done']}/{p['total']} variant rollouts")
            seen = len(client.progress)
            if any(p.get("finished") or p.get("failed") for p in client.progress):
                break
            if procs.dead():
                print(f"error: node exited: {procs.dead()}")
                return 1
        failed = [p for p in client.progress if p.get("failed")]
        if failed:
            print(f"error: simulation phase failed: {failed[-1]['failed']}")
            return 1

        # 2-3. for each episode: a new sample, gated and activated, then driven (as in the
        # paper's real phase: every episode runs a different certified sample)
        print(f"\n[2] {args.episodes} x (request_policy: sample, gate, activate; then "
              f"run_episode: {args.episode_duration:g} s at 0.3 m/s on sim_rover)")
        shown = 0
        for _ in range(args.episodes):
            resp = client.call("/learner/request_policy", timeout=900)
            for v in client.verdicts[shown:]:
                print(f"    gate: {v.hardware_id}: {v.message}")
            shown = len(client.verdicts)
            print(f"    -> {resp.message}")
            if not resp.success:
                return 1
            ep = client.call("/learner/run_episode", timeout=600)
            print(f"    {ep.message}")
            if not ep.success:
                return 1

        # 4. update on those episodes only
        print("\n[3] update: CREPS on the episodes just run (never the simulated ones)")
        up = client.call("/learner/update", timeout=120)
        print(f"    {up.message}")
        code = 0 if up.success else 1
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
    updates = []
    upath = state / "updates.jsonl"
    if upath.exists():
        updates = [json.loads(x) for x in upath.read_text().splitlines() if x.strip()]
    sim = [u for u in updates if u.get("kind") == "sim"]
    if sim:
        plot_learning_curves(sim, 0.8, out / "learning_curve.png",
                             title="Simulation phase (cautious verdicts)")
    print(f"\ndone in {time.monotonic() - t_start:.0f} s. Learner state: {state}")
    print(f"simulation-phase learning curves: {out / 'learning_curve.png'}")
    if recorder is not None:
        print(f"bag of the whole run: {bag_dir}\n"
              f"  inspect:  .venv/bin/python -m creps_ros.cli.bag_tool info {bag_dir}\n"
              f"  episodes: .venv/bin/python -m creps_ros.cli.bag_tool episodes {bag_dir} "
              f"--out episodes.jsonl\n"
              f"  replay:   .venv/bin/python -m creps_ros.nodes.bag_replay {bag_dir} --clock\n"
              f"  (on a ROS install: ros2 bag info {bag_dir}; open the .mcap in Foxglove)")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
