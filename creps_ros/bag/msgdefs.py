"""Message definitions and type hashes from the installed interface packages, without rclpy.

rosbag2 stores, per topic, the complete ``ros2msg`` definition: the top-level ``.msg`` text,
then every type it uses (recursively, each once), each preceded by a line of 80 ``=`` and a
line ``MSG: pkg/Type`` (:func:`full_definition` builds exactly that, in rosbag2's order), and
the RIHS01 type description hash from the ``.json`` file rosidl installs next to the
``.msg`` (:func:`type_hash`).
"""

from __future__ import annotations

import json
import os
import re
import sys
from functools import lru_cache
from pathlib import Path

DELIMITER = "=" * 80 + "\n"
PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring"})
# a field or constant line starts with its type (the same expression rosbag2 uses)
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_ACTION_PART = re.compile(r"^([A-Za-z][A-Za-z0-9]*)_(Goal|Result|Feedback|FeedbackMessage)$")
_ACTION_SEPARATOR = re.compile(r"^---[ \t]*$", re.MULTILINE)
_TYPE_NAME = re.compile(r"^([a-zA-Z][a-zA-Z0-9_]*)/(?:(msg|srv|action)/)?([a-zA-Z][a-zA-Z0-9_]*)$")


class DefinitionNotFound(LookupError):
    """No ``.msg`` file for a type in this environment."""


def split_type(name: str) -> tuple[str, str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> (pkg, "msg", Type); ValueError otherwise."""
    m = _TYPE_NAME.match(name)
    if not m:
        raise ValueError(f"not a ROS 2 type name: {name!r} (expected pkg/msg/Type)")
    return m.group(1), m.group(2) or "msg", m.group(3)


def normalize_type(name: str) -> str:
    """``pkg/Type`` -> ``pkg/msg/Type`` (unchanged if already qualified)."""
    pkg, ns, typ = split_type(name)
    return f"{pkg}/{ns}/{typ}"


def share_dirs() -> list[Path]:
    """Install prefixes' ``share`` directories: AMENT_PREFIX_PATH first, then this Python
    environment (pip-installed ROS puts interface packages under ``sys.prefix/share``)."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes += [sys.prefix, sys.base_prefix]
    out: list[Path] = []
    for p in prefixes:
        d = Path(p) / "share"
        if d.is_dir() and d not in out:
            out.append(d)
    return out


@lru_cache(maxsize=512)
def _interface_file(pkg: str, ns: str, typ: str, ext: str) -> Path | None:
    for share in share_dirs():
        f = share / pkg / ns / f"{typ}{ext}"
        if f.is_file():
            return f
    return None


def _action_part_text(pkg: str, typ: str) -> str | None:
    """The text of one part of an installed action (``Fibonacci_Goal``, ``_Result``,
    ``_Feedback``, or ``_FeedbackMessage``, the type of its ``_action/feedback`` topic), as
    rosidl defines it: a section of the ``.action`` file, or the goal id and the feedback."""
    m = _ACTION_PART.match(typ)
    if m is None:
        return None
    f = _interface_file(pkg, "action", m.group(1), ".action")
    if f is None:
        return None
    sections = _ACTION_SEPARATOR.split(f.read_text(encoding="utf-8"))
    if len(sections) != 3:
        raise ValueError(f"{f} does not have three sections (goal, result, feedback)")
    part = m.group(2)
    if part == "FeedbackMessage":
        return (f"unique_identifier_msgs/UUID goal_id\n"
                f"{pkg}/action/{m.group(1)}_Feedback feedback\n")
    return sections[("Goal", "Result", "Feedback").index(part)].strip("\n") + "\n"


def msg_text(name: str) -> str:
    """The installed ``.msg`` text of a type, or of an action's part (``DefinitionNotFound``
    if absent)."""
    pkg, ns, typ = split_type(name)
    f = _interface_file(pkg, ns, typ, ".msg")
    if f is not None:
        return f.read_text(encoding="utf-8")
    text = _action_part_text(pkg, typ) if ns in ("action", "msg") else None
    if text is None:
        raise DefinitionNotFound(f"no definition for {pkg}/{ns}/{typ} in this environment")
    return text


def dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a ``.msg`` text as written (``pkg/Type``), sorted."""
    deps = set()
    for m in _FIELD_TYPE.finditer(text):
        t = m.group(1)
        if t in PRIMITIVES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)


@lru_cache(maxsize=256)
def full_definition(name: str) -> str:
    """The complete ``ros2msg`` definition rosbag2 writes as the MCAP schema of ``name``."""
    seen: set[str] = set()

    def append(type_name: str, depth: int) -> str:
        if depth <= 0:
            raise ValueError(f"definition of {name} nests too deeply")
        text = msg_text(type_name)
        out = text
        for dep in dependencies(text, split_type(type_name)[0]):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + DELIMITER + f"MSG: {dep}\n" + append(dep, depth - 1)
        return out

    return append(name, 50)


@lru_cache(maxsize=256)
def type_hash(name: str) -> str:
    """RIHS01 hash of the installed type description, or "" when not available."""
    try:
        pkg, ns, typ = split_type(name)
    except ValueError:
        return ""
    f = _interface_file(pkg, ns, typ, ".json")
    action = _ACTION_PART.match(typ) if ns == "action" else None
    if f is None and action is not None:     # an action's parts are in the action's file
        f = _interface_file(pkg, ns, action.group(1), ".json")
    if f is None:
        return ""
    try:
        doc = json.loads(f.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return ""
    want = f"{pkg}/{ns}/{typ}"
    for entry in doc.get("type_hashes", []):
        if entry.get("type_name") == want:
            return str(entry.get("hash_string", ""))
    return ""


def available(name: str) -> bool:
    """Whether the type's definition is installed (not whether Python bindings import)."""
    try:
        msg_text(name)
    except (ValueError, OSError, DefinitionNotFound):
        return False
    return True
