"""The typed messages of the controller's, the robot's and the learner's topics <-> plain
values (creps_ros_interfaces/msg, visualization_msgs/MarkerArray).

Publishers build their messages here; subscribers read them here. A received message has
the types its definition says (fixed-size arrays have their size), but any value: the
readers check the values and raise :class:`~creps_ros.common.wire.InputError`, never
anything else.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

from builtin_interfaces.msg import Time
from creps_ros_interfaces.msg import ActivePolicy as ActivePolicyMsg
from creps_ros_interfaces.msg import CertificateEvent as CertificateEventMsg
from creps_ros_interfaces.msg import (
    ControllerState,
    LearnerProgress,
    UpperPolicy,
)
from creps_ros_interfaces.msg import UnsafeEvent as UnsafeEventMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from creps_ros.common.stamps import seconds_of
from creps_ros.common.wire import InputError, parse_json
from creps_ros.control.flipper_loop import ControlOutput, Mode
from creps_ros.control.markers import ARROW, SPHERE, TEXT, MarkerSpec
from creps_ros.core.policies import policy_from_dict
from creps_ros.core.policy_io import PolicyFormatError
from creps_ros.core.upper_policy import UpperLevelPolicy
from creps_ros.learning.inputs import parse_active_policy, parse_unsafe_event
from creps_ros.learning.policy_summary import policy_mean, policy_std
from creps_ros.nodes.fields import constraint_msgs, duration_msg, time_msg

#: longest ``UpperPolicy.document`` a subscriber reads [bytes]: a particle policy of 2000
#: particles in 6 dimensions is ~0.3 MB
MAX_POLICY_DOCUMENT_BYTES = 8 * 1024 * 1024
#: longest ``LearnerProgress.failed`` the learner sends [characters]
MAX_FAILED_CHARS = 2000

_MARKER_TYPES = {SPHERE: Marker.SPHERE, TEXT: Marker.TEXT_VIEW_FACING, ARROW: Marker.ARROW}


# ----------------------------------------------------------------- flipper_controller/state

_MODE_TO_MSG = {Mode.POLICY: ControllerState.MODE_POLICY, Mode.SAFE: ControllerState.MODE_SAFE,
                Mode.SHIELD: ControllerState.MODE_SHIELD}
_MSG_TO_MODE = {v: k for k, v in _MODE_TO_MSG.items()}


def controller_state(out: ControlOutput, header: Header) -> ControllerState:
    """The controller's state message for one command."""
    return ControllerState(
        header=header, pitch=float(out.pitch), height_ahead=float(out.height_ahead),
        front=float(out.front), rear=float(out.rear), mode=_MODE_TO_MSG[out.mode],
        saturated=bool(out.saturated))


def read_controller_state(msg: ControllerState) -> tuple[float, Mode, bool]:
    """``(pitch, mode, saturated)`` of a controller state; InputError for a mode that is
    none of MODE_SAFE, MODE_POLICY, MODE_SHIELD. The pitch may be non-finite (the caller
    keeps only finite ones)."""
    mode = _MSG_TO_MODE.get(int(msg.mode))
    if mode is None:
        raise InputError(f"controller state with mode {int(msg.mode)} (none of MODE_SAFE, "
                         f"MODE_POLICY, MODE_SHIELD)")
    return float(msg.pitch), mode, bool(msg.saturated)


def controller_diagnostics(out: ControlOutput | None, name: str, header: Header,
                           extra: Sequence[tuple[str, str]] = ()) -> DiagnosticArray:
    """The controller's ``/diagnostics`` status for its latest command: level OK while the
    policy runs (or before any command), WARN in the safe pose, ERROR while the tilt shield
    holds the recovery pose; the message is the mode and its reasons, the values the mode,
    the reasons one by one, the tilt, pitch and roll [deg], the command [rad], the age of
    every input and of the map's newest scan [s] and ``extra`` (key, value) pairs (the
    node's input counters)."""
    more = [KeyValue(key=k, value=v) for k, v in extra]
    if out is None:
        status = DiagnosticStatus(level=DiagnosticStatus.OK, name=name,
                                  hardware_id="flipper_controller", message="no command yet",
                                  values=more)
        return DiagnosticArray(header=header, status=[status])
    level = {Mode.POLICY: DiagnosticStatus.OK, Mode.SAFE: DiagnosticStatus.WARN,
             Mode.SHIELD: DiagnosticStatus.ERROR}[out.mode]
    values = [KeyValue(key="mode", value=str(out.mode)),
              *[KeyValue(key=f"reason_{i}", value=r) for i, r in enumerate(out.reasons)],
              *[KeyValue(key=k, value=f"{math.degrees(v):.2f}")
                for k, v in (("pitch_deg", out.pitch), ("roll_deg", out.roll))],
              KeyValue(key="tilt_deg", value=f"{out.tilt:.2f}"),
              KeyValue(key="front", value=f"{out.front:.4f}"),
              KeyValue(key="rear", value=f"{out.rear:.4f}"),
              *[KeyValue(key=f"{k}_age_s", value=f"{v:.3f}" if math.isfinite(v) else "none")
                for k, v in out.ages], *more]
    message = str(out.mode) + (": " + "; ".join(out.reasons) if out.reasons else "")
    status = DiagnosticStatus(level=level, name=name, hardware_id="flipper_controller",
                              message=message, values=values)
    return DiagnosticArray(header=header, status=[status])


# ----------------------------------------------------- active_policy, certificate_events

def active_policy(candidate_id: str, omega: Sequence[float], model_id: str,
                  activated_at: float) -> ActivePolicyMsg:
    """The controller's active policy, activated at ``activated_at`` [s, its clock]."""
    return ActivePolicyMsg(candidate_id=candidate_id, omega=[float(w) for w in omega],
                           model_id=model_id, activated_at=time_msg(activated_at))


def read_active_policy(msg: ActivePolicyMsg):
    """The :class:`creps_ros.learning.inputs.ActivePolicy` a message reports; InputError
    for an over-long candidate id or a non-finite omega."""
    return parse_active_policy(msg.candidate_id, [float(w) for w in msg.omega])


def certificate_event(time: float, accepted: bool, reason: str, candidate_id: str = "",
                      omega: Sequence[float] = ()) -> CertificateEventMsg:
    """The controller's judgement of a certificate at ``time`` [s, its clock]."""
    return CertificateEventMsg(header=Header(stamp=time_msg(time)), accepted=bool(accepted),
                               reason=reason, candidate_id=candidate_id,
                               omega=[float(w) for w in omega])


# ------------------------------------------------------------------------- unsafe_events

#: the robot's body frame of an unsafe event
BODY_FRAME = "base_link"


def event_value_si(cause: str, value: float) -> float:
    """An unsafe event's value in the message's SI units: the detectors report a tip-over's
    tilt in degrees, the message carries radians; the other causes are already SI
    (an acceleration [m/s^2], a contact count)."""
    return math.radians(value) if cause == UnsafeEventMsg.CAUSE_TIP_OVER else float(value)


def unsafe_event(event: dict[str, Any], frame_id: str = BODY_FRAME) -> UnsafeEventMsg:
    """The robot's event dict (``time`` [s, robot clock], ``episode_time`` [s], ``cause``,
    ``value`` as the detectors give it) as a message (stamped at ``time``, SI units)."""
    cause = str(event["cause"])
    return UnsafeEventMsg(header=Header(stamp=time_msg(float(event["time"])),
                                        frame_id=frame_id),
                          episode_time=duration_msg(float(event["episode_time"])),
                          cause=cause, value=event_value_si(cause, float(event["value"])))


def read_unsafe_event(msg: UnsafeEventMsg) -> dict[str, Any]:
    """The event as a flat dict (:func:`creps_ros.learning.inputs.parse_unsafe_event`):
    ``time`` the stamp [s], ``episode_time`` [s], ``cause`` and ``value`` (SI)."""
    return parse_unsafe_event(seconds_of(msg.header.stamp), seconds_of(msg.episode_time),
                              msg.cause, msg.value)


# ------------------------------------------------------------ learner/policy, /progress

def upper_policy(policy: UpperLevelPolicy, iteration: int) -> UpperPolicy:
    """The learner's policy: its kind, mean and marginal std of omega, and the whole
    policy as its policy-file document."""
    return UpperPolicy(kind=str(policy.kind), iteration=int(iteration),
                       mean=[float(v) for v in policy_mean(policy)],
                       std=[float(v) for v in policy_std(policy)],
                       document=json.dumps(policy.to_dict()))


def read_upper_policy(msg: UpperPolicy) -> UpperLevelPolicy:
    """The policy an UpperPolicy message carries, rebuilt from its document with the
    package's policy loader; InputError for a document that is not a policy (too long,
    not JSON, malformed) or whose kind differs from the message's."""
    doc = parse_json(msg.document, max_bytes=MAX_POLICY_DOCUMENT_BYTES,
                     what="policy document")
    try:
        policy = policy_from_dict(doc)
    except (PolicyFormatError, ValueError, TypeError) as exc:
        raise InputError(f"policy document: {exc}") from exc
    if policy.kind != msg.kind:
        raise InputError(f"policy document of kind {policy.kind!r} in a message of kind "
                         f"{msg.kind[:40]!r}")
    return policy


def learner_progress(stamp: Time, phase: str, **fields: Any) -> LearnerProgress:
    """One progress message; ``fields`` are LearnerProgress fields (``iteration``,
    ``attempt``, ``candidate_id``, ``done``, ``total``, ``finished_iteration``,
    ``mean_reward``, ``mean_constraints``, ``status``, ``finished``, ``failed``, and a real
    update's record: ``eta``, ``weight_kl``, ``policy_kl``, ``mean_shift``,
    ``reward_noise``, ``eta_floor``, ``step_cut``, ``why``)."""
    msg = LearnerProgress(stamp=stamp, phase=phase)
    for name, value in fields.items():
        if name not in LearnerProgress.get_fields_and_field_types():
            raise TypeError(f"LearnerProgress has no field {name!r}")
        if name == "mean_constraints":
            value = constraint_msgs(value)
        elif name in ("failed", "why"):
            value = str(value)[:MAX_FAILED_CHARS]
        elif name == "mean_reward":
            value = float(value)
        setattr(msg, name, value)
    return msg


# --------------------------------------------------------------- flipper_controller/markers

def marker_array(specs: Sequence[MarkerSpec], header: Header, namespace: str,
                 lifetime: float) -> MarkerArray:
    """visualization_msgs/MarkerArray of plain marker specs (all in ``header``'s frame),
    each shown for ``lifetime`` s unless replaced (0: until replaced)."""
    life = duration_msg(max(lifetime, 0.0) if math.isfinite(lifetime) else 0.0)
    markers = []
    for spec in specs:
        m = Marker(header=header, ns=namespace, id=spec.id, type=_MARKER_TYPES[spec.kind],
                   action=Marker.ADD, lifetime=life, frame_locked=True, text=spec.text)
        m.pose.orientation.w = 1.0
        if spec.kind == ARROW:
            m.points = [Point(x=p[0], y=p[1], z=p[2]) for p in spec.points]
        else:
            m.pose.position.x, m.pose.position.y, m.pose.position.z = spec.points[0]
        m.scale.x, m.scale.y, m.scale.z = spec.scale
        m.color = ColorRGBA(r=spec.color[0], g=spec.color[1], b=spec.color[2],
                            a=spec.color[3])
        markers.append(m)
    return MarkerArray(markers=markers)
