"""The Ray executor on a multi-node cluster: ``python -m creps_ros.bench.ray_cluster``.

Starts a Ray cluster of two nodes on this machine with ``ray start`` (a head and a second
node, ``--cpus-per-node`` CPUs each, separate processes, their files in a temporary
directory, token authentication with a token of their own), waits until the cluster
reports both nodes, and then:

* **histories**: runs the same small experiment (``python -m creps_ros experiment``, a
  profile of ``--iterations`` x ``--samples`` of ``--arms`` from ``--initial-policies``,
  arms and initial policies as in config/experiment.yaml) twice, once with
  ``--executor process --workers N`` and once with ``--executor ray --ray-address HEAD``
  (N: the cluster's CPUs), and compares their ``history/`` and ``policies/`` files byte
  by byte.  They must be identical: results may not depend on the number or kind of
  workers.  Exit status 1 if any differs;
* **serial pass**: every variant rollout of the experiment's learning iterations, rebuilt
  from its history, run once one after another in this process: the seconds per rollout
  of exactly the rollouts the cost model is checked on.  Every sample that ran all its
  variants must get the reward and safety its history recorded (exit status 1 if not);
* **overhead**: one batch of ``--tasks`` cautious variant rollouts (tasks the evaluator
  sends to an executor: picked with ``--seed`` from the experiment's learning rollouts,
  or with ``--skip histories`` from verdicts of policies drawn from the first initial
  policy) run serially, on the process pool and on the cluster, interleaved ``--rounds``
  times (serial, process, Ray, serial, ...) so a drift of the machine's load hits all
  three alike.  The overhead per task, (wall x cores - serial wall) / tasks: median and
  range over the rounds; also the part of it spent outside the tasks' own rollouts (wall
  x cores - the tasks' wall times as the workers measured them), which on a shared
  machine separates what the executor costs from the cores the other work takes; and,
  in each round, ``--echo-tasks`` tasks that do nothing but carry a rollout's result
  (its traces included) to a worker and back: the executor's own cost per task, wall /
  tasks;
* **cost model**: rollouts x (seconds per rollout + overhead per task) / cores, the
  seconds per rollout of the serial pass and the overhead of the batch, against each
  experiment's measured learning time (the iterations' wall times in its summary.json);
  also with the barrier the evaluator puts after each wave of variants: each wave's
  rollouts handed to the first free worker, each taking its time in the serial pass
  plus the overhead, the next wave starting when the wave's last rollout is done
  (without a serial pass: ceil(wave / cores) rollouts one after another); and the rest
  of the command (start-up, the final evaluation, the report) as measured;
* **projection**: the learning time of ``--project`` (default ``full``) on
  ``--project-cores`` dedicated CPUs with the serial pass's rollout times and Ray's own
  cost per task: the cost model and the waves scheduled (each wave's rollout times
  drawn from the serial pass).

The cluster is always stopped, whatever fails: SIGTERM to each ``ray start --block``
process (it drains its node and stops its processes), then SIGKILL to their process
groups, to their descendants and to any process left that names the temporary
directory.  ``ray stop`` is not used: it stops every Ray process of the machine, other
users' included.  Exit status 3: no two-node cluster could be started here (the reason
is printed).

``--json FILE`` keeps every figure, ``--markdown FILE`` the summary table with the
machine and the command; ``--out DIR`` keeps the experiments' directories and the nodes'
logs (default: a temporary directory, removed).  Keep it small on a shared machine and
run it at a lower priority (``nice -n 10``).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import math
import os
import pickle
import secrets
import shlex
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from creps_ros.common.fileio import atomic_write_text
from creps_ros.common.provenance import commit, machine
from creps_ros.common.resources import config_path
from creps_ros.common.yaml_config import read_yaml
from creps_ros.sim.quiet import c_stdout_redirected

ROOT = Path(__file__).resolve().parents[2]
#: exit status when no two-node cluster could be started here
NO_CLUSTER = 3


class ClusterError(RuntimeError):
    """A node of the local cluster did not start or did not join."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("", 0))
        return int(s.getsockname()[1])


def processes() -> dict[int, tuple[int, int, bytes]]:
    """Every process of this machine: pid -> (parent pid, start time in clock ticks after
    boot, command line); the start time tells a pid from a later process reusing it."""
    out = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
                fields = stat[stat.rindex(")") + 2:].split()
                out[int(entry.name)] = (int(fields[1]), int(fields[19]),
                                        (entry / "cmdline").read_bytes())
            except (OSError, ValueError, IndexError):
                pass
    return out


def descendants(pids: list[int]) -> set[tuple[int, int]]:
    """The processes started by ``pids``, their children and so on (``pids`` not
    included), as (pid, start time)."""
    table = processes()
    children: dict[int, list[int]] = {}
    for pid, (ppid, _, _) in table.items():
        children.setdefault(ppid, []).append(pid)
    found: set[tuple[int, int]] = set()
    todo = list(pids)
    while todo:
        for child in children.get(todo.pop(), []):
            if (child, table[child][1]) not in found:
                found.add((child, table[child][1]))
                todo.append(child)
    return found


class LocalCluster:
    """A Ray head and ``nodes - 1`` more nodes on this machine, each its own
    ``ray start --block`` process (a process group of its own), sharing one temporary
    directory and one authentication token; stopped by process id, never ``ray stop``.
    This process becomes a driver of the cluster too: it must not have imported Ray
    before :meth:`start` (Ray reads the authentication mode from the environment when it
    is imported).

        with LocalCluster(nodes=2, cpus_per_node=1) as cluster:
            subprocess.run([...], env=cluster.env())   # a driver: RAY_AUTH_* set
    """

    def __init__(self, nodes: int = 2, cpus_per_node: int = 1, log_dir: Path | None = None,
                 timeout: float = 180.0) -> None:
        self.n_nodes, self.cpus_per_node, self.timeout = int(nodes), int(cpus_per_node), timeout
        # short: Ray's socket paths live under it (a Unix socket path has ~107 characters)
        self.temp_dir = Path(tempfile.mkdtemp(prefix="rayc", dir="/tmp"))
        self.log_dir = Path(log_dir) if log_dir is not None else self.temp_dir
        self.token_path = self.temp_dir / "auth_token"
        self.address: str | None = None
        self.nodes: list[dict[str, Any]] = []
        self.start_s = 0.0
        self._procs: list[subprocess.Popen] = []
        self._saved_env: dict[str, str | None] = {}

    def env(self) -> dict[str, str]:
        """The environment of a node or a driver: this checkout first on the path, token
        authentication with this cluster's token, no usage statistics."""
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            [str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
        env.update({"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN_PATH": str(self.token_path),
                    "RAY_USAGE_STATS_ENABLED": "0"})
        return env

    def _start_node(self, args: list[str], name: str) -> subprocess.Popen:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        with open(self.log_dir / f"{name}.log", "w") as log:
            proc = subprocess.Popen(
                [sys.executable, "-m", "ray.scripts.scripts", "start", "--block",
                 "--num-cpus", str(self.cpus_per_node), "--disable-usage-stats", *args],
                env=self.env(), cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL, start_new_session=True)
        self._procs.append(proc)
        return proc

    def _log_tail(self, name: str) -> str:
        try:
            return (self.log_dir / f"{name}.log").read_text(errors="replace")[-1500:]
        except OSError:
            return ""

    def start(self) -> None:
        t0 = time.perf_counter()
        self.token_path.write_text(secrets.token_hex(32))
        self.token_path.chmod(0o600)
        head = self._start_node(["--head", "--port", str(free_port()),
                                 "--include-dashboard", "false",
                                 "--temp-dir", str(self.temp_dir)], "head")
        address_file = self.temp_dir / "ray_current_cluster"   # the head writes its address
        deadline = time.monotonic() + self.timeout
        while not (address_file.exists() and address_file.read_text().strip()):
            if head.poll() is not None:
                raise ClusterError(f"the head exited ({head.returncode}):\n"
                                   f"{self._log_tail('head')}")
            if time.monotonic() > deadline:
                raise ClusterError(f"the head gave no address in {self.timeout:.0f} s:\n"
                                   f"{self._log_tail('head')}")
            time.sleep(0.5)
        self.address = address_file.read_text().strip()
        for k in range(1, self.n_nodes):
            self._start_node(["--address", self.address], f"node{k}")
        for key in ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN_PATH", "RAY_USAGE_STATS_ENABLED"):
            self._saved_env[key] = os.environ.get(key)
            os.environ[key] = self.env()[key]     # this process is a driver too
        self.nodes = self._wait_for_nodes(deadline)
        self.start_s = time.perf_counter() - t0

    def _wait_for_nodes(self, deadline: float) -> list[dict[str, Any]]:
        import ray

        ray.init(address=self.address, include_dashboard=False, log_to_driver=False,
                 configure_logging=False)
        try:
            while True:
                alive = [n for n in ray.nodes() if n.get("Alive")]
                if len(alive) >= self.n_nodes:
                    return [{"node_id": n["NodeID"][:12], "ip": n["NodeManagerAddress"],
                             "cpus": n.get("Resources", {}).get("CPU", 0.0)} for n in alive]
                dead = [i for i, p in enumerate(self._procs) if p.poll() is not None]
                if dead or time.monotonic() > deadline:
                    name = "head" if dead and dead[0] == 0 else f"node{dead[0] if dead else 1}"
                    raise ClusterError(f"{len(alive)} of {self.n_nodes} nodes joined:\n"
                                       f"{self._log_tail(name)}")
                time.sleep(0.5)
        finally:
            ray.shutdown()

    def stop(self) -> list[int]:
        """Stop every node: SIGTERM, then SIGKILL to the process groups, to the nodes'
        descendants (Ray's workers lead process groups of their own) and to whatever
        still names the temporary directory; the pids that had to be killed so."""
        family = descendants([p.pid for p in self._procs])
        for proc in reversed(self._procs):   # the other nodes first, the head last
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in reversed(self._procs):
            try:
                proc.wait(timeout=45)
            except subprocess.TimeoutExpired:
                pass
        killed = []
        for proc in self._procs:
            try:
                os.killpg(proc.pid, signal.SIGKILL)   # each node leads its own group
            except (ProcessLookupError, PermissionError):
                pass
            if proc.poll() is None:
                proc.wait(timeout=10)
        mark = str(self.temp_dir).encode()
        for pid, (_, started, cmdline) in processes().items():
            if ((pid, started) in family or mark in cmdline) and pid != os.getpid():
                try:
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
                except (ProcessLookupError, PermissionError):
                    pass
        for key, value in self._saved_env.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        shutil.rmtree(self.temp_dir, ignore_errors=True)
        return killed

    def __enter__(self) -> LocalCluster:
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        left = self.stop()
        if left:
            print(f"cluster: {len(left)} process(es) outlived their node and were killed: "
                  f"{left}", file=sys.stderr)


# ----------------------------------------------------------------------------- histories


def write_profile(path: Path, args: argparse.Namespace) -> None:
    """An experiment.yaml with one profile, ``cluster``, and the shipped arms and initial
    policies."""
    shipped = read_yaml(config_path("experiment.yaml"))
    profile: dict[str, Any] = {"iterations": args.iterations, "samples": args.samples,
                               "seeds": 1, "arms": args.arms.split(","),
                               "initial_policies": args.initial_policies.split(",")}
    if args.learning_reward:
        profile["learning_reward"] = args.learning_reward
    doc = {"profiles": {"cluster": profile}, "initial_policies": shipped["initial_policies"],
           "arms": shipped["arms"]}
    atomic_write_text(path, yaml.safe_dump(doc, sort_keys=False))


def run_experiment(label: str, out: Path, profile: Path, executor_args: list[str],
                   env: dict[str, str]) -> dict[str, Any]:
    """One ``python -m creps_ros experiment`` into ``out``: its wall time and summary."""
    cmd = [sys.executable, "-m", "creps_ros", "experiment", "--profile", "cluster",
           "--config", str(profile), "--out", str(out), "--motion", "0", "--no-context",
           *executor_args]
    log_path = out.parent / f"{out.name}.log"
    t0 = time.perf_counter()
    with open(log_path, "w") as log:
        log.write("$ " + shlex.join(cmd) + "\n")
        log.flush()
        code = subprocess.call(cmd, env=env, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    wall = time.perf_counter() - t0
    if code != 0 or not (out / "summary.json").exists():
        tail = log_path.read_text(errors="replace")[-2000:]
        raise RuntimeError(f"the {label} experiment failed (exit {code}):\n{tail}")
    summary = json.loads((out / "summary.json").read_text())
    runs = summary["arms"]
    return {"label": label, "command": shlex.join(cmd[1:]), "wall_s": wall,
            "learning_s": sum(float(r["wall_s"]) for r in runs),
            "rollouts": sum(int(r["rollouts"]) for r in runs),
            "samples": sum(int(r["samples"]) for r in runs),
            "waves": wave_sizes(out / "history")}


def wave_sizes(history: Path) -> list[int]:
    """Every wave's task count over all runs and iterations: a sample that ran k variant
    rollouts was in the first k waves of its iteration."""
    waves = []
    for path in sorted(history.glob("*.jsonl")):
        by_iteration: dict[int, list[int]] = {}
        for line in path.read_text().splitlines():
            if line.strip():
                row = json.loads(line)
                by_iteration.setdefault(row["iteration"], []).append(row["variant_rollouts"])
        for ran in by_iteration.values():
            waves += [sum(1 for k in ran if k > w) for w in range(max(ran))]
    return waves


def compare_trees(a: Path, b: Path, parts: tuple[str, ...] = ("history", "policies")
                  ) -> dict[str, Any]:
    """Byte comparison of the files under ``parts`` of two experiment directories:
    the files compared, and every difference (missing on one side, or the first line
    that differs)."""
    names = sorted({p.relative_to(root).as_posix() for root in (a, b) for part in parts
                    for p in (root / part).rglob("*") if p.is_file()})
    diffs = []
    for name in names:
        fa, fb = a / name, b / name
        if not (fa.exists() and fb.exists()):
            diffs.append(f"{name}: only in {'the first' if fa.exists() else 'the second'}")
            continue
        ta, tb = fa.read_bytes(), fb.read_bytes()
        if ta != tb:
            la, lb = ta.splitlines(), tb.splitlines()
            line = next((i for i, (x, y) in enumerate(zip(la, lb, strict=False))
                         if x != y),
                        min(len(la), len(lb)))
            diffs.append(f"{name}: differs from line {line + 1} ({len(la)} / {len(lb)} lines)")
    return {"files": len(names), "identical": not diffs and bool(names), "differences": diffs}


# ----------------------------------------------------------------------------- overhead


def _planning(learning_reward: str | None) -> tuple[Any, dict[str, Any]]:
    """The experiment's evaluator's model and the options its learning batches plan
    their verdicts with."""
    from creps_ros.sim.config import load_config
    from creps_ros.sim.obstacles import obstacle_config

    cfg = obstacle_config("pallet", load_config())
    mode = learning_reward or cfg.cautious.learning_reward
    options: dict[str, Any] = {"stop_on_unsafe": mode != "paper"}
    if mode == "paper":
        options["topple_tilt_deg"] = cfg.cautious.topple_tilt_deg
    return cfg, options


def learning_tasks(history: Path, learning_reward: str | None
                   ) -> tuple[list[Any], list[list[int]], list[tuple[list[int], Any,
                                                                    dict[str, Any]]]]:
    """Every variant rollout the learning iterations of the experiment whose ``history``
    directory is given ran, rebuilt from its samples (policy, verdict seed, rollouts
    run, failing variant): the waves follow the evaluator's order, the variants that
    found most policies unsafe so far first, so a sample that ran k rollouts ran the
    first k variants of that order.  Also the waves (each a list of indices into the
    rollouts, in the order the executor got them) and, per sample that ran every
    variant, where its rollouts are in the list (in design order), its verdict's plan
    and its history row, to check the rebuilt rollouts against what the experiment
    recorded."""
    from creps_ros.sim.cautious import plan_verdict

    cfg, options = _planning(learning_reward)
    names = [v.name for v in plan_verdict(np.zeros(6), 0, cfg).variants]
    tasks: list[Any] = []
    waves: list[list[int]] = []
    full: list[tuple[list[int], Any, dict[str, Any]]] = []
    for path in sorted(history.glob("*.jsonl")):
        rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        failures = [0] * len(names)
        for it in sorted({r["iteration"] for r in rows}):
            order = sorted(range(len(names)), key=lambda k: (-failures[k], k))
            batch = [r for r in rows if r["iteration"] == it]
            first = len(waves)
            waves += [[] for _ in range(max(r["variant_rollouts"] for r in batch))]
            for r in batch:
                plan = plan_verdict(r["omega"], int(r["seed"]), cfg, **options)
                ran = order[:r["variant_rollouts"]]
                if len(ran) == len(names):
                    full.append(([len(tasks) + ran.index(k) for k in range(len(names))],
                                 plan, r))
                for j, k in enumerate(ran):
                    waves[first + j].append(len(tasks))
                    tasks.append(plan.tasks[k])
                if r["failing_variant"] is not None:
                    failures[names.index(r["failing_variant"])] += 1
    return tasks, waves, full


def reproduced(results: list[Any], full: list[tuple[list[int], Any, dict[str, Any]]]
               ) -> int:
    """How many of the samples that ran every variant get the reward and safety their
    history row recorded from the rebuilt rollouts' results."""
    same = 0
    for where, plan, row in full:
        v = plan.verdict([results[i] for i in where])
        same += int(float(v.reward) == row["reward"] and bool(v.safe) == row["safe"])
    return same


def timing_tasks(n_tasks: int, seed: int, initial_policy: str, learning_reward: str | None,
                 pool: list[Any] | None = None) -> list[Any]:
    """``n_tasks`` variant rollouts picked at random (``seed``) from ``pool`` (e.g. an
    experiment's :func:`learning_tasks`), or without one from the verdicts of
    ``n_tasks`` policies drawn from ``initial_policy`` (config/experiment.yaml)."""
    from creps_ros.sim.cautious import plan_verdict

    rng = np.random.default_rng(seed)
    if not pool:
        cfg, options = _planning(learning_reward)
        init = read_yaml(config_path("experiment.yaml"))["initial_policies"][initial_policy]
        omegas = np.asarray(init["mean"]) + rng.standard_normal((n_tasks, 6)) \
            * np.asarray(init["std"])
        pool = [t for k, w in enumerate(omegas) for t in plan_verdict(w, k, cfg, **options).tasks]
    pick = sorted(rng.choice(len(pool), size=min(n_tasks, len(pool)), replace=False))
    return [pool[i] for i in pick]


def serial_pass(tasks: list[Any]) -> tuple[list[float], list[Any]]:
    """Each task's wall time and result, ``tasks`` run one after another in this
    process."""
    from creps_ros.sim.cautious import run_variant

    walls, results = [], []
    with c_stdout_redirected():
        run_variant(tasks[0])   # the world built once, as the timed batches have it
        for t in tasks:
            t0 = time.perf_counter()
            results.append(run_variant(t))
            walls.append(time.perf_counter() - t0)
    return walls, results


def echo(x: Any) -> Any:
    """Executor task that returns its argument: what a task costs without its work."""
    return x


def time_batches(tasks: list[Any], address: str, cores: int, rounds: int, n_echo: int
                 ) -> dict[str, Any]:
    """The batch serially, on a process pool of ``cores`` workers and on the cluster,
    interleaved; per round and executor the wall time and the tasks' own wall times; and
    ``n_echo`` tasks that only carry a rollout's result there and back."""
    from creps_ros.sim.cautious import run_variant
    from creps_ros.sim.executors import make_executor

    warm = tasks[:min(len(tasks), 2 * cores)]
    walls: dict[str, list[float]] = {"serial": [], "process": [], "ray": []}
    inside: dict[str, list[float]] = {"serial": [], "process": [], "ray": []}
    reference = None
    same = True
    with contextlib.ExitStack() as stack:
        with c_stdout_redirected():   # PyBullet's prints, here and in the pool's workers
            executors = {"serial": stack.enter_context(make_executor("serial")),
                         "process": stack.enter_context(make_executor("process", cores)),
                         "ray": stack.enter_context(make_executor("ray", address=address))}
            if executors["ray"].workers != cores:
                raise ClusterError(f"the cluster has {executors['ray'].workers} CPUs, "
                                   f"expected {cores}")
            for ex in executors.values():
                payload = ex.map(run_variant, warm)[0]   # workers up, worlds built
            executors["process"].map(echo, [payload] * cores)
            executors["ray"].map(echo, [payload] * cores)
        echo_walls: dict[str, list[float]] = {"process": [], "ray": []}
        for r in range(rounds):
            for name, ex in executors.items():
                with c_stdout_redirected():
                    t0 = time.perf_counter()
                    results = ex.map(run_variant, tasks)
                    walls[name].append(time.perf_counter() - t0)
                inside[name].append(sum(res.wall_time for res in results))
                if reference is None:
                    reference = results
                else:
                    same = same and all(x.same_outcome(y) for x, y in
                                        zip(reference, results, strict=True))
            for name in echo_walls:
                t0 = time.perf_counter()
                executors[name].map(echo, [payload] * n_echo)
                echo_walls[name].append(time.perf_counter() - t0)
            print(f"  round {r + 1}/{rounds}: " + ", ".join(
                f"{k} {v[-1]:.2f} s" for k, v in walls.items()), flush=True)
    return {"tasks": len(tasks), "cores": cores, "rounds": rounds, "walls": walls,
            "inside": inside, "same_outcomes": same, "echo_tasks": n_echo,
            "echo_walls": echo_walls, "result_bytes": len(pickle.dumps(payload))}


def _stats(xs: list[float]) -> dict[str, float]:
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs)}


def overheads(t: dict[str, Any]) -> dict[str, Any]:
    """Seconds per rollout (serial) and, per parallel executor and round,
    (wall x cores - serial wall) / tasks and (wall x cores - the tasks' own time) / tasks."""
    n, c = t["tasks"], t["cores"]
    serial = t["walls"]["serial"]
    out: dict[str, Any] = {"per_rollout": _stats([w / n for w in serial])}
    for name in ("process", "ray"):
        walls, inside = t["walls"][name], t["inside"][name]
        out[name] = {
            "wall": _stats(walls),
            "per_task": _stats([(w * c - s) / n for w, s in zip(walls, serial, strict=True)]),
            "outside_tasks": _stats([(w * c - i) / n for w, i in zip(walls, inside,
                                                                       strict=True)]),
            "task_slowdown": _stats([i / s for i, s in zip(inside, serial, strict=True)]),
        }
        if t.get("echo_tasks"):
            out[name]["echo_per_task"] = _stats([w / t["echo_tasks"]
                                                 for w in t["echo_walls"][name]])
    return out


# ----------------------------------------------------------------------------- cost model


def predict(rollouts: int, per_rollout: float, per_task: float, cores: int) -> float:
    """The cost model: rollouts x (seconds per rollout + overhead per task) / cores."""
    return rollouts * (per_rollout + per_task) / cores


def predict_waves(waves: list[int], per_rollout: float, per_task: float, cores: int) -> float:
    """The same with the barrier after each wave: ceil(wave / cores) rollouts in a row."""
    return sum(math.ceil(w / cores) for w in waves) * (per_rollout + per_task)


def predict_schedule(waves: list[list[int]], durations: list[float], per_task: float,
                     cores: int) -> float:
    """The waves one after another, each spread over ``cores`` workers as the executors
    hand out tasks (the next task to the first worker free), each task taking its
    serial time plus ``per_task``: the sum of the waves' makespans."""
    total = 0.0
    for wave in waves:
        free = [0.0] * cores
        for i in wave:
            k = free.index(min(free))
            free[k] += durations[i] + per_task
        total += max(free)
    return total


def cost_model(runs: dict[str, dict[str, Any]], ov: dict[str, Any], cores: int,
               serial: dict[str, Any] | None = None) -> dict[str, Any]:
    """Predicted against measured learning time per experiment; seconds per rollout from
    the serial pass over the experiment's own rollouts if there was one (and the waves
    scheduled with each rollout's own time), else the timed batch's (and every wave
    ceil(wave / cores) rollouts long)."""
    s = serial["per_rollout"] if serial else ov["per_rollout"]["median"]
    rows = {}
    for name, run in runs.items():
        o = ov[name]["per_task"]["median"]
        rows[name] = {"rollouts": run["rollouts"], "waves": len(run["waves"]),
                      "per_rollout": s, "per_task": o,
                      "per_rollout_from": "serial pass" if serial else "timed batch",
                      "predicted_s": predict(run["rollouts"], s, o, cores),
                      "predicted_waves_s": predict_schedule(
                          serial["waves"], serial["durations"], o, cores) if serial
                      else predict_waves(run["waves"], s, o, cores),
                      "learning_s": run["learning_s"], "wall_s": run["wall_s"],
                      "rest_s": run["wall_s"] - run["learning_s"]}
    return rows


def project(profile: str, durations: list[float], per_task: float, cores: list[int],
            seed: int = 0) -> dict[str, Any]:
    """The learning time of a profile of config/experiment.yaml on ``cores`` CPUs, if its
    rollouts cost what ``durations`` (a serial pass's) did: the cost model, and the waves
    scheduled (every sample of a batch runs every variant, as with the paper's reward;
    the runs one after another; each wave's rollout times drawn from ``durations``)."""
    from creps_ros.experiments.design import load_experiment

    exp = load_experiment(profile)
    n_var = 8   # the gate's ff8 design
    runs = len(exp.arms) * len(exp.initial_policies) * exp.seeds
    n_waves = runs * exp.iterations * n_var
    rollouts = n_waves * exp.samples
    rng = np.random.default_rng(seed)
    mean = float(np.mean(durations))
    rows = []
    for c in cores:
        # the same number of waves, each a fresh draw of ``samples`` rollout times
        drawn = rng.choice(durations, size=(min(n_waves, 400), exp.samples))
        per_wave = statistics.mean(predict_schedule([list(range(exp.samples))], list(w),
                                                    per_task, c) for w in drawn)
        rows.append({"cores": c, "predicted_s": predict(rollouts, mean, per_task, c),
                     "scheduled_s": per_wave * n_waves})
    return {"profile": profile, "runs": runs, "waves": n_waves, "rollouts": rollouts,
            "per_rollout": mean, "per_task": per_task, "rows": rows}


# ----------------------------------------------------------------------------- report


def markdown(rep: dict[str, Any]) -> str:
    ov, t = rep.get("overhead"), rep.get("timing")
    h = rep["histories"]
    lines = [f"`python -m creps_ros.bench.ray_cluster {rep['command']}` ({rep['date']}; "
             f"{rep['machine']}; load average {rep['load_start']:.1f} at the start, "
             f"{rep['load_end']:.1f} at the end; commit {rep['commit'][:12]})", "",
             f"Cluster: {len(rep['nodes'])} nodes x {rep['cpus_per_node']} CPU "
             f"(`ray start`, up in {rep['cluster_start_s']:.0f} s), address "
             f"{rep['address']}."]
    if h is not None:
        lines += ["", f"Histories, process x {rep['cores']} against Ray on the cluster: "
                      f"**{'identical' if h['identical'] else 'DIFFERENT'}** ({h['files']} "
                      f"files of `history/` and `policies/`)"
                      + ("" if h["identical"] else ": " + "; ".join(h["differences"])) + "."]
    if ov is not None:
        p = ov["per_rollout"]
        lines += ["", f"Batch of {t['tasks']} cautious rollouts, {t['rounds']} rounds "
                      f"interleaved (median, min-max over the rounds); rollout outcomes "
                      f"identical on all three: {'yes' if t['same_outcomes'] else 'NO'}; a "
                      f"result is {t['result_bytes'] / 1e3:.0f} kB pickled, "
                      f"{t['echo_tasks']} of them carried there and back per round:", "",
                  "| executor | wall [s] | per rollout [s] | overhead per task [s] | of it "
                  "outside the tasks [s] | tasks' own time / serial | a result there and "
                  "back [ms] |",
                  "|---|---|---|---|---|---|---|",
                  f"| serial | {_cell(t['walls']['serial'])} | {_cell(p)} | | | | |"]
        for name in ("process", "ray"):
            o = ov[name]
            ms = {k: 1e3 * v for k, v in o["echo_per_task"].items()}
            lines.append(f"| {name} x {t['cores']} | {_cell(o['wall'])} | | "
                         f"{_cell(o['per_task'], 3)} | {_cell(o['outside_tasks'], 3)} | "
                         f"{_cell(o['task_slowdown'])} | {_cell(ms, 1)} |")
    sp = rep.get("serial_pass")
    if sp:
        lines += ["", f"The experiment's {sp['rollouts']} learning rollouts, rebuilt from "
                      f"its history, once serially: {sp['wall_s']:.1f} s, "
                      f"{sp['per_rollout']:.3f} s per rollout; {sp['reproduced']} of the "
                      f"{sp['checked']} samples that ran every variant get the reward and "
                      f"safety the history recorded."]
    if rep.get("cost_model"):
        first = next(iter(rep["cost_model"].values()))
        lines += ["", f"Cost model, rollouts x (s per rollout + overhead per task) / cores, "
                      f"s per rollout {first['per_rollout']:.3f} ({first['per_rollout_from']}), "
                      f"against the experiment's learning time:", "",
                  "| experiment | rollouts | waves | predicted [s] | the waves scheduled "
                  "[s] | measured learning [s] | whole command [s] |",
                  "|---|---|---|---|---|---|---|"]
        for name, r in rep["cost_model"].items():
            lines.append(f"| {name} | {r['rollouts']} | {r['waves']} | "
                         f"{r['predicted_s']:.1f} | {r['predicted_waves_s']:.1f} | "
                         f"{r['learning_s']:.1f} | {r['wall_s']:.1f} |")
    pj = rep.get("projection")
    if pj:
        lines += ["", f"Projection for the `{pj['profile']}` profile ({pj['runs']} runs one "
                      f"after another, {pj['waves']} waves, {pj['rollouts']} learning "
                      f"rollouts), {pj['per_rollout']:.3f} s per rollout and "
                      f"{1e3 * pj['per_task']:.1f} ms per task (Ray's, a result there and "
                      f"back), on dedicated cores:", "",
                  "| cores | cost model [h] | the waves scheduled [h] |", "|---|---|---|"]
        lines += [f"| {r['cores']} | {r['predicted_s'] / 3600:.1f} | "
                  f"{r['scheduled_s'] / 3600:.1f} |" for r in pj["rows"]]
    return "\n".join(lines) + "\n"


def _cell(x: dict[str, float] | list[float], digits: int = 2) -> str:
    s = _stats(x) if isinstance(x, list) else x
    return f"{s['median']:.{digits}f} ({s['min']:.{digits}f}-{s['max']:.{digits}f})"


def parse(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m creps_ros.bench.ray_cluster",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--cpus-per-node", type=int, default=1)
    ap.add_argument("--iterations", type=int, default=2, help="the experiment's iterations")
    ap.add_argument("--samples", type=int, default=8, help="cautious samples per iteration")
    ap.add_argument("--arms", default="creps_gauss", help="comma list of arms")
    ap.add_argument("--initial-policies", default="flat", help="comma list")
    ap.add_argument("--learning-reward", default="paper", choices=("paper", "stop_at_unsafe"),
                    help="how a learning sample's variants run (default: the full profile's)")
    ap.add_argument("--tasks", type=int, default=16, help="rollouts of the timed batch")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds of the batch")
    ap.add_argument("--echo-tasks", type=int, default=64,
                    help="tasks per round that only carry a rollout's result there and back")
    ap.add_argument("--seed", type=int, default=0, help="seed of the timed batch's policies")
    ap.add_argument("--skip", default="", help="comma list of histories,serial,overhead")
    ap.add_argument("--project", default="full",
                    help="a profile whose learning time to project from the figures ('': none)")
    ap.add_argument("--project-cores", default="2,16,32,64,150",
                    help="the cluster sizes of the projection")
    ap.add_argument("--out", type=Path, help="keep the experiments and the nodes' logs here")
    ap.add_argument("--json", type=Path, help="write every figure here")
    ap.add_argument("--markdown", type=Path, help="write the summary here")
    args = ap.parse_args(argv)
    if args.iterations < 1 or args.samples < 2 or args.tasks < 1 or args.rounds < 1 \
            or args.cpus_per_node < 1 or args.echo_tasks < 1:
        ap.error("need --iterations >= 1, --samples >= 2, --tasks, --rounds, --echo-tasks "
                 "and --cpus-per-node >= 1")
    return args


def measure(args: argparse.Namespace, skip: set[str], cluster: LocalCluster, work: Path,
            rep: dict[str, Any]) -> int:
    """Everything measured on the running cluster, into ``rep``; the exit status."""
    cores = int(sum(n["cpus"] for n in cluster.nodes))
    rep.update(address=cluster.address, nodes=cluster.nodes, cores=cores,
               cluster_start_s=cluster.start_s)
    print(f"cluster up in {cluster.start_s:.0f} s at {cluster.address}: "
          f"{len(cluster.nodes)} nodes, {cores} CPUs", flush=True)
    status = 0
    runs: dict[str, dict[str, Any]] = {}
    if "histories" not in skip:
        profile = work / "experiment.yaml"
        write_profile(profile, args)
        for name, ex_args in (("process", ["--executor", "process", "--workers", str(cores)]),
                              ("ray", ["--executor", "ray", "--ray-address", cluster.address])):
            out = work / name
            shutil.rmtree(out, ignore_errors=True)   # a fresh run, never a resume
            runs[name] = r = run_experiment(name, out, profile, ex_args, cluster.env())
            print(f"experiment on {name}: {r['wall_s']:.1f} s, of it learning "
                  f"{r['learning_s']:.1f} s, {r['rollouts']} rollouts in "
                  f"{len(r['waves'])} waves", flush=True)
        rep["experiments"] = runs
        rep["histories"] = h = compare_trees(work / "process", work / "ray")
        print(f"histories: {'identical' if h['identical'] else 'DIFFERENT'} "
              f"({h['files']} files)", flush=True)
        for d in h["differences"]:
            print(f"  {d}")
        if not h["identical"]:
            status = 1
    pool: list[Any] = []
    if runs:
        with c_stdout_redirected():   # PyBullet's banner on import
            pool, waves, full = learning_tasks(work / "process" / "history",
                                               args.learning_reward)
        if len(pool) != runs["process"]["rollouts"]:
            raise RuntimeError(f"rebuilt {len(pool)} rollouts from the history, the "
                               f"experiment ran {runs['process']['rollouts']}")
    if "serial" not in skip and pool:
        print(f"the experiment's {len(pool)} learning rollouts once serially", flush=True)
        durations, results = serial_pass(pool)
        wall = sum(durations)
        rep["serial_pass"] = sp = {"rollouts": len(pool), "wall_s": wall,
                                   "per_rollout": wall / len(pool), "checked": len(full),
                                   "reproduced": reproduced(results, full),
                                   "durations": durations, "waves": waves}
        print(f"  {wall:.1f} s, {wall / len(pool):.3f} s per rollout; {sp['reproduced']} of "
              f"{sp['checked']} samples that ran every variant get their recorded reward "
              f"and safety", flush=True)
        if sp["reproduced"] != sp["checked"]:
            status = 1
    if "overhead" not in skip:
        print(f"timing {args.tasks} rollouts x {args.rounds} rounds (serial, process x "
              f"{cores}, ray x {cores})", flush=True)
        with c_stdout_redirected():   # PyBullet's banner on import
            tasks = timing_tasks(args.tasks, args.seed, args.initial_policies.split(",")[0],
                                 args.learning_reward, pool)
        rep["timing"] = time_batches(tasks, cluster.address, cores, args.rounds,
                                     args.echo_tasks)
        rep["overhead"] = overheads(rep["timing"])
        if runs:
            rep["cost_model"] = cost_model(runs, rep["overhead"], cores,
                                           rep.get("serial_pass"))
        if rep.get("serial_pass") and args.project:
            rep["projection"] = project(
                args.project, rep["serial_pass"]["durations"],
                rep["overhead"]["ray"]["echo_per_task"]["median"],
                [int(c) for c in args.project_cores.split(",")], args.seed)
    return status


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    skip = set(filter(None, args.skip.split(",")))
    if importlib.util.find_spec("ray") is None:   # not imported: see LocalCluster
        print("no two-node cluster: Ray is not installed (pip install 'ray==2.60.0')")
        return NO_CLUSTER
    work = Path(tempfile.mkdtemp(prefix="creps_ray_cluster_")) if args.out is None \
        else args.out.resolve()
    work.mkdir(parents=True, exist_ok=True)
    rep: dict[str, Any] = {
        "command": shlex.join(sys.argv[1:] if argv is None else argv),
        "date": time.strftime("%Y-%m-%d"), "machine": machine(), "commit": commit(ROOT),
        "load_start": os.getloadavg()[0], "cpus_per_node": args.cpus_per_node,
        "histories": None}
    print(f"ray cluster benchmark: {machine()}, load average {rep['load_start']:.1f}; "
          f"work in {work}", flush=True)
    status = 0
    cluster = LocalCluster(nodes=2, cpus_per_node=args.cpus_per_node, log_dir=work)
    try:
        try:
            cluster.start()
        except Exception as exc:  # whatever keeps Ray from forming the cluster here
            print(f"no two-node cluster: {type(exc).__name__}: {exc}")
            return NO_CLUSTER
        status = measure(args, skip, cluster, work, rep)
    finally:
        left = cluster.stop()
        if left:
            print(f"cluster: {len(left)} process(es) outlived their node and were killed: "
                  f"{left}", file=sys.stderr)
        if args.out is None:
            shutil.rmtree(work, ignore_errors=True)
    rep["load_end"] = os.getloadavg()[0]
    text = markdown(rep)
    print("\n" + text)
    if args.json is not None:
        atomic_write_text(args.json, json.dumps(rep, indent=1) + "\n")
    if args.markdown is not None:
        atomic_write_text(args.markdown, text)
    return status


if __name__ == "__main__":
    raise SystemExit(main())
