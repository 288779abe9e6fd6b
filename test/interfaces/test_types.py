"""The creps_ros_interfaces types are installed in this environment and introspect as
``ros2 interface show`` would show them: fields, types, constants, definitions."""

from __future__ import annotations

import importlib
import math
import sys
from pathlib import Path

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.type_support import check_for_type_support

from creps_ros.bag.msgdefs import msg_text

PACKAGE = "creps_ros_interfaces"
MESSAGES = ["ActivePolicy", "Certificate", "CertificateEvent", "ConstraintValue",
            "ControllerState",
            "EpisodeRecord", "GateVerdict", "LearnerProgress", "Margin", "PolicyCandidate",
            "UnsafeEvent", "UpperPolicy"]
SERVICES = ["RequestPolicy", "Update"]
ACTIONS = ["EvaluateCandidate", "LearnInSim", "RunEpisode"]


def interface(kind: str, name: str):
    return getattr(importlib.import_module(f"{PACKAGE}.{kind}"), name)


def share() -> Path:
    return Path(sys.prefix) / "share" / PACKAGE


@pytest.mark.parametrize("kind,name", [("msg", n) for n in MESSAGES]
                         + [("srv", n) for n in SERVICES] + [("action", n) for n in ACTIONS])
def test_every_interface_imports_with_type_support_and_its_definition(kind, name):
    cls = interface(kind, name)
    check_for_type_support(cls)  # loads the C type support libraries, as rclpy does
    assert (share() / kind / f"{name}.{kind}").is_file()
    assert (share() / kind / f"{name}.idl").is_file()


def test_the_ament_index_lists_every_interface():
    index = Path(sys.prefix) / "share/ament_index/resource_index"
    assert (index / "packages" / PACKAGE).is_file()
    listed = (index / "rosidl_interfaces" / PACKAGE).read_text().split()
    expected = ([f"msg/{n}.msg" for n in MESSAGES] + [f"srv/{n}.srv" for n in SERVICES]
                + [f"action/{n}.action" for n in ACTIONS])
    assert set(expected) <= set(listed)


def test_message_fields_and_types():
    from creps_ros_interfaces.msg import (
        ActivePolicy,
        Certificate,
        ControllerState,
        EpisodeRecord,
        GateVerdict,
        PolicyCandidate,
    )

    assert PolicyCandidate.get_fields_and_field_types() == {
        "candidate_id": "string", "omega": "double[6]", "iteration": "uint32",
        "mac": "string"}
    assert GateVerdict.get_fields_and_field_types() == {
        "candidate_id": "string", "status": "string", "safe": "boolean", "reason": "string",
        "omega": "sequence<double>", "reward": "double",
        "constraints": f"sequence<{PACKAGE}/ConstraintValue>",
        "failing_variant": "string", "event": "string",
        "margins": f"sequence<{PACKAGE}/Margin>", "seconds": "double", "mac": "string"}
    assert ControllerState.get_fields_and_field_types() == {
        "header": "std_msgs/Header", "pitch": "double", "height_ahead": "double",
        "front": "double", "rear": "double", "mode": "uint8", "saturated": "boolean"}
    assert ActivePolicy.get_fields_and_field_types() == {
        "candidate_id": "string", "omega": "double[6]", "model_id": "string",
        "activated_at": "builtin_interfaces/Time"}
    cert = Certificate.get_fields_and_field_types()
    assert list(cert) == ["format", "version", "omega", "verdict", "candidate_id",
                          "issued_at", "expires_at", "nonce", "model_id", "mac"]
    episode = EpisodeRecord.get_fields_and_field_types()
    assert episode["events"] == f"sequence<{PACKAGE}/UnsafeEvent>"
    assert episode["episode_id"] == "uint64" and episode["aborted"] == "boolean"
    assert episode["wall_time"] == "builtin_interfaces/Time"
    assert episode["constraints"] == f"sequence<{PACKAGE}/ConstraintValue>"


def test_stamped_messages_have_a_header_and_si_units():
    from creps_ros_interfaces.msg import CertificateEvent, ConstraintValue, UnsafeEvent

    assert UnsafeEvent.get_fields_and_field_types() == {
        "header": "std_msgs/Header", "episode_time": "builtin_interfaces/Duration",
        "cause": "string", "value": "double"}
    assert CertificateEvent.get_fields_and_field_types()["header"] == "std_msgs/Header"
    assert "time" not in CertificateEvent.get_fields_and_field_types()
    assert ConstraintValue.get_fields_and_field_types() == {"name": "string",
                                                            "value": "double"}
    assert (ConstraintValue.SAFETY, ConstraintValue.WITHIN_LIMITS) == ("safety",
                                                                        "within_limits")
    text = msg_text(f"{PACKAGE}/msg/UnsafeEvent")
    assert "tilt [rad]" in text and "[deg]" not in text


def test_constants():
    from creps_ros_interfaces.msg import Certificate, ControllerState, EpisodeRecord, GateVerdict

    assert (ControllerState.MODE_SAFE, ControllerState.MODE_POLICY,
            ControllerState.MODE_SHIELD) == (0, 1, 2)
    assert (GateVerdict.STATUS_SAFE, GateVerdict.STATUS_UNSAFE,
            GateVerdict.STATUS_REJECTED) == ("safe", "unsafe", "rejected")
    assert (EpisodeRecord.SOURCE_REAL, EpisodeRecord.SOURCE_SIM) == ("real", "sim")
    assert Certificate.FORMAT == "creps_ros.certificate"
    text = msg_text(f"{PACKAGE}/msg/ControllerState")  # what the bag writer stores
    assert "uint8 MODE_POLICY = 1" in text and "std_msgs/Header header" in text


def test_service_and_action_parts():
    from creps_ros_interfaces.action import LearnInSim, RunEpisode
    from creps_ros_interfaces.srv import RequestPolicy, Update

    assert RequestPolicy.Request.get_fields_and_field_types() == {}
    resp = RequestPolicy.Response.get_fields_and_field_types()
    assert resp["omega"] == "double[6]" and resp["verdict"] == f"{PACKAGE}/GateVerdict"
    assert {"expected_reward", "expected_constraints", "kl", "policy_kl", "feasible",
            "status"} <= set(Update.Response.get_fields_and_field_types())
    assert list(LearnInSim.Goal.get_fields_and_field_types()) == ["iterations", "samples"]
    assert list(LearnInSim.Feedback.get_fields_and_field_types()) == [
        "iteration", "rollouts_done", "rollouts_total", "has_batch", "batch_mean_reward",
        "batch_mean_safety"]
    assert list(RunEpisode.Goal.get_fields_and_field_types()) == ["duration", "speed"]
    assert list(RunEpisode.Feedback.get_fields_and_field_types()) == [
        "elapsed", "distance", "pitch"]
    assert {"reward", "safe", "within_limits", "aborted", "abort_reason"} <= set(
        RunEpisode.Result.get_fields_and_field_types())


def test_omega_is_a_fixed_array_of_six_and_a_record_round_trips_through_cdr():
    from creps_ros_interfaces.msg import (
        ConstraintValue,
        EpisodeRecord,
        PolicyCandidate,
        UnsafeEvent,
    )

    assert list(PolicyCandidate().omega) == [0.0] * 6
    rec = EpisodeRecord(episode_id=2**40, candidate_id="it1-c0-x", omega=[0.1] * 6,
                        reward=math.pi,
                        constraints=[ConstraintValue(name="safety", value=1.0),
                                     ConstraintValue(name="within_limits", value=0.5)],
                        events=[UnsafeEvent(cause="tip_over", value=1.66)])
    back = deserialize_message(serialize_message(rec), EpisodeRecord)
    assert back == rec
    assert back.events[0].cause == "tip_over" and list(back.omega) == [0.1] * 6


@pytest.mark.parametrize("name", [*MESSAGES, *[f"{a}_{part}" for a in ACTIONS for part in
                                                ("Goal", "Result", "Feedback",
                                                 "FeedbackMessage")]])
def test_the_stored_definition_hashes_to_the_installed_type_hash(name):
    """The definition the bag writer stores for each message and each action part (the
    feedback topic's type included) is the exact type: an independent reader hashes it to
    the RIHS01 hash rosidl installed, so it can decode and check a bag without the
    package."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from creps_ros.bag.msgdefs import DELIMITER, full_definition, type_hash

    ns = "msg" if name in MESSAGES else "action"
    full = f"{PACKAGE}/{ns}/{name}"
    head, *rest = full_definition(full).split(DELIMITER)
    types = get_types_from_msg(head, full)
    for part in rest:
        first, _, body = part.partition("\n")
        types.update(get_types_from_msg(body, first.removeprefix("MSG: ").strip()))
    store = get_typestore(Stores.EMPTY)
    store.register(types)
    assert type_hash(full).startswith("RIHS01_")
    assert store.hash_rihs01(full) == type_hash(full)
