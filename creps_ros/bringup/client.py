"""A small client of a running graph: call the learner's services, watch its topics.

``ros2 service call`` is not on pip; the demo and the integration tests use this
instead. It owns its own rclpy context on the graph's domain.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable

import rclpy
from creps_ros_interfaces.srv import RequestPolicy, Update
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from std_srvs.srv import Trigger

#: the learner's typed services by their last name component; every other one is a Trigger
SERVICE_TYPES: dict[str, type] = {"request_policy": RequestPolicy, "update": Update}


def service_type(name: str) -> type:
    """The type of the graph's service ``name`` (e.g. ``/learner/request_policy``)."""
    return SERVICE_TYPES.get(name.rsplit("/", 1)[-1], Trigger)


class GraphClient:
    def __init__(self, domain_id: int | None = None, name: str = "creps_client") -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.verdicts: list[DiagnosticStatus] = []
        self.progress: list[dict] = []
        self.episodes: list[dict] = []
        self.policies: list[dict] = []
        self.active: list[dict] = []
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             reliability=ReliabilityPolicy.RELIABLE)
        n = self.node
        n.create_subscription(DiagnosticStatus, "safety_gate/verdicts", self.verdicts.append,
                              reliable)
        n.create_subscription(String, "learner/progress",
                              lambda m: self.progress.append(json.loads(m.data)), reliable)
        n.create_subscription(String, "learner/episodes",
                              lambda m: self.episodes.append(json.loads(m.data)), reliable)
        n.create_subscription(String, "learner/policy",
                              lambda m: self.policies.append(json.loads(m.data)), latched)
        n.create_subscription(String, "flipper_controller/active_policy",
                              lambda m: self.active.append(json.loads(m.data)), latched)
        self._clients: dict[str, object] = {}

    def spin(self, seconds: float, until: Callable[[], bool] | None = None) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)
            if until is not None and until():
                return True
        return until() if until is not None else True

    def wait_for_services(self, names: list[str], timeout: float = 60.0) -> list[str]:
        """Wait until every service is offered; returns those still missing."""
        end = time.monotonic() + timeout
        missing = list(names)
        while missing and time.monotonic() < end:
            for name in list(missing):
                if self._client(name).service_is_ready():
                    missing.remove(name)
            self.spin(0.1)
        return missing

    def _client(self, name: str):
        if name not in self._clients:
            self._clients[name] = self.node.create_client(service_type(name), name)
        return self._clients[name]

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
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
