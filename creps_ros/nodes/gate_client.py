"""The learner's side of the safety gate's ``evaluate`` action.

:class:`GateClient` sends one signed candidate as an ``EvaluateCandidate`` goal and
returns the gate's verdict, verified (the verdict's MAC, and for a safe one its
certificate), as :class:`~creps_ros.learning.policy_request.Verdict`, or why there is
none. It is what :func:`~creps_ros.learning.policy_request.request_policy` calls
``judge``.

The same signed candidate may be sent again: the gate answers it with the verdict it
gave (:class:`~creps_ros.safety.gate.SafetyGate`). So the client sends it again when the
goal's acceptance does not come within :data:`GOAL_RESPONSE_TIMEOUT` (a request lost in
a flood of others; the wait doubles with each send, :func:`goal_response_timeout`), and
when the gate says nothing about an accepted goal for ``silence_timeout`` (no feedback,
no result: the gate restarted, or its answer was lost); a restarted gate evaluates it
again, with the same result (its rollouts are seeded). Only ``timeout`` ends the wait.
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections.abc import Callable
from typing import Any

from creps_ros_interfaces.action import EvaluateCandidate
from rclpy.action import ActionClient
from rclpy.callback_groups import CallbackGroup
from rclpy.node import Node

from creps_ros.common.wire import InputError
from creps_ros.learning.candidate import Candidate
from creps_ros.learning.policy_request import Verdict
from creps_ros.nodes.safety_messages import (
    MAX_REASON_CHARS,
    candidate_to_msg,
    result_certificate,
    verdict_fields,
)
from creps_ros.safety.certificate import CertificateVerifier
from creps_ros.safety.signing import check_verdict, sign_candidate

#: a goal not accepted (or refused) within this is sent again [wall s]; the wait doubles
#: with each send, up to :data:`MAX_GOAL_RESPONSE_TIMEOUT` (:func:`goal_response_timeout`)
GOAL_RESPONSE_TIMEOUT = 5.0
#: the longest wait for a goal's acceptance before it is sent again, before jitter [wall s]
MAX_GOAL_RESPONSE_TIMEOUT = 60.0
#: default ``silence_timeout``: an accepted goal the gate says nothing about for this long
#: is sent again [wall s] (the gate sends feedback at every variant rollout; a queued goal
#: hears each time the queue moves)
SILENCE_TIMEOUT = 30.0
#: how often the wait looks at the clock and the server [wall s]
POLL = 0.1


def goal_response_timeout(sends: int, token: str = "") -> float:
    """How long to wait for the acceptance of a goal sent the ``sends``-th time before
    sending it again [wall s]: :data:`GOAL_RESPONSE_TIMEOUT`, doubled with each send up
    to :data:`MAX_GOAL_RESPONSE_TIMEOUT`, times 1 to 1.5 by a hash of ``token`` (the
    candidate id) and ``sends``. Goal requests are lost when the gate's request history
    overflows (a flood of goals from others): clients resending at a fixed pace would
    keep it overflowing, and goals lost together would come back together, so each
    waits longer the more it has sent, and not as long as the others."""
    base = min(GOAL_RESPONSE_TIMEOUT * 2.0 ** max(0, sends - 1), MAX_GOAL_RESPONSE_TIMEOUT)
    digest = hashlib.blake2b(f"{sends}:{token}".encode(), digest_size=8).digest()
    return base * (1.0 + 0.5 * int.from_bytes(digest, "big") / 2.0**64)


class GateClient:
    """Judges candidates through the gate's ``evaluate`` action (one at a time)."""

    def __init__(self, node: Node, key: bytes, now: Callable[[], float],
                 callback_group: CallbackGroup, action_name: str = "safety_gate/evaluate",
                 ok: Callable[[], bool] = lambda: True,
                 silence_timeout: Callable[[], float] = lambda: SILENCE_TIMEOUT) -> None:
        self._key = key
        self._silence = silence_timeout
        self._now = now
        self._ok = ok
        self._verifier = CertificateVerifier(key)
        self.action_name = action_name
        self._client = ActionClient(node, EvaluateCandidate, action_name,
                                    callback_group=callback_group)
        self._heard = time.monotonic()
        #: goals sent for the last candidate judged (1 unless something was lost)
        self.sends = 0

    def judge(self, candidate: Candidate, timeout: float) -> Verdict | str:
        """The gate's verified verdict on ``candidate`` within ``timeout`` wall seconds,
        or why there is none."""
        signed = sign_candidate(self._key, candidate.id, candidate.omega,
                                iteration=candidate.iteration)
        goal = EvaluateCandidate.Goal(candidate=candidate_to_msg(signed))
        end = time.monotonic() + timeout
        self.sends = 0
        while self._ok():
            left = end - time.monotonic()
            if left <= 0:
                break
            if not self._client.server_is_ready():
                time.sleep(POLL)
                continue
            self.sends += 1
            handle = _wait(self._client.send_goal_async(goal, feedback_callback=self._hear),
                           min(left, goal_response_timeout(self.sends, candidate.id)))
            if handle is None:
                continue                  # the goal or its acceptance was lost: again
            if not handle.accepted:
                return (f"the safety gate refused the goal for {candidate.id} (not a "
                        f"candidate signed with its key)")
            result = self._result(handle, end)
            if result is not None:
                return self._verified(candidate, result)
        if self.sends == 0:
            return (f"no safety gate serves {self.action_name} (waited {timeout:g} s)")
        return f"no verdict for {candidate.id} within {timeout:g} s ({self.sends} goal(s) sent)"

    def _hear(self, _feedback: Any) -> None:
        self._heard = time.monotonic()

    def _result(self, handle: Any, end: float) -> Any | None:
        """The goal's result, or None to send it again (silence) or give up (time)."""
        future = handle.get_result_async()
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        self._heard = time.monotonic()
        while self._ok():
            if done.wait(POLL):
                response = future.result()
                return None if response is None else response.result
            now = time.monotonic()
            if now >= end or now - self._heard >= self._silence():
                handle.cancel_goal_async()   # (a queued goal leaves the gate's queue)
                return None
        return None

    def _verified(self, candidate: Candidate, result: Any) -> Verdict | str:
        return verify_result(self._key, self._verifier, self._now(), candidate, result)


def verify_result(key: bytes, verifier: CertificateVerifier, now: float,
                  candidate: Candidate, result: Any) -> Verdict | str:
    """An ``EvaluateCandidate`` result as received -> the verified verdict on
    ``candidate``, or why it is not one: a verdict the gate did not sign, about another
    candidate, or safe without a valid certificate of that candidate."""
    msg = result.verdict
    try:
        checked = check_verdict(key, verdict_fields(msg), result_certificate(result),
                                verifier, now)
    except InputError as exc:
        return f"the gate's answer for {candidate.id} does not verify: {exc}"
    if checked.candidate_id != candidate.id:
        return (f"the gate's answer for {candidate.id} names another candidate "
                f"({checked.candidate_id[:64]!r})")
    return Verdict(checked, msg, str(msg.reason)[:MAX_REASON_CHARS])


def _wait(future: Any, timeout: float) -> Any | None:
    """The future's result within ``timeout`` wall seconds, else None."""
    done = threading.Event()
    future.add_done_callback(lambda _f: done.set())
    if not done.wait(timeout):
        return None
    return future.result()


__all__ = ["GOAL_RESPONSE_TIMEOUT", "GateClient", "MAX_GOAL_RESPONSE_TIMEOUT",
           "SILENCE_TIMEOUT", "goal_response_timeout", "verify_result"]
