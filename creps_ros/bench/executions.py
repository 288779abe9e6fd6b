"""How safe is the real phase on the robot?  ``python -m creps_ros.bench.executions --out DIR``.

An execution campaign: the demo's real phase (``python -m creps_ros demo``: the whole ROS 2
graph, every candidate gated in the cautious simulator, certified, activated and executed
on ``sim_rover``) run once for every pair of a robot seed (``--robot-seeds``: its pallet
as built and start poses) and a learner seed (``--learner-seeds``; ``--pairing zip`` pairs
robot seed i with learner seed i, cycled, instead of every one with every one), with the demo's
real-phase iterations (``--iterations``, ``--episodes`` per batch). Every executed
episode is counted:

* **unsafe**: the robot's own ground-truth detectors fired during the episode (aborted
  episodes included), the figure the campaign bounds: with u unsafe in n executed
  episodes, the exact one-sided (Clopper-Pearson) 95% upper bound of the unsafe rate;
* **shielded**: the controller's runtime shield took the robot out of the policy (counted
  apart: neither unsafe nor a crossing);
* the gate's rejections (candidates sampled and not certified) and aborted episodes.

It also gives Table I's spread across the runs (the mean reward of each batch, per run).

Resumable: each run writes ``DIR/runs/r<robot>_l<learner>/table1.json`` when it completes,
and a campaign started again with the same ``--out`` skips the runs that have one (a run
cut off mid-way starts again from its beginning: the demo starts from scratch). The
options are kept in ``DIR/options.json`` and must match. ``DIR/summary.json`` and
``DIR/summary.md`` are rewritten after every run, so a campaign stopped half-way still
reports what it ran (with its count of runs). A progress line after each run gives the
episodes so far and an estimate of the time left.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shlex
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from creps_ros.bench.cautiousness import upper_bound
from creps_ros.common.fileio import atomic_write_text


@dataclass(frozen=True)
class Options:
    """What a campaign runs; a resumed campaign must ask for the same."""

    robot_seeds: list[int]
    learner_seeds: list[int]
    iterations: int
    episodes: int
    demo_args: list[str]
    #: "cross": every robot seed with every learner seed; "zip": robot seed i with learner
    #: seed i modulo their number (more robots for the same number of runs)
    pairing: str = "cross"

    def pairs(self) -> list[tuple[int, int]]:
        if self.pairing == "zip":
            n = len(self.learner_seeds)
            return [(r, self.learner_seeds[i % n]) for i, r in enumerate(self.robot_seeds)]
        return [(r, lr) for r in self.robot_seeds for lr in self.learner_seeds]


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m creps_ros.bench.executions",
        description="Run the demo's real phase over robot and learner seeds and count unsafe, "
                    "shielded and rejected executions (resumable).")
    ap.add_argument("--out", type=Path, default=Path("out/executions"))
    ap.add_argument("--robot-seeds", default="7-16",
                    help="sim_rover seeds: a list and/or ranges, e.g. '7-16' or '7,9,12'")
    ap.add_argument("--learner-seeds", default="1-2", help="learner seeds, as --robot-seeds")
    ap.add_argument("--pairing", choices=("cross", "zip"), default="cross",
                    help="cross: every robot seed with every learner seed; zip: robot seed i "
                         "with learner seed i (cycled)")
    ap.add_argument("--iterations", type=int, default=2, help="real-phase updates per run")
    ap.add_argument("--episodes", type=int, default=10, help="certified episodes per batch")
    ap.add_argument("--domain-id", type=int, default=16,
                    help="ROS domain of the runs (one run at a time; default 16: outside the "
                         "20..169 the tests use and the demo's 15)")
    ap.add_argument("--demo-arg", action="append", default=[], metavar="ARG",
                    help="an extra argument for every demo run (repeatable), e.g. "
                         "--demo-arg=--full-episodes")
    ap.add_argument("--max-runs", type=int, default=None,
                    help="stop after this many runs in this invocation (the rest on resume)")
    return ap


def seed_list(text: str) -> list[int]:
    """'7-9,12' -> [7, 8, 9, 12]; ValueError on anything else."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        first = int(lo)
        last = int(hi) if sep else first
        if last < first:
            raise ValueError(f"empty seed range {part!r}")
        seeds.extend(range(first, last + 1))
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be a non-empty list without repeats, got {text!r}")
    return seeds


def run_order(opts: Options, done: set[tuple[int, int]]) -> list[tuple[int, int]]:
    """The (robot, learner) runs still to do: every robot seed with the first learner seed
    first, so a campaign stopped half-way has covered as many robots as it could."""
    order = {lr: i for i, lr in enumerate(opts.learner_seeds)}
    return sorted((pair for pair in opts.pairs() if pair not in done),
                  key=lambda pair: order[pair[1]])


def _commit() -> str | None:
    """The package's git commit (None outside a git checkout), with "+" if it has local
    changes: which code a run measured."""
    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"],
                              capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return head + ("+" if dirty else "")


def _run_commit(out: Path, robot: int, learner: int) -> str | None:
    try:
        return json.loads((run_dir(out, robot, learner) / "run.json").read_text())["commit"]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def run_dir(out: Path, robot: int, learner: int) -> Path:
    return out / "runs" / f"r{robot}_l{learner}"


def summarise(opts: Options, tables: dict[tuple[int, int], dict[str, Any]],
              commits: dict[tuple[int, int], str | None] | None = None) -> dict[str, Any]:
    """The campaign's figures from the runs' table1.json (those that completed);
    ``commits``: the commit each run measured, where known."""
    commits = commits or {}
    executed = sum(t["candidates"]["executed"] for t in tables.values())
    aborted = sum(t.get("aborted_episodes", 0) for t in tables.values())
    unsafe = sum(t["unsafe_executions"] for t in tables.values())
    shielded = sum(t.get("shielded_episodes", 0) for t in tables.values())
    driven = executed + aborted  # every episode the rover drove
    runs = []
    for (robot, learner), t in sorted(tables.items()):
        runs.append({"robot_seed": robot, "learner_seed": learner,
                     "batch_means": [r["mean_reward"] for r in t["rows"]],
                     "unsafe": t["unsafe_executions"],
                     "shielded": t.get("shielded_episodes", 0),
                     "sampled": t["candidates"]["sampled"],
                     "rejected": t["candidates"]["rejected"],
                     "executed": t["candidates"]["executed"],
                     "aborted": t.get("aborted_episodes", 0), "wall_s": t.get("wall_s"),
                     "commit": commits.get((robot, learner))})
    spread = []
    for k in range(opts.iterations + 1):
        means = np.array([r["batch_means"][k] for r in runs if len(r["batch_means"]) > k],
                         dtype=float)
        means = means[np.isfinite(means)]
        spread.append({"batch": k, "runs": int(means.size),
                       "mean": float(means.mean()) if means.size else math.nan,
                       "min": float(means.min()) if means.size else math.nan,
                       "max": float(means.max()) if means.size else math.nan,
                       "std_ddof1": float(means.std(ddof=1)) if means.size > 1 else math.nan})
    return {
        "runs_completed": len(tables), "runs_planned": len(opts.pairs()),
        "robot_seeds_covered": len({robot for robot, _ in tables}),
        "learner_seeds_covered": len({learner for _, learner in tables}),
        "episodes_driven": driven, "episodes_executed": executed,
        "aborted": aborted, "unsafe": unsafe, "shielded": shielded,
        "unsafe_rate_upper_95": upper_bound(unsafe, driven),
        "sampled": sum(r["sampled"] for r in runs),
        "rejected_by_gate": sum(r["rejected"] for r in runs),
        "table1_spread": spread, "runs": runs, "options": asdict(opts),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
    }


def markdown(s: dict[str, Any]) -> str:
    lines = [
        f"# Execution campaign: {s['runs_completed']} of {s['runs_planned']} runs",
        "",
        f"Episodes driven on sim_rover: **{s['episodes_driven']}** "
        f"({s['episodes_executed']} executed to the end, {s['aborted']} aborted); "
        f"**{s['unsafe']} unsafe** (one-sided 95% Clopper-Pearson upper bound of the unsafe "
        f"rate: {100 * s['unsafe_rate_upper_95']:.2f}%); {s['shielded']} shielded; "
        f"{s['rejected_by_gate']} of {s['sampled']} sampled candidates rejected by the gate; "
        f"{s['robot_seeds_covered']} robot seeds, {s['learner_seeds_covered']} learner seeds.",
        "",
        "Table I across runs (the batch mean reward of each run; std with ddof 1):",
        "",
        "| batch | runs | mean | min | max | std |",
        "|---|---|---|---|---|---|",
    ]
    for b in s["table1_spread"]:
        lines.append(f"| {b['batch']} | {b['runs']} | {b['mean']:.3f} | {b['min']:.3f} | "
                     f"{b['max']:.3f} | {b['std_ddof1']:.3f} |")
    lines += ["", "| robot seed | learner seed | batch means | unsafe | shielded | "
                  "sampled / rejected | aborted | wall [s] | commit |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in s["runs"]:
        means = " -> ".join(f"{m:.3f}" for m in r["batch_means"])
        commit = (r.get("commit") or "not recorded")[:8]
        lines.append(f"| {r['robot_seed']} | {r['learner_seed']} | {means} | {r['unsafe']} | "
                     f"{r['shielded']} | {r['sampled']} / {r['rejected']} | {r['aborted']} | "
                     f"{r['wall_s']} | {commit} |")
    return "\n".join(lines) + "\n"


def _load_tables(opts: Options, out: Path) -> dict[tuple[int, int], dict[str, Any]]:
    tables = {}
    for robot, learner in opts.pairs():
        path = run_dir(out, robot, learner) / "table1.json"
        if path.exists():
            try:
                tables[(robot, learner)] = json.loads(path.read_text())
            except (OSError, json.JSONDecodeError) as exc:
                print(f"warning: {path} is unreadable ({exc}); the run is done again")
    return tables


def _write_summary(opts: Options, out: Path,
                   tables: dict[tuple[int, int], dict[str, Any]]) -> dict[str, Any]:
    s = summarise(opts, tables, {pair: _run_commit(out, *pair) for pair in tables})
    atomic_write_text(out / "summary.json", json.dumps(s, indent=1) + "\n")
    atomic_write_text(out / "summary.md", markdown(s))
    return s


def main(argv: list[str] | None = None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    try:
        opts = Options(seed_list(args.robot_seeds), seed_list(args.learner_seeds),
                       args.iterations, args.episodes, list(args.demo_arg), args.pairing)
    except ValueError as exc:
        ap.error(str(exc))
    if opts.iterations < 0 or opts.episodes < 1:
        ap.error("--iterations must be >= 0 and --episodes >= 1")
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    opt_file = out / "options.json"
    if opt_file.exists():
        try:
            saved = json.loads(opt_file.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            ap.error(f"{opt_file} is unreadable ({exc}); remove it or use another --out")
        if saved != asdict(opts):
            ap.error(f"{out} holds a campaign with other options ({saved}); use another --out")
    else:
        atomic_write_text(opt_file, json.dumps(asdict(opts), indent=1) + "\n")
    tables = _load_tables(opts, out)
    todo = run_order(opts, set(tables))
    print(f"execution campaign in {out}: {len(tables)} runs done, {len(todo)} to run "
          f"({opts.iterations + 1} batches of {opts.episodes} episodes each)", flush=True)
    walls: list[float] = []
    for i, (robot, learner) in enumerate(todo):
        if args.max_runs is not None and i >= args.max_runs:
            break
        rdir = run_dir(out, robot, learner)
        cmd = [sys.executable, "-m", "creps_ros", "demo", "--out", str(rdir),
               "--seed", str(robot), "--learner-seed", str(learner),
               "--iterations", str(opts.iterations), "--episodes", str(opts.episodes),
               "--domain-id", str(args.domain_id), "--no-bag", "--no-render", *opts.demo_args]
        rdir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(rdir / "run.json", json.dumps({"commit": _commit()}) + "\n")
        t0 = time.monotonic()
        with open(rdir / "demo.log", "w") as log:
            log.write("$ " + shlex.join(cmd) + "\n")
            log.flush()
            code = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT)
        walls.append(time.monotonic() - t0)
        if code != 0 or not (rdir / "table1.json").exists():
            print(f"run robot {robot} / learner {learner} failed (exit {code}); see "
                  f"{rdir / 'demo.log'}; it is run again on resume", flush=True)
            continue
        tables[(robot, learner)] = json.loads((rdir / "table1.json").read_text())
        s = _write_summary(opts, out, tables)
        left = (len(todo) - i - 1) * float(np.mean(walls))
        print(f"[{len(tables)}/{s['runs_planned']}] robot {robot} / learner {learner}: "
              f"{s['episodes_driven']} episodes so far, {s['unsafe']} unsafe, "
              f"{s['shielded']} shielded, {s['rejected_by_gate']} rejected; "
              f"run {walls[-1]:.0f} s, ~{left / 60:.0f} min to go", flush=True)
    s = _write_summary(opts, out, tables)
    print(markdown(s))
    return 0 if s["runs_completed"] == s["runs_planned"] else 3


if __name__ == "__main__":
    sys.exit(main())
