"""Reading the package's YAML configuration with one set of rules.

Every reader (learning settings, the demo's run, the simulator model) goes through
:func:`read_yaml` and :func:`check_value`: a missing or malformed file, an unknown key
and a value of the wrong kind are a :class:`ConfigError` that names the file and the
key. Values are never coerced: ``"false"`` is not a bool, ``20.7`` is not an int, an
integer is a float, NaN and infinities are refused.
"""

from __future__ import annotations

import math
from os import PathLike
from pathlib import Path
from typing import Any

import yaml

__all__ = ["ConfigError", "check_value", "node_parameters", "read_section", "read_yaml"]


class ConfigError(ValueError):
    """A configuration file is missing, malformed or has invalid values."""


def read_yaml(path: str | PathLike[str]) -> Any:
    """The parsed document; ConfigError for a missing file or invalid YAML."""
    path = Path(path)
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise ConfigError(f"{path}: file not found") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from exc


def check_value(where: str, raw: Any, kind: type) -> Any:
    """``raw`` if it is of ``kind`` (int, float, bool, str, list, tuple of floats); else
    ConfigError naming ``where`` (e.g. ``"config/creps.yaml: creps.epsilon"``)."""
    if kind is bool:
        if not isinstance(raw, bool):
            raise ConfigError(f"{where} must be true or false, got {raw!r}")
        return raw
    if kind is int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ConfigError(f"{where} must be an integer, got {raw!r}")
        return raw
    if kind is float:
        if isinstance(raw, bool) or not isinstance(raw, int | float) or not math.isfinite(raw):
            raise ConfigError(f"{where} must be a finite number, got {raw!r}")
        return float(raw)
    if kind is str:
        if not isinstance(raw, str):
            raise ConfigError(f"{where} must be a string, got {raw!r}")
        return raw
    if kind is tuple:  # a list of finite numbers
        if not isinstance(raw, list | tuple):
            raise ConfigError(f"{where} must be a list of numbers, got {raw!r}")
        return tuple(check_value(f"{where}[{i}]", v, float) for i, v in enumerate(raw))
    if kind is list:
        if not isinstance(raw, list):
            raise ConfigError(f"{where} must be a list, got {raw!r}")
        return raw
    raise TypeError(f"no rule for {kind!r}")


def read_section(path: str | PathLike[str], doc: Any, name: str,
                 keys: dict[str, type]) -> dict[str, Any]:
    """Section ``name`` of ``doc`` with exactly ``keys``, each checked by
    :func:`check_value`; ConfigError for a missing section or key, or an unknown key."""
    if not isinstance(doc, dict) or not isinstance(doc.get(name), dict):
        raise ConfigError(f"{path}: expected a mapping with a '{name}:' section")
    section = doc[name]
    unknown = set(section) - set(keys)
    if unknown:
        raise ConfigError(f"{path}: unknown keys in '{name}': {sorted(unknown)}")
    missing = set(keys) - set(section)
    if missing:
        raise ConfigError(f"{path}: missing keys in '{name}': {sorted(missing)}")
    return {key: check_value(f"{path}: {name}.{key}", section[key], kind)
            for key, kind in keys.items()}


def node_parameters(doc: Any, node: str, where: str = "") -> dict[str, Any]:
    """The ``ros__parameters`` a ROS 2 parameter file ``doc`` gives the node named ``node``
    in any namespace: the sections keyed ``/**``, ``/**/node`` and ``node`` (in that order,
    later ones winning, as rcl reads them for a node outside any namespace); ConfigError
    naming ``where`` if there is none."""
    if not isinstance(doc, dict):
        raise ConfigError(f"{where or 'parameter file'}: expected a mapping of node names")
    out: dict[str, Any] = {}
    found = False
    for key in ("/**", f"/**/{node}", node, f"/{node}"):
        section = doc.get(key)
        if isinstance(section, dict) and isinstance(section.get("ros__parameters"), dict):
            out.update(section["ros__parameters"])
            found = True
    if not found:
        raise ConfigError(f"{where or 'parameter file'}: no ros__parameters for {node!r} "
                          f"(keys: {', '.join(map(str, doc))})")
    return out
