"""What bag_record and bag_replay share on the ROS side: message classes by type name,
QoS profiles to and from rclpy, topic-name checks and the command-line split."""

from __future__ import annotations

import importlib

from rclpy.exceptions import NameValidationException
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from creps_ros.bag.qos import adapted, make_profile


def message_class(type_name: str):
    """``pkg/msg/Type`` -> the Python message class, or ImportError/ValueError."""
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"not a message type name: {type_name!r}")
    module = importlib.import_module(f"{parts[0]}.{parts[1]}")
    try:
        return getattr(module, parts[2])
    except AttributeError:
        pass
    # an action's parts (pkg/action/Fibonacci_FeedbackMessage, as on its _action/feedback
    # topic) live in the module of the action class, not in the package's namespace
    action = getattr(module, parts[2].partition("_")[0], None) if parts[1] == "action" else None
    if action is not None:
        owner = importlib.import_module(action.__module__)
        if hasattr(owner, parts[2]):
            return getattr(owner, parts[2])
    raise ImportError(f"{parts[0]}.{parts[1]} has no {parts[2]}")


def profile_of(qos) -> dict:
    """rclpy QoSProfile (as offered by a publisher) -> rosbag2 profile dict."""
    return make_profile(int(qos.history), int(qos.depth), int(qos.reliability),
                        int(qos.durability), qos.deadline.nanoseconds,
                        qos.lifespan.nanoseconds, int(qos.liveliness),
                        qos.liveliness_lease_duration.nanoseconds,
                        qos.avoid_ros_namespace_conventions)


def rclpy_qos(profiles: list[dict], depth: int) -> QoSProfile:
    """A QoS compatible with every recorded/offered profile (rosbag2's adaptation), for a
    subscription (bag_record) or for the publisher that replays them (bag_replay)."""
    a = adapted(profiles, depth)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=a["depth"],
        reliability=(ReliabilityPolicy.RELIABLE if a["reliability"] == "reliable"
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if a["durability"] == "transient_local"
                    else DurabilityPolicy.VOLATILE))


def split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """argv -> (our arguments, [argv0] + the ``--ros-args ... [--]`` sections for rclpy).

    Done by hand because rclpy would also take ``OLD:=NEW`` outside ``--ros-args`` (the
    deprecated remapping syntax), which is what ``bag_replay --remap`` looks like."""
    ours: list[str] = []
    ros: list[str] = argv[:1]
    inside = False
    for a in argv[1:]:
        if a == "--ros-args":
            inside = True
            ros.append(a)
        elif inside and a == "--":
            inside = False
        elif inside:
            ros.append(a)
        else:
            ours.append(a)
    return ours, ros


def one_line(exc: BaseException) -> str:
    """rclpy's name errors draw a caret diagram over several lines; keep the first."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return lines[0].rstrip(":") if lines else type(exc).__name__


def check_topic_name(name: str) -> str:
    """ValueError with a one-line reason unless ``name`` is a valid (relative or absolute)
    topic name."""
    from rclpy.validate_topic_name import validate_topic_name

    try:
        validate_topic_name(name)
    except NameValidationException as exc:
        raise ValueError(f"invalid topic name {name!r}: {one_line(exc)}") from None
    return name
