"""bag_replay: publish a rosbag2 MCAP bag's messages with their recorded timing.

::

    bag_replay BAG [--rate R] [--loop] [--start-offset S] [--topics T ...]
               [--remap OLD:=NEW ...] [--clock [HZ]] [--wait-for-subscribers [S]]
               [--delay S] [--ros-args ...]

``BAG`` is a bag directory (``metadata.yaml`` + ``.mcap`` files, from ``bag_record``,
``ros2 bag record`` or any rosbag2 writer) or a single ``.mcap`` file. Messages go out as
the serialized bytes stored in the bag (``publish(bytes)``: no deserialization), each topic
with a QoS compatible with the recorded publishers' (so latched topics stay latched), at
their log times scaled by ``--rate``. ``--clock`` also publishes ``/clock``
(rosgraph_msgs/Clock) with the bag time at HZ (default 40), for nodes with
``use_sim_time``.

A bag that cannot be read — missing, not MCAP, truncated, corrupt — is a one-line error
naming the file and the byte offset (exit status 1); an unfinished file (recorder killed)
asks for ``bag_tool reindex``. A topic whose type is not installed here is reported and
skipped; the others play.
"""

from __future__ import annotations

import argparse
import sys
import time

import rclpy
from rclpy.duration import Duration
from rclpy.exceptions import NameValidationException, ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.qos import QoSProfile

from creps_ros.bag import msgdefs
from creps_ros.bag.errors import BagError
from creps_ros.bag.reader import BagReader
from creps_ros.nodes.bag_common import (
    check_topic_name,
    message_class,
    one_line,
    rclpy_qos,
    split_ros_args,
)


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="bag_replay", description="Replay a rosbag2 MCAP bag.")
    p.add_argument("bag", help="bag directory or .mcap file")
    p.add_argument("-r", "--rate", type=float, default=1.0, help="playback speed factor")
    p.add_argument("-l", "--loop", action="store_true", help="start over at the end")
    p.add_argument("--start-offset", type=float, default=0.0, metavar="S",
                   help="skip the first S seconds of the bag")
    p.add_argument("--topics", nargs="+", metavar="T", help="play only these topics")
    p.add_argument("--remap", nargs="+", default=[], metavar="OLD:=NEW",
                   help="publish topic OLD as NEW")
    p.add_argument("--clock", nargs="?", type=float, const=40.0, default=None, metavar="HZ",
                   help="publish /clock at HZ (default 40) with the bag time")
    p.add_argument("--wait-for-subscribers", nargs="?", type=float, const=30.0, default=None,
                   metavar="S", help="wait up to S seconds (default 30) until every topic "
                   "has a subscriber before playing")
    p.add_argument("--delay", type=float, default=0.0, metavar="S",
                   help="sleep S seconds after creating the publishers")
    p.add_argument("--qos-depth", type=int, default=0, metavar="N",
                   help="publisher history depth (default: the recorded depth, at least 10)")
    args = p.parse_args(argv)
    if not args.rate > 0:
        p.error("--rate must be positive")
    if args.start_offset < 0 or args.delay < 0:
        p.error("--start-offset and --delay must not be negative")
    if args.clock is not None and not args.clock > 0:
        p.error("--clock frequency must be positive")
    remaps = {}
    for r in args.remap:
        old, sep, new = r.partition(":=")
        if not sep or not old or not new:
            p.error(f"--remap expects OLD:=NEW, got {r!r}")
        try:
            check_topic_name(new)
        except ValueError as exc:
            p.error(f"--remap: {exc}")
        remaps[old] = new
    args.remaps = remaps
    return args


ACK_WAIT_S = 5.0        # how long the end of a replay waits for reliable subscribers' acks


def publisher_qos(profiles: list[dict], depth_override: int) -> QoSProfile:
    depth = depth_override or max([10] + [p["depth"] for p in profiles
                                          if p["history"] == "keep_last"])
    return rclpy_qos(profiles, depth)


def log(text: str) -> None:
    print(f"bag_replay: {text}", file=sys.stderr, flush=True)


class Player:
    def __init__(self, args: argparse.Namespace, bag: BagReader, topics: dict) -> None:
        self.args = args
        self.bag = bag
        self.topics = topics                     # name -> (TopicMeta, class)
        self.node = rclpy.create_node("bag_replay")
        self.pubs = {}
        for name, (meta, cls) in topics.items():
            out = args.remaps.get(name, name)
            self.pubs[name] = self.node.create_publisher(
                cls, out, publisher_qos(meta.offered_qos_profiles, args.qos_depth))
        self.clock_pub = None
        if args.clock is not None:
            from rosgraph_msgs.msg import Clock

            self.clock_cls = Clock
            self.clock_pub = self.node.create_publisher(Clock, "/clock", 10)
        self.counts = dict.fromkeys(topics, 0)

    def ok(self) -> bool:
        return self.node.context.ok()

    def wait_for_subscribers(self, timeout: float) -> None:
        end = time.monotonic() + timeout
        while self.ok() and time.monotonic() < end:
            if all(p.get_subscription_count() > 0 for p in self.pubs.values()):
                return
            time.sleep(0.05)
        lonely = [n for n, p in self.pubs.items() if p.get_subscription_count() == 0]
        if lonely:
            log(f"no subscriber after {timeout:.0f} s on {', '.join(lonely)}; playing anyway")

    def publish_clock(self, bag_ns: int) -> None:
        msg = self.clock_cls()
        msg.clock.sec, msg.clock.nanosec = divmod(int(bag_ns), 1_000_000_000)
        self.clock_pub.publish(msg)

    def sleep_until(self, wall: float, bag_at, cap_ns: int) -> bool:
        """Sleep until monotonic time ``wall``, publishing /clock on the way, never beyond
        ``cap_ns`` (the bag time of the message about to go out: a late wake-up must not
        show subscribers a clock ahead of it); False if shut down meanwhile."""
        period = 1.0 / self.args.clock if self.clock_pub is not None else None
        while self.ok():
            now = time.monotonic()
            if self.clock_pub is not None and now >= self._next_clock:
                try:
                    self.publish_clock(min(bag_at(now), cap_ns))
                except Exception:
                    if not self.ok():   # shut down (SIGINT) between the check and publish
                        return False
                    raise
                self._next_clock = max(self._next_clock + period, now - period)
            if now >= wall:
                return True
            step = wall - now
            if period is not None:
                step = min(step, max(0.0, self._next_clock - now))
            time.sleep(min(step, 0.05))
        return False

    def play_once(self, start_ns: int) -> bool:
        rate = self.args.rate
        t0_wall = time.monotonic()
        self._next_clock = t0_wall

        def bag_at(wall: float) -> int:
            return start_ns + int((wall - t0_wall) * rate * 1e9)

        for m in self.bag.messages(topics=set(self.topics), start_time=start_ns):
            target = t0_wall + (m.log_time - start_ns) / 1e9 / rate
            if not self.sleep_until(target, bag_at, m.log_time):
                return False
            try:
                self.pubs[m.topic].publish(m.data)
            except Exception:
                if not self.ok():       # shut down (SIGINT) between the check and publish
                    return False
                raise
            self.counts[m.topic] += 1
        return self.ok()

    def run(self, first_ns: int) -> None:
        start_ns = first_ns + int(self.args.start_offset * 1e9)
        if self.args.wait_for_subscribers is not None:
            self.wait_for_subscribers(self.args.wait_for_subscribers)
        if self.args.delay:
            time.sleep(self.args.delay)
        while self.play_once(start_ns) and self.args.loop:
            pass
        # let reliable subscribers get the tail: one deadline for all topics, so a subscriber
        # that never acknowledges delays the exit by ACK_WAIT_S at most
        deadline = time.monotonic() + ACK_WAIT_S
        for p in self.pubs.values():
            if self.ok():
                p.wait_for_all_acked(Duration(seconds=max(0.0, deadline - time.monotonic())))

    def close(self) -> None:
        self.node.destroy_node()


def select_topics(bag: BagReader, args: argparse.Namespace) -> dict:
    available = bag.topics
    names = list(available)
    if args.topics:
        unknown = [t for t in args.topics if t not in available]
        for t in unknown:
            log(f"topic {t} is not in the bag (has: {', '.join(sorted(available))})")
        names = [t for t in args.topics if t in available]
    for old in args.remaps:
        if old not in available:
            log(f"--remap {old}: no such topic in the bag")
    chosen = {}
    for name in names:
        meta = available[name]
        if meta.serialization_format != "cdr":
            log(f"skipping {name}: serialization format {meta.serialization_format!r} is not "
                "cdr")
            continue
        try:
            cls = message_class(meta.type)
        except (ImportError, ValueError):
            log(f"skipping {name}: type {meta.type or '(none)'} is not available in this "
                f"environment ({meta.message_count} messages)")
            continue
        installed = msgdefs.type_hash(meta.type)
        if meta.type_description_hash and installed and meta.type_description_hash != installed:
            # the bytes follow the bag's definition, not this one: subscribers would misread
            log(f"skipping {name}: recorded with another definition of {meta.type} "
                f"({meta.type_description_hash[:18]}..., installed {installed[:18]}...; "
                f"{meta.message_count} messages); `bag_tool episodes` reads it with the "
                "bag's own definitions")
            continue
        chosen[name] = (meta, cls)
    return chosen


def first_time(bag: BagReader, topics) -> int:
    rng = bag.time_range()
    if rng is not None:
        return rng[0]
    for m in bag.messages(topics=set(topics)):
        return m.log_time
    return 0


def main(args: list[str] | None = None) -> int:
    ours, ros = split_ros_args(sys.argv if args is None else args)
    cli = parse_args(ours)
    try:
        bag = BagReader(cli.bag)
        topics = select_topics(bag, cli)
        if not topics:
            log("error: nothing to play")
            return 1
        start = first_time(bag, topics)
    except BagError as exc:
        log(f"error: {exc}")
        return 1
    rclpy.init(args=ros)
    player = None
    try:
        player = Player(cli, bag, topics)
        player.run(start)
        total = sum(player.counts.values())
        log(f"played {total} messages on {len(topics)} topics"
            + ("" if player.ok() else " (interrupted)"))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (BagError, ParameterException, NameValidationException) as exc:
        log(f"error: {one_line(exc)}")
        return 1
    finally:
        if player is not None:
            player.close()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
