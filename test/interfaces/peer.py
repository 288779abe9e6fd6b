"""The other process of the interface tests: a publisher, a subscriber, or a server of
the creps_ros_interfaces services and actions.

``python -m test.interfaces.peer ROLE`` on the domain in ROS_DOMAIN_ID, where ROLE is

* ``talk``: publishes a ControllerState on ``state`` and an EpisodeRecord on ``episodes``
  every 0.1 s for at most LIFETIME seconds;
* ``listen``: prints the first GateVerdict received on ``verdicts`` as one JSON line and
  exits 0 (1 if none came within LIFETIME seconds);
* ``serve``: serves RequestPolicy on ``/peer/request_policy``, Update on
  ``/peer/update`` and the RunEpisode action on ``/peer/run_episode`` (feedback every
  0.05 s, cancellable) until terminated or LIFETIME seconds have passed.

Each prints ``ready`` once its endpoints exist.
"""

from __future__ import annotations

import json
import math
import sys
import time

import rclpy
from builtin_interfaces.msg import Duration, Time
from creps_ros_interfaces.action import RunEpisode
from creps_ros_interfaces.msg import (
    ConstraintValue,
    ControllerState,
    EpisodeRecord,
    GateVerdict,
    Margin,
    UnsafeEvent,
)
from creps_ros_interfaces.srv import RequestPolicy, Update
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Header

#: a peer never outlives its test by long [s]
LIFETIME = 60.0
OMEGA = [0.5, 2.0, 0.3, -0.1, 0.0, -0.2]


def controller_state() -> ControllerState:
    msg = ControllerState(pitch=0.12, height_ahead=0.05, front=0.7, rear=-0.3,
                          mode=ControllerState.MODE_POLICY, saturated=True)
    msg.header.frame_id = "base_link"
    return msg


def constraints(safety: float, within_limits: float) -> list[ConstraintValue]:
    return [ConstraintValue(name=ConstraintValue.SAFETY, value=safety),
            ConstraintValue(name=ConstraintValue.WITHIN_LIMITS, value=within_limits)]


def episode_record() -> EpisodeRecord:
    return EpisodeRecord(
        episode_id=7, candidate_id="it2-c3-ab12", omega=OMEGA, reward=0.81,
        constraints=constraints(1.0, 0.95), source=EpisodeRecord.SOURCE_REAL, iteration=2,
        wall_time=Time(sec=1_800_000_000), aborted=False, distance=7.3, n_events=1,
        events=[UnsafeEvent(header=Header(stamp=Time(sec=12, nanosec=500_000_000),
                                          frame_id="base_link"),
                            episode_time=Duration(sec=3, nanosec=250_000_000),
                            cause=UnsafeEvent.CAUSE_HARD_HIT, value=41.0)],
        safe_pose_fraction=0.02)


def talk(node: Node) -> None:
    state_pub = node.create_publisher(ControllerState, "state", 10)
    episode_pub = node.create_publisher(EpisodeRecord, "episodes", 10)

    def publish() -> None:
        state_pub.publish(controller_state())
        episode_pub.publish(episode_record())

    node.create_timer(0.1, publish)


def listen(node: Node, done: list[bool]) -> None:
    def on_verdict(msg: GateVerdict) -> None:
        if done:
            return
        print(json.dumps({
            "candidate_id": msg.candidate_id, "status": msg.status, "safe": msg.safe,
            "omega": list(msg.omega), "reward": msg.reward,
            "constraints": {c.name: c.value for c in msg.constraints},
            "failing_variant": msg.failing_variant,
            "margins": {m.name: m.value for m in msg.margins}, "seconds": msg.seconds}),
            flush=True)
        done.append(True)

    node.create_subscription(GateVerdict, "verdicts", on_verdict, 10)


def serve(node: Node) -> None:
    group = ReentrantCallbackGroup()

    def request_policy(req: RequestPolicy.Request, resp: RequestPolicy.Response):
        resp.success, resp.message = True, "activated it0-c1-peer after 2 candidate(s)"
        resp.candidate_id, resp.omega, resp.attempts = "it0-c1-peer", OMEGA, 2
        resp.verdict = GateVerdict(
            candidate_id="it0-c1-peer", status=GateVerdict.STATUS_SAFE, safe=True,
            reason="safe in 8 variants", omega=OMEGA, reward=0.7, constraints=constraints(1.0, 1.0),
            margins=[Margin(name="tilt", value=0.4), Margin(name="hit", value=0.2)],
            seconds=1.6)
        return resp

    def update(req: Update.Request, resp: Update.Response):
        resp.success, resp.message, resp.iteration, resp.n_episodes = True, "ok", 3, 10
        resp.mean_reward, resp.mean_constraints = 0.6, constraints(0.9, 1.0)
        resp.expected_reward, resp.expected_constraints = 0.7, constraints(0.95, 1.0)
        resp.kl, resp.policy_kl, resp.feasible, resp.status = 0.5, 0.3, True, "optimal"
        resp.new_mean = OMEGA
        return resp

    def execute(goal_handle) -> RunEpisode.Result:
        goal = goal_handle.request
        start = time.monotonic()
        result = RunEpisode.Result()
        while (t := time.monotonic() - start) < goal.duration:
            if goal_handle.is_cancel_requested:
                goal_handle.canceled()
                result.aborted, result.abort_reason = True, "cancelled"
                result.message = f"stopped at {t:.2f} s"
                return result
            ns = round(t * 1e9)
            goal_handle.publish_feedback(RunEpisode.Feedback(
                elapsed=Duration(sec=ns // 10**9, nanosec=ns % 10**9),
                distance=goal.speed * t, pitch=0.01 * math.sin(t)))
            time.sleep(0.05)
        goal_handle.succeed()
        result.success, result.episode_id, result.safe = True, 4, True
        result.reward, result.within_limits = 0.9, 1.0
        return result

    node.create_service(RequestPolicy, "/peer/request_policy", request_policy,
                        callback_group=group)
    node.create_service(Update, "/peer/update", update, callback_group=group)
    node.peer_action = ActionServer(
        node, RunEpisode, "/peer/run_episode", execute, callback_group=group,
        goal_callback=lambda goal: (GoalResponse.ACCEPT if goal.duration > 0
                                    else GoalResponse.REJECT),
        cancel_callback=lambda handle: CancelResponse.ACCEPT)


def main(role: str) -> int:
    rclpy.init()
    node = rclpy.create_node(f"peer_{role}")
    done: list[bool] = []
    if role == "talk":
        talk(node)
    elif role == "listen":
        listen(node, done)
    elif role == "serve":
        serve(node)
    else:
        print(f"unknown role {role!r}", file=sys.stderr)
        return 2
    print("ready", flush=True)
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(node)
    end = time.monotonic() + LIFETIME
    try:
        while rclpy.ok() and time.monotonic() < end and not done:
            executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0 if role != "listen" or done else 1


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1]))
