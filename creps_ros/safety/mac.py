"""The one home of the package's message authentication: HMAC-SHA256 over canonical JSON.

The learner's candidates, the gate's verdicts (:mod:`creps_ros.safety.signing`) and the
gate's certificates (:mod:`creps_ros.safety.certificate`) are all signed as
:func:`mac_of` a payload dict and checked with :func:`mac_matches` (constant time). A MAC
on the wire is :data:`MAC_HEX`: 64 lowercase hex digits.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import re

import numpy as np

__all__ = ["MAC_HEX", "as_list", "canonical", "mac_matches", "mac_of"]

#: a MAC as it travels: 64 lowercase hex digits
MAC_HEX = re.compile(r"[0-9a-f]{64}")


def canonical(payload: dict) -> bytes:
    """The payload's canonical bytes: JSON with sorted keys and no spaces."""
    return json.dumps(payload, sort_keys=True, separators=(",", ":")).encode()


def mac_of(key: bytes, payload: dict) -> str:
    """HMAC-SHA256 of the payload's canonical form, as 64 hex digits."""
    return hmac.new(key, canonical(payload), hashlib.sha256).hexdigest()


def mac_matches(key: bytes, payload: dict, mac: str) -> bool:
    """Whether ``mac`` is the payload's MAC under ``key`` (constant-time comparison)."""
    return hmac.compare_digest(mac_of(key, payload), mac)


def as_list(values: object) -> object:
    """A sequence of a message (list, tuple, numpy array, array.array) as a list; anything
    else as it is (the caller's checks refuse it)."""
    if isinstance(values, (list, tuple)):
        return list(values)
    if isinstance(values, np.ndarray) and values.ndim == 1:
        return [float(v) for v in values]
    if type(values).__name__ == "array" and hasattr(values, "typecode"):
        return list(values)
    return values
