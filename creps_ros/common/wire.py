"""Reading data that comes from outside the process: bounded, checked, one error type.

Anything on a topic may come from any process on the DDS domain (the pip Fast DDS
has no security plugins), so a subscriber must survive every message, not only the
ones its peers send. The rules every parsing entry point follows:

* the size is checked *before* any work: :func:`parse_json` refuses text longer
  than ``max_bytes`` (UTF-8) with a length check only;
* every error parsing can raise (``ValueError`` incl. ``JSONDecodeError``,
  ``RecursionError`` for deep nesting, ``TypeError``, ``UnicodeError``,
  ``OverflowError``) becomes :class:`InputError`, the one documented error, whose
  message says why without echoing the input;
* the parsed document nests at most ``max_depth`` levels and integers have at most
  :data:`MAX_INT_DIGITS` digits, so later code (``str``, ``json.dumps``, ``float``)
  cannot recurse deeply or overflow on it;
* the shape is then checked with :func:`require_object`, :func:`bounded_str`,
  :func:`finite_float`, :func:`finite_vector` and :func:`unit_quaternion`, which
  raise the same error.

The callers (the nodes' subscription callbacks and the logic they call) catch
:class:`InputError`, log a rate-limited reason and keep going. Stdlib only: every
layer may use it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from typing import Any

#: integers in parsed JSON longer than this are refused (a float64 has 17 significant
#: digits; CPython refuses int <-> str conversions beyond 4300 digits with ValueError)
MAX_INT_DIGITS = 64

#: nesting depth allowed in parsed JSON: every document the nodes exchange has <= 3
#: (certificate -> payload -> omega)
DEFAULT_MAX_DEPTH = 8

#: longest identifier (candidate id, model id, nonce, event cause) accepted [characters]
MAX_ID_CHARS = 128

#: |norm^2 - 1| allowed for an orientation quaternion before it is refused as not a
#: rotation (within it, the quaternion is normalised)
QUATERNION_TOLERANCE = 0.1


class InputError(ValueError):
    """Data from outside the process was refused; the message says why."""


_PARSE_ERRORS = (ValueError, RecursionError, TypeError, UnicodeError, OverflowError)


def _parse_int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise InputError(f"integer with {len(text)} digits (at most {MAX_INT_DIGITS})")
    return int(text)


def _refuse_constant(name: str) -> float:
    raise InputError(f"{name} is not JSON")


def _depth(doc: object, max_depth: int) -> int:
    """Nesting depth of a parsed document (iterative: no recursion of its own)."""
    deepest, todo = 0, [(doc, 1)]
    while todo:
        node, depth = todo.pop()
        if isinstance(node, dict):
            children: Iterable[Any] = node.values()
        elif isinstance(node, list):
            children = node
        else:
            continue
        deepest = max(deepest, depth)
        if deepest > max_depth:
            return deepest
        todo.extend((child, depth + 1) for child in children)
    return deepest


def parse_json(text: object, *, max_bytes: int, what: str = "message",
               max_depth: int = DEFAULT_MAX_DEPTH) -> Any:
    """``text`` parsed as strict JSON (no NaN/Infinity), or :class:`InputError`.

    Refuses, before parsing, anything that is not a ``str`` or is longer than
    ``max_bytes`` bytes in UTF-8; after parsing, documents nested deeper than
    ``max_depth`` (a list or object is one level).
    """
    if not isinstance(text, str):
        raise InputError(f"{what} is a {type(text).__name__}, not text")
    if len(text) > max_bytes:  # a character is at least one byte: no encoding needed
        raise InputError(f"{what} has more than {max_bytes} bytes")
    try:
        size = len(text.encode("utf-8"))
    except UnicodeError as exc:
        raise InputError(f"{what} is not valid UTF-8 text") from exc
    if size > max_bytes:
        raise InputError(f"{what} has {size} bytes (at most {max_bytes})")
    try:
        doc = json.loads(text, parse_int=_parse_int, parse_constant=_refuse_constant)
    except InputError as exc:
        raise InputError(f"{what}: {exc}") from exc
    except json.JSONDecodeError as exc:
        raise InputError(f"{what} is not JSON ({exc.msg} at character {exc.pos})") from exc
    except RecursionError as exc:
        raise InputError(f"{what} nests too deeply") from exc
    except _PARSE_ERRORS as exc:
        raise InputError(f"{what} is not readable JSON ({type(exc).__name__})") from exc
    if _depth(doc, max_depth) > max_depth:
        raise InputError(f"{what} nests deeper than {max_depth} levels")
    return doc


def require_object(doc: object, keys: Iterable[str], what: str = "message") -> dict[str, Any]:
    """``doc`` if it is a JSON object holding every key in ``keys``, else InputError."""
    if not isinstance(doc, dict):
        raise InputError(f"{what} must be a JSON object, got {_kind(doc)}")
    missing = [k for k in keys if k not in doc]
    if missing:
        raise InputError(f"{what} lacks {', '.join(missing)}")
    return doc


def bounded_str(value: object, what: str, max_chars: int = MAX_ID_CHARS) -> str:
    """``value`` if it is a string of at most ``max_chars`` characters, else InputError."""
    if not isinstance(value, str):
        raise InputError(f"{what} must be a string, got {_kind(value)}")
    if len(value) > max_chars:
        raise InputError(f"{what} has {len(value)} characters (at most {max_chars})")
    return value


def finite_float(value: object, what: str) -> float:
    """``value`` as a finite float if it is a real number (not a bool), else InputError."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{what} must be a number, got {_kind(value)}")
    try:
        out = float(value)
    except OverflowError as exc:
        raise InputError(f"{what} is too large for a float") from exc
    if not math.isfinite(out):
        raise InputError(f"{what} must be finite, got {out}")
    return out


def finite_vector(value: object, n: int, what: str) -> tuple[float, ...]:
    """``value`` as ``n`` finite floats if it is a list/tuple of ``n`` numbers, else
    InputError."""
    if not isinstance(value, (list, tuple)):
        raise InputError(f"{what} must be a list of {n} numbers, got {_kind(value)}")
    if len(value) != n:
        raise InputError(f"{what} must have {n} values, got {len(value)}")
    return tuple(finite_float(v, f"{what}[{i}]") for i, v in enumerate(value))


def unit_quaternion(q: object, what: str = "quaternion",
                    tolerance: float = QUATERNION_TOLERANCE) -> tuple[float, float, float, float]:
    """A quaternion (x, y, z, w) normalised, if finite with ``|norm^2 - 1| <= tolerance``;
    else InputError (a zero, huge or non-finite quaternion is no rotation)."""
    x, y, z, w = finite_vector(q, 4, what)
    norm2 = x * x + y * y + z * z + w * w          # inf for a huge one: refused below
    if not abs(norm2 - 1.0) <= tolerance:
        raise InputError(f"{what} has norm {math.sqrt(norm2):.4g}, not a unit rotation")
    norm = math.sqrt(norm2)
    return x / norm, y / norm, z / norm, w / norm


def _kind(value: object) -> str:
    """A short description of a value's type for error messages (never its content)."""
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, list):
        return "a list"
    return type(value).__name__


__all__ = ["DEFAULT_MAX_DEPTH", "InputError", "MAX_ID_CHARS", "MAX_INT_DIGITS",
           "QUATERNION_TOLERANCE", "bounded_str", "finite_float", "finite_vector",
           "parse_json", "require_object", "unit_quaternion"]
