"""The fault campaign's classes (:mod:`test.faults`) and its report."""

from __future__ import annotations

import dataclasses
import math
import os
import secrets
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from creps_ros.bench.replay import BenchError, Children, ros_env
from creps_ros.common.provenance import machine
from test.faults.harness import (
    BURST,
    MEASURED,
    OMEGA,
    BenchClock,
    BenchGate,
    BenchRobot,
    ClassResult,
    Feeder,
    GoalResponses,
    GoalResult,
    NodeDied,
    NodeProc,
    Nodes,
    Ros,
    Setup,
    TrackedGoal,
    alive_check,
    answers,
    command_problem,
    controller_spec,
    evaluate_client,
    fill_disk,
    flat_ground,
    full_log,
    fuzz_topic,
    gap_figures,
    gate_spec,
    goal_figures,
    good_cloud,
    good_imu,
    good_odom,
    learner_spec,
    load_learner_state,
    mount_tmpfs,
    publish_streams,
    reliable,
    rss_kib,
    sensor_qos,
    settle_goals,
    skipped_scans,
    tail,
    unmount,
)
from test.fuzz.seeded import (
    Fuzzer,
)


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
            ("recorder memory", self.recorder_memory),
            ("parameters", lambda: self.parameters(ctl, gate, lrn)),
            ("certificates", lambda: self.certificates(cert_g, cert_ctl, nonces)),
            ("clocks", lambda: self.imu_stamps(self._soak_proc)),
            ("clock episodes", self.episode_clocks),
            ("soak", lambda: self.soak(self._soak_proc)),
            ("kills", self.kills),
            ("disk", self.disk),
        ]
        if s.only:
            steps = [(name, step) for name, step in steps if name in s.only]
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

    def _gate_bench(self, proc: subprocess.Popen, name: str
                    ) -> tuple[ClassResult, Ros, Any, Callable[[], None]] | None:
        """For a class-5 case on the running gate ``proc``: its result, a bench node
        ``name`` on the gate's namespace, an evaluate client of it and a check that the
        gate is alive; None (the case failed as not tested) if the gate is not running."""
        res = self.result("5 burst")
        if proc.poll() is not None:
            res.fail(f"safety_gate is not running (exited {proc.returncode}): not tested")
            return None
        ros = self.ros_on(1, name)
        return res, ros, evaluate_client(ros.node), alive_check(proc, "safety_gate")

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
        client = ros.client(srv, f"learner/{service}")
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
              alive: Callable[[], None], answer_timeout: float = 20.0) -> bool:
        """Act as the controller for the learner's current candidate, which ``peer``
        answers as the gate (safe, certified): report it active until ``request`` (a
        request_policy call) succeeds. A request that ended otherwise, or had no answer in
        ``answer_timeout`` s after the report (a reply the middleware dropped, see
        :meth:`Ros.client`), is made again, three times in all."""
        for attempt in range(3):
            if attempt:
                seen = len(peer.candidates)
                request = self._learner_call(ros, "request_policy", alive)
                ros.wait(lambda s=seen: len(peer.candidates) > s, 60, alive)
            time.sleep(0.5)          # the verdict reaches the learner
            cid, omega = peer.candidates[-1]
            peer.activate(cid, omega, peer.now())
            ros.wait(request.done, answer_timeout, alive)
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

        bench = self._gate_bench(proc, "faults_burst")
        if bench is None:
            return
        res, ros, client, alive = bench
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
                f"time); the gate's /diagnostics count {answered_by_gate} verdicts and "
                f"{gate_counts.get('refused goals', '?')} refused goals in all, the fuzz's "
                f"included; gate RSS incl. workers {rss0 / 1024:.0f} -> {rss1 / 1024:.0f} MiB")
            if not settled:
                res.fail("burst: goals still without an answer after 180 s of silence")
            self._goal_failures(res, "burst, signed", signed, signed=True)
            self._goal_failures(res, "burst, unsigned and forged", forged, signed=False)
            if missing := [g2 for g2 in signed if not g2.results]:
                res.fail(f"burst: {len(missing)} signed candidates without a verdict, e.g. "
                         f"{missing[0].candidate_id}")
            # (a resend after the certificate expired is rejected "... certificate
            # expired ...": a judged candidate is certified once)
            if odd := [(s, r) for g2 in signed for _, s, r, _ in g2.results
                       if s not in ("safe", "unsafe") and not r.startswith("queue full")
                       and "certificate expired" not in r]:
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
        """Bounded memory for hostile goals: goals with a 1 MB
        candidate_id, a 1 MB mac or both, at up to MEMORY_RATE a second for MEMORY_FLOOD
        seconds, to the gate: its RSS (with its evaluation workers) before, during, at
        the end and MEMORY_AFTER seconds after; then a signed goal: the time to its
        verdict. A failure: a hostile goal accepted, the RSS above the start by more than
        MEMORY_LIMIT_MIB at any point, or no verdict for the signed goal."""
        from creps_ros_interfaces.action import EvaluateCandidate
        from creps_ros_interfaces.msg import PolicyCandidate

        from creps_ros.nodes.safety_messages import candidate_to_msg
        from creps_ros.safety.signing import sign_candidate

        bench = self._gate_bench(proc, "faults_memory")
        if bench is None:
            return
        res, ros, client, alive = bench
        key = self.s.key
        flood_s, after_s = (x[self.s.short] for x in (self.MEMORY_FLOOD, self.MEMORY_AFTER))
        big_id, big_mac = "9" * 1_000_000, "a" * 1_000_000
        mac = sign_candidate(key, "memory", OMEGA).mac
        goals = [EvaluateCandidate.Goal(candidate=PolicyCandidate(
            candidate_id=cid, omega=OMEGA, mac=m)) for cid, m in
            ((big_id, mac), ("memory", big_mac), (big_id, big_mac))]
        answered = GoalResponses()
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
                    answered.count)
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

    #: recorder_memory: 1 MB messages sent per second at most, and each flood's length [s]:
    #: (full run, --short)
    RECORDER_RATE = 50.0
    RECORDER_FLOOD = (20.0, 8.0)
    #: recorder_memory: what a second flood may add to the first one's peak [MiB] (the
    #: middleware keeps the memory of the messages it queued and reuses it: a second flood
    #: like the first costs nothing new unless something leaks)
    RECORDER_GROWTH_MIB = 100

    def recorder_memory(self, ros_params: tuple[str, ...] = ()) -> None:
        """Memory of the recorder under large messages: ``bag_record`` (its defaults, or
        ``ros_params``) on one topic that the bench floods twice with 1 MB strings
        (std_msgs/String, reliable; new random hex in each) at up to RECORDER_RATE a
        second for RECORDER_FLOOD seconds, with MEMORY_AFTER seconds between and after:
        its RSS before, at the peak of each flood and at the end; then the bag, closed by
        SIGINT, read back with the ``mcap`` library. The recorder queues up to its
        ``qos_depth`` messages per topic in the middleware when writing falls behind, so
        what it may hold is ``qos_depth`` times the largest message (a figure, not a
        failure). A failure: the recorder died or did not close the bag, the second flood
        took it more than RECORDER_GROWTH_MIB above the first one's peak (memory that
        grows with every message), or a bag that cannot be read or lacks the messages."""
        from mcap.reader import make_reader
        from std_msgs.msg import String

        res = self.result("5 burst")
        ns = self.domain(9)
        ros = self.ros_on(9, "faults_recorder")
        topic = f"{ns}/hostile_text"
        pub = ros.node.create_publisher(String, "hostile_text", reliable(10))
        out = self.s.root / "recorder_bag"
        log = self.s.root / "recorder_memory.log"
        proc = self.nodes.children.popen("bag_record", [
            sys.executable, "-m", "creps_ros.nodes.bag_record", "-o", str(out), topic,
            "--ros-args", "-r", f"__ns:={ns}", *(a for kv in ros_params for a in ("-p", kv))],
            ros_env(self.s.domain), log)
        alive = alive_check(proc, "bag_record")
        flood_s, after_s = self.RECORDER_FLOOD[self.s.short], self.MEMORY_AFTER[self.s.short]

        def flood() -> tuple[int, float, int]:
            """(messages sent, seconds, peak RSS [KiB]) of one flood and the wait after."""
            peak, sent = rss_kib(proc.pid), 0
            t0 = next_rss = time.monotonic()
            while (now := time.monotonic()) - t0 < flood_s:
                # new random hex in every message: compression halves the writes, no more
                pub.publish(String(data=self.rng.bytes(500_000).hex()))
                sent += 1
                if now >= next_rss:
                    alive()
                    peak, next_rss = max(peak, rss_kib(proc.pid)), now + 0.25
                time.sleep(max(0.0, t0 + sent / self.RECORDER_RATE - time.monotonic()))
            seconds = time.monotonic() - t0
            while time.monotonic() - t0 - seconds < after_s:
                alive()
                peak = max(peak, rss_kib(proc.pid))
                time.sleep(0.25)
            return sent, seconds, peak

        try:
            if not ros.wait(lambda: ros.node.count_subscribers("hostile_text") > 0, 60,
                            alive):
                raise NodeDied("bag_record did not subscribe to the topic in 60 s")
            time.sleep(1.0)
            rss0 = rss_kib(proc.pid)
            (sent1, t1, peak1), (sent2, t2, peak2) = flood(), flood()
            rss_end, sent = rss_kib(proc.pid), sent1 + sent2
            res.tried += sent
            Children.stop(proc)
            if proc.returncode != 0:
                res.fail(f"recorder memory: bag_record exited {proc.returncode} on SIGINT:\n"
                         f"{tail(log)}")
            bags = sorted(out.glob("*.mcap"))
            recorded = whole = 0
            try:
                for bag in bags:
                    with bag.open("rb") as fh:
                        for _schema, channel, message in make_reader(fh).iter_messages():
                            if channel.topic == topic:
                                recorded += 1
                                whole += len(message.data) >= 1_000_000
            except Exception as exc:  # any reader error is the finding
                res.fail(f"recorder memory: the bag cannot be read back: {exc!r}")
            size = sum(b.stat().st_size for b in bags) / 1e6
            res.figures.append(
                f"recorder memory ({', '.join(ros_params) or 'bag_record defaults'}): two "
                f"floods of 1 MB messages, {sent1} in {t1:.1f} s and {sent2} in {t2:.1f} s "
                f"(at most {self.RECORDER_RATE:g}/s), {after_s:g} s apart: {recorded} of "
                f"{sent} in the bag ({whole} of them whole; {size:.0f} MB on disk); "
                f"bag_record RSS {rss0 / 1024:.0f} MiB before, peak {peak1 / 1024:.0f} MiB "
                f"in the first flood, {peak2 / 1024:.0f} MiB in the second, "
                f"{rss_end / 1024:.0f} MiB at the end")
            if peak2 - peak1 > self.RECORDER_GROWTH_MIB * 1024:
                res.fail(f"recorder memory: the second flood took bag_record to "
                         f"{peak2 / 1024:.0f} MiB, more than {self.RECORDER_GROWTH_MIB} MiB "
                         f"above the first one's peak {peak1 / 1024:.0f} MiB")
            if not bags or whole < sent // 2:
                res.fail(f"recorder memory: {whole} of the flood's {sent} messages in the bag")
        except NodeDied as exc:
            res.fail(f"recorder memory: {exc}:\n{tail(log)}")
        finally:
            Children.stop(proc)
            shutil.rmtree(out, ignore_errors=True)

    #: goal_flood: (signed goals, unsigned goals sent per signed one): (full run, --short)
    FLOOD = ((10, 5000), (4, 500))

    def goal_flood(self, g: NodeProc, proc: subprocess.Popen) -> None:
        """An answer for every authenticated goal: a flood of unsigned
        goals to the gate, as fast as the bench sends them, with a signed goal amid each
        FLOOD[1] of them. Every signed goal must end with a verdict the gate signed (a goal
        whose response does not come is sent again, as the learner's GateClient does:
        the gate answers the same candidate with the same verdict); no unsigned one may be
        accepted. Figures: how many signed goals needed a resend and the worst time from
        a signed candidate's first goal to its verdict."""
        from creps_ros_interfaces.action import EvaluateCandidate

        from creps_ros.nodes.safety_messages import candidate_to_msg
        from creps_ros.safety.signing import SignedCandidate, sign_candidate

        bench = self._gate_bench(proc, "faults_flood")
        if bench is None:
            return
        res, ros, client, alive = bench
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
        answered = GoalResponses()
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
                    client.send_goal_async(unsigned).add_done_callback(answered.count)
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


