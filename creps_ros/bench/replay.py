"""Replay fidelity: how many flipper commands a replayed bag reproduces bit for bit.

    python -m creps_ros.bench.replay [--runs 3] [--load 0] [--seconds 12] [--out DIR]

Each run, as test/nodes/test_replay_determinism.py does it: ``sim_rover`` (nominal model,
real time) drives over the pallet at 0.3 m/s for ``--seconds`` while a
``flipper_controller`` runs a certified climbing policy, and ``bag_record`` records the
controller's inputs (``/imu``, ``/odom``, ``/points``, ``/certified_policy``) and outputs
(``/flipper_controller/state``, ``/flipper_position_controller/commands``). Then
``bag_replay`` plays the recorded inputs into a fresh controller on another ROS domain,
recorded the same way. ``--load K`` starts K busy-loop processes for the replay.

The controller states while the policy ran are keyed by IMU pitch (unique per message).
Per run the table gives how many the live and the replayed controller produced, how many
pitches both have, the fraction of those whose (height, front, rear) are bit-identical, and
p50 / p99 of |front command difference| [rad]. Each command is the policy at the message's
pitch and at the height the controller holds when it arrives; which height that is depends
on how scans, odometry and IMU messages interleave on arrival, so the identical fraction is
a figure of the machine's scheduling (the test asserts what holds under any scheduling).
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from creps_ros.bringup.graph import NodeSpec
from creps_ros.bringup.runner import GraphProcesses
from creps_ros.common.provenance import machine
from creps_ros.common.resources import share_directory

INPUTS = ("/imu", "/odom", "/points", "/certified_policy")
OUTPUTS = ("/flipper_controller/state", "/flipper_position_controller/commands")
STATE_TOPIC = "/flipper_controller/state"
#: climbs the pallet: the height input matters (the integration test's policy)
OMEGA = [0.4, 3.0, 0.5, 0.0, 0.0, 0.0]
SPEED = 0.3            # [m/s] driven by cmd_vel
#: ROS domains the benchmark uses, [first, last + 1): clear of the test harness' 20..169
DOMAINS = (170, 232)

SIM_ROVER = NodeSpec("sim_rover", "creps_ros.nodes.sim_rover", "sim_rover.yaml",
                     {"world": "nominal", "real_time_factor": 1.0})
# the controllers run on system time (the certificate is issued on it) while sim_rover
# stamps its IMU with simulated time, and the replayed bag keeps the recorded stamps: the
# IMU stamp check would refuse them all, so it is off here
CONTROLLER = NodeSpec("flipper_controller", "creps_ros.nodes.flipper_controller",
                      "flipper_controller.yaml",
                      {"imu_timeout": 1.0, "points_timeout": 5.0,
                       "max_imu_stamp_offset": 0.0}, needs_key=True)


class BenchError(RuntimeError):
    """A node did not start or a step failed; the message says which, with its log."""


@dataclass(frozen=True)
class RunResult:
    live: int
    replayed: int
    common: int
    identical: float
    front_p50: float
    front_p99: float
    replay_seconds: float


def domain_id(n: int) -> int:
    """``n`` folded into :data:`DOMAINS`."""
    lo, hi = DOMAINS
    return lo + (n - lo) % (hi - lo)


def ros_env(domain: int) -> dict[str, str]:
    return dict(os.environ, ROS_DOMAIN_ID=str(domain),
                ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")


def _tail(path: Path, lines: int = 15) -> str:
    try:
        text = path.read_text(errors="replace").splitlines()
    except OSError:
        return "(no log)"
    return "\n".join(text[-lines:]) or "(empty log)"


class Children:
    """Every process a run starts, so one ``stop_all`` in a ``finally`` ends them all."""

    def __init__(self) -> None:
        self.graphs: list[GraphProcesses] = []
        self.procs: list[tuple[str, subprocess.Popen, Path | None]] = []

    def graph(self, specs: list[NodeSpec], key: Path, domain: int,
              log_dir: Path) -> GraphProcesses:
        g = GraphProcesses(specs, share_directory() / "config", key, env=ros_env(domain),
                           log_dir=log_dir, echo=False)
        self.graphs.append(g)
        return g

    def popen(self, name: str, argv: list[str], env: dict[str, str] | None,
              log: Path | None) -> subprocess.Popen:
        out = open(log, "w") if log is not None else subprocess.DEVNULL
        try:
            proc = subprocess.Popen(argv, env=env, stdout=out, stderr=subprocess.STDOUT)
        finally:
            if log is not None:
                out.close()   # the child holds its own copy
        self.procs.append((name, proc, log))
        return proc

    def check(self, graph: GraphProcesses | None = None, ignore: tuple[str, ...] = ()) -> None:
        """BenchError naming any node that has exited (with the end of its log)."""
        for name, code in graph.dead() if graph is not None else []:
            log = graph.log_dir / f"{name}.log" if graph.log_dir else None
            raise BenchError(f"{name} exited with status {code}:\n"
                             f"{_tail(log) if log else ''}")
        for name, proc, log in self.procs:
            if proc.poll() is not None and name not in ignore and not name.startswith("hog"):
                raise BenchError(f"{name} exited with status {proc.returncode}:\n"
                                 f"{_tail(log) if log else ''}")

    @staticmethod
    def stop(proc: subprocess.Popen, timeout: float = 30.0) -> None:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()

    def stop_all(self) -> None:
        for name, proc, _log in reversed(self.procs):
            if name.startswith("hog"):
                proc.kill()
            self.stop(proc)
        for g in reversed(self.graphs):
            g.stop()
        self.procs.clear()
        self.graphs.clear()


def recorder_argv(out: Path, topics: tuple[str, ...]) -> list[str]:
    return [sys.executable, "-m", "creps_ros.nodes.bag_record", "-o", str(out), *topics,
            "--ros-args", "-p", "status_period:=0.0"]


HOG = "while True:\n    pass\n"


def policy_states(bag: Path) -> dict[float, tuple[float, float, float]]:
    """First controller state per IMU pitch while the policy ran: pitch -> (height, front,
    rear), read with the package's own bag reader."""
    from creps_ros_interfaces.msg import ControllerState
    from rclpy.serialization import deserialize_message

    from creps_ros.bag.reader import BagReader

    out: dict[float, tuple[float, float, float]] = {}
    for m in BagReader(bag).messages(topics={STATE_TOPIC}):
        s = deserialize_message(m.data, ControllerState)
        if s.mode == ControllerState.MODE_POLICY and s.pitch not in out:
            out[float(s.pitch)] = (float(s.height_ahead), float(s.front), float(s.rear))
    return out


def compare(live: dict, replayed: dict, seconds: float) -> RunResult:
    common = sorted(set(live) & set(replayed))
    same = [live[p] == replayed[p] for p in common]
    diff = np.array([abs(live[p][1] - replayed[p][1]) for p in common])
    nan = float("nan")
    return RunResult(
        live=len(live), replayed=len(replayed), common=len(common),
        identical=float(np.mean(same)) if same else nan,
        front_p50=float(np.percentile(diff, 50)) if diff.size else nan,
        front_p99=float(np.percentile(diff, 99)) if diff.size else nan,
        replay_seconds=seconds)


def _wait(children: Children, graph: GraphProcesses, what: str, timeout: float,
          until, spin) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        children.check(graph)
        if until():
            return
        spin(0.05)
    children.check(graph)
    raise BenchError(f"timed out after {timeout:.0f} s waiting for {what}")


def live_run(run_dir: Path, key: Path, domain: int, seconds: float,
             children: Children) -> Path:
    """sim_rover + controller + recorder on ``domain``; returns the bag."""
    import rclpy
    from creps_ros_interfaces.msg import Certificate as CertificateMsg
    from geometry_msgs.msg import Twist
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from creps_ros.nodes.safety_messages import certificate_to_msg
    from creps_ros.safety.certificate import issue_certificate, load_key

    bag = run_dir / "live_bag"
    graph = children.graph([SIM_ROVER, CONTROLLER], key, domain, run_dir / "live_logs")
    children.popen("bag_record (live)", recorder_argv(bag, INPUTS + OUTPUTS),
                   ros_env(domain), run_dir / "live_logs" / "bag_record.log")
    ctx = Context()
    # no rclpy SIGINT handler: Ctrl-C raises KeyboardInterrupt, and the finally blocks
    # stop every child
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("replay_bench_driver", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)

    def spin(s: float) -> None:
        end = time.monotonic() + s
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=min(0.01, max(0.0, end - time.monotonic())))

    try:
        cert_pub = node.create_publisher(CertificateMsg, "certified_policy", 10)
        cmd_pub = node.create_publisher(Twist, "cmd_vel", 10)
        # the controller and the recorder both listening before the certificate goes out
        _wait(children, graph, "flipper_controller and bag_record to subscribe to "
              "/certified_policy", 90, lambda: cert_pub.get_subscription_count() >= 2, spin)
        _wait(children, graph, "sim_rover to subscribe to /cmd_vel", 60,
              lambda: cmd_pub.get_subscription_count() >= 1, spin)
        spin(3.0)
        cert_pub.publish(certificate_to_msg(issue_certificate(
            load_key(key), OMEGA, candidate_id="replay_bench", now=time.time(),
            validity_s=600, model_id="bench")))
        twist = Twist()
        twist.linear.x = SPEED
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            cmd_pub.publish(twist)
            spin(0.05)
        children.check(graph)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    children.stop_all()
    return bag


def replay_run(run_dir: Path, key: Path, live_bag: Path, domain: int, load: int,
               children: Children) -> tuple[Path, float]:
    """A fresh controller + recorder on ``domain``, the live inputs replayed into it."""
    bag = run_dir / "replay_bag"
    graph = children.graph([CONTROLLER], key, domain, run_dir / "replay_logs")
    children.popen("bag_record (replay)", recorder_argv(bag, OUTPUTS), ros_env(domain),
                   run_dir / "replay_logs" / "bag_record.log")
    for k in range(load):
        children.popen(f"hog{k}", [sys.executable, "-c", HOG], None, None)
    time.sleep(3.0)
    children.check(graph)
    log = run_dir / "replay_logs" / "bag_replay.log"
    t0 = time.monotonic()
    play = children.popen("bag_replay", [
        sys.executable, "-m", "creps_ros.nodes.bag_replay", str(live_bag), "--topics",
        *INPUTS, "--wait-for-subscribers", "30"], ros_env(domain), log)
    while play.poll() is None:
        if time.monotonic() - t0 > 300:
            raise BenchError(f"bag_replay did not finish in 300 s:\n{_tail(log)}")
        children.check(graph, ignore=("bag_replay",))
        time.sleep(0.1)
    seconds = time.monotonic() - t0
    if play.returncode != 0:
        raise BenchError(f"bag_replay exited with status {play.returncode}:\n{_tail(log)}")
    time.sleep(2.0)
    children.stop_all()
    return bag, seconds


def one_run(run_dir: Path, domains: tuple[int, int], seconds: float, load: int
            ) -> RunResult:
    from creps_ros.safety.certificate import generate_key_file

    run_dir.mkdir(parents=True, exist_ok=True)
    key = generate_key_file(run_dir / "gate.key")
    children = Children()
    try:
        live_bag = live_run(run_dir, key, domains[0], seconds, children)
        live = policy_states(live_bag)
        if not live:
            raise BenchError(f"the live controller never ran the policy (no state with the "
                             f"policy active in {live_bag}):\n"
                             f"{_tail(run_dir / 'live_logs' / 'flipper_controller.log')}")
        replay_bag, replay_s = replay_run(run_dir, key, live_bag, domains[1], load, children)
    finally:
        children.stop_all()
    return compare(live, policy_states(replay_bag), replay_s)


def _terminate(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m creps_ros.bench.replay",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3, help="live + replay pairs (default 3)")
    ap.add_argument("--load", type=int, default=0, metavar="K",
                    help="busy-loop CPU hog processes during each replay (default 0)")
    ap.add_argument("--seconds", type=float, default=12.0,
                    help="driving time of the live run [s] (default 12)")
    ap.add_argument("--out", type=Path, help="keep the bags and logs here (default: a "
                    "temporary directory, removed)")
    ap.add_argument("--domain", type=int, default=DOMAINS[0] + 2 * (os.getpid() % 30),
                    help=f"ROS domain of the first live run, each run takes the next two "
                    f"(within {DOMAINS[0]}..{DOMAINS[1] - 1}, clear of the tests' 20..169)")
    args = ap.parse_args(argv)
    if args.runs < 1 or args.load < 0 or not (math.isfinite(args.seconds)
                                                and args.seconds > 0):
        ap.error("--runs >= 1, --load >= 0 and --seconds > 0")

    # SIGTERM like Ctrl-C: unwind through the finally blocks that stop the children
    signal.signal(signal.SIGTERM, _terminate)
    root = args.out if args.out is not None else Path(tempfile.mkdtemp(prefix="creps_replay_"))
    print(f"replay benchmark: {args.runs} run(s), {args.seconds:g} s over the pallet at "
          f"{SPEED} m/s, omega {OMEGA}, {args.load} CPU hog(s) during the replay")
    print(f"machine: {machine()}; load average before "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)
    rows: list[RunResult] = []
    try:
        for i in range(args.runs):
            live, replay = (domain_id(args.domain + 2 * i + k) for k in (0, 1))
            try:
                rows.append(one_run(root / f"run{i}", (live, replay), args.seconds, args.load))
            except BenchError as exc:
                print(f"run {i}: {exc}", file=sys.stderr)
                return 1
            print(f"  run {i} done", flush=True)
    finally:
        if args.out is None:
            shutil.rmtree(root, ignore_errors=True)
    print(f"{'run':>3} {'live':>6} {'replayed':>8} {'common':>6} {'identical':>9} "
          f"{'p50 |dfront| rad':>16} {'p99 |dfront| rad':>16} {'replay s':>8}")
    for i, r in enumerate(rows):
        print(f"{i:>3} {r.live:>6} {r.replayed:>8} {r.common:>6} {r.identical:>9.3f} "
              f"{r.front_p50:>16.2e} {r.front_p99:>16.2e} {r.replay_seconds:>8.1f}")
    print(f"load average after {' '.join(f'{x:.2f}' for x in os.getloadavg())}"
          + (f"; bags and logs in {root}" if args.out is not None else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
