"""bag_record: record topics of the live graph into a rosbag2 (Jazzy) MCAP bag.

::

    bag_record -o DIR TOPIC [TOPIC ...]
    bag_record -o DIR --all [--all-actions] [--exclude REGEX] [--include-hidden-topics]
               [--max-bag-size BYTES] [--max-bag-duration S] [--compression zstd|lz4|none]
               [--ros-args -p flush_period:=1.0 ...]

Topic types come from the graph (``get_topic_names_and_types``); each topic is subscribed
with ``raw=True`` — the serialized CDR bytes go into the bag untouched — and with a QoS
compatible with every publisher's offered QoS (reliable only if all publishers are,
transient local only if all are, so latched topics keep their last message). The offered
profiles and the type hash are stored per topic. The graph is checked every
``discovery_period``: listed topics are picked up whenever they appear, and with ``--all``
every new topic is. ``--all-actions`` adds every action's feedback and status topics
(``<action>/_action/feedback``, ``<action>/_action/status``), which are hidden topics, so a
bag shows an action's progress and outcome. A type whose Python bindings are not installed
is reported and skipped.

SIGINT/SIGTERM close the bag cleanly (final chunk, summary, ``metadata.yaml``), after taking
the messages published before the signal that are still on their way (until none has come
for 0.5 s, 3 s at most; source timestamps decide, so a publisher on another machine needs a
synchronised clock). After SIGKILL,
``bag_tool reindex DIR`` recovers everything but the last ``flush_period`` seconds.
Writing is :class:`creps_ros.bag.writer.BagWriter`.
"""

from __future__ import annotations

import argparse
import datetime as dt
import re
import signal
import sys
import time
from functools import partial

import rclpy
from rclpy.exceptions import NameValidationException, ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from creps_ros.bag.errors import BagError
from creps_ros.bag.writer import BagWriter
from creps_ros.nodes.bag_common import (
    check_topic_name,
    message_class,
    one_line,
    profile_of,
    rclpy_qos,
    split_ros_args,
)
from creps_ros.nodes.params import ParamSpec, declare

PARAMS = [
    ParamSpec("discovery_period", 0.5, "how often the graph is checked for new topics [s]",
              0.05, 60.0, read_only=True),
    ParamSpec("qos_depth", 1000, "history depth of the recording subscriptions (a burst up "
              "to this many messages per topic is absorbed without loss; applies to topics "
              "subscribed after a change)", 1, 100000),
    ParamSpec("chunk_size", 1048576, "MCAP chunk size [bytes] before compression",
              1024, 1 << 30, read_only=True),
    ParamSpec("flush_period", 1.0, "a chunk is written out at least this often [s]: the "
              "most a SIGKILL can lose", 0.01, 600.0, read_only=True),
    ParamSpec("metadata_period", 5.0, "metadata.yaml is refreshed this often while "
              "recording [s]", 0.1, 3600.0, read_only=True),
    ParamSpec("status_period", 10.0, "period of the progress log line [s] (0: never)",
              0.0, 3600.0, read_only=True),
    ParamSpec("drain_idle", 4.0, "after SIGINT/SIGTERM, messages published before the "
              "signal are still taken until none has come for this long [s]; longer than "
              "a reliable writer's heartbeat period (3 s in Fast DDS), so that a message "
              "whose first delivery was lost while the recorder was frozen or behind is "
              "sent again and recorded", 0.0, 60.0, read_only=True),
    ParamSpec("drain_max", 4.5, "the drain after a stop signal lasts this long at most "
              "[s] (under the 5 s ros2 launch gives a process between SIGINT and SIGTERM)",
              0.0, 120.0, read_only=True),
]


def is_hidden(topic: str) -> bool:
    return any(part.startswith("_") for part in topic.split("/") if part)


def is_action_topic(topic: str) -> bool:
    """An action's feedback or status topic (the goal, result and cancel are services)."""
    return topic.endswith(("/_action/feedback", "/_action/status"))


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="bag_record", description="Record topics into a "
                                "rosbag2 MCAP bag (ROS 2 Jazzy layout).")
    p.add_argument("topics", nargs="*", metavar="TOPIC", help="topics to record")
    p.add_argument("-o", "--output", help="bag directory to create (default "
                   "rosbag2_YYYY_MM_DD-HH_MM_SS)")
    p.add_argument("-a", "--all", action="store_true", help="record every topic, including "
                   "ones that appear later")
    p.add_argument("-e", "--regex", help="also record topics matching this regex")
    p.add_argument("-x", "--exclude", help="do not record topics matching this regex")
    p.add_argument("--include-hidden-topics", action="store_true",
                   help="with --all/--regex, also record hidden topics (a part starting _)")
    p.add_argument("--all-actions", action="store_true",
                   help="record the feedback and status topics of every action")
    p.add_argument("-b", "--max-bag-size", type=int, default=0, metavar="BYTES",
                   help="start a new file when the current one reaches this size (0: never)")
    p.add_argument("-d", "--max-bag-duration", type=float, default=0.0, metavar="S",
                   help="start a new file after this many seconds of messages (0: never)")
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd",
                   help="MCAP chunk compression (default zstd)")
    args = p.parse_args(argv)
    if not (args.topics or args.all or args.regex or args.all_actions):
        p.error("give topics to record, --all, --all-actions or --regex")
    for name, rx in (("--exclude", args.exclude), ("--regex", args.regex)):
        if rx is not None:
            try:
                re.compile(rx)
            except re.error as exc:
                p.error(f"{name}: bad regular expression: {exc}")
    if args.max_bag_size < 0 or args.max_bag_duration < 0:
        p.error("--max-bag-size and --max-bag-duration must not be negative")
    if args.output is None:
        args.output = dt.datetime.now().strftime("rosbag2_%Y_%m_%d-%H_%M_%S")
    return args


class BagRecorder(Node):
    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__("bag_record")
        self.p = declare(self, PARAMS)
        self.args = args
        self.explicit = {self.resolve_topic_name(check_topic_name(t)) for t in args.topics}
        self.include = re.compile(args.regex) if args.regex else None
        self.exclude = re.compile(args.exclude) if args.exclude else None
        self.use_sim_time = bool(self.get_parameter("use_sim_time").value)
        self.bag = BagWriter(args.output, compression=args.compression,
                             chunk_size=self.p["chunk_size"], max_bag_size=args.max_bag_size,
                             max_bag_duration=args.max_bag_duration,
                             flush_period=self.p["flush_period"],
                             metadata_period=self.p["metadata_period"])
        self.subs: dict[str, object] = {}
        self.skipped: set[str] = set()
        #: wall time [ns] of the stop signal; set, messages published later are dropped
        self.stop_ns: int | None = None
        self.create_timer(self.p["discovery_period"], self.discover)
        self.create_timer(min(0.2, self.p["flush_period"]), self.bag.tick)
        if self.p["status_period"] > 0:
            self.create_timer(self.p["status_period"], self.status)
        what = "all topics" if args.all else ", ".join(sorted(self.explicit)) or ""
        if self.include is not None:
            what += f"{', ' if what else ''}topics matching {args.regex!r}"
        if args.all_actions:
            what += f"{', ' if what else ''}every action's feedback and status"
        self.get_logger().info(f"recording {what} into {self.bag.dir}")
        self.discover()

    def wanted(self, topic: str) -> bool:
        if topic in self.explicit:
            return True
        if self.exclude is not None and self.exclude.search(topic):
            return False
        if self.args.all_actions and is_action_topic(topic):
            return True
        if not self.args.include_hidden_topics and is_hidden(topic):
            return False
        if self.args.all:
            return True
        return self.include is not None and bool(self.include.search(topic))

    def discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subs or topic in self.skipped or not self.wanted(topic):
                continue
            pubs = self.get_publishers_info_by_topic(topic)
            if not pubs:
                continue            # only subscribers so far: nothing to record, nor a QoS
            type_name = types[0]
            if len(types) > 1:
                self.get_logger().warning(f"{topic} has several types {types}; recording "
                                          f"{type_name}")
            try:
                cls = message_class(type_name)
            except (ImportError, ValueError) as exc:
                self.skipped.add(topic)
                self.get_logger().error(f"not recording {topic}: type {type_name} is not "
                                        f"available here ({exc})")
                continue
            pubs = [p for p in pubs if p.topic_type == type_name] or pubs
            profiles = [profile_of(p.qos_profile) for p in pubs]
            type_hash = str(pubs[0].topic_type_hash)
            handle = self.bag.add_topic(topic, type_name, profiles,
                                        type_hash=type_hash if type_hash.startswith("RIHS")
                                        else None)
            qos = rclpy_qos(profiles, self.p["qos_depth"])
            self.subs[topic] = self.create_subscription(
                cls, topic, partial(self.on_message, handle), qos, raw=True)
            self.get_logger().info(
                f"recording {topic} [{type_name}] ({qos.reliability.name.lower()}, "
                f"{qos.durability.name.lower()}, {len(pubs)} publisher(s))")

    def on_message(self, handle: int, data: bytes, info: dict) -> None:
        if self.stop_ns is not None and int(info.get("source_timestamp") or 0) > self.stop_ns:
            return                  # published after the stop signal: not this recording's
        if self.use_sim_time:
            log_time = self.get_clock().now().nanoseconds
        else:
            log_time = info.get("received_timestamp") or self.get_clock().now().nanoseconds
        self.bag.write(handle, data, int(log_time),
                       int(info.get("source_timestamp") or log_time),
                       int(info.get("publication_sequence_number") or 0))

    def status(self) -> None:
        self.get_logger().info(f"{self.bag.message_count} messages on {len(self.subs)} "
                               f"topics so far")

    def close(self) -> None:
        meta = self.bag.close()
        if self.bag.error is not None:
            return                  # its one line, with the counts, is printed by main
        print(f"bag_record: wrote {meta.message_count} messages on {len(meta.topics)} topics "
              f"in {len(meta.files)} file(s) to {self.bag.dir}", file=sys.stderr)


def drain(node: BagRecorder, executor: SingleThreadedExecutor) -> None:
    """Take the messages published before the stop signal that the recorder has not taken
    yet (it was behind a burst, or stopped while busy, and the writers send again what it
    missed at their next heartbeat) before the bag is closed: until none has come for the
    ``drain_idle`` parameter, ``drain_max`` at most. Those published later (source
    timestamp after the signal) are dropped, so a graph still publishing ends the drain
    after ``drain_idle``."""
    idle_s, max_s = node.p["drain_idle"], node.p["drain_max"]
    node.stop_ns = time.time_ns()
    print(f"bag_record: stopping: taking what was published up to {node.stop_ns} ns "
          f"(source time; until {idle_s:g} s without one, {max_s:g} s at most)",
          file=sys.stderr)
    end = time.monotonic() + max_s
    count, idle_since = node.bag.message_count, time.monotonic()
    while rclpy.ok() and time.monotonic() < end and time.monotonic() - idle_since < idle_s:
        executor.spin_once(timeout_sec=0.05)
        if node.bag.message_count != count:
            count, idle_since = node.bag.message_count, time.monotonic()


def main(args: list[str] | None = None) -> int:
    ours, ros = split_ros_args(sys.argv if args is None else args)
    cli = parse_args(ours)
    # our own signal handling: rclpy's would shut the context down at once, and messages
    # the middleware holds but the executor has not taken yet would be lost
    rclpy.init(args=ros, signal_handler_options=SignalHandlerOptions.NO)
    stop = {"signal": None}

    def on_signal(signum: int, _frame: object) -> None:
        stop["signal"] = signum

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    node = None
    try:
        node = BagRecorder(cli)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while stop["signal"] is None:
            executor.spin_once(timeout_sec=0.1)
        drain(node, executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, BagError, ParameterException, NameValidationException) as exc:
        print(f"bag_record: error: {one_line(exc)}", file=sys.stderr)
        return 1
    finally:
        if node is not None:
            try:
                node.close()
            except BagError as exc:
                print(f"bag_record: error: {exc}", file=sys.stderr)
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
