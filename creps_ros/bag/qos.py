"""QoS profiles as rosbag2 stores them (metadata version 9: enum names, sec/nsec times).

A profile is a plain dict::

    {"history": "keep_last", "depth": 10, "reliability": "reliable",
     "durability": "volatile", "deadline": {"sec": 9223372036, "nsec": 854775807}, ...}

``metadata.yaml`` holds a list of these per topic; the MCAP channel metadata key
``offered_qos_profiles`` holds the same list as a YAML string. Version 8 bags used the
integer enum values; :func:`parse_profiles` reads both.
"""

from __future__ import annotations

from typing import Any

import yaml

INFINITE_NS = 2**63 - 1
HISTORY = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}
RELIABILITY = {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown",
               4: "best_available"}
DURABILITY = {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown",
              4: "best_available"}
LIVELINESS = {0: "system_default", 1: "automatic", 2: "manual_by_node", 3: "manual_by_topic",
              4: "unknown", 5: "best_available"}
_KEYS = ("history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
         "liveliness_lease_duration", "avoid_ros_namespace_conventions")


def _time(ns: int) -> dict[str, int]:
    ns = int(ns)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def time_ns(t: dict[str, int]) -> int:
    return int(t["sec"]) * 1_000_000_000 + int(t["nsec"])


def make_profile(history: int = 1, depth: int = 10, reliability: int = 1, durability: int = 2,
                 deadline_ns: int = INFINITE_NS, lifespan_ns: int = INFINITE_NS,
                 liveliness: int = 1, liveliness_lease_ns: int = INFINITE_NS,
                 avoid_ros_namespace_conventions: bool = False) -> dict[str, Any]:
    """A profile dict from the integer enum values rmw/rclpy use."""
    return {
        "history": HISTORY.get(int(history), "unknown"), "depth": int(depth),
        "reliability": RELIABILITY.get(int(reliability), "unknown"),
        "durability": DURABILITY.get(int(durability), "unknown"),
        "deadline": _time(deadline_ns), "lifespan": _time(lifespan_ns),
        "liveliness": LIVELINESS.get(int(liveliness), "unknown"),
        "liveliness_lease_duration": _time(liveliness_lease_ns),
        "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions)}


def _name(value: Any, table: dict[int, str]) -> str:
    if isinstance(value, bool):
        return "unknown"
    if isinstance(value, int):
        return table.get(value, "unknown")
    text = str(value).lower()
    return text if text in table.values() else "unknown"


def normalize(profile: dict[str, Any]) -> dict[str, Any]:
    """Any stored profile (v8 integers or v9 names, missing keys) -> v9 dict."""
    def t(key: str) -> dict[str, int]:
        v = profile.get(key) or {"sec": INFINITE_NS // 10**9, "nsec": INFINITE_NS % 10**9}
        return {"sec": int(v.get("sec", 0)), "nsec": int(v.get("nsec", 0))}

    return {
        "history": _name(profile.get("history", 1), HISTORY),
        "depth": int(profile.get("depth", 0)),
        "reliability": _name(profile.get("reliability", 1), RELIABILITY),
        "durability": _name(profile.get("durability", 2), DURABILITY),
        "deadline": t("deadline"), "lifespan": t("lifespan"),
        "liveliness": _name(profile.get("liveliness", 1), LIVELINESS),
        "liveliness_lease_duration": t("liveliness_lease_duration"),
        "avoid_ros_namespace_conventions": bool(profile.get("avoid_ros_namespace_conventions",
                                                            False))}


def dump_profiles(profiles: list[dict[str, Any]]) -> str:
    """The YAML string rosbag2 puts in the MCAP channel metadata."""
    if not profiles:
        return ""
    ordered = [{k: normalize(p)[k] for k in _KEYS} for p in profiles]
    return yaml.safe_dump(ordered, sort_keys=False, default_flow_style=False).strip()


def parse_profiles(value: str | list | None) -> list[dict[str, Any]]:
    """A YAML string or a list (as found in metadata.yaml) -> list of v9 dicts; [] if empty
    or unreadable."""
    if not value:
        return []
    if isinstance(value, str):
        try:
            value = yaml.safe_load(value)
        except yaml.YAMLError:
            return []
    if not isinstance(value, list):
        return []
    return [normalize(p) for p in value if isinstance(p, dict)]


def adapted(profiles: list[dict[str, Any]], depth: int) -> dict[str, Any]:
    """One profile compatible with all offered ones (rosbag2's rule): reliable only if every
    publisher is reliable, transient_local only if every publisher is; keep_last ``depth``.
    No profiles at all (a bag from a writer that stores none): reliable, volatile."""
    reliable = all(p["reliability"] == "reliable" for p in profiles)
    latched = bool(profiles) and all(p["durability"] == "transient_local" for p in profiles)
    return {"history": "keep_last", "depth": int(depth),
            "reliability": "reliable" if reliable else "best_effort",
            "durability": "transient_local" if latched else "volatile"}
