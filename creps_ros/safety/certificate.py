"""Authenticated certificates for gate-approved flipper policies.

Fast DDS from the pip wheels has no DDS security, so anyone on the network can
publish on any topic. The safety gate therefore signs what it approves and the
flipper controller activates only policies whose certificate verifies:

* HMAC-SHA256 over a canonical JSON payload: the 6 policy parameters (exact,
  as ``float.hex``), the verdict, candidate id, issue and expiry times, a random
  nonce and the id of the simulator model that certified it;
* a shared key in a file readable by its owner only (checked on load);
* expiry (a certificate is valid for a bounded time) and replay protection (each
  nonce is accepted once; remembered until it expires, so memory stays bounded).
  The memory lives in the process unless the verifier is given a ``nonce_file``: then
  the nonces still valid are written there (atomically) before a certificate is
  accepted and read back on start, so a certificate captured before a restart is
  refused after it too;
* a clock that steps (an NTP correction, a wrong RTC at boot, ``/clock`` moved forward
  and back): nonces are pruned by the clock, so after a step forward and back a pruned
  nonce would be new again. The verifier also keeps the newest ``issued_at`` it accepted
  (in the nonce file too) and refuses a certificate issued before it: a gate issues in
  time order, so only a replay is older. What it assumes of the clock: that the gate's and
  the controller's advance together; after a step back, genuine certificates are refused
  (the safe pose holds) until the clock passes the newest accepted issue time again.

Two forms carry the same signed payload. On the topic (``certified_policy``,
creps_ros_interfaces/Certificate) it is the fields themselves, :class:`SignedCertificate`
here (the nodes convert it to and from the message, :mod:`creps_ros.nodes.safety_messages`);
in files (a bag audit, tests) the JSON wire form ``{"payload": {...}, "mac": "<hex>"}``
(:func:`issue`). Either way the MAC covers the canonical JSON of the payload
(:meth:`Certificate.payload`: sorted keys, floats as ``float.hex``), so a float64
field that round-trips exactly through the message gives the same MAC. Times are
seconds in whatever clock both sides share (ROS time, sim time included), passed in
explicitly.

Anyone may publish a certificate, so :meth:`CertificateVerifier.verify` raises
:class:`CertificateError` for *every* input it does not accept and nothing else. The
fields form: ``format``/``version`` must be this module's, ``omega`` 6 finite numbers,
the times finite, every string at most :data:`~creps_ros.common.wire.MAX_ID_CHARS`
characters and the MAC 64 lowercase hex digits, all checked before the MAC is
computed. The JSON form: text over :data:`MAX_CERTIFICATE_BYTES` is refused before
parsing, the JSON is read by :func:`creps_ros.common.wire.parse_json` (depth and
integer size bounded), the MAC must be 64 lowercase hex digits, and the payload's
fields are type-checked.
"""

from __future__ import annotations

import json
import math
import os
import secrets
import stat
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from creps_ros.common.fileio import atomic_write_text
from creps_ros.common.wire import (
    InputError,
    bounded_str,
    finite_float,
    finite_vector,
    parse_json,
    require_object,
)
from creps_ros.core.flipper_policy import N_PARAMS, validate_omega
from creps_ros.safety.mac import MAC_HEX, as_list, mac_matches, mac_of

FORMAT = "creps_ros.certificate"
VERSION = 1
MIN_KEY_BYTES = 32
#: longest certificate accepted on the wire [bytes]; a real one is ~500-700 B
MAX_CERTIFICATE_BYTES = 4096


class CertificateError(ValueError):
    """A certificate was rejected; ``reason`` is a short machine-readable code."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


class KeyFileError(RuntimeError):
    """The key file is missing, too short or readable by others."""


class NonceFileError(ValueError):
    """The nonce file cannot be read as one this module wrote."""


NONCE_FORMAT = "creps_ros.seen_nonces"


# ----------------------------------------------------------------------------- keys


def generate_key_file(path: str | Path) -> Path:
    """Create a new random key file with mode 0600 (fails if it exists)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(secrets.token_hex(MIN_KEY_BYTES) + "\n")
    return path


#: a key file is a hex line: anything longer is not one
MAX_KEY_FILE_BYTES = 4096


def _read_bounded(path: Path, limit: int) -> bytes:
    """At most ``limit`` + 1 bytes of ``path``, opened without blocking (a FIFO put in a
    file's place must not hang the reader) and without following a symlink swapped in
    after the caller's check."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOFOLLOW", 0))
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OSError(f"{path} is not a regular file")
        chunks, left = [], limit + 1
        while left > 0:
            chunk = os.read(fd, min(left, 1 << 16))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
        return b"".join(chunks)
    finally:
        os.close(fd)


def load_key(path: str | Path) -> bytes:
    """Read a hex key; refuse files that group or others may read or write."""
    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError as exc:
        raise KeyFileError(f"certificate key file not found: {path}") from exc
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f"certificate key {path} is not a regular file")
    if st.st_mode & 0o077:
        raise KeyFileError(
            f"certificate key {path} has mode {stat.S_IMODE(st.st_mode):04o}; it must be "
            f"readable by its owner only (chmod 600 {path})")
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        raise KeyFileError(f"certificate key {path} is not owned by this user")
    if not st.st_mode & stat.S_IRUSR:   # root reads a mode-000 file all the same
        raise KeyFileError(f"certificate key {path} has mode {stat.S_IMODE(st.st_mode):04o}; "
                           f"its owner must be able to read it (chmod 600 {path})")
    if st.st_size > MAX_KEY_FILE_BYTES:
        raise KeyFileError(f"certificate key {path} has {st.st_size} bytes, more than a key "
                           f"file holds ({MAX_KEY_FILE_BYTES})")
    try:
        text = _read_bounded(path, MAX_KEY_FILE_BYTES).decode("ascii").strip()
        key = bytes.fromhex(text)
    except (UnicodeDecodeError, ValueError) as exc:
        raise KeyFileError(f"certificate key {path} is not hex text") from exc
    except OSError as exc:
        raise KeyFileError(f"certificate key {path} cannot be read ({exc})") from exc
    if len(key) < MIN_KEY_BYTES:
        raise KeyFileError(f"certificate key {path} has {len(key)} bytes, need >= "
                           f"{MIN_KEY_BYTES}")
    return key


# ----------------------------------------------------------------------------- payload


@dataclass(frozen=True)
class Certificate:
    """What the gate vouches for."""

    omega: tuple[float, ...]
    verdict: str
    candidate_id: str
    issued_at: float
    expires_at: float
    nonce: str
    model_id: str

    def payload(self) -> dict:
        return {
            "format": FORMAT, "version": VERSION,
            "omega": [float(v).hex() for v in self.omega],
            "verdict": self.verdict, "candidate_id": self.candidate_id,
            "issued_at": float(self.issued_at).hex(), "expires_at": float(self.expires_at).hex(),
            "nonce": self.nonce, "model_id": self.model_id,
        }

    @property
    def omega_array(self) -> np.ndarray:
        return np.array(self.omega, dtype=float)


@dataclass(frozen=True)
class SignedCertificate:
    """A certificate as its fields (the Certificate message's): the payload and its MAC.

    Built from a message it holds whatever the sender put there: nothing is checked
    until :meth:`CertificateVerifier.verify`."""

    format: object
    version: object
    omega: object
    verdict: object
    candidate_id: object
    issued_at: object
    expires_at: object
    nonce: object
    model_id: object
    mac: object

    @classmethod
    def of(cls, cert: Certificate, mac: str) -> SignedCertificate:
        return cls(FORMAT, VERSION, tuple(cert.omega), cert.verdict, cert.candidate_id,
                   cert.issued_at, cert.expires_at, cert.nonce, cert.model_id, mac)

    def certificate(self) -> Certificate:
        """The payload, checked field by field (CertificateError "malformed" otherwise)."""
        try:
            if self.format != FORMAT or self.version != VERSION:
                raise CertificateError("malformed", "unknown format/version")
            return Certificate(
                omega=finite_vector(as_list(self.omega), N_PARAMS, "omega"),
                verdict=bounded_str(self.verdict, "verdict"),
                candidate_id=bounded_str(self.candidate_id, "candidate_id"),
                issued_at=finite_float(self.issued_at, "issued_at"),
                expires_at=finite_float(self.expires_at, "expires_at"),
                nonce=bounded_str(self.nonce, "nonce"),
                model_id=bounded_str(self.model_id, "model_id"))
        except InputError as exc:
            raise CertificateError("malformed", f"bad payload field: {exc}") from exc

    def wire(self) -> str:
        """The JSON wire form of a valid certificate (CertificateError otherwise)."""
        return json.dumps({"payload": self.certificate().payload(), "mac": self.mac},
                          sort_keys=True)

    def as_dict(self) -> dict:
        """The fields as JSON-able values (floats as numbers: JSON keeps them exact)."""
        return {"format": self.format, "version": self.version,
                "omega": list(as_list(self.omega)), "verdict": self.verdict,
                "candidate_id": self.candidate_id, "issued_at": self.issued_at,
                "expires_at": self.expires_at, "nonce": self.nonce,
                "model_id": self.model_id, "mac": self.mac}

    @classmethod
    def from_dict(cls, doc: dict) -> SignedCertificate:
        """The inverse of :meth:`as_dict` (missing fields: None, refused by verify)."""
        values = {name: doc.get(name) for name in _SIGNED_FIELDS}
        if isinstance(values["omega"], list):
            values["omega"] = tuple(values["omega"])
        return cls(**values)


_SIGNED_FIELDS = ("format", "version", "omega", "verdict", "candidate_id", "issued_at",
                  "expires_at", "nonce", "model_id", "mac")


def issue_certificate(key: bytes, omega: object, *, candidate_id: str, now: float,
                      validity_s: float, model_id: str,
                      verdict: str = "safe") -> SignedCertificate:
    """Sign a certificate for ``omega``; returns its fields."""
    arr = validate_omega(omega)
    if not validity_s > 0:
        raise ValueError(f"validity_s must be > 0, got {validity_s}")
    cert = Certificate(omega=tuple(float(v) for v in arr), verdict=verdict,
                       candidate_id=str(candidate_id), issued_at=float(now),
                       expires_at=float(now) + float(validity_s),
                       nonce=secrets.token_hex(16), model_id=str(model_id))
    return SignedCertificate.of(cert, mac_of(key, cert.payload()))


def issue(key: bytes, omega: object, *, candidate_id: str, now: float, validity_s: float,
          model_id: str, verdict: str = "safe") -> str:
    """Sign a certificate for ``omega``; returns the JSON wire string."""
    return issue_certificate(key, omega, candidate_id=candidate_id, now=now,
                             validity_s=validity_s, model_id=model_id,
                             verdict=verdict).wire()


def _hex_float(value: object, what: str) -> float:
    if not isinstance(value, str) or len(value) > 64:
        raise CertificateError("malformed", f"{what} must be a hex float string")
    try:
        out = float.fromhex(value)
    except (ValueError, OverflowError) as exc:
        raise CertificateError("malformed", f"{what} is not a hex float") from exc
    if not np.isfinite(out):
        raise CertificateError("malformed", f"{what} must be finite")
    return out


def _parse(payload: dict) -> Certificate:
    try:
        require_object(payload, ("format", "version", "omega", "verdict", "candidate_id",
                                 "issued_at", "expires_at", "nonce", "model_id"), "payload")
        if payload["format"] != FORMAT or payload["version"] != VERSION:
            raise CertificateError("malformed", "unknown format/version")
        raw_omega = payload["omega"]
        if not isinstance(raw_omega, list) or len(raw_omega) != N_PARAMS:
            raise CertificateError("malformed", f"omega must be {N_PARAMS} values")
        omega = tuple(_hex_float(v, "omega") for v in raw_omega)
        return Certificate(
            omega=omega, verdict=bounded_str(payload["verdict"], "verdict"),
            candidate_id=bounded_str(payload["candidate_id"], "candidate_id"),
            issued_at=_hex_float(payload["issued_at"], "issued_at"),
            expires_at=_hex_float(payload["expires_at"], "expires_at"),
            nonce=bounded_str(payload["nonce"], "nonce"),
            model_id=bounded_str(payload["model_id"], "model_id"))
    except InputError as exc:
        raise CertificateError("malformed", f"bad payload field: {exc}") from exc


class CertificateVerifier:
    """Checks MAC, verdict, validity window and replay; remembers accepted nonces.

    ``max_clock_skew_s`` tolerates a gate clock slightly ahead of ours. With
    ``nonce_file``, the accepted nonces (with their certificates' expiry) are persisted
    there, written with :func:`~creps_ros.common.fileio.atomic_write_text` before
    :meth:`verify` returns a certificate, and loaded on construction; entries are dropped
    once their certificate has expired. A file that exists but cannot be read raises
    :class:`NonceFileError` (naming it): starting with an empty memory would accept every
    captured certificate still valid. A write that fails refuses the certificate
    (``CertificateError("nonce_store", ...)``): accepting it unrecorded would let it be
    replayed after a restart.
    """

    def __init__(self, key: bytes, max_clock_skew_s: float = 1.0,
                 max_validity_s: float = 3600.0,
                 nonce_file: str | os.PathLike[str] | None = None) -> None:
        if len(key) < MIN_KEY_BYTES:
            raise ValueError(f"key must have >= {MIN_KEY_BYTES} bytes")
        self._key = key
        self.max_clock_skew_s = float(max_clock_skew_s)
        self.max_validity_s = float(max_validity_s)
        self.nonce_file = Path(nonce_file) if nonce_file is not None else None
        self._seen: dict[str, float] = {}  # nonce -> expiry
        #: the newest issued_at accepted (-inf: none): an older certificate is a replay
        self.newest_issued = -math.inf
        if self.nonce_file is not None:
            self._seen, self.newest_issued = _read_nonces(self.nonce_file)

    def verify(self, wire: object, now: float) -> Certificate:
        """Return the certificate or raise CertificateError with the reason (for any
        input whatsoever: see the module docstring). ``wire`` is a
        :class:`SignedCertificate` (the message's fields) or the JSON wire form."""
        if isinstance(wire, SignedCertificate):
            cert = wire.certificate()        # every field checked before the MAC
            mac = wire.mac
            if not isinstance(mac, str) or not MAC_HEX.fullmatch(mac):
                raise CertificateError("malformed",
                                       "not a certificate: mac must be 64 lowercase hex digits")
            if not mac_matches(self._key, cert.payload(), mac):
                raise CertificateError("bad_mac",
                                       "signature does not match (forged or tampered)")
            return self._accept(cert, now)
        try:
            doc = require_object(parse_json(wire, max_bytes=MAX_CERTIFICATE_BYTES,
                                            what="certificate"), ("payload", "mac"),
                                 "certificate")
            payload, mac = doc["payload"], doc["mac"]
            if not isinstance(payload, dict) or not isinstance(mac, str):
                raise InputError("payload must be an object and mac a string")
            if not MAC_HEX.fullmatch(mac):
                raise InputError("mac must be 64 lowercase hex digits")
        except InputError as exc:
            raise CertificateError("malformed", f"not a certificate: {exc}") from exc
        if not mac_matches(self._key, payload, mac):
            raise CertificateError("bad_mac", "signature does not match (forged or tampered)")
        return self._accept(_parse(payload), now)

    def _accept(self, cert: Certificate, now: float) -> Certificate:
        """The checks after the MAC: verdict, validity window, expiry, replay."""
        if cert.verdict != "safe":
            raise CertificateError("not_safe", f"verdict is {cert.verdict!r}")
        if cert.expires_at - cert.issued_at > self.max_validity_s:
            raise CertificateError("malformed", "validity window longer than allowed")
        if now > cert.expires_at:
            raise CertificateError("expired", f"expired {now - cert.expires_at:.3f} s ago")
        if cert.issued_at > now + self.max_clock_skew_s:
            raise CertificateError("not_yet_valid",
                                   f"issued {cert.issued_at - now:.3f} s in the future")
        self._prune(now)
        if cert.nonce in self._seen:
            raise CertificateError("replayed", f"nonce {cert.nonce[:8]}... already used")
        if cert.issued_at < self.newest_issued:
            raise CertificateError(
                "replayed", f"issued {self.newest_issued - cert.issued_at:.3f} s before the "
                f"newest certificate accepted (a gate issues in time order: a replay, or "
                f"this clock stepped back)")
        newest = max(self.newest_issued, cert.issued_at)
        if self.nonce_file is not None:
            try:
                _write_nonces(self.nonce_file, {**self._seen, cert.nonce: cert.expires_at},
                              newest)
            except OSError as exc:
                raise CertificateError(
                    "nonce_store", f"cannot record the nonce in {self.nonce_file} "
                    f"({exc.strerror or exc}); refused so that it cannot be replayed later"
                ) from exc
        self._seen[cert.nonce] = cert.expires_at
        self.newest_issued = newest
        return cert

    def _prune(self, now: float) -> None:
        for nonce in [n for n, exp in self._seen.items() if exp < now]:
            del self._seen[nonce]

    @property
    def remembered(self) -> int:
        return len(self._seen)


#: most nonces a nonce file may hold (a certificate per candidate, each valid <= 1 h)
MAX_NONCES = 100_000
_NONCE_FILE_HINT = ("delete it only if no certificate issued in the last validity period "
                    "(certificate_validity of the gate) can be replayed")


def _read_nonces(path: Path) -> tuple[dict[str, float], float]:
    """The nonce -> expiry map of ``path`` and the newest issue time accepted; empty and
    -inf if the file does not exist. Checked before it is read: a regular file of at most
    the size a full store takes (a FIFO or a link to /dev/zero is refused, not read)."""
    limit = MAX_NONCES * 128
    try:
        st = path.stat()
    except FileNotFoundError:
        return {}, -math.inf
    except OSError as exc:
        raise NonceFileError(f"nonce file {path} cannot be read ({exc}); "
                             f"{_NONCE_FILE_HINT}") from exc
    if not stat.S_ISREG(st.st_mode) or st.st_size > limit:
        raise NonceFileError(f"nonce file {path} is not a regular file of at most {limit} "
                             f"bytes; {_NONCE_FILE_HINT}")
    try:
        text = _read_bounded(path, limit).decode("utf-8")
    except (OSError, UnicodeError) as exc:
        raise NonceFileError(f"nonce file {path} cannot be read ({exc}); "
                             f"{_NONCE_FILE_HINT}") from exc
    try:
        doc = require_object(parse_json(text, max_bytes=MAX_NONCES * 128, what="nonce file"),
                             ("format", "version", "nonces"), "nonce file")
        if doc["format"] != NONCE_FORMAT or doc["version"] != VERSION:
            raise InputError("unknown format/version")
        raw = doc["nonces"]
        if not isinstance(raw, dict) or len(raw) > MAX_NONCES:
            raise InputError(f"nonces must be an object of at most {MAX_NONCES} entries")
        seen = {bounded_str(n, "nonce"): _hex_float(exp, "expiry") for n, exp in raw.items()}
        newest = doc.get("newest_issued_at")   # absent in files of older versions
        return seen, (-math.inf if newest is None else _hex_float(newest, "newest_issued_at"))
    except (InputError, CertificateError) as exc:
        raise NonceFileError(f"nonce file {path} is not one this verifier wrote ({exc}); "
                             f"{_NONCE_FILE_HINT}") from exc


def _write_nonces(path: Path, seen: dict[str, float], newest_issued: float) -> None:
    if len(seen) > MAX_NONCES:
        raise OSError(f"more than {MAX_NONCES} unexpired nonces")
    atomic_write_text(path, json.dumps({
        "format": NONCE_FORMAT, "version": VERSION,
        "nonces": {n: float(exp).hex() for n, exp in seen.items()},
        "newest_issued_at": float(newest_issued).hex()}, sort_keys=True))
