"""Seeded message fuzzing for the fault campaign (:mod:`test.faults`): random and
mutated-valid messages for every subscriber and goal, each draw from one
``numpy.random.Generator``."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

#: floats every numeric field is tried with
SPECIAL = [math.nan, math.inf, -math.inf, 1e308, -1e308, 1e200, -1e200, 5e-324, 0.0, -0.0,
           1.0, -1.0, 1e-300, 2.0**63, -(2.0**63)]


class Fuzzer:
    """Hostile messages from one seeded Generator: random, and mutations of valid ones."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def chance(self, p: float) -> bool:
        return bool(self.rng.random() < p)

    def pick(self, seq: list | tuple) -> Any:
        return seq[int(self.rng.integers(len(seq)))]

    def num(self) -> float:
        r = self.rng.random()
        if r < 0.4:
            return self.pick(SPECIAL)
        if r < 0.7:
            return float(self.rng.normal() * 10.0 ** self.rng.uniform(-5, 300))
        return float(self.rng.normal())

    def text(self, huge: int = 200_000) -> str:
        """Empty, long (over 4096 characters, under ``huge``; just under ``huge`` if that
        is smaller), non-ASCII, any bytes, or printable ASCII."""
        r = self.rng.random()
        if r < 0.15:
            return ""
        if r < 0.2:
            return "a" * int(self.rng.integers(min(4097, huge - 1), huge))
        if r < 0.45:
            cps = self.rng.integers(0x80, 0x2FFFF, int(self.rng.integers(1, 200)))
            return "".join(chr(int(c)) for c in cps if not 0xD800 <= c <= 0xDFFF)
        if r < 0.7:
            return bytes(self.rng.integers(0, 256, int(self.rng.integers(1, 300)),
                                           dtype=np.uint8)).decode("latin-1")
        return "".join(chr(int(c)) for c in self.rng.integers(32, 127,
                                                               int(self.rng.integers(1, 80))))

    def json_value(self, depth: int = 0) -> Any:
        r = self.rng.random()
        if depth > 4 or r < 0.5:
            return self.pick([None, True, False, self.num(), int(self.rng.integers(-9, 9)),
                              10 ** int(self.rng.integers(20, 400)), self.text(5000)])
        if r < 0.75:
            return [self.json_value(depth + 1) for _ in range(int(self.rng.integers(0, 7)))]
        return {self.text(20) if self.chance(0.3) else f"k{i}": self.json_value(depth + 1)
                for i in range(int(self.rng.integers(0, 6)))}

    def json_text(self, valid: dict[str, Any] | None) -> str:
        """A string for a JSON subscriber; with ``valid``, half are mutations of it."""
        if valid is not None and self.chance(0.5):
            return self.mutate(valid)
        r = self.rng.random()
        if r < 0.1:
            n = int(self.rng.choice([10, 100, 1000, 10_000, 100_000]))
            return "[" * n + "]" * n if self.chance(0.5) else '{"a":' * n + "1" + "}" * n
        if r < 0.17:
            return '{"x": ' + "9" * int(self.rng.integers(65, 6000)) + "}"
        if r < 0.45:
            return self.text()
        try:
            return json.dumps(self.json_value())
        except (ValueError, RecursionError):
            return "{}"

    def mutate(self, valid: dict[str, Any]) -> str:
        doc = json.loads(json.dumps(valid))
        target = doc
        # certificates nest their fields in "payload"
        if isinstance(doc.get("payload"), dict) and self.chance(0.6):
            target = doc["payload"]
        keys = sorted(target)
        r = self.rng.random()
        k = self.pick(keys)
        if r < 0.35:
            target[k] = self.json_value()                       # wrong type / value
        elif r < 0.5:
            del target[k]
        elif r < 0.6:
            target[self.text(30)] = self.json_value()            # unknown key
        elif r < 0.75 and isinstance(target[k], list) and target[k]:
            lst = target[k]
            lst[int(self.rng.integers(len(lst)))] = self.pick(
                [self.num(), self.text(100), None, [], float.hex(self.num())])
            if self.chance(0.3):
                lst.append(self.num()) if self.chance(0.5) else lst.pop()
        elif r < 0.85:
            target[k] = self.text(9000)                          # empty / huge / non-ASCII
        else:
            text = json.dumps(doc)                               # cut short
            return text[: int(self.rng.integers(0, len(text)))]
        try:
            return json.dumps(doc)
        except (ValueError, RecursionError):
            return "{}"

    # ------------------------------------------------------------ ROS messages

    def quaternion(self) -> tuple[float, float, float, float]:
        q = self.rng.normal(size=4)
        q /= np.linalg.norm(q)
        r = self.rng.random()
        if r < 0.15:
            return (0.0, 0.0, 0.0, 0.0)
        if r < 0.3:
            q = q * self.pick([1e200, 1e308, 1e-200, 1.022, 0.9, 1.06, 1e3])
        elif r < 0.5:
            q[int(self.rng.integers(4))] = self.pick(SPECIAL)
        elif r < 0.7:
            q = np.array([self.num() for _ in range(4)])
        return tuple(float(v) for v in q)

    def header(self, msg: Any) -> None:
        if self.chance(0.3):
            msg.header.frame_id = self.text(20_000)
        if self.chance(0.2):
            msg.header.stamp.sec = int(self.rng.integers(-(2**31), 2**31 - 1))
            msg.header.stamp.nanosec = int(self.rng.integers(0, 2**32 - 1))

    def imu(self) -> Any:
        from sensor_msgs.msg import Imu

        msg = Imu()
        self.header(msg)
        o = msg.orientation
        o.x, o.y, o.z, o.w = self.quaternion()
        for vec in (msg.angular_velocity, msg.linear_acceleration):
            vec.x, vec.y, vec.z = self.num(), self.num(), self.num()
        if self.chance(0.2):
            msg.orientation_covariance = [self.num() for _ in range(9)]
        return msg

    def odom(self) -> Any:
        from nav_msgs.msg import Odometry

        msg = Odometry()
        self.header(msg)
        if self.chance(0.2):
            msg.child_frame_id = self.text(20_000)
        p, o = msg.pose.pose.position, msg.pose.pose.orientation
        if self.chance(0.5):
            p.x, p.y, p.z = self.num(), self.num(), self.num()
        else:
            p.x, p.y, p.z = (float(v) for v in self.rng.normal(size=3))
        o.x, o.y, o.z, o.w = self.quaternion()
        if self.chance(0.2):
            msg.pose.covariance = [self.num() for _ in range(36)]
        t = msg.twist.twist.linear
        t.x, t.y, t.z = self.num(), self.num(), self.num()
        return msg

    def cloud(self) -> Any:
        from sensor_msgs.msg import PointCloud2, PointField

        rng = self.rng
        n = int(rng.integers(0, 2000))
        pts = rng.normal(size=(n, 3)) * rng.choice([0.01, 1.0, 1e3, 1e30])
        if n and self.chance(0.4):
            mask = rng.random(size=pts.shape) < rng.random()
            pts[mask] = rng.choice([math.nan, math.inf, -math.inf, 1e308], size=int(mask.sum()))
        msg = PointCloud2()
        self.header(msg)
        msg.height, msg.width, msg.point_step = 1, n, 12
        msg.fields = [PointField(name=c, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                      for i, c in enumerate("xyz")]
        with np.errstate(over="ignore", invalid="ignore"):
            msg.data = pts.astype(np.float32).tobytes()
        msg.row_step, msg.is_dense = 12 * n, False
        r = rng.random()
        if r < 0.12:
            msg.width, msg.row_step = 0, 0                            # 0-width
        elif r < 0.2:
            msg.height = 0
        elif r < 0.32:
            msg.width = int(rng.integers(0, 2**32 - 1))               # mismatched / huge
        elif r < 0.4:
            msg.height = int(rng.integers(2, 2**16))
            msg.row_step = int(rng.integers(0, 2**32 - 1))
        elif r < 0.5:
            msg.point_step = int(rng.choice([0, 1, 4, 11, 2**32 - 1]))
        elif r < 0.6:
            f = msg.fields[int(rng.integers(3))]
            f.datatype = int(rng.integers(0, 256))
            f.offset = int(rng.choice([0, 9, 12, 2**32 - 1]))
        elif r < 0.68:
            msg.fields = msg.fields[: int(rng.integers(0, 3))]
            if self.chance(0.5):
                msg.fields.append(PointField(name=self.text(50), offset=0, datatype=7,
                                             count=int(rng.integers(0, 2**32 - 1))))
        elif r < 0.76:
            msg.data = bytes(rng.integers(0, 256, int(rng.integers(0, 30_000)),
                                          dtype=np.uint8))
        elif r < 0.82:
            msg.is_bigendian = True
        elif r < 0.86:
            for f in msg.fields:                                       # float64 overlap
                f.datatype, f.offset = PointField.FLOAT64, 4 * int(rng.integers(0, 3))
        return msg

    def state(self) -> Any:
        """A ControllerState: half near a real one, half any values; any mode."""
        from creps_ros_interfaces.msg import ControllerState

        msg = ControllerState()
        self.header(msg)
        if self.chance(0.5):
            msg.pitch, msg.height_ahead, msg.front, msg.rear = (
                float(self.rng.normal()), 0.1, 0.5, 0.0)
            msg.mode = ControllerState.MODE_POLICY
        else:
            msg.pitch, msg.height_ahead, msg.front, msg.rear = (self.num() for _ in range(4))
            msg.mode = int(self.rng.integers(0, 256))
        msg.saturated = self.chance(0.5)
        return msg

    def active_policy(self, cid: str, omega: list[float]) -> Any:
        """An ActivePolicy of the learner's candidate with hostile field values."""
        from builtin_interfaces.msg import Time
        from creps_ros_interfaces.msg import ActivePolicy as ActivePolicyMsg

        values = list(omega)
        r = self.rng.random()
        if r < 0.3:
            values[int(self.rng.integers(len(values)))] = self.num()
        elif r < 0.45:
            values = [self.num() for _ in values]
        return ActivePolicyMsg(
            candidate_id=self.text() if self.chance(0.4) else cid, omega=values,
            model_id=self.text() if self.chance(0.3) else "bench",
            activated_at=self.time() if self.chance(0.3) else Time(sec=1))

    def unsafe_event(self) -> Any:
        """An UnsafeEvent with hostile field values."""
        from builtin_interfaces.msg import Duration, Time
        from creps_ros_interfaces.msg import UnsafeEvent
        from std_msgs.msg import Header

        def value(good: float) -> float:
            return self.num() if self.chance(0.4) else good

        return UnsafeEvent(header=Header(stamp=self.time() if self.chance(0.4) else Time(sec=1),
                                         frame_id=self.text() if self.chance(0.2) else ""),
                           episode_time=self.duration() if self.chance(0.4)
                           else Duration(nanosec=500_000_000),
                           cause=self.text() if self.chance(0.5) else "tip_over",
                           value=value(1.05))

    def time(self) -> Any:
        """A builtin_interfaces/Time anywhere in its range (1970, int32 extremes)."""
        from builtin_interfaces.msg import Time

        return Time(sec=int(self.pick([0, 1, 2**31 - 1, -(2**31), 1_800_000_000])),
                    nanosec=int(self.pick([0, 999_999_999, 500_000_000])))

    def duration(self) -> Any:
        """A builtin_interfaces/Duration anywhere in its range (negative, int32 extremes)."""
        from builtin_interfaces.msg import Duration

        return Duration(sec=int(self.pick([0, -1, 2**31 - 1, -(2**31), 30])),
                        nanosec=int(self.pick([0, 999_999_999])))

    def constraints(self) -> list[Any]:
        """ConstraintValue[]: none, the two named ones with any values, unknown or repeated
        names, or thousands of them."""
        from creps_ros_interfaces.msg import ConstraintValue

        n = int(self.rng.choice([0, 2, 2, 3, 1000]))
        names = ["safety", "within_limits"]
        return [ConstraintValue(name=names[i] if i < 2 and self.chance(0.8)
                                else self.text(100), value=self.num()) for i in range(n)]

    def mac(self, genuine: str) -> str:
        """A MAC field: the genuine one (a replay, or a tampered message), another 64 hex
        digits, upper case, cut short, or any text."""
        r = self.rng.random()
        if r < 0.3:
            return genuine
        if r < 0.55:
            return self.rng.bytes(32).hex()
        if r < 0.65:
            return genuine.upper()
        if r < 0.75:
            return genuine[: int(self.rng.integers(0, 64))]
        return self.text(5000)

    def typed(self, valid: Any, strings: tuple[str, ...], floats: tuple[str, ...],
              vectors: tuple[str, ...]) -> Any:
        """A copy of the message ``valid`` with 1..3 fields given hostile values (strings:
        empty / huge / non-ASCII; floats: NaN, inf, huge; vectors: hostile values, the
        fixed size kept; ``mac``: see :meth:`mac`); now and then unchanged (a replay)."""
        msg = type(valid)()
        for name in valid.get_fields_and_field_types():
            setattr(msg, name, getattr(valid, name))
        if self.chance(0.1):
            return msg
        for _ in range(int(self.rng.integers(1, 4))):
            name = self.pick((*strings, *floats, *vectors, "mac"))
            if name == "mac":
                msg.mac = self.mac(valid.mac)
            elif name in strings:
                setattr(msg, name, self.text(20_000))
            elif name in floats:
                setattr(msg, name, self.num())
            else:
                values = [float(v) for v in getattr(valid, name)]
                for _ in range(int(self.rng.integers(1, len(values) + 1))):
                    values[int(self.rng.integers(len(values)))] = self.num()
                setattr(msg, name, values)
        return msg

    def candidate(self, valid: Any) -> Any:
        """A hostile PolicyCandidate from a signed one."""
        msg = self.typed(valid, ("candidate_id",), (), ("omega",))
        if self.chance(0.1):
            msg.iteration = int(self.rng.integers(0, 2**32))
        return msg

    def certificate(self, valid: Any) -> Any:
        """A hostile Certificate from a genuine one (already accepted: an unchanged copy is
        a replay)."""
        return self.typed(valid, ("format", "verdict", "candidate_id", "nonce", "model_id"),
                          ("issued_at", "expires_at"), ("omega",))

    def verdict(self, key: bytes, cid: str, omega: list[float], now: float) -> Any:
        """A GateVerdict for the learner's pending candidate ``cid``: any status with its
        genuine MAC or a hostile one, for ``cid`` or another id, hostile figures."""
        from creps_ros_interfaces.msg import GateVerdict as GateVerdictMsg
        from creps_ros_interfaces.msg import Margin

        from creps_ros.safety.signing import sign_verdict

        status = self.pick(["safe", "unsafe", "rejected", self.text(5000)])
        target = cid if self.chance(0.8) else self.text(5000)
        mac = sign_verdict(key, cid, status) if status in ("safe", "unsafe", "rejected") \
            else self.rng.bytes(32).hex()
        msg = GateVerdictMsg(candidate_id=target, status=status, safe=self.chance(0.5),
                          reason=self.text(5000), reward=self.num(), seconds=self.num(),
                          failing_variant=self.text(5000), event=self.text(5000),
                          mac=mac if self.chance(0.5) else self.mac(mac))
        n = int(self.rng.choice([0, 6, 6, 100, 10_000]))
        msg.omega = list(omega) if n == 6 and self.chance(0.5) else [self.num()
                                                                    for _ in range(n)]
        msg.constraints = self.constraints()
        msg.margins = [Margin(name=self.text(5000) if self.chance(0.1) else f"m{i}",
                              value=self.num())
                       for i in range(int(self.rng.choice([0, 3, 500])))]
        return msg

    def learner_certificate(self, key: bytes, cid: str, omega: list[float],
                            now: float) -> Any:
        """A Certificate for the learner's pending candidate: genuine (from another time,
        for another omega or id) or with hostile fields."""
        from creps_ros.nodes.safety_messages import certificate_to_msg
        from creps_ros.safety.certificate import issue_certificate

        cert = certificate_to_msg(issue_certificate(
            key if self.chance(0.7) else self.rng.bytes(32),
            omega if self.chance(0.7) else [0.1] * 6,
            candidate_id=cid if self.chance(0.8) else "other",
            now=now + float(self.pick([0.0, -7200.0, 7200.0])), validity_s=60.0,
            model_id="bench"))
        return self.certificate(cert) if self.chance(0.7) else cert

    def evaluation_result(self, key: bytes, cid: str, omega: list[float], now: float) -> Any:
        """A hostile result of the gate's evaluate action for the learner's goal on
        ``cid``: a verdict of :meth:`verdict` with, or without, a certificate of
        :meth:`learner_certificate` (it says whether it has one; now and then wrongly)."""
        from creps_ros_interfaces.action import EvaluateCandidate

        result = EvaluateCandidate.Result(verdict=self.verdict(key, cid, omega, now))
        has = self.chance(0.7)
        if has:
            result.certificate = self.learner_certificate(key, cid, omega, now)
        result.has_certificate = has if self.chance(0.9) else not has
        return result


# ---------------------------------------------------------------------------- helpers


