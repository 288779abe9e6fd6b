"""A small client of a running graph: call the learner's services, send goals to its
actions, watch its topics.

``ros2 service call`` and ``ros2 action send_goal`` are not on pip; the demo and the
integration tests use this instead. It owns its own rclpy context on the graph's domain.

What it watches, as the messages arrived (oldest first): ``verdicts``, ``episodes``,
``progress`` (creps_ros_interfaces/LearnerProgress), ``policies``
(creps_ros_interfaces/UpperPolicy: :func:`creps_ros.nodes.topic_messages.read_upper_policy`
rebuilds the policy of one) and ``active`` (creps_ros_interfaces/ActivePolicy).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import rclpy
from action_msgs.msg import GoalStatus
from creps_ros_interfaces.action import LearnInSim, RunEpisode
from creps_ros_interfaces.msg import ActivePolicy as ActivePolicyMsg
from creps_ros_interfaces.msg import EpisodeRecord as EpisodeRecordMsg
from creps_ros_interfaces.msg import GateVerdict as GateVerdictMsg
from creps_ros_interfaces.msg import (
    LearnerProgress,
    UpperPolicy,
)
from creps_ros_interfaces.srv import RequestPolicy, ResetRobot, Update
from rclpy.action import ActionClient
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

#: the graph's typed services by their last name component (the learner's, and sim_rover's
#: reset); every other one is a Trigger
SERVICE_TYPES: dict[str, type] = {"request_policy": RequestPolicy, "update": Update,
                                  "reset": ResetRobot}


#: the learner's actions by their last name component
ACTION_TYPES: dict[str, type] = {"run_episode": RunEpisode, "learn_in_sim": LearnInSim}


def service_type(name: str) -> type:
    """The type of the graph's service ``name`` (e.g. ``/learner/request_policy``)."""
    return SERVICE_TYPES.get(name.rsplit("/", 1)[-1], Trigger)


def action_type(name: str) -> type | None:
    """The type of the graph's action ``name`` (e.g. ``/learner/run_episode``), or None
    if it is not one of the learner's actions."""
    return ACTION_TYPES.get(name.rsplit("/", 1)[-1])


class Goal:
    """A goal sent to an action of the graph (:meth:`GraphClient.send_goal`): its
    feedback as it arrives, its result, a cancel. Each wait spins the client."""

    def __init__(self, client: GraphClient, name: str, action: type, handle: object,
                 feedback: list, why: str = "") -> None:
        self.client, self.name, self.action = client, name, action
        self.handle, self.feedback, self.why = handle, feedback, why
        self._result = None if handle is None else handle.get_result_async()
        #: the goal's final GoalStatus (STATUS_UNKNOWN until the result is in)
        self.status = GoalStatus.STATUS_UNKNOWN

    @property
    def accepted(self) -> bool:
        return self.handle is not None and self.handle.accepted

    def done(self) -> bool:
        return self._result is None or self._result.done()

    def result(self, timeout: float = 300.0, cancel_on_timeout: bool = True):
        """The goal's result (it has ``success`` and ``message``); a failed one if the
        goal was not accepted, or no result came within ``timeout`` s (the goal is then
        cancelled first, unless ``cancel_on_timeout`` is False)."""
        if self._result is None:
            return self.action.Result(success=False, message=self.why)
        self.client.spin(timeout, until=self._result.done)
        if not self._result.done():
            if cancel_on_timeout:
                self.cancel()
            return self.action.Result(success=False,
                                      message=f"{self.name}: no result in {timeout} s")
        answer = self._result.result()
        self.status = answer.status
        return answer.result

    def cancel(self, timeout: float = 30.0) -> bool:
        """Ask the action server to cancel the goal; whether it accepted (within
        ``timeout`` s). The goal's result then says how it ended."""
        if self.handle is None or self.done():
            return False
        future = self.handle.cancel_goal_async()
        self.client.spin(timeout, until=future.done)
        return future.done() and len(future.result().goals_canceling) > 0


class GraphClient:
    def __init__(self, domain_id: int | None = None, name: str = "creps_client") -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        #: set to a check of the graph (e.g. its processes all running): every wait ends
        #: early, as unanswered, once it returns False
        self.alive: Callable[[], bool] | None = None
        self.verdicts: list[GateVerdictMsg] = []
        self.progress: list[LearnerProgress] = []
        self.episodes: list[EpisodeRecordMsg] = []
        self.policies: list[UpperPolicy] = []
        self.active: list[ActivePolicyMsg] = []
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             reliability=ReliabilityPolicy.RELIABLE)
        n = self.node
        n.create_subscription(GateVerdictMsg, "safety_gate/verdicts", self.verdicts.append,
                              reliable)
        n.create_subscription(LearnerProgress, "learner/progress", self.progress.append,
                              reliable)
        n.create_subscription(EpisodeRecordMsg, "learner/episodes", self.episodes.append,
                              reliable)
        n.create_subscription(UpperPolicy, "learner/policy", self.policies.append, latched)
        n.create_subscription(ActivePolicyMsg, "flipper_controller/active_policy",
                              self.active.append, latched)
        self._clients: dict[str, object] = {}

    def spin(self, seconds: float, until: Callable[[], bool] | None = None) -> bool:
        """Spin for ``seconds``, or until ``until()`` holds (returns whether it did), or
        until :attr:`alive` says the graph is gone."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)
            if until is not None and until():
                return True
            if self.alive is not None and not self.alive():
                break
        return until() if until is not None else True

    def wait_for_services(self, names: list[str], timeout: float = 60.0) -> list[str]:
        """Wait until every service (or action: :func:`action_type`) is offered; returns
        those still missing."""
        end = time.monotonic() + timeout
        missing = list(names)
        while missing and time.monotonic() < end:
            for name in list(missing):
                ready = (self._action_client(name).server_is_ready() if action_type(name)
                         else self._client(name).service_is_ready())
                if ready:
                    missing.remove(name)
            self.spin(0.1)
        return missing

    def _client(self, name: str):
        if name not in self._clients:
            self._clients[name] = self.node.create_client(service_type(name), name)
        return self._clients[name]

    def _action_client(self, name: str) -> ActionClient:
        key = f"action:{name}"
        if key not in self._clients:
            self._clients[key] = ActionClient(self.node, action_type(name), name)
        return self._clients[key]

    def send_goal(self, name: str, goal: object | None = None,
                  on_feedback: Callable[[object], None] | None = None,
                  timeout: float = 30.0) -> Goal:
        """Send ``goal`` (None: the action's default goal) to the action ``name`` and wait
        up to ``timeout`` s for the server to accept it. The returned :class:`Goal`
        collects the feedback (and passes each to ``on_feedback``)."""
        action = action_type(name)
        if action is None:
            raise ValueError(f"{name} is not an action of the graph "
                             f"({sorted(ACTION_TYPES)})")
        client = self._action_client(name)
        feedback: list = []

        def collect(msg: object) -> None:
            feedback.append(msg.feedback)
            if on_feedback is not None:
                on_feedback(msg.feedback)

        if not client.wait_for_server(timeout_sec=min(timeout, 30.0)):
            return Goal(self, name, action, None, feedback, f"action {name} not available")
        future = client.send_goal_async(action.Goal() if goal is None else goal,
                                        feedback_callback=collect)
        self.spin(timeout, until=future.done)
        if not future.done():
            return Goal(self, name, action, None, feedback,
                        f"{name}: goal not answered in {timeout} s")
        handle = future.result()
        if not handle.accepted:
            return Goal(self, name, action, None, feedback, f"{name}: goal rejected")
        return Goal(self, name, action, handle, feedback)

    def run(self, name: str, goal: object | None = None, timeout: float = 300.0,
            on_feedback: Callable[[object], None] | None = None):
        """Send a goal to the action ``name`` and wait for its result (a failed one if
        the server is missing, or no result came within ``timeout`` s: the goal is then
        cancelled)."""
        return self.send_goal(name, goal, on_feedback, min(timeout, 30.0)).result(timeout)

    def call(self, name: str, timeout: float = 300.0):
        """Call a service of the graph with an empty request and wait (spinning) for its
        answer: a response of the service's type (:func:`service_type`), each with
        ``success`` and ``message``; a failed one if the service is missing or silent."""
        srv = service_type(name)
        client = self._client(name)
        if not client.wait_for_service(timeout_sec=min(timeout, 30.0)):
            return srv.Response(success=False, message=f"service {name} not available")
        future = client.call_async(srv.Request())
        self.spin(timeout, until=future.done)
        if not future.done():
            return srv.Response(success=False, message=f"{name}: no answer in {timeout} s")
        return future.result()

    def close(self) -> None:
        for key, client in self._clients.items():
            if key.startswith("action:"):
                client.destroy()
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
