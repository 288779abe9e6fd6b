"""Versioned JSON persistence of upper-level policies.

File layout (plain JSON, human-inspectable, no pickle so a policy file cannot execute code)::

    {"format": "creps_ros.upper_policy", "version": 1, "kind": "<kind>", ...fields}

Floats are written with ``repr`` precision, so a round trip is bit-exact and a loaded policy
draws the same samples for the same seed. Anything malformed (wrong header, missing or
mis-shaped field, NaN, non-PD matrix, truncated file) raises :class:`PolicyFormatError` naming
the problem.
"""

from __future__ import annotations

import json
import os
from os import PathLike
from typing import TYPE_CHECKING, Any, Self

from creps_ros.common.fileio import atomic_write_text

if TYPE_CHECKING:
    from collections.abc import Callable

FORMAT = "creps_ros.upper_policy"
VERSION = 1
KIND_LINEAR_GAUSSIAN = "linear_gaussian"
KIND_IMPORTANCE_SAMPLING = "importance_sampling"
KINDS = (KIND_LINEAR_GAUSSIAN, KIND_IMPORTANCE_SAMPLING)

__all__ = [
    "FORMAT",
    "KINDS",
    "VERSION",
    "PolicyFormatError",
    "read_policy_file",
    "write_policy_file",
]


class PolicyFormatError(ValueError):
    """A policy file or dict is not a valid ``creps_ros.upper_policy`` document."""


def header(kind: str) -> dict[str, Any]:
    """The leading fields every policy dict starts with."""
    return {"format": FORMAT, "version": VERSION, "kind": kind}


def check_header(data: Any, expected_kind: str | None = None) -> str:
    """Validate format/version/kind and return the kind.

    ``expected_kind`` is set by ``Class.from_dict`` so loading a particle policy as a Gaussian
    fails with a clear message rather than a missing-field error.
    """
    if not isinstance(data, dict):
        raise PolicyFormatError(f"policy document must be a JSON object, got {type(data).__name__}")
    fmt = data.get("format")
    if fmt != FORMAT:
        raise PolicyFormatError(f"format: expected {FORMAT!r}, got {fmt!r}")
    version = data.get("version")
    if isinstance(version, bool) or version != VERSION:
        raise PolicyFormatError(f"version: unsupported version {version!r} (supported: {VERSION})")
    kind = data.get("kind")
    if kind not in KINDS:
        raise PolicyFormatError(f"kind: unknown policy kind {kind!r} (known: {', '.join(KINDS)})")
    if expected_kind is not None and kind != expected_kind:
        raise PolicyFormatError(
            f"kind: file holds a {kind!r} policy, expected {expected_kind!r} (use load_policy)"
        )
    return kind


def require(data: dict[str, Any], name: str) -> Any:
    """``data[name]`` or a PolicyFormatError naming the missing field."""
    if name not in data:
        raise PolicyFormatError(f"{name}: missing field")
    return data[name]


def build(kind: str, factory: Callable[[], Any]) -> Any:
    """Run a constructor on decoded fields, turning its ValueErrors into PolicyFormatErrors."""
    try:
        return factory()
    except PolicyFormatError:
        raise
    except (ValueError, TypeError) as exc:
        raise PolicyFormatError(f"invalid {kind} policy: {exc}") from exc


def write_policy_file(path: str | PathLike[str], data: dict[str, Any]) -> None:
    """Atomically write ``data`` as JSON: temp file in the same directory, fsync, os.replace.

    A reader (e.g. the controller picking up a new policy) therefore sees either the old or the
    new file, never a half-written one.
    """
    atomic_write_text(path, json.dumps(data, allow_nan=False, indent=1) + "\n")


def read_policy_file(path: str | PathLike[str]) -> dict[str, Any]:
    """Parse a policy file and check its header (OSError for a missing/unreadable file)."""
    with open(path, encoding="utf-8") as fh:
        try:
            data = json.load(fh)
        except json.JSONDecodeError as exc:
            raise PolicyFormatError(
                f"{os.fspath(path)}: not valid JSON (truncated?): {exc}"
            ) from None
        except UnicodeDecodeError as exc:
            raise PolicyFormatError(f"{os.fspath(path)}: not UTF-8 text: {exc}") from None
    check_header(data)
    return data


class PolicyFile:
    """``save`` and ``load`` for a policy class with ``to_dict`` / ``from_dict``."""

    def save(self, path: str | PathLike[str]) -> None:
        """Atomically write the policy JSON (the old file or the new, never half of one)."""
        write_policy_file(path, self.to_dict())

    @classmethod
    def load(cls, path: str | PathLike[str]) -> Self:
        """Read a file written by :meth:`save`; PolicyFormatError naming the file if
        malformed."""
        data = read_policy_file(path)
        try:
            return cls.from_dict(data)
        except PolicyFormatError as exc:
            raise PolicyFormatError(f"{os.fspath(path)}: {exc}") from exc
