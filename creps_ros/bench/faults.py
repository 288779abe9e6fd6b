"""Fault campaign (issue 17): hostile input, forged certificates, parameters, kills, bursts.

    python -m creps_ros.bench.faults [--short] [--seed S] [--messages N] [--kills N]
                                     [--soak-seconds S] [--out FILE] [--doc FILE | --no-doc]

Every class runs against real node processes on one ROS domain
(``ROS_DOMAIN_ID`` 232 — the highest Fast DDS accepts —, a namespace per class and run,
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), and every child is stopped in ``finally``:

1. **fuzz** — ``--messages`` generated messages (seeded ``numpy`` Generator; random and
   mutated-valid: NaN/inf/huge floats, empty, huge and non-ASCII strings, deep JSON, long
   integers, wrong field types, zero/huge quaternions, 0-width and mismatched
   PointCloud2; typed PolicyCandidate, GateVerdict and Certificate messages with hostile
   field values: NaN/inf/huge floats, empty, huge and non-ASCII strings, wrong and
   malformed MACs, foreign formats, replays of a genuine one) into every subscriber of
   ``flipper_controller`` (imu, odom, points, certified_policy; a certified saturating
   policy runs on valid inputs meanwhile), ``safety_gate`` (goals of its
   ``safety_gate/evaluate`` action: each refused when it arrives or answered with one
   verdict the gate signed about it, one verdict made for the signed candidate the
   others mutate, and a new signed goal judged afterwards) and ``learner`` (the bench
   serving its gate's evaluate action: named hostile results — forged, unsigned, status
   changed, another key, no, tampered, expired or another omega's or candidate's
   certificate, another candidate's verdict — each refused, then fuzzed results, one per
   goal (at most 2000), through repeated ``request_policy`` calls, none of which may
   succeed; hostile active_policy reports while a certified candidate waits for
   activation; odom, unsafe_events and controller state during a ``run_episode``, the
   bench acting as the gate and the controller; the typed ActivePolicy, UnsafeEvent and
   ControllerState with hostile field values too, any mode). Then: each process is alive
   and answers a parameter service, and every command the controller sent was 4 finite
   values within the flipper limits. A goal whose response does not come is sent again,
   a result that does not come asked for again, as the learner's gate client does.
2. **certificates** — genuine, forged MAC, tampered omega, expired, future-dated,
   another key, replayed, replayed after a restart with ``nonce_file`` set, and a new
   genuine one after the restart: each accepted or refused as it should be.
3. **parameters** — each declared parameter of each node set to a valid new value on the
   running node: read-only ones must be refused, the others accepted and read back (and,
   for the controller, listed in ``LIVE_PARAMS``); ``use_sim_time:=true`` must leave the
   controller's watchdog commanding.
4. **kills** — ``--kills`` SIGKILLs of the learner at seeded random points (during
   start-up, or a random delay after calling ``~/update``) on one ``state_dir`` that the
   bench fills with episodes through :class:`~creps_ros.learning.learner_state.Learner`; after
   each kill the state is loaded with the package's loader and checked: every episode
   there once, none lost, none in two updates, none both updated and pending.
5. **burst** — 600 goals (signed, unsigned, signed with another key, random MAC) as fast
   as possible to ``safety_gate/evaluate``: each signed one answered with one verdict
   (safe, unsafe, or rejected "queue full"), each other one refused when it arrives;
   RSS (process and children, ``/proc``) before and after. Then (issue 30 item 9) goals
   with a 1 MB candidate_id, a 1 MB mac or both at up to 100 a second for 20 s (8 s
   with ``--short``): all refused, the gate's RSS before, during, at the end and 60 s
   (10 s) after within 300 MiB of the start, and a signed goal's time to its verdict
   before and after. And (item 10) 50,000 unsigned goals as fast as possible with a
   signed one amid each 5,000 (2,000 and 500 with ``--short``): every signed one ends
   with its verdict (sent again when its goal response is lost, as the learner does),
   how many needed that, and the worst time to the verdict.
6. **soak** — ``--soak-seconds`` of 200 Hz IMU, 50 Hz odometry and 10 Hz 10k-point
   clouds into the controller running a policy: RSS and IMU -> state latency (the state
   is published right after the command) median / p99 in the first and the last window.
   Then the command gaps (between consecutive commands as they reach the bench, on its
   steady clock: max, p99, median, how many over two watchdog periods) and the share of
   states in policy mode under that load, under IMU messages with a 1 MB ``frame_id``
   at 40 Hz and under 48k-point clouds at 30 Hz (max(6 s, a fifth of the soak) each),
   with the scans the map process skipped. Figures only: a failure is a command out of
   the limits, a node that died, or no command for longer than the watchdog's period
   plus 5 s.
7. **clocks** — IMU stamped 10 h ahead, at 1970, at int32-min and 5 s behind the
   controller's clock while odometry and clouds keep the policy able to run: the safe
   pose each time, and the policy back on IMU stamped now. Then a learner with
   ``use_sim_time`` on the bench's ``/clock`` (remapped into the class's namespace), the
   bench acting as gate, controller and robot: a ``/clock`` step two seconds into an
   episode, 1000 s forward in one, 30 s back in the next, must end each at once as
   aborted with a reason that names the clock, the rover told to stop, the episode
   recorded as aborted in ``episodes.jsonl`` (read with the package's loader) and used
   by no update.
8. **disk** — the learner's ``state_dir`` on a 1 MiB tmpfs that the bench fills:
   ``request_policy`` and ``update`` refused naming the full disk, the node alive and
   answering; the space freed, ``request_policy`` writes its candidate and succeeds (the
   bench as gate and controller); a restart on the directory has every episode, the
   iteration and the update it had. Skipped (a figure says so) where a tmpfs cannot be
   mounted: it needs root and mount(8).

The table lists per class the cases tried and the failures; every failure is also
printed with what was sent. Exit status 0 when there are none, 1 otherwise, 2 when the
campaign itself could not run. ``--doc FILE`` (a run without ``--short``) rewrites the
"Measured" section of that document with the table, e.g. ``--doc docs/reliability.md`` in
a clone of the repository.
"""

from __future__ import annotations

import argparse
import dataclasses
import errno
import json
import math
import os
import re
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from creps_ros.bench.replay import BenchError, Children, ros_env
from creps_ros.bringup.graph import NodeSpec
from creps_ros.common.provenance import machine
from creps_ros.core.flipper_policy import DEFAULT_LIMITS

#: ROS domain of this benchmark (clear of the tests' 20..169 and the replay benchmark's
#: 170..231; Fast DDS refuses domains above 232: its port numbers would exceed 65535)
DOMAIN = 232
FULL = {"messages": 10000, "kills": 50, "soak": 300.0}
SHORT = {"messages": 300, "kills": 5, "soak": 20.0}
BURST = 600
#: saturating policy: the raw commands leave the flipper limits, the controller must clip
OMEGA = [5.0, 5.0, 2.0, -5.0, -5.0, -2.0]
SPECIAL = [math.nan, math.inf, -math.inf, 1e308, -1e308, 1e200, -1e200, 5e-324, 0.0, -0.0,
           1.0, -1.0, 1e-300, 2.0**63, -(2.0**63)]
MEASURED = "## Measured"


@dataclass
class ClassResult:
    name: str
    tried: int = 0
    failures: list[str] = field(default_factory=list)
    figures: list[str] = field(default_factory=list)

    def fail(self, text: str) -> None:
        self.failures.append(text)


# ---------------------------------------------------------------------------- processes


def rss_kib(pid: int, children: bool = True) -> int:
    """Resident memory of ``pid`` and all its descendants [KiB] (``/proc``);
    ``children=False``: of ``pid`` alone."""
    total, todo, seen = 0, [pid], set()
    while todo:
        p = todo.pop()
        if p in seen:
            continue
        seen.add(p)
        try:
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1])
            if not children:
                break
            for task in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (task / "children").read_text().split()]
        except (OSError, ValueError):
            continue
    return total


def tail(path: Path | None, lines: int = 12) -> str:
    if path is None:
        return ""
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no log)"


def full_log(g: NodeProc) -> str:
    try:
        return g.log.read_text(errors="replace")
    except OSError:
        return ""


@dataclass
class NodeProc:
    """One node process: its Popen, its log, the namespace it runs in."""

    name: str
    proc: subprocess.Popen
    log: Path
    namespace: str

    def stop(self) -> None:
        Children.stop(self.proc)


class Nodes:
    """Node processes, all stopped by :meth:`stop_all`.

    Fast DDS accepts ROS domains up to 232 only (its port formula), so every class runs
    on the one domain given, isolated by its own namespace (``-r __ns:=...``, unique per
    run); the parameters are the nodes' declared defaults plus the overrides given (the
    package's YAML files hold the same values, a test checks that).
    """

    def __init__(self, root: Path, key: Path, domain: int) -> None:
        self.root, self.key, self.domain = root, key, domain
        self.children = Children()
        self._n = 0

    def start(self, spec: NodeSpec, namespace: str,
              remaps: dict[str, str] | None = None) -> tuple[NodeProc, subprocess.Popen]:
        """Start ``spec`` in ``namespace``; ``remaps``: more ``-r from:=to`` rules (e.g.
        ``/clock`` into the namespace, so that one class's clock reaches no other node)."""
        self._n += 1
        log = self.root / f"{self._n:03d}_{spec.name}.log"
        params = dict(spec.parameters, key_file=str(self.key))
        argv = [sys.executable, "-m", spec.module, "--ros-args", "-r", f"__ns:={namespace}"]
        for src, dst in (remaps or {}).items():
            argv += ["-r", f"{src}:={dst}"]
        for k, v in params.items():
            argv += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
        proc = self.children.popen(spec.name, argv, ros_env(self.domain), log)
        return NodeProc(spec.name, proc, log, namespace), proc

    @staticmethod
    def log(g: NodeProc, name: str) -> str:
        return tail(g.log)

    def stop_all(self) -> None:
        self.children.stop_all()


def controller_spec(**params: Any) -> NodeSpec:
    return NodeSpec("flipper_controller", "creps_ros.nodes.flipper_controller",
                    "flipper_controller.yaml", params, needs_key=True)


def gate_spec(**params: Any) -> NodeSpec:
    return NodeSpec("safety_gate", "creps_ros.nodes.safety_gate", "safety_gate.yaml",
                    params, needs_key=True)


def learner_spec(**params: Any) -> NodeSpec:
    return NodeSpec("learner", "creps_ros.nodes.learner", "learner.yaml", params,
                    needs_key=True)


class GoalResult:
    """An action goal's result as a future: done() once the result is in (or the goal was
    not accepted), result() the action's Result. Its callbacks run on the node's thread."""

    def __init__(self, sent: Any) -> None:
        self._done = threading.Event()
        self._result: Any = None
        sent.add_done_callback(self._on_sent)

    def _on_sent(self, future: Any) -> None:
        handle = future.result()
        if not handle.accepted:
            self._done.set()
            return
        handle.get_result_async().add_done_callback(self._on_result)

    def _on_result(self, future: Any) -> None:
        self._result = future.result().result
        self._done.set()

    def done(self) -> bool:
        return self._done.is_set()

    def result(self) -> Any:
        """The Result message (None if the goal was not accepted)."""
        return self._result


class TrackedGoal:
    """One candidate sent to the safety gate's ``evaluate`` action as the learner's
    :class:`~creps_ros.nodes.gate_client.GateClient` sends it: the same goal again
    when no goal response came within its ``goal_response_timeout`` (a request lost
    in a flood; the wait doubles with each send). An accepted goal's result is asked
    for again when the gate said nothing about the goal (no feedback, no result) for
    GateClient's ``SILENCE_TIMEOUT`` (a request or response lost: the gate keeps
    each goal's one result for the asking); GateClient sends the goal again then,
    which the gate answers with the same verdict. ``resend=False``: sent once,
    whatever happens. Each result is checked on arrival with ``key``: a verdict the
    gate signed about this candidate, for a safe one with a certificate valid now
    (:func:`result_problem`). Callbacks run on the bench node's thread."""

    def __init__(self, client: Any, candidate: Any, key: bytes, resend: bool = True) -> None:
        from creps_ros_interfaces.action import EvaluateCandidate

        self.client, self.key, self.resend = client, key, resend
        self.goal = EvaluateCandidate.Goal(candidate=candidate)
        self.candidate_id = candidate.candidate_id
        self.sends = self.responses = self.refused = self.result_requests = 0
        #: the accepted goals: [handle, its result or None, when it was last asked for]
        self.handles: list[list[Any]] = []
        #: (GoalStatus, verdict status, its reason, why it is not the gate's verdict or
        #: None): one per accepted goal, as it came
        self.results: list[tuple[int, str, str, str | None]] = []
        self.first_sent = self.last_sent = self.heard = math.nan
        self.answered_at = math.nan                  # the first result [steady s]
        self.evaluation_s = math.nan                 # the gate's time for it (its verdict)

    def send(self) -> None:
        now = self.last_sent = time.monotonic()
        self.sends += 1
        if self.sends == 1:
            self.first_sent = self.heard = now   # (a resend is not news from the gate)
        future = self.client.send_goal_async(
            self.goal, feedback_callback=self._hear if self.resend else None)
        future.add_done_callback(self._on_response)

    def _hear(self, _feedback: Any) -> None:
        self.heard = time.monotonic()

    def _on_response(self, future: Any) -> None:
        self.heard = time.monotonic()
        handle = future.result()
        self.responses += 1
        if not handle.accepted:
            self.refused += 1
            return
        entry = [handle, None, 0.0]
        self.handles.append(entry)
        self._ask(entry)

    def _ask(self, entry: list[Any]) -> None:
        entry[2] = time.monotonic()
        self.result_requests += 1
        entry[0].get_result_async().add_done_callback(
            lambda future: self._on_result(entry, future))

    def _on_result(self, entry: list[Any], future: Any) -> None:
        from action_msgs.msg import GoalStatus

        now = self.heard = time.monotonic()
        if entry[1] is not None:
            return                   # asked twice, both answered: the one result again
        response = entry[1] = future.result()
        problem = result_problem(self.key, self.candidate_id, response.result)
        if response.status != GoalStatus.STATUS_SUCCEEDED:
            problem = f"goal ended with status {response.status}, not succeeded" + (
                f"; {problem}" if problem else "")
        verdict = response.result.verdict
        self.results.append((response.status, str(verdict.status)[:40],
                             str(verdict.reason)[:80], problem))
        if math.isnan(self.answered_at):
            self.answered_at = now
            self.evaluation_s = float(verdict.seconds)

    @property
    def accepted(self) -> int:
        return len(self.handles)

    @property
    def waiting(self) -> bool:
        """No goal response yet, or an accepted goal without its result."""
        return self.responses == 0 or len(self.results) < len(self.handles)

    def step(self, now: float) -> None:
        """Send the goal again, or ask for a result again, where GateClient would."""
        from creps_ros.nodes.gate_client import SILENCE_TIMEOUT, goal_response_timeout

        if not self.resend:
            return
        if self.responses == 0:
            if now - self.last_sent >= goal_response_timeout(self.sends, self.candidate_id):
                self.send()
            return
        if now - self.heard < SILENCE_TIMEOUT:
            return
        for entry in self.handles:
            if entry[1] is None and now - entry[2] >= SILENCE_TIMEOUT:
                self._ask(entry)

    @property
    def to_verdict(self) -> float:
        """From its first goal to its first result [s] (NaN: none)."""
        return self.answered_at - self.first_sent


def evaluate_client(node: Any) -> Any:
    """An action client of the gate's ``evaluate`` action for the bench: its goal
    requests as GateClient's (the default history: a goal request lost is sent again;
    a deep history of requests kept for retransmission would hold a flood's goals back
    for minutes), the results and feedback with a history deep enough for the hundreds
    of goals the bench has out at once (a result lost is lost at the gate)."""
    from creps_ros_interfaces.action import EvaluateCandidate
    from rclpy.action import ActionClient

    deep = reliable(10_000)
    return ActionClient(node, EvaluateCandidate, "safety_gate/evaluate",
                        result_service_qos_profile=deep, feedback_sub_qos_profile=deep)


def result_problem(key: bytes, candidate_id: str, result: Any) -> str | None:
    """Why an ``EvaluateCandidate`` result is not a verdict the gate signed about
    ``candidate_id`` (a safe one with its certificate, valid now), else None."""
    from creps_ros.common.wire import InputError
    from creps_ros.nodes.safety_messages import result_certificate, verdict_fields
    from creps_ros.safety.certificate import CertificateVerifier
    from creps_ros.safety.signing import check_verdict

    try:
        checked = check_verdict(key, verdict_fields(result.verdict),
                                result_certificate(result), CertificateVerifier(key),
                                time.time())
    except InputError as exc:
        return f"the verdict does not verify: {exc}"
    if checked.candidate_id != candidate_id:
        return f"the verdict names another candidate ({checked.candidate_id[:40]!r})"
    return None


def settle_goals(goals: list[TrackedGoal], alive: Callable[[], None], quiet: float) -> bool:
    """Send goals or ask for results again where due (:meth:`TrackedGoal.step`) until none
    of the goals waits for anything (still so a second later), or nothing was heard about
    them for ``quiet`` s (then False)."""
    waiting = list(goals)
    while True:
        alive()
        now = time.monotonic()
        waiting = [g for g in waiting if g.waiting]
        if not waiting:
            time.sleep(1.0)
            waiting = [g for g in goals if g.waiting]
            if not waiting:
                return True
            continue
        if now - max(g.heard for g in waiting) > quiet:
            return False
        for g in waiting:
            g.step(now)
        time.sleep(0.05)


def goal_figures(goals: list[TrackedGoal]) -> str:
    """Goals refused at goal time, accepted, their results and verdicts, resends."""
    statuses = Counter(s for g in goals for _, s, _, _ in g.results)
    asked = sum(g.result_requests - g.accepted for g in goals)
    return (f"{sum(g.refused > 0 and not g.accepted for g in goals)} refused at goal time, "
            f"{sum(g.accepted > 0 for g in goals)} accepted ({sum(g.accepted for g in goals)} "
            f"goals, {sum(len(g.results) for g in goals)} results: {dict(statuses)}), "
            f"{sum(g.sends > 1 for g in goals)} sent again (no goal response in 5 s: "
            f"{sum(g.sends for g in goals) - len(goals)} resends), {asked} results asked "
            f"for again (30 s without a word)")


class BenchGate:
    """The safety gate's ``evaluate`` action served by the bench on ``node``, for a
    learner under test: a goal whose candidate is not signed with ``key`` is refused, as
    the gate refuses it; an accepted one is recorded (``candidates``) and answered as the
    gate would — its verdict, signed, safe with a certificate issued on ``now`` (the
    learner's clock) — or, while ``hostile`` is set, with the result
    ``hostile(candidate_id, omega)`` makes (forged, tampered, unsigned answers). Also the
    flipper controller's ``active_policy`` publisher, for the bench to activate a
    certified candidate."""

    def __init__(self, node: Any, key: bytes, now: Callable[[], float]) -> None:
        from creps_ros_interfaces.action import EvaluateCandidate
        from creps_ros_interfaces.msg import ActivePolicy as ActivePolicyMsg
        from rclpy.action import ActionServer, GoalResponse

        self.key, self.now = key, now
        self.candidates: list[tuple[str, list[float]]] = []
        self.hostile: Callable[[str, list[float]], Any] | None = None
        self.answered = self.refused = self.not_sendable = 0
        self._accept, self._reject = GoalResponse.ACCEPT, GoalResponse.REJECT
        self.active_pub = node.create_publisher(
            ActivePolicyMsg, "flipper_controller/active_policy", reliable(1, latched=True))
        self.server = ActionServer(node, EvaluateCandidate, "safety_gate/evaluate",
                                   self._execute, goal_callback=self._goal)

    def _parse(self, candidate: Any) -> tuple[str, list[float]]:
        from creps_ros.nodes.safety_messages import candidate_from_msg
        from creps_ros.safety.signing import parse_signed_candidate

        cid, omega = parse_signed_candidate(candidate_from_msg(candidate), self.key)
        return cid, [float(v) for v in omega]

    def _goal(self, goal: Any) -> Any:
        try:
            self._parse(goal.candidate)
        except ValueError:
            self.refused += 1
            return self._reject
        return self._accept

    def genuine(self, cid: str, omega: list[float], key: bytes | None = None,
                now: float | None = None) -> Any:
        """The gate's result for a candidate: safe, with its certificate valid for 600 s
        from ``now`` (default: now), signed with ``key`` (default the graph's)."""
        from creps_ros.nodes.safety_messages import evaluation_result
        from creps_ros.safety.certificate import issue_certificate
        from creps_ros.safety.gate import Evaluation, GateVerdict, signed_verdict

        key = key or self.key
        cert = issue_certificate(key, omega, candidate_id=cid,
                                 now=self.now() if now is None else now, validity_s=600.0,
                                 model_id="bench")
        return evaluation_result(signed_verdict(GateVerdict(
            cid, "safe", "safe", tuple(omega), Evaluation(True, 1.0, (1.0, 1.0)), 0.0, cert),
            key))

    def _execute(self, goal_handle: Any) -> Any:
        from creps_ros_interfaces.action import EvaluateCandidate

        cid, omega = self._parse(goal_handle.request.candidate)
        self.candidates.append((cid, omega))
        try:
            result = (self.hostile or self.genuine)(cid, omega)
        except (ValueError, TypeError, AssertionError, OverflowError, UnicodeError):
            self.not_sendable += 1           # a fuzzed value no message holds: unsigned
            result = EvaluateCandidate.Result()
        goal_handle.succeed()
        self.answered += 1
        return result

    def activate(self, cid: str, omega: list[float], now: float) -> None:
        """Report ``cid`` active, as the controller does once it runs it."""
        from creps_ros.nodes.topic_messages import active_policy

        self.active_pub.publish(active_policy(cid, omega, "bench", now))


class Ros:
    """A node of the bench on one domain, spun on its own thread."""

    def __init__(self, domain: int, name: str, namespace: str) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, namespace=namespace, context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        import rclpy
        from rclpy.executors import ExternalShutdownException

        while rclpy.ok(context=self.ctx):
            try:
                self.executor.spin_once(timeout_sec=0.1)
            except (ExternalShutdownException, KeyboardInterrupt):
                return
            except Exception as exc:  # a bench callback: say so, keep spinning
                if not rclpy.ok(context=self.ctx):
                    return
                print(f"faults: bench callback failed: {exc!r}", file=sys.stderr)

    def now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    @staticmethod
    def wait(until: Callable[[], bool], timeout: float,
             alive: Callable[[], None] | None = None) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if alive is not None:
                alive()
            if until():
                return True
            time.sleep(0.02)
        return until()

    def call(self, srv_type: Any, name: str, request: Any, timeout: float = 20.0) -> Any:
        """The response, or None if the service did not answer within ``timeout``."""
        client = self.node.create_client(srv_type, name)
        try:
            if not self.wait(client.service_is_ready, timeout):
                return None
            future = client.call_async(request)
            self.wait(future.done, timeout)
            return future.result() if future.done() else None
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)
        self._thread.join(2.0)


def reliable(depth: int, latched: bool = False) -> Any:
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                      else DurabilityPolicy.VOLATILE)


def sensor_qos() -> Any:
    from rclpy.qos import qos_profile_sensor_data

    return qos_profile_sensor_data


def answers(ros: Ros, node: str, timeout: float = 20.0) -> bool:
    """The node's executor still serves: its ``list_parameters`` answers."""
    from rcl_interfaces.srv import ListParameters

    return ros.call(ListParameters, f"{node}/list_parameters", ListParameters.Request(),
                    timeout) is not None


# ---------------------------------------------------------------------------- generators


class Fuzzer:
    """Hostile messages from one seeded Generator: random, and mutations of valid ones."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def chance(self, p: float) -> bool:
        return bool(self.rng.random() < p)

    def pick(self, seq: list | tuple) -> Any:
        return seq[int(self.rng.integers(len(seq)))]

    def num(self) -> float:
        r = self.rng.random()
        if r < 0.4:
            return self.pick(SPECIAL)
        if r < 0.7:
            return float(self.rng.normal() * 10.0 ** self.rng.uniform(-5, 300))
        return float(self.rng.normal())

    def text(self, huge: int = 200_000) -> str:
        """Empty, long (over 4096 characters, under ``huge``; just under ``huge`` if that
        is smaller), non-ASCII, any bytes, or printable ASCII."""
        r = self.rng.random()
        if r < 0.15:
            return ""
        if r < 0.2:
            return "a" * int(self.rng.integers(min(4097, huge - 1), huge))
        if r < 0.45:
            cps = self.rng.integers(0x80, 0x2FFFF, int(self.rng.integers(1, 200)))
            return "".join(chr(int(c)) for c in cps if not 0xD800 <= c <= 0xDFFF)
        if r < 0.7:
            return bytes(self.rng.integers(0, 256, int(self.rng.integers(1, 300)),
                                           dtype=np.uint8)).decode("latin-1")
        return "".join(chr(int(c)) for c in self.rng.integers(32, 127,
                                                               int(self.rng.integers(1, 80))))

    def json_value(self, depth: int = 0) -> Any:
        r = self.rng.random()
        if depth > 4 or r < 0.5:
            return self.pick([None, True, False, self.num(), int(self.rng.integers(-9, 9)),
                              10 ** int(self.rng.integers(20, 400)), self.text(5000)])
        if r < 0.75:
            return [self.json_value(depth + 1) for _ in range(int(self.rng.integers(0, 7)))]
        return {self.text(20) if self.chance(0.3) else f"k{i}": self.json_value(depth + 1)
                for i in range(int(self.rng.integers(0, 6)))}

    def json_text(self, valid: dict[str, Any] | None) -> str:
        """A string for a JSON subscriber; with ``valid``, half are mutations of it."""
        if valid is not None and self.chance(0.5):
            return self.mutate(valid)
        r = self.rng.random()
        if r < 0.1:
            n = int(self.rng.choice([10, 100, 1000, 10_000, 100_000]))
            return "[" * n + "]" * n if self.chance(0.5) else '{"a":' * n + "1" + "}" * n
        if r < 0.17:
            return '{"x": ' + "9" * int(self.rng.integers(65, 6000)) + "}"
        if r < 0.45:
            return self.text()
        try:
            return json.dumps(self.json_value())
        except (ValueError, RecursionError):
            return "{}"

    def mutate(self, valid: dict[str, Any]) -> str:
        doc = json.loads(json.dumps(valid))
        target = doc
        # certificates nest their fields in "payload"
        if isinstance(doc.get("payload"), dict) and self.chance(0.6):
            target = doc["payload"]
        keys = sorted(target)
        r = self.rng.random()
        k = self.pick(keys)
        if r < 0.35:
            target[k] = self.json_value()                       # wrong type / value
        elif r < 0.5:
            del target[k]
        elif r < 0.6:
            target[self.text(30)] = self.json_value()            # unknown key
        elif r < 0.75 and isinstance(target[k], list) and target[k]:
            lst = target[k]
            lst[int(self.rng.integers(len(lst)))] = self.pick(
                [self.num(), self.text(100), None, [], float.hex(self.num())])
            if self.chance(0.3):
                lst.append(self.num()) if self.chance(0.5) else lst.pop()
        elif r < 0.85:
            target[k] = self.text(9000)                          # empty / huge / non-ASCII
        else:
            text = json.dumps(doc)                               # cut short
            return text[: int(self.rng.integers(0, len(text)))]
        try:
            return json.dumps(doc)
        except (ValueError, RecursionError):
            return "{}"

    # ------------------------------------------------------------ ROS messages

    def quaternion(self) -> tuple[float, float, float, float]:
        q = self.rng.normal(size=4)
        q /= np.linalg.norm(q)
        r = self.rng.random()
        if r < 0.15:
            return (0.0, 0.0, 0.0, 0.0)
        if r < 0.3:
            q = q * self.pick([1e200, 1e308, 1e-200, 1.022, 0.9, 1.06, 1e3])
        elif r < 0.5:
            q[int(self.rng.integers(4))] = self.pick(SPECIAL)
        elif r < 0.7:
            q = np.array([self.num() for _ in range(4)])
        return tuple(float(v) for v in q)

    def header(self, msg: Any) -> None:
        if self.chance(0.3):
            msg.header.frame_id = self.text(20_000)
        if self.chance(0.2):
            msg.header.stamp.sec = int(self.rng.integers(-(2**31), 2**31 - 1))
            msg.header.stamp.nanosec = int(self.rng.integers(0, 2**32 - 1))

    def imu(self) -> Any:
        from sensor_msgs.msg import Imu

        msg = Imu()
        self.header(msg)
        o = msg.orientation
        o.x, o.y, o.z, o.w = self.quaternion()
        for vec in (msg.angular_velocity, msg.linear_acceleration):
            vec.x, vec.y, vec.z = self.num(), self.num(), self.num()
        if self.chance(0.2):
            msg.orientation_covariance = [self.num() for _ in range(9)]
        return msg

    def odom(self) -> Any:
        from nav_msgs.msg import Odometry

        msg = Odometry()
        self.header(msg)
        if self.chance(0.2):
            msg.child_frame_id = self.text(20_000)
        p, o = msg.pose.pose.position, msg.pose.pose.orientation
        if self.chance(0.5):
            p.x, p.y, p.z = self.num(), self.num(), self.num()
        else:
            p.x, p.y, p.z = (float(v) for v in self.rng.normal(size=3))
        o.x, o.y, o.z, o.w = self.quaternion()
        if self.chance(0.2):
            msg.pose.covariance = [self.num() for _ in range(36)]
        t = msg.twist.twist.linear
        t.x, t.y, t.z = self.num(), self.num(), self.num()
        return msg

    def cloud(self) -> Any:
        from sensor_msgs.msg import PointCloud2, PointField

        rng = self.rng
        n = int(rng.integers(0, 2000))
        pts = rng.normal(size=(n, 3)) * rng.choice([0.01, 1.0, 1e3, 1e30])
        if n and self.chance(0.4):
            mask = rng.random(size=pts.shape) < rng.random()
            pts[mask] = rng.choice([math.nan, math.inf, -math.inf, 1e308], size=int(mask.sum()))
        msg = PointCloud2()
        self.header(msg)
        msg.height, msg.width, msg.point_step = 1, n, 12
        msg.fields = [PointField(name=c, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                      for i, c in enumerate("xyz")]
        with np.errstate(over="ignore", invalid="ignore"):
            msg.data = pts.astype(np.float32).tobytes()
        msg.row_step, msg.is_dense = 12 * n, False
        r = rng.random()
        if r < 0.12:
            msg.width, msg.row_step = 0, 0                            # 0-width
        elif r < 0.2:
            msg.height = 0
        elif r < 0.32:
            msg.width = int(rng.integers(0, 2**32 - 1))               # mismatched / huge
        elif r < 0.4:
            msg.height = int(rng.integers(2, 2**16))
            msg.row_step = int(rng.integers(0, 2**32 - 1))
        elif r < 0.5:
            msg.point_step = int(rng.choice([0, 1, 4, 11, 2**32 - 1]))
        elif r < 0.6:
            f = msg.fields[int(rng.integers(3))]
            f.datatype = int(rng.integers(0, 256))
            f.offset = int(rng.choice([0, 9, 12, 2**32 - 1]))
        elif r < 0.68:
            msg.fields = msg.fields[: int(rng.integers(0, 3))]
            if self.chance(0.5):
                msg.fields.append(PointField(name=self.text(50), offset=0, datatype=7,
                                             count=int(rng.integers(0, 2**32 - 1))))
        elif r < 0.76:
            msg.data = bytes(rng.integers(0, 256, int(rng.integers(0, 30_000)),
                                          dtype=np.uint8))
        elif r < 0.82:
            msg.is_bigendian = True
        elif r < 0.86:
            for f in msg.fields:                                       # float64 overlap
                f.datatype, f.offset = PointField.FLOAT64, 4 * int(rng.integers(0, 3))
        return msg

    def state(self) -> Any:
        """A ControllerState: half near a real one, half any values; any mode."""
        from creps_ros_interfaces.msg import ControllerState

        msg = ControllerState()
        self.header(msg)
        if self.chance(0.5):
            msg.pitch, msg.height_ahead, msg.front, msg.rear = (
                float(self.rng.normal()), 0.1, 0.5, 0.0)
            msg.mode = ControllerState.MODE_POLICY
        else:
            msg.pitch, msg.height_ahead, msg.front, msg.rear = (self.num() for _ in range(4))
            msg.mode = int(self.rng.integers(0, 256))
        msg.saturated = self.chance(0.5)
        return msg

    def active_policy(self, cid: str, omega: list[float]) -> Any:
        """An ActivePolicy of the learner's candidate with hostile field values."""
        from builtin_interfaces.msg import Time
        from creps_ros_interfaces.msg import ActivePolicy as ActivePolicyMsg

        values = list(omega)
        r = self.rng.random()
        if r < 0.3:
            values[int(self.rng.integers(len(values)))] = self.num()
        elif r < 0.45:
            values = [self.num() for _ in values]
        return ActivePolicyMsg(
            candidate_id=self.text() if self.chance(0.4) else cid, omega=values,
            model_id=self.text() if self.chance(0.3) else "bench",
            activated_at=self.time() if self.chance(0.3) else Time(sec=1))

    def unsafe_event(self) -> Any:
        """An UnsafeEvent with hostile field values."""
        from builtin_interfaces.msg import Duration, Time
        from creps_ros_interfaces.msg import UnsafeEvent
        from std_msgs.msg import Header

        def value(good: float) -> float:
            return self.num() if self.chance(0.4) else good

        return UnsafeEvent(header=Header(stamp=self.time() if self.chance(0.4) else Time(sec=1),
                                         frame_id=self.text() if self.chance(0.2) else ""),
                           episode_time=self.duration() if self.chance(0.4)
                           else Duration(nanosec=500_000_000),
                           cause=self.text() if self.chance(0.5) else "tip_over",
                           value=value(1.05))

    def time(self) -> Any:
        """A builtin_interfaces/Time anywhere in its range (1970, int32 extremes)."""
        from builtin_interfaces.msg import Time

        return Time(sec=int(self.pick([0, 1, 2**31 - 1, -(2**31), 1_800_000_000])),
                    nanosec=int(self.pick([0, 999_999_999, 500_000_000])))

    def duration(self) -> Any:
        """A builtin_interfaces/Duration anywhere in its range (negative, int32 extremes)."""
        from builtin_interfaces.msg import Duration

        return Duration(sec=int(self.pick([0, -1, 2**31 - 1, -(2**31), 30])),
                        nanosec=int(self.pick([0, 999_999_999])))

    def constraints(self) -> list[Any]:
        """ConstraintValue[]: none, the two named ones with any values, unknown or repeated
        names, or thousands of them."""
        from creps_ros_interfaces.msg import ConstraintValue

        n = int(self.rng.choice([0, 2, 2, 3, 1000]))
        names = ["safety", "within_limits"]
        return [ConstraintValue(name=names[i] if i < 2 and self.chance(0.8)
                                else self.text(100), value=self.num()) for i in range(n)]

    def mac(self, genuine: str) -> str:
        """A MAC field: the genuine one (a replay, or a tampered message), another 64 hex
        digits, upper case, cut short, or any text."""
        r = self.rng.random()
        if r < 0.3:
            return genuine
        if r < 0.55:
            return secrets.token_hex(32)
        if r < 0.65:
            return genuine.upper()
        if r < 0.75:
            return genuine[: int(self.rng.integers(0, 64))]
        return self.text(5000)

    def typed(self, valid: Any, strings: tuple[str, ...], floats: tuple[str, ...],
              vectors: tuple[str, ...]) -> Any:
        """A copy of the message ``valid`` with 1..3 fields given hostile values (strings:
        empty / huge / non-ASCII; floats: NaN, inf, huge; vectors: hostile values, the
        fixed size kept; ``mac``: see :meth:`mac`); now and then unchanged (a replay)."""
        msg = type(valid)()
        for name in valid.get_fields_and_field_types():
            setattr(msg, name, getattr(valid, name))
        if self.chance(0.1):
            return msg
        for _ in range(int(self.rng.integers(1, 4))):
            name = self.pick((*strings, *floats, *vectors, "mac"))
            if name == "mac":
                msg.mac = self.mac(valid.mac)
            elif name in strings:
                setattr(msg, name, self.text(20_000))
            elif name in floats:
                setattr(msg, name, self.num())
            else:
                values = [float(v) for v in getattr(valid, name)]
                for _ in range(int(self.rng.integers(1, len(values) + 1))):
                    values[int(self.rng.integers(len(values)))] = self.num()
                setattr(msg, name, values)
        return msg

    def candidate(self, valid: Any) -> Any:
        """A hostile PolicyCandidate from a signed one."""
        msg = self.typed(valid, ("candidate_id",), (), ("omega",))
        if self.chance(0.1):
            msg.iteration = int(self.rng.integers(0, 2**32))
        return msg

    def certificate(self, valid: Any) -> Any:
        """A hostile Certificate from a genuine one (already accepted: an unchanged copy is
        a replay)."""
        return self.typed(valid, ("format", "verdict", "candidate_id", "nonce", "model_id"),
                          ("issued_at", "expires_at"), ("omega",))

    def verdict(self, key: bytes, cid: str, omega: list[float], now: float) -> Any:
        """A GateVerdict for the learner's pending candidate ``cid``: any status with its
        genuine MAC or a hostile one, for ``cid`` or another id, hostile figures."""
        from creps_ros_interfaces.msg import GateVerdict as GateVerdictMsg
        from creps_ros_interfaces.msg import Margin

        from creps_ros.safety.signing import sign_verdict

        status = self.pick(["safe", "unsafe", "rejected", self.text(5000)])
        target = cid if self.chance(0.8) else self.text(5000)
        mac = sign_verdict(key, cid, status) if status in ("safe", "unsafe", "rejected") \
            else secrets.token_hex(32)
        msg = GateVerdictMsg(candidate_id=target, status=status, safe=self.chance(0.5),
                          reason=self.text(5000), reward=self.num(), seconds=self.num(),
                          failing_variant=self.text(5000), event=self.text(5000),
                          mac=mac if self.chance(0.5) else self.mac(mac))
        n = int(self.rng.choice([0, 6, 6, 100, 10_000]))
        msg.omega = list(omega) if n == 6 and self.chance(0.5) else [self.num()
                                                                    for _ in range(n)]
        msg.constraints = self.constraints()
        msg.margins = [Margin(name=self.text(5000) if self.chance(0.1) else f"m{i}",
                              value=self.num())
                       for i in range(int(self.rng.choice([0, 3, 500])))]
        return msg

    def learner_certificate(self, key: bytes, cid: str, omega: list[float],
                            now: float) -> Any:
        """A Certificate for the learner's pending candidate: genuine (from another time,
        for another omega or id) or with hostile fields."""
        from creps_ros.nodes.safety_messages import certificate_to_msg
        from creps_ros.safety.certificate import issue_certificate

        cert = certificate_to_msg(issue_certificate(
            key if self.chance(0.7) else secrets.token_bytes(32),
            omega if self.chance(0.7) else [0.1] * 6,
            candidate_id=cid if self.chance(0.8) else "other",
            now=now + float(self.pick([0.0, -7200.0, 7200.0])), validity_s=60.0,
            model_id="bench"))
        return self.certificate(cert) if self.chance(0.7) else cert

    def evaluation_result(self, key: bytes, cid: str, omega: list[float], now: float) -> Any:
        """A hostile result of the gate's evaluate action for the learner's goal on
        ``cid``: a verdict of :meth:`verdict` with, or without, a certificate of
        :meth:`learner_certificate` (it says whether it has one; now and then wrongly)."""
        from creps_ros_interfaces.action import EvaluateCandidate

        result = EvaluateCandidate.Result(verdict=self.verdict(key, cid, omega, now))
        has = self.chance(0.7)
        if has:
            result.certificate = self.learner_certificate(key, cid, omega, now)
        result.has_certificate = has if self.chance(0.9) else not has
        return result


# ---------------------------------------------------------------------------- helpers


def flat_ground(nx: int = 60, ny: int = 20) -> np.ndarray:
    """Ground ahead of a base at the origin in the laser frame (the package's mount)."""
    xs, ys = np.meshgrid(np.linspace(0.2, 1.2, nx), np.linspace(-0.3, 0.3, ny))
    world = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    return world - np.array([0.14, 0.0, 0.092 + 0.16])


def good_imu(pitch: float) -> Any:
    from sensor_msgs.msg import Imu

    msg = Imu()
    msg.orientation.y, msg.orientation.w = math.sin(pitch / 2), math.cos(pitch / 2)
    return msg


def good_odom() -> Any:
    from nav_msgs.msg import Odometry

    msg = Odometry()
    msg.pose.pose.position.z = 0.092
    msg.pose.pose.orientation.w = 1.0
    return msg


def good_cloud(points: np.ndarray) -> Any:
    from std_msgs.msg import Header

    from creps_ros.nodes.conversions import points_to_cloud

    return points_to_cloud(points, Header(frame_id="laser"))


def command_problem(cmd: list[float]) -> str | None:
    lo, hi = DEFAULT_LIMITS
    if len(cmd) != 4:
        return f"{len(cmd)} values"
    if not all(math.isfinite(v) and lo <= v <= hi for v in cmd):
        return f"out of [{lo:.4f}, {hi:.4f}] or not finite: {cmd}"
    return None


class Feeder:
    """Valid IMU (100 Hz), odometry (20 Hz) and clouds (5 Hz) on a thread, so the policy
    runs while the fuzz goes on."""

    def __init__(self, imu_pub: Any, odom_pub: Any, cloud_pub: Any) -> None:
        self._pubs = imu_pub, odom_pub, cloud_pub
        self._stop = threading.Event()
        self._cloud = good_cloud(flat_ground())
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        imu_pub, odom_pub, cloud_pub = self._pubs
        k = 0
        while not self._stop.wait(0.01):
            try:
                imu_pub.publish(good_imu(-0.1))
                if k % 5 == 0:
                    odom_pub.publish(good_odom())
                if k % 20 == 0:
                    cloud_pub.publish(self._cloud)
            except Exception:  # the context is closing
                return
            k += 1

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


class BenchClock:
    """Simulated time that the bench publishes on a ``rosgraph_msgs/Clock`` topic at 100
    Hz: it runs at the speed of the steady clock from ``start`` [s] and steps when told to
    (a simulator restarted or reset, a clock publisher replaced)."""

    def __init__(self, pub: Any, start: float = 100.0) -> None:
        self._pub = pub
        self._offset = start - time.monotonic()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def now(self) -> float:
        with self._lock:
            return time.monotonic() + self._offset

    def jump(self, seconds: float) -> None:
        with self._lock:
            self._offset += seconds

    def _run(self) -> None:
        from rosgraph_msgs.msg import Clock

        from creps_ros.nodes.fields import time_msg

        while not self._stop.wait(0.01):
            try:
                self._pub.publish(Clock(clock=time_msg(self.now())))
            except Exception:  # the context is closing
                return

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


class BenchRobot:
    """The rover and its flipper controller as the learner sees them, on a
    :class:`BenchClock`: at 20 Hz one tick, an odometry pose and a policy-mode controller
    state with the same stamp; the pose moves on at the last ``cmd_vel`` speed for one
    tick of wall time (a clock that steps moves no robot)."""

    PERIOD = 0.05

    def __init__(self, clock: BenchClock, odom_pub: Any, state_pub: Any) -> None:
        self.clock = clock
        self._pubs = odom_pub, state_pub
        #: every cmd_vel the learner sent: (steady time, speed)
        self.speeds: list[tuple[float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def on_cmd_vel(self, msg: Any) -> None:
        self.speeds.append((time.monotonic(), float(msg.linear.x)))

    def _run(self) -> None:
        from creps_ros_interfaces.msg import ControllerState
        from std_msgs.msg import Header

        from creps_ros.nodes.fields import time_msg

        odom_pub, state_pub = self._pubs
        x = 0.0
        while not self._stop.wait(self.PERIOD):
            x += (self.speeds[-1][1] if self.speeds else 0.0) * self.PERIOD
            stamp = time_msg(self.clock.now())
            odom = good_odom()
            odom.header.stamp = stamp
            odom.pose.pose.position.x = x
            state = ControllerState(header=Header(stamp=stamp, frame_id="base_link"),
                                    pitch=0.0, mode=ControllerState.MODE_POLICY)
            try:
                odom_pub.publish(odom)
                state_pub.publish(state)
            except Exception:  # the context is closing
                return

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


def mount_tmpfs(path: Path, size: str) -> str | None:
    """Mount a tmpfs of ``size`` (mount's syntax: ``1m``) on ``path``: None once mounted,
    else why it could not be (not root, no mount(8), the mount refused)."""
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        return "not root"
    if shutil.which("mount") is None:
        return "no mount(8) here"
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        return f"mount refused it: {done.stderr.strip() or done.returncode}"
    return None


def unmount(path: Path) -> None:
    subprocess.run(["umount", "-l", str(path)], capture_output=True, check=False)


def fill_disk(path: Path) -> int:
    """Write the file ``path`` until its file system is full (ENOSPC); the bytes written."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    total = 0
    try:
        for chunk in (1 << 16, 1 << 12, 1 << 8, 1):
            block = bytes(chunk)
            while True:
                try:
                    n = os.write(fd, block)
                except OSError as exc:
                    if exc.errno != errno.ENOSPC:
                        raise
                    break
                total += n
                if n < chunk:
                    break
    finally:
        os.close(fd)
    return total


def load_learner_state(state_dir: Path) -> Any:
    """The learner's state in ``state_dir`` through the package's loader, with the
    settings a learner node started with its defaults uses (this commits it again, as a
    node starting on it does)."""
    from creps_ros.common.resources import config_path
    from creps_ros.core.policies import initial_policy
    from creps_ros.learning.creps_config import load_learning_config
    from creps_ros.learning.learner_state import Learner
    from creps_ros.learning.store import LearnerStore
    from creps_ros.nodes.learner import PARAMS

    defaults = {p.name: p.default for p in PARAMS}
    cfg = load_learning_config(config_path("creps.yaml"))
    settings = dataclasses.replace(cfg.settings, n_samples=defaults["sim_samples"])
    return Learner(LearnerStore(state_dir), settings,
                   initial_policy("gaussian", defaults["initial_mean"],
                                  defaults["initial_std"]), defaults["seed"],
                   real_settings=cfg.real_settings,
                   noise_from_crossings=cfg.noise_from_crossings)


def gap_figures(arrivals: np.ndarray, states: list[tuple[float, int]], t0: float,
                t1: float, period: float, policy_mode: int) -> str:
    """Command gaps (between consecutive arrivals within ``[t0, t1]``, steady clock [s];
    ``period``: the watchdog's) and the share of controller states (arrival, mode) in
    ``policy_mode`` over the same window, as a line for the table."""
    sel = arrivals[(arrivals >= t0) & (arrivals <= t1)]
    modes = [m for t, m in states if t0 <= t <= t1]
    share = (f"policy mode in {100.0 * modes.count(policy_mode) / len(modes):.1f}% of "
             f"{len(modes)} states" if modes else "no controller state")
    if sel.size < 2:
        return f"{sel.size} commands; {share}"
    gaps = np.diff(sel)
    slow = int(np.sum(gaps > 2 * period))
    return (f"{sel.size} commands ({sel.size / (t1 - t0):.1f}/s), gap max "
            f"{gaps.max() * 1e3:.1f} ms / p99 {np.percentile(gaps, 99) * 1e3:.1f} ms / "
            f"median {np.median(gaps) * 1e3:.1f} ms, {slow} over {2e3 * period:.0f} ms; "
            f"{share}")


def skipped_scans(log: str) -> int:
    """The controller's count of scans its map process skipped, from its latest
    (throttled) warning: a lower bound."""
    found = re.findall(r"terrain map process behind: (\d+) scans skipped", log)
    return int(found[-1]) if found else 0


def publish_streams(streams: list[tuple[float, Callable[[], None]]], seconds: float,
                    alive: Callable[[], None]) -> int:
    """Call each stream's publish function once per its period [s] for ``seconds`` of
    the steady clock (a stream that fell behind skips what it missed); the calls made."""
    t0 = time.monotonic()
    due = [t0] * len(streams)
    calls = 0
    next_check = t0
    while (now := time.monotonic()) - t0 < seconds:
        for i, (period, publish) in enumerate(streams):
            if now >= due[i]:
                publish()
                calls += 1
                due[i] = due[i] + period if due[i] + period > now else now + period
        if now >= next_check:
            alive()
            next_check = now + 1.0
        time.sleep(max(0.0, min(due) - time.monotonic()))
    return calls


def fuzz_topic(pub: Any, make: Callable[[], Any], n: int, pace: float,
               alive: Callable[[], None]) -> tuple[int, int]:
    """Publish ``n`` generated messages; (sent, not sendable)."""
    sent = bad = 0
    for i in range(n):
        try:
            msg = make()
        except (ValueError, TypeError, AssertionError, OverflowError):
            bad += 1
            continue
        try:
            pub.publish(msg)
            sent += 1
        except (ValueError, TypeError, AssertionError, OverflowError, UnicodeError):
            bad += 1
        if pace:
            time.sleep(pace)
        if i % 200 == 0:
            alive()
    return sent, bad


def alive_check(proc: subprocess.Popen, name: str) -> Callable[[], None]:
    def check() -> None:
        if proc.poll() is not None:
            raise NodeDied(f"{name} exited with status {proc.returncode}")
    return check


class NodeDied(RuntimeError):
    """A node under test exited: a defect, reported as a failure of the class."""


# ---------------------------------------------------------------------------- the classes


@dataclass
class Setup:
    root: Path
    key_path: Path
    key: bytes
    seed: int
    domain: int
    messages: int
    kills: int
    soak: float
    short: bool
    pace: float = 0.001


class Campaign:
    def __init__(self, s: Setup) -> None:
        self.s = s
        self.nodes = Nodes(s.root, s.key_path, s.domain)
        self.rng = np.random.default_rng(s.seed)
        self.results: dict[str, ClassResult] = {}
        self.ros: list[Ros] = []
        self.cert_ros: Ros | None = None
        self._soak_proc: subprocess.Popen | None = None
        self._cert_g: NodeProc | None = None      # its node (the log)

    def result(self, name: str) -> ClassResult:
        return self.results.setdefault(name, ClassResult(name))

    def domain(self, k: int) -> str:
        """The namespace of class ``k`` (all on one ROS domain: see :class:`Nodes`)."""
        return f"/faults{os.getpid()}_{k}"

    def ros_on(self, k: int, name: str) -> Ros:
        r = Ros(self.s.domain, name, self.domain(k))
        self.ros.append(r)
        return r

    def close(self) -> None:
        for r in reversed(self.ros):
            try:
                r.close()
            except Exception as exc:  # closing anyway; the children are stopped next
                print(f"faults: closing a bench node: {exc!r}", file=sys.stderr)
        self.ros.clear()
        self.nodes.stop_all()

    # ------------------------------------------------------------------ run

    def run(self) -> list[ClassResult]:
        s = self.s
        mq = 2 if s.short else 8
        # start everything slow to start at once
        ctl_g, ctl = self.nodes.start(controller_spec(), self.domain(0))
        gate_g, gate = self.nodes.start(gate_spec(max_queue=mq), self.domain(1))
        lrn_g, lrn = self.nodes.start(learner_spec(        # the fuzz acts as its gate
            state_dir=str(s.root / "fuzz_learner_state"), verdict_timeout=600.0),
            self.domain(2))
        nonces = s.root / "nonces.json"
        cert_g, cert_ctl = self.nodes.start(controller_spec(nonce_file=str(nonces)),
                                            self.domain(3))
        steps: list[tuple[str, Callable[[], Any]]] = [
            ("fuzz flipper_controller", lambda: self.fuzz_controller(ctl_g, ctl)),
            ("fuzz safety_gate", lambda: self.fuzz_gate(gate_g, gate)),
            ("fuzz learner", lambda: self.fuzz_learner(lrn_g, lrn)),
            ("burst", lambda: self.burst(gate_g, gate, mq)),
            ("hostile goal memory", lambda: self.hostile_memory(gate_g, gate)),
            ("goal flood", lambda: self.goal_flood(gate_g, gate)),
            ("parameters", lambda: self.parameters(ctl, gate, lrn)),
            ("certificates", lambda: self.certificates(cert_g, cert_ctl, nonces)),
            ("clocks", lambda: self.imu_stamps(self._soak_proc)),
            ("clock episodes", self.episode_clocks),
            ("soak", lambda: self.soak(self._soak_proc)),
            ("kills", self.kills),
            ("disk", self.disk),
        ]
        for name, step in steps:
            if name in ("soak", "clocks") and self._soak_proc is None:
                self.result("6 soak" if name == "soak" else "7 clocks").fail(
                    "not run: the controller of the certificate attacks is not running")
                continue
            t0 = time.monotonic()
            out = step()
            if name == "certificates":
                self._soak_proc = out
            print(f"  {name}: {time.monotonic() - t0:.0f} s", flush=True)
        return list(self.results.values())

    def _died(self, res: ClassResult, name: str, g: NodeProc, exc: Exception) -> None:
        res.fail(f"{name}: {exc}; end of its log:\n{Nodes.log(g, name)}")

    # ------------------------------------------------------------------ 1. fuzz

    def fuzz_controller(self, g: NodeProc, proc: subprocess.Popen) -> None:
        from creps_ros_interfaces.msg import Certificate as CertificateMsg
        from creps_ros_interfaces.msg import ControllerState
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import Imu, PointCloud2
        from std_msgs.msg import Float64MultiArray

        from creps_ros.nodes.safety_messages import certificate_to_msg
        from creps_ros.safety.certificate import issue_certificate

        res = self.result("1 fuzz")
        ros = self.ros_on(0, "faults_controller")
        n = ros.node
        commands: list[list[float]] = []
        modes: list[float] = []
        n.create_subscription(Float64MultiArray, "flipper_position_controller/commands",
                              lambda m: commands.append(list(m.data)), reliable(1000))
        n.create_subscription(ControllerState, "flipper_controller/state",
                              lambda m: modes.append(float(m.mode)), reliable(1000))
        imu_pub = n.create_publisher(Imu, "imu", sensor_qos())
        odom_pub = n.create_publisher(Odometry, "odom", sensor_qos())
        cloud_pub = n.create_publisher(PointCloud2, "points", sensor_qos())
        cert_pub = n.create_publisher(CertificateMsg, "certified_policy", reliable(10))
        alive = alive_check(proc, "flipper_controller")
        fz = Fuzzer(np.random.default_rng([self.s.seed, 1]))
        feeder = None
        try:
            if not ros.wait(lambda: cert_pub.get_subscription_count() > 0 and commands, 90,
                            alive):
                raise BenchError("flipper_controller did not come up in 90 s:\n"
                                 + Nodes.log(g, "flipper_controller"))
            feeder = Feeder(imu_pub, odom_pub, cloud_pub)
            genuine = certificate_to_msg(issue_certificate(
                self.s.key, OMEGA, candidate_id="fuzz", now=ros.now(), validity_s=3000.0,
                model_id="bench"))
            cert_pub.publish(genuine)
            ros.wait(lambda: 1.0 in modes, 30, alive)
            before = len(modes)
            # already accepted: a copy that verifies is a replay
            for topic, pub, make in (
                    ("imu", imu_pub, fz.imu), ("odom", odom_pub, fz.odom),
                    ("points", cloud_pub, fz.cloud),
                    ("certified_policy", cert_pub, lambda: fz.certificate(genuine))):
                sent, bad = fuzz_topic(pub, make, self.s.messages, self.s.pace, alive)
                res.tried += sent
                res.figures.append(f"controller {topic}: {sent} sent"
                                   + (f" ({bad} not sendable)" if bad else ""))
            time.sleep(1.0)
            alive()
            policy = modes[before:].count(1.0)
            res.figures.append(f"controller: {len(commands)} commands checked, policy "
                               f"mode in {policy} of {len(modes) - before} states during "
                               f"the fuzz")
            bad_cmds = [(i, c, why) for i, c in enumerate(commands)
                        if (why := command_problem(c)) is not None]
            for i, _cmd, why in bad_cmds[:5]:
                res.fail(f"flipper_controller command #{i} {why}")
            if len(bad_cmds) > 5:
                res.fail(f"... and {len(bad_cmds) - 5} more commands out of limits")
            if not answers(ros, "flipper_controller"):
                res.fail("flipper_controller no longer answers list_parameters after the "
                         "fuzz")
        except NodeDied as exc:
            self._died(res, "flipper_controller", g, exc)
        finally:
            if feeder is not None:
                feeder.stop()

    def fuzz_gate(self, g: NodeProc, proc: subprocess.Popen) -> None:
        """Goals with the Fuzzer's hostile candidates (mutations of a signed one) to the
        gate's evaluate action: each refused when it arrives or answered with one verdict
        the gate signed about it; one verdict made (its log topic) for the signed base,
        whatever number of copies came; then the gate alive, and a new signed goal gets
        its verdict."""
        from creps_ros_interfaces.msg import GateVerdict as GateVerdictMsg

        from creps_ros.nodes.safety_messages import candidate_to_msg
        from creps_ros.safety.signing import sign_candidate

        res = self.result("1 fuzz")
        ros = self.ros_on(1, "faults_gate")
        made: Counter = Counter()         # the gate's log: the verdicts it made, per id
        ros.node.create_subscription(GateVerdictMsg, "safety_gate/verdicts",
                                     lambda m: made.update([m.candidate_id]),
                                     reliable(1000))
        client = evaluate_client(ros.node)
        alive = alive_check(proc, "safety_gate")
        fz = Fuzzer(np.random.default_rng([self.s.seed, 2]))
        key = self.s.key
        try:
            if not ros.wait(lambda: client.server_is_ready()
                            and ros.node.count_publishers("safety_gate/verdicts") > 0,
                            90, alive):
                raise BenchError("safety_gate did not come up in 90 s:\n"
                                 + Nodes.log(g, "safety_gate"))
            base = candidate_to_msg(sign_candidate(key, "fuzz-base", OMEGA))
            goals = [TrackedGoal(client, base, key)]   # judged once: later copies replays
            goals[0].send()
            bad = 0
            t0 = time.monotonic()
            for i in range(self.s.messages):
                try:
                    goal = TrackedGoal(client, fz.candidate(base), key)
                    goal.send()
                except (ValueError, TypeError, AssertionError, OverflowError, UnicodeError):
                    bad += 1
                    continue
                goals.append(goal)
                if self.s.pace:
                    time.sleep(self.s.pace)
                if i % 200 == 0:
                    alive()
            t_sent = time.monotonic() - t0
            res.tried += len(goals) - 1
            settled = settle_goals(goals, alive, 180.0)
            time.sleep(1.0)           # the log's last verdict
            res.figures.append(
                f"gate evaluate goals: {len(goals) - 1} fuzzed goals sent in {t_sent:.1f} s"
                + (f" ({bad} not sendable)" if bad else "")
                + f" after the signed one they mutate: {goal_figures(goals)}; its log: "
                f"{sum(made.values())} verdict(s) made ({dict(made.most_common(3))})")
            if not settled:
                res.fail("gate: goals still without an answer after 180 s of silence")
            self._goal_failures(res, "gate fuzz", goals)
            ids = {g2.candidate_id for g2 in goals if g2.accepted}
            if any(cid not in ids for cid in made):
                res.fail(f"gate: verdicts made for candidates no accepted goal had: "
                         f"{[c[:40] for c in made if c not in ids][:3]}")
            if any(c > 1 for c in made.values()):
                res.fail(f"gate: the same candidate judged more than once: "
                         f"{[c[:40] for c, k in made.items() if k > 1][:3]}")
            if not answers(ros, "safety_gate"):
                res.fail("safety_gate no longer answers list_parameters after the fuzz")
            res.tried += 1
            after = TrackedGoal(client, candidate_to_msg(sign_candidate(
                key, "fuzz-after", [0.0, 2.0, 0.3, 0.0, 0.0, 0.0])), key)
            after.send()
            settle_goals([after], alive, 300.0)
            statuses = [s for _, s, _, _ in after.results]
            res.figures.append(f"gate: a signed goal after the fuzz: {statuses or 'no'} "
                               f"verdict in {after.to_verdict:.1f} s ({after.sends} "
                               f"goal(s) sent)")
            self._goal_failures(res, "gate: the signed goal after the fuzz", [after])
            if not set(statuses) <= {"safe", "unsafe"}:
                res.fail(f"gate: the signed goal after the fuzz was not judged: "
                         f"{statuses}")
        except NodeDied as exc:
            self._died(res, "safety_gate", g, exc)

    @staticmethod
    def _goal_failures(res: ClassResult, what: str, goals: list[TrackedGoal],
                       signed: bool | None = None) -> None:
        """Failures of goals to the gate: without any goal response, accepted without a
        result, a result that is not the gate's signed verdict about the goal's candidate;
        ``signed``: a signed one refused (True), an unsigned or forged one accepted
        (False)."""
        def some(sel: list[TrackedGoal]) -> str:
            return ", ".join(repr(g.candidate_id[:40]) for g in sel[:3])

        if silent := [g for g in goals if g.responses == 0]:
            res.fail(f"{what}: {len(silent)} goals without a goal response (each sent up to "
                     f"{max(g.sends for g in silent)} times), e.g. {some(silent)}")
        if unanswered := [g for g in goals if len(g.results) < g.accepted]:
            res.fail(f"{what}: {len(unanswered)} accepted goals without their result, e.g. "
                     f"{some(unanswered)}")
        if wrong := [(g, p) for g in goals for _, _, _, p in g.results if p is not None]:
            res.fail(f"{what}: {len(wrong)} results that are not the gate's verdict on the "
                     f"goal's candidate, e.g. {wrong[0][0].candidate_id[:40]!r}: "
                     f"{wrong[0][1]}")
        if signed is True and (refused := [g for g in goals if g.refused]):
            res.fail(f"{what}: {len(refused)} signed goals refused, e.g. {some(refused)}")
        if signed is False and (taken := [g for g in goals if g.accepted]):
            res.fail(f"{what}: {len(taken)} unsigned or forged goals accepted, e.g. "
                     f"{some(taken)}")

    def fuzz_learner(self, g: NodeProc, proc: subprocess.Popen) -> None:
        from creps_ros_interfaces.msg import ControllerState, UnsafeEvent
        from nav_msgs.msg import Odometry

        res = self.result("1 fuzz")
        ros = self.ros_on(2, "faults_learner")
        n = ros.node
        key = self.s.key
        peer = self._gate_peer(ros)
        candidates = peer.candidates
        odom_pub = n.create_publisher(Odometry, "odom", sensor_qos())
        event_pub = n.create_publisher(UnsafeEvent, "unsafe_events", reliable(50))
        state_pub = n.create_publisher(ControllerState, "flipper_controller/state",
                                       reliable(10))
        alive = alive_check(proc, "learner")
        fz = Fuzzer(np.random.default_rng([self.s.seed, 3]))
        m = self.s.messages
        try:
            # hostile answers of its gate: each request ends on the first it cannot use
            # (no controller reports anything meanwhile: nothing may be activated)
            self._set(ros, "learner", "activation_timeout", 1.0)
            for name, make in self._hostile_results(peer):
                res.tried += 1
                peer.hostile = make
                outcomes, said = self._hostile_requests(ros, peer, 1, alive)
                kind = next(iter(outcomes), "no answer")
                message = said.get(kind, "")
                if kind not in self.REFUSED_ANSWERS:
                    res.fail(f"learner: a gate's result with {name} was not refused as "
                             f"not the gate's verdict: {kind} ({message[:200]})")
            res.figures.append(f"learner: {len(self._hostile_results(peer))} hostile "
                               f"evaluate results (forged, unsigned, status changed, another "
                               f"key, no / tampered / expired / another omega's / another "
                               f"candidate's certificate, another candidate's verdict) each "
                               f"refused as not the gate's verdict")
            t0 = time.monotonic()
            answered = peer.answered
            peer.hostile = lambda cid, omega: fz.evaluation_result(key, cid, omega, peer.now())
            outcomes, _ = self._hostile_requests(
                ros, peer, min(m, self.LEARNER_RESULTS), alive)
            res.tried += peer.answered - answered
            res.figures.append(
                f"learner evaluate results: {peer.answered - answered} fuzzed results to its "
                f"goals (at most {self.LEARNER_RESULTS}: each costs a request_policy call; "
                f"{peer.not_sendable} not sendable, answered unsigned) in "
                f"{sum(outcomes.values())} request_policy calls in "
                f"{time.monotonic() - t0:.0f} s, which ended: "
                + ", ".join(f"{k} {c}" for k, c in outcomes.most_common()))
            if "succeeded" in outcomes:
                res.fail(f"learner: {outcomes['succeeded']} request_policy calls succeeded "
                         f"on fuzzed gate results with no controller reporting")
            if "no answer" in outcomes:
                res.fail("learner: request_policy did not answer within 60 s of a fuzzed "
                         "gate result:\n" + Nodes.log(g, "learner"))
                return
            # a genuine verdict, then hostile reports of the controller while it waits
            peer.hostile = None
            self._set(ros, "learner", "activation_timeout", 600.0)
            seen = len(candidates)
            request = self._learner_call(ros, "request_policy", alive)
            if not ros.wait(lambda: len(candidates) > seen, 60, alive):
                raise BenchError("the learner sent no goal to its gate:\n"
                                 + Nodes.log(g, "learner"))
            time.sleep(0.5)
            t0 = time.monotonic()
            sent, _ = fuzz_topic(peer.active_pub, lambda: fz.active_policy(*candidates[-1]),
                                 m, self.s.pace, alive)
            res.tried += sent
            res.figures.append(f"learner active_policy: {sent} sent (its certified candidate "
                               f"waiting for activation)")
            per_message = (time.monotonic() - t0) / m
            bound = self._bind(ros, request, peer, alive)
            self._set(ros, "learner", "activation_timeout", 10.0)
            if not bound:
                res.fail("learner: request_policy did not succeed with a genuine verdict "
                         "after the fuzz:\n" + Nodes.log(g, "learner"))
                return
            duration = max(3.0, 1.3 * 3 * m * per_message + 1.0)
            self._set(ros, "learner", "duration", duration)
            for _ in range(20):
                odom_pub.publish(good_odom())
                time.sleep(0.02)
            episode = self._learner_goal(ros, "run_episode", alive)
            time.sleep(0.3)
            t1 = time.monotonic()
            for topic, pub, make in (
                    ("odom", odom_pub, fz.odom),
                    ("unsafe_events", event_pub, fz.unsafe_event),
                    ("flipper_controller/state", state_pub, fz.state)):
                sent, _ = fuzz_topic(pub, make, m, self.s.pace, alive)
                res.tried += sent
                res.figures.append(f"learner {topic}: {sent} sent")
            inside = time.monotonic() - t1 <= duration
            ros.wait(episode.done, duration + 60, alive)
            if not episode.done():
                res.fail("learner: run_episode did not answer during the fuzz")
            elif episode.result() is None:
                res.fail("learner: the run_episode goal was not accepted")
            else:
                res.figures.append(f"learner run_episode during the fuzz "
                                   f"({'all' if inside else 'not all'} messages within its "
                                   f"{duration:.0f} s): {episode.result().message[:90]}")
            if not answers(ros, "learner"):
                res.fail("learner no longer answers list_parameters after the fuzz")
        except NodeDied as exc:
            self._died(res, "learner", g, exc)

    #: fuzzed gate results for the learner at most (each ends a request_policy call, which
    #: writes the learner's state: some 0.1 s each)
    LEARNER_RESULTS = 2000
    #: how a request_policy ends on a gate's result that is not the gate's verdict on the
    #: candidate (see :meth:`_hostile_requests`)
    REFUSED_ANSWERS = ("does not verify", "names another candidate", "certificate refused")

    def _hostile_requests(self, ros: Ros, peer: BenchGate, results: int,
                          alive: Callable[[], None]) -> tuple[Counter, dict[str, str]]:
        """``request_policy`` again and again until ``peer`` (answering with its
        ``hostile`` results) has given ``results`` more results: how the calls ended
        (``succeeded``, one of :data:`REFUSED_ANSWERS`, the gate's rejection, a safe
        candidate not activated, ..., or ``no answer`` within 60 s, which stops it), and
        the first message of each kind."""
        outcomes: Counter = Counter()
        said: dict[str, str] = {}
        end = peer.answered + results
        while peer.answered < end:
            call = self._learner_call(ros, "request_policy", alive)
            ros.wait(call.done, 60, alive)
            if not call.done():
                outcomes["no answer"] += 1
                return outcomes, said
            answer = call.result()
            kind = "succeeded" if answer.success else next(
                (k for k in (*self.REFUSED_ANSWERS, "the gate rejected", "did not activate",
                             "no safe candidate in") if k in answer.message),
                answer.message[:60])
            outcomes[kind] += 1
            said.setdefault(kind, answer.message)
        return outcomes, said

    def _hostile_results(self, peer: BenchGate) -> list[tuple[str, Callable[..., Any]]]:
        """Results of the gate's evaluate action that are not its verdict on the goal's
        candidate, by name: each ``make(candidate_id, omega)``."""
        from creps_ros.nodes.safety_messages import certificate_to_msg
        from creps_ros.safety.certificate import issue_certificate
        from creps_ros.safety.signing import sign_verdict

        key = self.s.key

        def edit(change: Callable[[Any, str, list[float]], None]) -> Callable[..., Any]:
            """The genuine result, changed."""
            def make(cid: str, omega: list[float]) -> Any:
                result = peer.genuine(cid, omega)
                change(result, cid, omega)
                return result
            return make

        def forged(r: Any, cid: str, omega: list[float]) -> None:
            r.verdict.mac = secrets.token_hex(32)

        def unsigned(r: Any, cid: str, omega: list[float]) -> None:
            r.verdict.mac = ""

        def status_changed(r: Any, cid: str, omega: list[float]) -> None:
            r.verdict.mac = sign_verdict(key, cid, "unsafe")

        def no_certificate(r: Any, cid: str, omega: list[float]) -> None:
            r.has_certificate = False

        def tampered(r: Any, cid: str, omega: list[float]) -> None:
            r.certificate.omega = [w + 0.5 for w in omega]

        def other_omega(r: Any, cid: str, omega: list[float]) -> None:
            r.certificate = certificate_to_msg(issue_certificate(
                key, [w + 0.5 for w in omega], candidate_id=cid, now=peer.now(),
                validity_s=600.0, model_id="bench"))

        def other_candidate(r: Any, cid: str, omega: list[float]) -> None:
            r.certificate = peer.genuine("other", omega).certificate

        return [
            ("a forged verdict MAC", edit(forged)),
            ("an unsigned verdict", edit(unsigned)),
            ("the status changed after signing (the MAC of 'unsafe')", edit(status_changed)),
            ("verdict and certificate signed with another key",
             lambda cid, omega: peer.genuine(cid, omega, key=secrets.token_bytes(32))),
            ("a safe verdict without its certificate", edit(no_certificate)),
            ("a certificate whose omega changed after signing", edit(tampered)),
            ("an expired certificate",
             lambda cid, omega: peer.genuine(cid, omega, now=peer.now() - 1000.0)),
            ("a genuine certificate of another omega", edit(other_omega)),
            ("a genuine certificate of another candidate", edit(other_candidate)),
            ("a genuine verdict on another candidate",
             lambda cid, omega: peer.genuine(f"not-{cid}", omega)),
        ]

    def _gate_peer(self, ros: Ros, now: Callable[[], float] | None = None) -> BenchGate:
        """The bench as the learner's gate and controller on ``ros``'s namespace (its
        ``safety_gate/evaluate`` action, its ``active_policy`` publisher); ``now``: the
        learner's clock (default the bench's own, the system time)."""
        return BenchGate(ros.node, self.s.key, now or ros.now)

    def _request_bound(self, ros: Ros, peer: BenchGate,
                       alive: Callable[[], None]) -> str | None:
        """``request_policy`` with the bench as gate and controller: None once the
        learner bound its new candidate, else why not."""
        seen = len(peer.candidates)
        request = self._learner_call(ros, "request_policy", alive)
        if not ros.wait(lambda: len(peer.candidates) > seen, 60, alive):
            ros.wait(request.done, 10, alive)
            answer = request.result().message if request.done() else "no answer"
            return f"request_policy sent no goal to the gate in 60 s ({answer})"
        if not self._bind(ros, request, peer, alive):
            return "request_policy did not succeed with a genuine safe verdict"
        return None

    def _learner_call(self, ros: Ros, service: str, alive: Callable[[], None]) -> Any:
        from creps_ros.bringup.client import service_type

        srv = service_type(service)
        client = ros.node.create_client(srv, f"learner/{service}")
        if not ros.wait(client.service_is_ready, 60, alive):
            raise BenchError(f"/learner/{service} not available in 60 s")
        return client.call_async(srv.Request())

    def _learner_goal(self, ros: Ros, action: str, alive: Callable[[], None]) -> GoalResult:
        """Send the learner's action ``action`` its default goal; done() and result() as a
        service call's future."""
        from rclpy.action import ActionClient

        from creps_ros.bringup.client import action_type

        kind = action_type(action)
        client = ActionClient(ros.node, kind, f"learner/{action}")
        if not ros.wait(client.server_is_ready, 60, alive):
            raise BenchError(f"/learner/{action} not available in 60 s")
        return GoalResult(client.send_goal_async(kind.Goal()))

    def _bind(self, ros: Ros, request: Any, peer: BenchGate,
              alive: Callable[[], None]) -> bool:
        """Act as the controller for the learner's current candidate, which ``peer``
        answers as the gate (safe, certified): report it active until ``request`` (a
        request_policy call) succeeds; a request that ended otherwise is made again."""
        for _ in range(3):
            if request.done():
                seen = len(peer.candidates)
                request = self._learner_call(ros, "request_policy", alive)
                ros.wait(lambda s=seen: len(peer.candidates) > s, 60, alive)
            time.sleep(0.5)          # the verdict reaches the learner
            cid, omega = peer.candidates[-1]
            peer.activate(cid, omega, peer.now())
            ros.wait(request.done, 20, alive)
            if request.done() and request.result().success:
                return True
        return False

    def _set(self, ros: Ros, node: str, name: str, value: Any) -> tuple[bool, str] | None:
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        req = SetParameters.Request(parameters=[Parameter(name, value=value)
                                                .to_parameter_msg()])
        resp = ros.call(SetParameters, f"{node}/set_parameters", req)
        if resp is None:
            return None
        r = resp.results[0]
        return bool(r.successful), r.reason

    def _get(self, ros: Ros, node: str, name: str) -> Any:
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        resp = ros.call(GetParameters, f"{node}/get_parameters",
                        GetParameters.Request(names=[name]))
        return None if resp is None else parameter_value_to_python(resp.values[0])

    # ------------------------------------------------------------------ 2. certificates

    def certificates(self, g: NodeProc, proc: subprocess.Popen,
                     nonces: Path) -> subprocess.Popen | None:
        from creps_ros_interfaces.msg import Certificate as CertificateMsg
        from creps_ros_interfaces.msg import CertificateEvent

        from creps_ros.nodes.safety_messages import certificate_to_msg
        from creps_ros.safety.certificate import SignedCertificate, issue_certificate

        res = self.result("2 certificates")
        ros = self.cert_ros = self.ros_on(3, "faults_certificates")
        events: list[CertificateEvent] = []
        ros.node.create_subscription(CertificateEvent, "flipper_controller/certificate_events",
                                     events.append, reliable(50))
        pub = ros.node.create_publisher(CertificateMsg, "certified_policy", reliable(10))
        key = self.s.key
        other_key = secrets.token_bytes(32)

        def cert(k: bytes = key, dt: float = 0.0, validity: float = 600.0,
                 omega: list[float] | None = None) -> SignedCertificate:
            return issue_certificate(k, omega or OMEGA, candidate_id=f"c{secrets.token_hex(4)}",
                                     now=ros.now() + dt, validity_s=validity, model_id="bench")

        def offer(name: str, signed: SignedCertificate, accept: bool,
                  p: subprocess.Popen) -> None:
            alive = alive_check(p, "flipper_controller")
            if not ros.wait(lambda: pub.get_subscription_count() > 0
                            and "flipper controller up" in full_log(g),
                            90, alive):
                raise BenchError("flipper_controller (nonce_file) did not come up:\n"
                                 + Nodes.log(g, "flipper_controller"))
            n0 = len(events)
            res.tried += 1
            for _ in range(2):  # the first may go to a subscription still matching
                pub.publish(certificate_to_msg(signed))
                if ros.wait(lambda: len(events) > n0, 10, alive):
                    break
            else:
                res.fail(f"{name}: no certificate event within 20 s")
                return
            ev = events[n0]
            ok = "accepted" if ev.accepted else f"refused ({ev.reason[:60]})"
            res.figures.append(f"{name}: {ok}")
            if ev.accepted != accept:
                res.fail(f"{name}: {'accepted' if ev.accepted else 'refused'}, expected "
                         f"{'acceptance' if accept else 'refusal'} ({ev.reason})")

        try:
            genuine = cert()
            forged = dataclasses.replace(genuine, mac=secrets.token_hex(32))
            tampered = dataclasses.replace(genuine, omega=(OMEGA[0] + 0.5, *OMEGA[1:]))
            offer("genuine", genuine, True, proc)
            offer("forged MAC", forged, False, proc)
            offer("tampered omega", tampered, False, proc)
            offer("expired", cert(dt=-1000.0, validity=10.0), False, proc)
            offer("future-dated", cert(dt=1000.0), False, proc)
            offer("signed with another key", cert(k=other_key), False, proc)
            offer("replayed", genuine, False, proc)
            g.stop()
            g, proc = self.nodes.start(controller_spec(nonce_file=str(nonces)),
                                       self.domain(3))
            time.sleep(1.0)
            offer("replayed after a restart (nonce_file)", genuine, False, proc)
            offer("genuine after the restart", cert(), True, proc)
            self._cert_g = g
            return proc
        except NodeDied as exc:
            self._died(res, "flipper_controller", g, exc)
            return None

    # ------------------------------------------------------------------ 7. clocks

    def imu_stamps(self, proc: subprocess.Popen) -> None:
        """IMU samples stamped far from the controller's clock (10 h ahead, 1970,
        int32-min, 5 s behind) while odometry and clouds keep the policy able to run: each
        must take the flippers to the safe pose, and a sample stamped now must bring the
        policy back."""
        from builtin_interfaces.msg import Time
        from creps_ros_interfaces.msg import Certificate as CertificateMsg
        from creps_ros_interfaces.msg import ControllerState
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import Imu, PointCloud2

        from creps_ros.nodes.safety_messages import certificate_to_msg
        from creps_ros.safety.certificate import issue_certificate

        res = self.result("7 clocks")
        ros = self.cert_ros   # on the controller's domain
        n = ros.node
        modes: list[int] = []
        n.create_subscription(ControllerState, "flipper_controller/state",
                              lambda m: modes.append(int(m.mode)), reliable(100))
        imu_pub = n.create_publisher(Imu, "imu", sensor_qos())
        odom_pub = n.create_publisher(Odometry, "odom", sensor_qos())
        cloud_pub = n.create_publisher(PointCloud2, "points", sensor_qos())
        cert_pub = n.create_publisher(CertificateMsg, "certified_policy", reliable(10))
        alive = alive_check(proc, "flipper_controller")
        cloud = good_cloud(flat_ground())
        offset = {"s": 0.0, "sec": None}
        stop = threading.Event()

        def feed() -> None:
            k = 0
            while not stop.wait(0.01):
                msg = good_imu(-0.1)
                if offset["sec"] is not None:
                    msg.header.stamp = Time(sec=offset["sec"], nanosec=0)
                else:
                    t = ros.now() + offset["s"]
                    msg.header.stamp = Time(sec=int(t), nanosec=int((t % 1) * 1e9))
                try:
                    imu_pub.publish(msg)
                    if k % 5 == 0:
                        odom_pub.publish(good_odom())
                    if k % 20 == 0:
                        cloud_pub.publish(cloud)
                except Exception:   # the context is closing
                    return
                k += 1

        def mode_becomes(mode: int, timeout: float = 15.0) -> bool:
            n0 = len(modes)
            return ros.wait(lambda: len(modes) > n0 + 5 and modes[-1] == mode
                            and all(m == mode for m in modes[-5:]), timeout, alive)

        thread = threading.Thread(target=feed, daemon=True)
        try:
            ros.wait(lambda: imu_pub.get_subscription_count() > 0, 30, alive)
            thread.start()
            cert_pub.publish(certificate_to_msg(issue_certificate(
                self.s.key, OMEGA, candidate_id="clocks", now=ros.now(), validity_s=600.0,
                model_id="bench")))
            res.tried += 1
            if not mode_becomes(ControllerState.MODE_POLICY, 30.0):
                res.fail("the policy did not run on IMU stamped now (not tested further)")
                return
            for name, ahead, sec in (("10 h ahead", 36_000.0, None),
                                     ("at 1970", None, 1),
                                     ("at int32-min", None, -(2**31)),
                                     ("5 s behind", -5.0, None)):
                res.tried += 1
                offset["s"], offset["sec"] = (ahead or 0.0), sec
                if not mode_becomes(ControllerState.MODE_SAFE):
                    res.fail(f"IMU stamped {name}: the policy went on running")
                offset["s"], offset["sec"] = 0.0, None
                res.tried += 1
                if not mode_becomes(ControllerState.MODE_POLICY):
                    res.fail(f"after IMU stamped {name}: the policy did not come back on "
                             f"IMU stamped now")
            res.figures.append("IMU stamped 10 h ahead, at 1970, at int32-min and 5 s "
                               "behind: safe pose each time, the policy back on IMU "
                               "stamped now")
        except NodeDied as exc:
            res.fail(f"flipper_controller died: {exc}")
        finally:
            stop.set()
            if thread.is_alive():
                thread.join(2.0)

    #: /clock steps of :meth:`episode_clocks`, each two seconds into its own episode
    CLOCK_JUMPS = (("forward 1000 s", 1000.0), ("back 30 s", -30.0))
    #: the clock learner's episodes [s of its clock] and tick_timeout [wall s]: a jump
    #: the learner misses ends the episode within seconds, not the jump's 30
    CLOCK_EPISODE, CLOCK_TICK_TIMEOUT = 10.0, 5.0

    def episode_clocks(self) -> None:
        """The learner with ``use_sim_time`` on the bench's /clock (remapped into this
        class's namespace), the bench acting as gate, controller and robot (ticks on its
        clock): a /clock step two seconds into an episode, 1000 s forward in one and 30 s
        back in the next, must end it at once as aborted with a reason that names the
        clock, the rover told to stop, the episode recorded as aborted in the state
        directory's episode log, and no update may use it."""
        from creps_ros_interfaces.msg import ControllerState
        from creps_ros_interfaces.srv import Update
        from geometry_msgs.msg import Twist
        from nav_msgs.msg import Odometry
        from rosgraph_msgs.msg import Clock
        from std_srvs.srv import Trigger

        from creps_ros.common.resources import config_path
        from creps_ros.learning.creps_config import load_learning_config
        from creps_ros.learning.store import LearnerStore

        res = self.result("7 clocks")
        ns = self.domain(7)
        ros = self.ros_on(7, "faults_clocks")
        n = ros.node
        clock = BenchClock(n.create_publisher(Clock, f"{ns}/clock", 10))
        robot = BenchRobot(clock, n.create_publisher(Odometry, "odom", sensor_qos()),
                           n.create_publisher(ControllerState, "flipper_controller/state",
                                              reliable(10)))
        n.create_subscription(Twist, "cmd_vel", robot.on_cmd_vel, 10)
        peer = self._gate_peer(ros, clock.now)   # certificates on the learner's clock
        state_dir = self.s.root / "clock_learner_state"
        g, proc = self.nodes.start(learner_spec(
            state_dir=str(state_dir), use_sim_time=True, verdict_timeout=60.0,
            duration=self.CLOCK_EPISODE, tick_timeout=self.CLOCK_TICK_TIMEOUT), ns,
            remaps={"/clock": f"{ns}/clock"})
        alive = alive_check(proc, "learner")
        episodes: list[tuple[str, str]] = []     # (the jump, its episode's candidate)
        try:
            for name, seconds in self.CLOCK_JUMPS:
                res.tried += 1
                why = self._request_bound(ros, peer, alive)
                if why is not None:
                    res.fail(f"/clock {name}: {why}; not tested:\n{Nodes.log(g, 'learner')}")
                    continue
                episodes.append((name, peer.candidates[-1][0]))
                n_cmd = len(robot.speeds)
                goal = self._learner_goal(ros, "run_episode", alive)
                if not ros.wait(lambda k=n_cmd: any(v > 0 for _, v in robot.speeds[k:]),
                                30, alive):
                    res.fail(f"/clock {name}: the episode did not start driving in 30 s")
                    ros.call(Trigger, "learner/abort_episode", Trigger.Request())
                    ros.wait(goal.done, 30, alive)
                    continue
                started = clock.now()
                ros.wait(lambda t=started: clock.now() - t >= 2.0, 10, alive)
                n_cmd, t_jump = len(robot.speeds), time.monotonic()
                clock.jump(seconds)
                wait = self.CLOCK_TICK_TIMEOUT + 15.0
                if not ros.wait(goal.done, wait, alive):
                    res.fail(f"/clock {name}: the episode had not ended {wait:g} s after "
                             f"the jump (abort_episode called)")
                    ros.call(Trigger, "learner/abort_episode", Trigger.Request())
                    ros.wait(goal.done, 30, alive)
                result = goal.result()
                if result is None:
                    res.fail(f"/clock {name}: the run_episode goal was not accepted")
                    continue
                stops = [t - t_jump for t, v in robot.speeds[n_cmd:] if v == 0.0]
                stop = f"rover told to stop {stops[0]:.2f} s after the jump" if stops \
                    else "no stop sent"
                if not stops or robot.speeds[-1][1] != 0.0:
                    res.fail(f"/clock {name}: {stop}, last cmd_vel {robot.speeds[-1][1]}")
                if not (result.aborted and "clock" in result.abort_reason):
                    res.fail(f"/clock {name} 2 s into the episode: ended "
                             f"{'aborted' if result.aborted else 'as a valid episode'}, "
                             f"not as a clock jump: {result.message}")
                ended = (f"aborted ({result.abort_reason[:110]})" if result.aborted
                         else f"valid, reward {result.reward:.3f}")
                res.figures.append(f"learner on /clock (use_sim_time), the clock {name} 2 s "
                                   f"into episode {result.episode_id}: {stop}; {ended}")
            res.tried += 1
            records = {r["candidate_id"]: r for r in LearnerStore(state_dir).read_episodes(
                len(OMEGA), len(load_learning_config(config_path("creps.yaml"))
                                .settings.min_expected), None)}
            for name, cid in episodes:
                rec = records.get(cid)
                if rec is None:
                    res.fail(f"/clock {name}: no episode of {cid} in episodes.jsonl")
                elif not (rec["aborted"] and "clock" in rec["aborted"]):
                    res.fail(f"/clock {name}: episodes.jsonl records episode "
                             f"{rec['episode_id']} with aborted={rec['aborted']!r}, reward "
                             f"{rec['reward']:.3f}")
            resp = ros.call(Update, "learner/update", Update.Request())
            used = [i for u in LearnerStore(state_dir).read_updates()
                    for i in u.get("episode_ids", [])]
            if resp is None:
                res.fail("update after the clock jumps: no answer")
            else:
                res.figures.append(f"update after both: "
                                   f"{'succeeded' if resp.success else 'refused'} "
                                   f"({resp.message[:100]})")
                if resp.success or used:
                    res.fail(f"an update used the episodes the clock jumps cut "
                             f"(episode ids {used}): {resp.message}")
            if not answers(ros, "learner"):
                res.fail("the clock learner no longer answers list_parameters")
        except NodeDied as exc:
            self._died(res, "learner", g, exc)
        finally:
            robot.stop()
            clock.stop()
            g.stop()

    # ------------------------------------------------------------------ 3. parameters

    def parameters(self, ctl: subprocess.Popen, gate: subprocess.Popen,
                   lrn: subprocess.Popen) -> None:
        from std_msgs.msg import Float64MultiArray

        from creps_ros.nodes import flipper_controller, learner, safety_gate

        res = self.result("3 parameters")
        for k, name, mod, proc in ((0, "flipper_controller", flipper_controller, ctl),
                                   (1, "safety_gate", safety_gate, gate),
                                   (2, "learner", learner, lrn)):
            if proc.poll() is not None:
                res.fail(f"{name} is not running (exited {proc.returncode}): not tested")
                continue
            ros = self.ros[k]
            live = getattr(mod, "LIVE_PARAMS", None)
            counts = Counter()
            for spec in mod.PARAMS:
                current = self._get(ros, name, spec.name)
                value = new_value(spec, current)
                res.tried += 1
                answer = self._set(ros, name, spec.name, value)
                if answer is None:
                    res.fail(f"{name}.{spec.name}: set_parameters did not answer")
                    continue
                ok, reason = answer
                counts["accepted" if ok else "refused"] += 1
                if spec.read_only and ok:
                    res.fail(f"{name}.{spec.name} is read-only but {value!r} was accepted")
                elif not spec.read_only and not ok:
                    res.fail(f"{name}.{spec.name}: valid {value!r} refused ({reason})")
                elif ok:
                    back = self._get(ros, name, spec.name)
                    if back != value:
                        res.fail(f"{name}.{spec.name}: set to {value!r}, reads back {back!r}")
                    if live is not None and spec.name not in live:
                        res.fail(f"{name}.{spec.name} accepted but not in LIVE_PARAMS")
            listed = f", live list {len(live)}" if live is not None else ""
            res.figures.append(f"{name}: {len(mod.PARAMS)} parameters, {counts['refused']} "
                               f"refused (read-only), {counts['accepted']} accepted{listed}")
        # use_sim_time on a running controller must not switch the watchdog off
        if ctl.poll() is None:
            ros = self.ros[0]
            got: list[float] = []
            sub = ros.node.create_subscription(
                Float64MultiArray, "flipper_position_controller/commands",
                lambda m: got.append(time.monotonic()), reliable(100))
            res.tried += 1
            answer = self._set(ros, "flipper_controller", "use_sim_time", True)
            time.sleep(0.5)
            t0 = time.monotonic()
            time.sleep(2.0)
            n_cmds = sum(1 for t in got if t >= t0)
            res.figures.append(f"flipper_controller use_sim_time:=true -> "
                               f"{'accepted' if answer and answer[0] else 'refused'}, "
                               f"{n_cmds} commands in the next 2 s without IMU")
            if n_cmds == 0:
                res.fail("use_sim_time:=true stopped the controller's watchdog")
            ros.node.destroy_subscription(sub)

    # ------------------------------------------------------------------ 4. kills

    def kills(self) -> None:
        from creps_ros_interfaces.srv import Update

        from creps_ros.learning.store import StateError

        res = self.result("4 kills")
        state_dir = self.s.root / "kill_learner_state"
        rng = np.random.default_rng([self.s.seed, 4])

        def load() -> Any:
            return load_learner_state(state_dir)

        expected: set[int] = set()
        ros = self.ros_on(4, "faults_kills")
        spec = learner_spec(state_dir=str(state_dir))
        modes: Counter = Counter()
        answered = 0
        for i in range(self.s.kills):
            try:
                lrn = load()
            except StateError as exc:
                res.fail(f"kill {i}: the state does not load: {exc}")
                return
            if not self._check_state(res, f"after kill {i}", lrn, expected):
                return
            if len(lrn.pending_real_episodes()) < 2:
                for _ in range(int(rng.integers(2, 5))):
                    drawn = lrn.propose()   # one episode per candidate, as live
                    cid, omega = drawn.id, drawn.omega
                    rec = lrn.record_episode(
                        cid, omega, float(rng.random()),
                        [float(v) for v in rng.uniform(
                            0.5, 1.0, len(lrn.settings.min_expected))])
                    expected.add(rec.episode_id)
            del lrn
            g, proc = self.nodes.start(spec, self.domain(4))
            mode = "startup" if rng.random() < 0.3 else "update"
            modes[mode] += 1
            res.tried += 1
            if mode == "startup":
                time.sleep(float(rng.uniform(0.0, 4.0)))
            else:
                client = ros.node.create_client(Update, "learner/update")
                if not ros.wait(lambda c=client, p=proc: c.service_is_ready()
                                or p.poll() is not None, 60) or proc.poll() is not None:
                    res.fail(f"kill {i}: the restarted learner did not come up "
                             f"(exit {proc.poll()}):\n{Nodes.log(g, 'learner')}")
                    return
                time.sleep(0.3)   # the service's response path matched too
                future = client.call_async(Update.Request())
                time.sleep(float(rng.uniform(0.0, 0.5)))
                answered += future.done()
            if proc.poll() is not None:
                res.fail(f"kill {i}: the learner exited by itself (status {proc.returncode})"
                         f":\n{Nodes.log(g, 'learner')}")
                return
            proc.send_signal(signal.SIGKILL)
            proc.wait()
        try:
            lrn = load()
        except StateError as exc:
            res.fail(f"after the last kill: the state does not load: {exc}")
            return
        if not self._check_state(res, f"after kill {self.s.kills}", lrn, expected):
            return
        n_updates = lrn.n_updates
        del lrn
        # the node itself restarts on it and answers
        g, proc = self.nodes.start(spec, self.domain(4))
        resp = None
        for _ in range(3):  # a request right after discovery is sometimes not served
            resp = ros.call(Update, "learner/update", Update.Request(), 20)
            if resp is not None:
                break
            res.figures.append("update after the last kill: a call went unanswered, retried")
        if resp is None:
            res.fail(f"the learner did not answer update after the last kill:\n"
                     f"{Nodes.log(g, 'learner')}")
        g.stop()
        lrn = load()
        self._check_state(res, f"after kill {self.s.kills + 1}", lrn, expected)
        res.figures.append(
            f"{self.s.kills} SIGKILLs ({modes['startup']} during start-up, {modes['update']} "
            f"0-500 ms after calling update, {answered} of those after it had answered); "
            f"{len(expected)} episodes, {n_updates} updates committed")

    @staticmethod
    def _check_state(res: ClassResult, when: str, lrn: Any, expected: set[int]) -> bool:
        """Every episode of ``expected`` in ``lrn`` once, in at most one update, and none
        both updated and pending; each problem a failure ``when``."""
        ids = [e.episode_id for e in lrn.episodes]
        counted = Counter(i2 for u in lrn.store.read_updates() if u.get("kind") == "real"
                          for i2 in u["episode_ids"])
        pending = {e.episode_id for e in lrn.pending_real_episodes()}
        problems = []
        if dup := [k for k, c in Counter(ids).items() if c > 1]:
            problems.append(f"episodes recorded twice: {dup}")
        if lost := sorted(expected - set(ids)):
            problems.append(f"episodes lost: {lost}")
        if extra := sorted(set(ids) - expected):
            problems.append(f"episodes nobody recorded: {extra}")
        if twice := [k for k, c in counted.items() if c > 1]:
            problems.append(f"episodes in two updates: {twice}")
        if both := sorted(pending & set(counted)):
            problems.append(f"episodes updated and pending again: {both}")
        if unaccounted := sorted(expected - pending - set(counted)):
            problems.append(f"episodes neither updated nor pending: {unaccounted}")
        if len(lrn.store.read_updates()) != lrn.n_updates:
            problems.append(f"{len(lrn.store.read_updates())} update lines, n_updates "
                            f"{lrn.n_updates}")
        for p in problems:
            res.fail(f"{when}: {p}")
        return not problems

    # ------------------------------------------------------------------ 8. disk

    #: the tmpfs of :meth:`disk` (the learner's state takes some 20 KB of it)
    DISK_SIZE = "1m"

    def disk(self) -> None:
        """The learner's ``state_dir`` on a small tmpfs that the bench fills: request_policy
        and update must be refused naming the full disk while the node stays up and
        answers; once the space is back, request_policy must get past its state write
        (the bench then acts as gate and controller and the request succeeds); a restart
        on the same directory must find every episode, the iteration and the update it
        had. Skipped where a tmpfs cannot be mounted (root and mount(8))."""
        from creps_ros.learning.store import StateError

        res = self.result("8 disk")
        disk = self.s.root / "tiny_disk"
        why = mount_tmpfs(disk, self.DISK_SIZE)
        if why is not None:
            res.figures.append(f"skipped: needs root and mount ({why})")
            return
        g = None
        try:
            state_dir = disk / "learner_state"
            lrn = load_learner_state(state_dir)
            n_cons = len(lrn.settings.min_expected)
            expected = set()
            for k in range(4):           # 2 episodes, an update, 2 more since it
                drawn = lrn.propose()
                expected.add(lrn.record_episode(drawn.id, drawn.omega, 0.5 + 0.1 * k,
                                                [0.9] * n_cons).episode_id)
                if k == 1:
                    lrn.update(2)
            had = (lrn.iteration, lrn.n_updates, len(lrn.pending_real_episodes()))
            del lrn
            spec = learner_spec(state_dir=str(state_dir), verdict_timeout=20.0)
            g, proc = self.nodes.start(spec, self.domain(8))
            alive = alive_check(proc, "learner")
            ros = self.ros_on(8, "faults_disk")
            peer = self._gate_peer(ros)
            if not answers(ros, "learner", 60):
                res.fail(f"the learner on the tmpfs did not come up:\n{Nodes.log(g, 'learner')}")
                return
            filler = disk / "filler"
            filled = fill_disk(filler)
            for service in ("request_policy", "update"):
                res.tried += 1
                seen = len(peer.candidates)
                call = self._learner_call(ros, service, alive)
                ros.wait(call.done, 60, alive)
                if not call.done():
                    res.fail(f"{service} on a full disk: no answer in 60 s")
                    continue
                answer = call.result()
                res.figures.append(f"{service} on the full disk ({filled // 1024} KiB "
                                   f"filled): {'succeeded' if answer.success else 'refused'}"
                                   f" ({answer.message[:140]})")
                if answer.success or "No space left on device" not in answer.message:
                    res.fail(f"{service} on a full disk: not refused with the reason: "
                             f"{answer.message}")
                if len(peer.candidates) > seen:
                    res.fail(f"{service} on a full disk sent a candidate it could not "
                             f"record")
            res.tried += 1
            alive()
            if not answers(ros, "learner"):
                res.fail("the learner no longer answers list_parameters on a full disk")
            filler.unlink()
            res.tried += 1
            why = self._request_bound(ros, peer, alive)
            res.figures.append("request_policy with the space back: "
                               + ("succeeded (candidate written, certified, bound)"
                                  if why is None else why))
            if why is not None:
                res.fail(f"request_policy with the space back: {why}:\n"
                         f"{Nodes.log(g, 'learner')}")
            res.tried += 1
            g.stop()
            g, proc = self.nodes.start(spec, self.domain(8))
            up = f"iteration {had[0]}, {len(expected)} episodes, {had[2]} since the last " \
                 f"update"
            if not ros.wait(lambda: "learner up" in full_log(g), 60,
                            alive_check(proc, "learner")):
                res.fail(f"the learner did not restart on the state:\n{Nodes.log(g, 'learner')}")
                return
            g.stop()
            line = next(ln for ln in full_log(g).splitlines() if "learner up" in ln)
            if up not in line:
                res.fail(f"after the restart: {line.split(': ', 1)[-1]}; expected {up}")
            try:
                lrn = load_learner_state(state_dir)
            except StateError as exc:
                res.fail(f"after the restart: the state does not load: {exc}")
                return
            kept = self._check_state(res, "after the restart", lrn, expected)
            now = (lrn.iteration, lrn.n_updates, len(lrn.pending_real_episodes()))
            if now != had:
                res.fail(f"after the restart: (iteration, updates, pending) {now}, had {had}")
            elif kept and up in line:
                res.figures.append(f"restarted on the same state_dir: {up}, {had[1]} "
                                   f"update, as before the disk filled")
        except NodeDied as exc:
            if g is not None:
                self._died(res, "learner", g, exc)
        finally:
            if g is not None:
                g.stop()
            unmount(disk)

    # ------------------------------------------------------------------ 5. burst

    def burst(self, g: NodeProc, proc: subprocess.Popen, max_queue: int) -> None:
        """BURST goals to the gate's evaluate action as fast as the bench sends them,
        mixed: signed, unsigned, signed with another key, a MAC of 64 random hex digits.
        Every signed one accepted and answered with one verdict (safe, unsafe, or
        rejected "queue full"), every other one refused when it arrives (and in no verdict
        on the gate's log). A goal whose response did not come is sent again, as the
        learner's GateClient does."""
        from creps_ros_interfaces.msg import GateVerdict as GateVerdictMsg
        from diagnostic_msgs.msg import DiagnosticArray

        from creps_ros.nodes.safety_messages import candidate_to_msg
        from creps_ros.safety.signing import SignedCandidate, sign_candidate

        res = self.result("5 burst")
        if proc.poll() is not None:
            res.fail(f"safety_gate is not running (exited {proc.returncode}): not tested")
            return
        ros = self.ros_on(1, "faults_burst")
        made: Counter = Counter()        # the gate's log: the verdicts it made, per id
        ros.node.create_subscription(GateVerdictMsg, "safety_gate/verdicts",
                                     lambda m: made.update([m.candidate_id]),
                                     reliable(BURST + 100))
        gate_counts: dict[str, str] = {}

        def on_diagnostics(m: Any) -> None:
            for st in m.status:
                if st.name == "safety_gate" and st.hardware_id == "cautious_simulator":
                    gate_counts.update({kv.key: kv.value for kv in st.values})

        ros.node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
        client = evaluate_client(ros.node)
        alive = alive_check(proc, "safety_gate")
        rng = np.random.default_rng([self.s.seed, 5])
        key, other = self.s.key, secrets.token_bytes(32)
        try:
            ros.wait(lambda: client.server_is_ready()
                     and ros.node.count_publishers("safety_gate/verdicts") > 0, 30, alive)
            # the gate busy with nothing: earlier evaluations (the fuzz's) done
            time.sleep(2.0)
            rss0 = rss_kib(proc.pid)
            order: list[TrackedGoal] = []
            kinds: dict[str, list[TrackedGoal]] = {
                "signed": [], "unsigned": [], "another key": [], "random MAC": []}
            for i in range(BURST):
                cid = f"burst-{i}-{secrets.token_hex(4)}"
                omega = [float(v) for v in rng.normal(size=6)]
                kind = rng.random()
                if kind < 0.1:
                    name, cand = "signed", sign_candidate(key, cid, omega)
                elif kind < 0.4:
                    name, cand = "unsigned", SignedCandidate(cid, omega, "")
                elif kind < 0.7:
                    name, cand = "another key", sign_candidate(other, cid, omega)
                else:
                    name, cand = "random MAC", SignedCandidate(cid, omega,
                                                               secrets.token_hex(32))
                order.append(TrackedGoal(client, candidate_to_msg(cand), key))
                kinds[name].append(order[-1])
            t0 = time.monotonic()
            for goal in order:
                goal.send()
            t_send = time.monotonic() - t0
            res.tried += BURST
            settled = settle_goals(order, alive, 180.0)
            t_all = time.monotonic() - t0
            time.sleep(1.5)
            rss1 = rss_kib(proc.pid)
            signed = kinds["signed"]
            forged = [g2 for name, gs in kinds.items() if name != "signed" for g2 in gs]
            statuses = Counter(s for g2 in signed for _, s, _, _ in g2.results)
            answered_by_gate = sum(int(gate_counts.get(k, 0)) for k in
                                   ("safe", "unsafe", "rejected"))
            res.figures.append(
                f"{BURST} goals sent in {t_send:.2f} s ("
                + ", ".join(f"{len(gs)} {name}" for name, gs in kinds.items())
                + f"), all answered in {t_all:.1f} s; signed: "
                f"{sum(bool(g2.results) for g2 in signed)} with a verdict "
                f"({dict(statuses)}; max_queue {max_queue}), worst time to verdict "
                f"{max((g2.to_verdict for g2 in signed), default=math.nan):.1f} s, "
                f"{sum(g2.sends > 1 for g2 in signed)} sent again; unsigned and forged: "
                f"{sum(bool(g2.refused) for g2 in forged)} refused at goal time, "
                f"{sum(g2.sends > 1 for g2 in forged)} sent again (no goal response in "
                f"5 s); the gate's /diagnostics count {answered_by_gate} verdicts and "
                f"{gate_counts.get('refused goals', '?')} refused goals in all, the fuzz's "
                f"included; gate RSS incl. workers {rss0 / 1024:.0f} -> {rss1 / 1024:.0f} MiB")
            if not settled:
                res.fail("burst: goals still without an answer after 180 s of silence")
            self._goal_failures(res, "burst, signed", signed, signed=True)
            self._goal_failures(res, "burst, unsigned and forged", forged, signed=False)
            if missing := [g2 for g2 in signed if not g2.results]:
                res.fail(f"burst: {len(missing)} signed candidates without a verdict, e.g. "
                         f"{missing[0].candidate_id}")
            if odd := [(s, r) for g2 in signed for _, s, r, _ in g2.results
                       if s not in ("safe", "unsafe") and not r.startswith("queue full")]:
                res.fail(f"burst: {len(odd)} signed candidates neither judged nor refused "
                         f"for a full queue, e.g. {odd[0]}")
            if logged := [g2 for g2 in forged if made[g2.candidate_id]]:
                res.fail(f"burst: {len(logged)} unsigned or forged candidates in the gate's "
                         f"verdicts, e.g. {logged[0].candidate_id}")
        except NodeDied as exc:
            self._died(res, "safety_gate", g, exc)

    #: hostile_memory: what the gate may grow by during and after the flood of 1 MB goals
    #: [MiB] (generous: the cost of a few DDS histories of such messages; a leak of them
    #: is 1 MB a goal)
    MEMORY_LIMIT_MIB = 300
    #: hostile_memory: goals sent per second at most (the bench sends as fast as it can up
    #: to this), and the flood's and the wait's length [s]: (full run, --short)
    MEMORY_RATE = 100.0
    MEMORY_FLOOD, MEMORY_AFTER = (20.0, 8.0), (60.0, 10.0)

    def hostile_memory(self, g: NodeProc, proc: subprocess.Popen) -> None:
        """Issue 30 item 9, bounded memory for hostile goals: goals with a 1 MB
        candidate_id, a 1 MB mac or both, at up to MEMORY_RATE a second for MEMORY_FLOOD
        seconds, to the gate: its RSS (with its evaluation workers) before, during, at
        the end and MEMORY_AFTER seconds after; then a signed goal: the time to its
        verdict. A failure: a hostile goal accepted, the RSS above the start by more than
        MEMORY_LIMIT_MIB at any point, or no verdict for the signed goal."""
        from creps_ros_interfaces.action import EvaluateCandidate
        from creps_ros_interfaces.msg import PolicyCandidate

        from creps_ros.nodes.safety_messages import candidate_to_msg
        from creps_ros.safety.signing import sign_candidate

        res = self.result("5 burst")
        if proc.poll() is not None:
            res.fail(f"safety_gate is not running (exited {proc.returncode}): not tested")
            return
        ros = self.ros_on(1, "faults_memory")
        client = evaluate_client(ros.node)
        alive = alive_check(proc, "safety_gate")
        key = self.s.key
        flood_s, after_s = (x[self.s.short] for x in (self.MEMORY_FLOOD, self.MEMORY_AFTER))
        big_id, big_mac = "9" * 1_000_000, "a" * 1_000_000
        mac = sign_candidate(key, "memory", OMEGA).mac
        goals = [EvaluateCandidate.Goal(candidate=PolicyCandidate(
            candidate_id=cid, omega=OMEGA, mac=m)) for cid, m in
            ((big_id, mac), ("memory", big_mac), (big_id, big_mac))]
        answered: Counter = Counter()

        def on_response(future: Any) -> None:
            answered["accepted" if future.result().accepted else "refused"] += 1

        limit = self.MEMORY_LIMIT_MIB * 1024
        def genuine(name: str) -> TrackedGoal:
            """A signed goal of a new candidate, answered (or given up on)."""
            goal = TrackedGoal(client, candidate_to_msg(sign_candidate(
                key, f"memory-{name}-{secrets.token_hex(4)}",
                [0.0, 2.0, 0.3, 0.0, 0.0, 0.0])), key)
            goal.send()
            settle_goals([goal], alive, 300.0)
            return goal

        def rss() -> tuple[int, int]:
            return rss_kib(proc.pid), rss_kib(proc.pid, children=False)

        try:
            if not ros.wait(client.server_is_ready, 30, alive):
                raise NodeDied("safety_gate serves no evaluate action")
            before = genuine("before")   # the evaluation workers up, as after the flood
            time.sleep(1.0)
            rss0 = peak = rss()
            t0 = next_rss = time.monotonic()
            sent = 0
            while (now := time.monotonic()) - t0 < flood_s:
                client.send_goal_async(goals[sent % len(goals)]).add_done_callback(
                    on_response)
                sent += 1
                if now >= next_rss:
                    alive()
                    peak, next_rss = max(peak, rss()), now + 0.25
                time.sleep(max(0.0, t0 + sent / self.MEMORY_RATE - time.monotonic()))
            t_flood = time.monotonic() - t0
            rss_end = rss()
            peak = max(peak, rss_end)
            res.tried += sent + 1
            after = genuine("after")
            t_end = t0 + t_flood
            while time.monotonic() - t_end < after_s:
                alive()
                time.sleep(0.25)
            rss_after = rss()
            mb = sum(len(goals[k % len(goals)].candidate.candidate_id)
                     + len(goals[k % len(goals)].candidate.mac) for k in range(sent)) / 1e6
            statuses = [s for _, s, _, _ in after.results]

            def mib(kib: tuple[int, int]) -> str:
                return f"{kib[0] / 1024:.0f} ({kib[1] / 1024:.0f})"

            def latency(goal: TrackedGoal) -> str:
                return (f"{[s for _, s, _, _ in goal.results] or 'no'} verdict "
                        f"{goal.to_verdict:.1f} s after its first goal ({goal.sends} sent; "
                        f"its evaluation {goal.evaluation_s:.1f} s)")

            res.figures.append(
                f"hostile goal memory: {sent} goals with a 1 MB candidate_id, a 1 MB mac or "
                f"both ({mb:.0f} MB) in {t_flood:.1f} s ({sent / t_flood:.0f}/s, at most "
                f"{self.MEMORY_RATE:g}/s): {answered['refused']} refused at goal time, "
                f"{answered['accepted']} accepted, {sent - sum(answered.values())} without a "
                f"goal response; gate RSS incl. workers (the gate process alone) "
                f"{mib(rss0)} MiB before, peak {mib(peak)} MiB during, {mib(rss_end)} MiB at "
                f"the end, {mib(rss_after)} MiB {after_s:g} s after (limit: the start + "
                f"{self.MEMORY_LIMIT_MIB} MiB incl. workers); a signed goal before: "
                f"{latency(before)}; the next one after: {latency(after)}")
            if answered["accepted"]:
                res.fail(f"hostile goal memory: {answered['accepted']} goals with a 1 MB "
                         f"field accepted")
            for when, kib in (("during the flood (peak)", peak), ("at its end", rss_end),
                              (f"{after_s:g} s after it", rss_after)):
                if kib[0] - rss0[0] > limit:
                    res.fail(f"hostile goal memory: gate RSS incl. workers {when} "
                             f"{kib[0] / 1024:.0f} MiB, more than {self.MEMORY_LIMIT_MIB} MiB "
                             f"over the {rss0[0] / 1024:.0f} MiB before")
            self._goal_failures(res, "hostile goal memory: the signed goals",
                                [before, after], signed=True)
            if not set(statuses) & {"safe", "unsafe"}:
                res.fail(f"hostile goal memory: the signed goal after the flood was not "
                         f"judged: {statuses}")
        except NodeDied as exc:
            self._died(res, "safety_gate", g, exc)

    #: goal_flood: (signed goals, unsigned goals sent per signed one): (full run, --short)
    FLOOD = ((10, 5000), (4, 500))

    def goal_flood(self, g: NodeProc, proc: subprocess.Popen) -> None:
        """Issue 30 item 10, an answer for every authenticated goal: a flood of unsigned
        goals to the gate, as fast as the bench sends them, with a signed goal amid each
        FLOOD[1] of them. Every signed goal must end with a verdict the gate signed (a goal
        whose response does not come is sent again, as the learner's GateClient does:
        the gate answers the same candidate with the same verdict); no unsigned one may be
        accepted. Figures: how many signed goals needed a resend and the worst time from
        a signed candidate's first goal to its verdict."""
        from creps_ros_interfaces.action import EvaluateCandidate

        from creps_ros.nodes.safety_messages import candidate_to_msg
        from creps_ros.safety.signing import SignedCandidate, sign_candidate

        res = self.result("5 burst")
        if proc.poll() is not None:
            res.fail(f"safety_gate is not running (exited {proc.returncode}): not tested")
            return
        ros = self.ros_on(1, "faults_flood")
        client = evaluate_client(ros.node)
        alive = alive_check(proc, "safety_gate")
        key = self.s.key
        rng = np.random.default_rng([self.s.seed, 30])
        n_signed, per = self.FLOOD[self.s.short]
        safe_ish = np.array([0.0, 2.0, 0.3, 0.0, 0.0, 0.0])
        signed = [TrackedGoal(client, candidate_to_msg(sign_candidate(
            key, f"flood-{k}-{secrets.token_hex(4)}",
            [float(v) for v in safe_ish + 0.1 * rng.normal(size=6)])), key)
            for k in range(n_signed)]
        unsigned = EvaluateCandidate.Goal(candidate=candidate_to_msg(
            SignedCandidate("flood-unsigned", OMEGA, "")))
        answered: Counter = Counter()

        def on_response(future: Any) -> None:
            answered["accepted" if future.result().accepted else "refused"] += 1

        try:
            if not ros.wait(client.server_is_ready, 30, alive):
                raise NodeDied("safety_gate serves no evaluate action")
            time.sleep(1.0)
            t0 = time.monotonic()
            sent = 0
            for goal in signed:
                for j in range(per):
                    if j == per // 2:
                        goal.send()
                    client.send_goal_async(unsigned).add_done_callback(on_response)
                    sent += 1
                    if sent % 200 == 0:
                        alive()
                        now = time.monotonic()
                        for other in signed:
                            if other.sends:
                                other.step(now)
            t_flood = time.monotonic() - t0
            res.tried += sent + n_signed
            settled = settle_goals(signed, alive, 300.0)
            time.sleep(2.0)          # late answers to the unsigned ones
            statuses = Counter(s for g2 in signed for _, s, _, _ in g2.results)
            times = [g2.to_verdict for g2 in signed if g2.results]
            res.figures.append(
                f"goal flood: {sent} unsigned goals in {t_flood:.1f} s ({sent / t_flood:.0f}/s)"
                f" with {n_signed} signed ones among them (1 per {per}): unsigned "
                f"{answered['refused']} refused at goal time, {answered['accepted']} "
                f"accepted, {sent - sum(answered.values())} without a goal response (not "
                f"sent again); signed: {len(times)} with a verdict ({dict(statuses)}), "
                f"{sum(g2.sends > 1 for g2 in signed)} needed a resend "
                f"({sum(g2.sends for g2 in signed) - n_signed} resends), time from the first "
                f"goal to the verdict median {np.median(times) if times else math.nan:.1f} s "
                f"/ worst {max(times, default=math.nan):.1f} s")
            if not settled:
                res.fail("goal flood: signed goals still without an answer after 300 s of "
                         "silence")
            if answered["accepted"]:
                res.fail(f"goal flood: {answered['accepted']} unsigned goals accepted")
            self._goal_failures(res, "goal flood, signed", signed, signed=True)
            if missing := [g2 for g2 in signed if not g2.results]:
                res.fail(f"goal flood: {len(missing)} signed goals without a verdict, e.g. "
                         f"{missing[0].candidate_id} ({missing[0].sends} sent)")
        except NodeDied as exc:
            self._died(res, "safety_gate", g, exc)

    # ------------------------------------------------------------------ 6. soak

    def soak(self, proc: subprocess.Popen) -> None:
        from creps_ros_interfaces.msg import Certificate as CertificateMsg
        from creps_ros_interfaces.msg import ControllerState
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import Imu, PointCloud2
        from std_msgs.msg import Float64MultiArray

        from creps_ros.nodes.safety_messages import certificate_to_msg
        from creps_ros.safety.certificate import issue_certificate

        res = self.result("6 soak")
        ros = self.cert_ros   # on the controller's domain
        sent: dict[int, float] = {}
        lat: list[tuple[float, float]] = []   # (send time, latency)
        commands: list[list[float]] = []
        arrivals: list[float] = []                  # of each command [steady s]
        states: list[tuple[float, int]] = []        # (arrival, mode)
        modes = Counter()

        def on_command(m: Any) -> None:
            arrivals.append(time.monotonic())
            commands.append(list(m.data))

        def on_state(m: Any) -> None:
            t = time.monotonic()
            states.append((t, int(m.mode)))
            if not math.isfinite(m.pitch):
                return
            modes[float(m.mode)] += 1
            k = round((m.pitch + 0.1) * 1e6)
            t_sent = sent.pop(k, None)
            if t_sent is not None:
                lat.append((t_sent, t - t_sent))

        n = ros.node
        n.create_subscription(ControllerState, "flipper_controller/state", on_state,
                              reliable(1000))
        n.create_subscription(Float64MultiArray, "flipper_position_controller/commands",
                              on_command, reliable(1000))
        imu_pub = n.create_publisher(Imu, "imu", sensor_qos())
        odom_pub = n.create_publisher(Odometry, "odom", sensor_qos())
        cloud_pub = n.create_publisher(PointCloud2, "points", sensor_qos())
        cert_pub = n.create_publisher(CertificateMsg, "certified_policy", reliable(10))
        alive = alive_check(proc, "flipper_controller")
        cloud = good_cloud(flat_ground(200, 50))   # 10k points
        seconds = self.s.soak
        window = max(5.0, 0.1 * seconds)
        try:
            ros.wait(lambda: imu_pub.get_subscription_count() > 0, 30, alive)
            cert_pub.publish(certificate_to_msg(issue_certificate(
                self.s.key, OMEGA, candidate_id="soak", now=ros.now(), validity_s=3000.0,
                model_id="bench")))
            t0 = time.monotonic()
            rss_start = rss_end = 0
            i = 0
            next_t = t0
            while True:
                now = time.monotonic()
                if now - t0 >= seconds:
                    break
                if not rss_start and now - t0 >= 2.0:
                    rss_start = rss_kib(proc.pid)
                k = i % 100_000
                sent[k] = time.monotonic()
                imu_pub.publish(good_imu(-0.1 + k * 1e-6))
                if i % 4 == 0:
                    odom_pub.publish(good_odom())
                if i % 20 == 0:
                    cloud_pub.publish(cloud)
                if i % 400 == 0:
                    alive()
                    for stale in [s for s, ts in list(sent.items()) if now - ts > 5.0]:
                        sent.pop(stale, None)
                i += 1
                next_t += 0.005
                time.sleep(max(0.0, next_t - time.monotonic()))
            time.sleep(0.5)
            rss_end = rss_kib(proc.pid)
            alive()
            res.tried += i
            start = np.array([d for ts, d in lat if 2.0 <= ts - t0 < 2.0 + window]) * 1e3
            end = np.array([d for ts, d in lat if ts - t0 >= seconds - window]) * 1e3

            def fig(a: np.ndarray) -> str:
                if not a.size:
                    return "no samples"
                return (f"median {np.median(a):.2f} ms / p99 {np.percentile(a, 99):.2f} ms "
                        f"({a.size})")

            res.figures.append(f"{seconds:g} s, {i} IMU messages, {i // 20} 10k-point clouds; "
                               f"policy mode in {modes[1.0]} of {sum(modes.values())} states")
            res.figures.append(f"controller RSS incl. map process {rss_start / 1024:.0f} -> "
                               f"{rss_end / 1024:.0f} MiB")
            res.figures.append(f"IMU -> state latency, first {window:g} s: {fig(start)}; "
                               f"last {window:g} s: {fig(end)}")
            self._gaps(res, ros, (imu_pub, odom_pub, cloud_pub), states, arrivals,
                       (t0 + 2.0, t0 + seconds), alive)
            bad = [c for c in commands if command_problem(c) is not None]
            if bad:
                res.fail(f"soak: {len(bad)} commands out of limits, e.g. {bad[0]}")
            if not lat:
                res.fail("soak: no controller state answered an IMU message")
        except NodeDied as exc:
            res.fail(f"flipper_controller: {exc}")

    #: the loads of the gap measurement after the soak's own: (what, length of the IMU's
    #: frame_id, IMU rate [Hz], cloud grid (flat_ground), cloud rate [Hz]); odometry at
    #: 50 Hz throughout
    GAP_LOADS = (("1 MB IMU frame_ids at 40 Hz (10k-point clouds 10 Hz)", 1_000_000, 40.0,
                  (200, 50), 10.0),
                 ("48k-point clouds at 30 Hz (IMU 200 Hz)", 0, 200.0, (400, 120), 30.0))

    def _gaps(self, res: ClassResult, ros: Ros, pubs: tuple[Any, Any, Any],
              states: list[tuple[float, int]], arrivals: list[float],
              window: tuple[float, float], alive: Callable[[], None]) -> None:
        """The controller's command gaps (between consecutive commands as they arrive at
        the bench, on its steady clock) and the share of its states in policy mode under
        the soak's load (its ``window``), then under each of GAP_LOADS for max(6 s, a fifth
        of the soak), measured from 1 s into it. Figures only (timing on a loaded machine
        decides nothing); a failure is no command for longer than the watchdog's period
        plus 5 s."""
        from creps_ros_interfaces.msg import ControllerState

        imu_pub, odom_pub, cloud_pub = pubs
        rate = self._get(ros, "flipper_controller", "rate_hz") or 50.0
        period = 1.0 / float(rate)
        policy = ControllerState.MODE_POLICY
        res.figures.append("command gaps under the soak's load: " + gap_figures(
            np.array(arrivals), states, *window, period, policy))
        seconds = max(6.0, 0.2 * self.s.soak)
        odom = good_odom()
        t_first = window[0]
        for what, frame_id, imu_hz, grid, cloud_hz in self.GAP_LOADS:
            imu = good_imu(-0.1)
            imu.header.frame_id = "f" * frame_id
            big = good_cloud(flat_ground(*grid))
            log0 = skipped_scans(full_log(self._cert_g)) if self._cert_g else 0
            t0 = time.monotonic()
            sent = publish_streams([(1.0 / imu_hz, lambda m=imu: imu_pub.publish(m)),
                                    (0.02, lambda: odom_pub.publish(odom)),
                                    (1.0 / cloud_hz, lambda m=big: cloud_pub.publish(m))],
                                   seconds, alive)
            t1 = time.monotonic()
            res.tried += sent
            text = gap_figures(np.array(arrivals), states, t0 + 1.0, t1, period, policy)
            skipped = ""
            if self._cert_g is not None:
                skipped = (f"; the map process skipped at least "
                           f"{skipped_scans(full_log(self._cert_g)) - log0} scans (its "
                           f"warnings)")
            res.figures.append(f"command gaps with {what}, odometry 50 Hz, {seconds:g} s: "
                               f"{text}{skipped}")
        alive()
        every = np.array(arrivals)
        every = every[every >= t_first]
        worst = float(np.diff(every).max()) if every.size > 1 else math.inf
        if worst > period + 5.0:
            res.fail(f"soak: no command for {worst:.1f} s (the watchdog's period is "
                     f"{period * 1e3:.0f} ms)")


def new_value(spec: Any, current: Any) -> Any:
    """A valid value of ``spec`` that differs from ``current``."""
    d = spec.default
    cur = d if current is None else current
    if isinstance(d, bool):
        return not bool(cur)
    if isinstance(d, int):
        hi = spec.max if spec.max is not None else cur + 2
        return int(cur + 1) if cur + 1 <= hi else int(cur - 1)
    if isinstance(d, float):
        lo = spec.min if spec.min is not None else -1e9
        hi = spec.max if spec.max is not None else 1e9
        v = float(cur) * 1.5 if cur else 0.5
        if not lo <= v <= hi or v == cur:
            v = (lo + float(cur)) / 2
        return float(v)
    if isinstance(d, str):
        choices = {"policy_kind": ("gaussian", "importance_sampling"),
                   "executor": ("serial", "process"),
                   "obstacle": ("pallet", "double_pallet"),
                   "sim_obstacle": ("pallet", "double_pallet")}.get(spec.name)
        if choices:
            return choices[1] if cur == choices[0] else choices[0]
        return f"{cur}_changed" if cur else "/tmp/faults_changed"
    if isinstance(d, list | tuple):
        vals = list(cur)
        if vals and all(isinstance(v, str) for v in vals):
            return list(reversed(vals))
        return [float(v) + 0.01 for v in vals]
    raise TypeError(f"no new value for {spec.name}")


# ---------------------------------------------------------------------------- output


def table(results: list[ClassResult]) -> str:
    lines = ["| class | cases tried | failures |", "|---|---:|---:|"]
    for r in results:
        lines.append(f"| {r.name} | {r.tried} | {len(r.failures)} |")
    out = ["\n".join(lines), ""]
    for r in results:
        out.append(f"**{r.name}**")
        out += [f"- {f}" for f in r.figures]
        out += [f"- FAILURE: {f.splitlines()[0]}" for f in r.failures]
        out.append("")
    return "\n".join(out)


def write_doc(path: Path, body: str, command: str, seconds: float,
              load: tuple[float, float, float]) -> None:
    text = path.read_text()
    section = (f"{MEASURED}\n\nThe fault campaign, run {time.strftime('%Y-%m-%d')} on "
               f"{machine()} in {seconds / 60:.1f} min (load average at the start "
               f"{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}: 1 / 5 / 15 min):\n\n"
               f"```bash\n{command}\n```\n\n{body.rstrip()}\n")
    start = text.find(MEASURED + "\n")
    if start < 0:
        text = text.rstrip() + "\n\n" + section
    else:
        nxt = text.find("\n## ", start + len(MEASURED))
        text = text[:start] + section + (text[nxt:] if nxt >= 0 else "")
    path.write_text(text)


def _terminate(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m creps_ros.bench.faults",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--short", action="store_true", help="the CI-sized run "
                    f"({SHORT['messages']} messages, {SHORT['kills']} kills, "
                    f"{SHORT['soak']:g} s soak)")
    ap.add_argument("--seed", type=int, default=17)
    ap.add_argument("--messages", type=int, help=f"per subscriber (full {FULL['messages']})")
    ap.add_argument("--kills", type=int, help=f"SIGKILLs of the learner (full {FULL['kills']})")
    ap.add_argument("--soak-seconds", type=float, help=f"(full {FULL['soak']:g})")
    ap.add_argument("--out", type=Path, help="write the markdown table here")
    ap.add_argument("--doc", type=Path, default=None, help="rewrite this document's "
                    "'Measured' section with the table (a run without --short; e.g. "
                    "docs/reliability.md in a clone of the repository)")
    ap.add_argument("--keep", type=Path, help="keep logs and state here (default: removed)")
    ap.add_argument("--domain", type=int, default=DOMAIN,
                    help=f"ROS domain (default {DOMAIN}; each class in its own namespace)")
    args = ap.parse_args(argv)
    if args.doc is not None and not args.doc.is_file():
        ap.error(f"--doc {args.doc}: no such file (its 'Measured' section is rewritten)")
    base = SHORT if args.short else FULL
    messages = args.messages if args.messages is not None else base["messages"]
    kills = args.kills if args.kills is not None else base["kills"]
    soak = args.soak_seconds if args.soak_seconds is not None else base["soak"]
    if messages < 1 or kills < 1 or not (math.isfinite(soak) and soak >= 10):
        ap.error("--messages >= 1, --kills >= 1, --soak-seconds >= 10")
    if not 0 <= args.domain <= DOMAIN:
        ap.error(f"--domain within 0..{DOMAIN} (Fast DDS)")

    from creps_ros.safety.certificate import generate_key_file, load_key

    signal.signal(signal.SIGTERM, _terminate)
    root = args.keep or Path(tempfile.mkdtemp(prefix="creps_faults_"))
    root.mkdir(parents=True, exist_ok=True)
    key_path = generate_key_file(root / "gate.key")
    setup = Setup(root, key_path, load_key(key_path), args.seed, args.domain, messages,
                  kills, soak, args.short)
    print(f"fault campaign: {messages} messages per subscriber, {kills} kills, {soak:g} s "
          f"soak, seed {args.seed}; {machine()}", flush=True)
    t0, load = time.monotonic(), os.getloadavg()
    campaign = Campaign(setup)
    try:
        try:
            results = campaign.run()
        except BenchError as exc:
            print(f"faults: the campaign could not run: {exc}", file=sys.stderr)
            return 2
        finally:
            campaign.close()
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)
    seconds = time.monotonic() - t0
    body = table(results)
    print(body)
    for r in results:
        for f in r.failures:
            print(f"[{r.name}] FAILURE: {f}", file=sys.stderr)
    print(f"total: {sum(r.tried for r in results)} cases, "
          f"{sum(len(r.failures) for r in results)} failures in {seconds:.0f} s")
    if args.out is not None:
        args.out.write_text(body)
    if args.doc is not None and not args.short:
        command = "python -m creps_ros.bench.faults " + " ".join(
            argv if argv is not None else sys.argv[1:])
        write_doc(args.doc, body, command.strip(), seconds, load)
        print(f"wrote the Measured section of {args.doc}")
    return 1 if any(r.failures for r in results) else 0


if __name__ == "__main__":
    raise SystemExit(main())
