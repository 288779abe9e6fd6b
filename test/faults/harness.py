"""The fault campaign's harness: node processes, the bench's ROS side, goals to the
safety gate and what the bench feeds the nodes (:mod:`test.faults`)."""

from __future__ import annotations

import dataclasses
import errno
import math
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from creps_ros.bench.replay import Children, ros_env
from creps_ros.bringup.graph import NodeSpec
from creps_ros.core.flipper_policy import DEFAULT_LIMITS

#: ROS domain of this benchmark (clear of the tests' 20..169 and the replay benchmark's
#: 170..231; Fast DDS refuses domains above 232: its port numbers would exceed 65535)
DOMAIN = 232
FULL = {"messages": 10000, "kills": 50, "soak": 300.0}
SHORT = {"messages": 300, "kills": 5, "soak": 20.0}
BURST = 600
#: saturating policy: the raw commands leave the flipper limits, the controller must clip
OMEGA = [5.0, 5.0, 2.0, -5.0, -5.0, -2.0]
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


class GoalResponses(Counter):
    """How the gate answered goals at goal time: ``accepted`` and ``refused``, counted
    by :meth:`count`, a send_goal future's done-callback."""

    def count(self, future: Any) -> None:
        self["accepted" if future.result().accepted else "refused"] += 1


def evaluate_client(node: Any) -> Any:
    """An action client of the gate's ``evaluate`` action for the bench: its goal
    requests and their responses with the gate's depth (``GOAL_REQUEST_DEPTH``: the
    bench, one Python thread taking the answers to thousands of goals, must not drop the
    gate's answers faster than it reads them; a far deeper history of requests kept for
    retransmission would hold a flood's goals back for minutes), the results and
    feedback with a history deep enough for the hundreds of goals the bench has out at
    once (a result lost is lost at the gate)."""
    from creps_ros_interfaces.action import EvaluateCandidate
    from rclpy.action import ActionClient

    from creps_ros.nodes.safety_gate import GOAL_REQUEST_DEPTH

    deep = reliable(10_000)
    return ActionClient(node, EvaluateCandidate, "safety_gate/evaluate",
                        goal_service_qos_profile=reliable(GOAL_REQUEST_DEPTH),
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
            f"{sum(g.sends > 1 for g in goals)} sent again (no goal response in time: "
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
        self._clients: dict[tuple[Any, str], Any] = {}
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

    def client(self, srv_type: Any, name: str) -> Any:
        """The bench's one client of the service ``name``, made on first use and kept.

        A client made just before its call can lose the answer: the service replies as
        soon as the request is in, and if its reply writer has not yet discovered the new
        client's reader (under load this takes longer than the server waits, 100 ms in
        rmw_fastrtps), the middleware drops the reply ("client will not receive
        response"). A kept client has been discovered by its second call."""
        key = (srv_type, name)
        if key not in self._clients:
            self._clients[key] = self.node.create_client(srv_type, name)
        return self._clients[key]

    def call(self, srv_type: Any, name: str, request: Any, timeout: float = 20.0) -> Any:
        """The response, or None if the service did not answer within ``timeout``."""
        client = self.client(srv_type, name)
        if not self.wait(client.service_is_ready, timeout):
            return None
        future = client.call_async(request)
        self.wait(future.done, timeout)
        return future.result() if future.done() else None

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
    #: the steps to run (their names as the campaign prints them); empty: all
    only: frozenset[str] = frozenset()


