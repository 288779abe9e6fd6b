"""The typed messages of the controller's, the robot's and the learner's topics: built from
plain values, read back with their values checked (InputError, never anything else)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from builtin_interfaces.msg import Duration, Time
from creps_ros_interfaces.msg import (
    ActivePolicy,
    ControllerState,
    LearnerProgress,
    UnsafeEvent,
    UpperPolicy,
)
from hypothesis import given
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Header
from visualization_msgs.msg import Marker

from creps_ros.common.wire import InputError
from creps_ros.control.flipper_loop import ControlOutput, Mode
from creps_ros.control.markers import MarkerGeometry, controller_markers
from creps_ros.core.policies import initial_policy
from creps_ros.nodes.topic_messages import (
    active_policy,
    certificate_event,
    controller_state,
    learner_progress,
    marker_array,
    read_active_policy,
    read_controller_state,
    read_unsafe_event,
    read_upper_policy,
    unsafe_event,
    upper_policy,
)
from test.fuzz import FUZZ, hostile_texts

OMEGA = [0.5, 2.0, 0.3, 0.0, 0.0, -0.2]
STD = [0.1, 0.2, 0.05, 0.01, 0.01, 0.1]
hostile_floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                           st.sampled_from([math.nan, math.inf, -math.inf, 1e308]))
hostile_times = st.builds(Time, sec=st.integers(-(2**31), 2**31 - 1),
                          nanosec=st.integers(0, 2**32 - 1))
hostile_durations = st.builds(Duration, sec=st.integers(-(2**31), 2**31 - 1),
                              nanosec=st.integers(0, 2**32 - 1))
hostile_strings = st.one_of(st.text(max_size=100),
                            st.integers(min_value=100, max_value=100_000).map(lambda n: "é" * n))


def round_trip(msg):
    """As a subscriber gets it: serialised and read back."""
    return deserialize_message(serialize_message(msg), type(msg))


def test_controller_state_carries_one_command():
    out = ControlOutput(front=0.4, rear=-0.1, mode=Mode.POLICY, reasons=(), pitch=0.05,
                        height_ahead=0.12, saturated=True)
    msg = round_trip(controller_state(out, Header(stamp=Time(sec=3), frame_id="base_link")))
    assert (msg.pitch, msg.height_ahead, msg.front, msg.rear) == (0.05, 0.12, 0.4, -0.1)
    assert msg.mode == ControllerState.MODE_POLICY and msg.saturated
    assert msg.header.frame_id == "base_link" and msg.header.stamp.sec == 3
    assert read_controller_state(msg) == (0.05, Mode.POLICY, True)
    safe = controller_state(ControlOutput(0.0, 0.0, Mode.SAFE, ("stale",), math.nan,
                                          math.nan), Header())
    assert safe.mode == ControllerState.MODE_SAFE and not safe.saturated
    pitch, mode, saturated = read_controller_state(round_trip(safe))
    assert math.isnan(pitch) and mode is Mode.SAFE and not saturated


def test_controller_state_carries_the_shield():
    out = ControlOutput(front=0.0, rear=0.0, mode=Mode.SHIELD,
                        reasons=("tilt shield latched: ...",), pitch=-0.7, height_ahead=0.1)
    msg = round_trip(controller_state(out, Header()))
    assert msg.mode == ControllerState.MODE_SHIELD == 2
    assert read_controller_state(msg) == (-0.7, Mode.SHIELD, False)


@pytest.mark.parametrize("mode", [3, 7, 255])
def test_a_state_of_an_unknown_mode_is_refused(mode):
    with pytest.raises(InputError, match="mode"):
        read_controller_state(round_trip(ControllerState(mode=mode)))


def test_active_policy_and_certificate_events_round_trip():
    msg = round_trip(active_policy("it0-c3", np.array(OMEGA), "m", 12.5))
    assert read_active_policy(msg).candidate_id == "it0-c3"
    assert read_active_policy(msg).omega == tuple(OMEGA)
    assert msg.activated_at == Time(sec=12, nanosec=500_000_000)
    ok = round_trip(certificate_event(1.5, True, "ok", "it0-c3", OMEGA))
    assert ok.accepted and list(ok.omega) == OMEGA and ok.candidate_id == "it0-c3"
    assert ok.header.stamp == Time(sec=1, nanosec=500_000_000)
    bad = round_trip(certificate_event(1.5, False, "malformed: x"))
    assert not bad.accepted and list(bad.omega) == [] and bad.candidate_id == ""


def test_unsafe_event_round_trips_as_the_robots_dict():
    event = {"time": 3.5, "episode_time": 1.25, "cause": "hard_hit", "value": 41.0}
    msg = round_trip(unsafe_event(event))
    assert msg.header.stamp == Time(sec=3, nanosec=500_000_000)
    assert msg.header.frame_id == "base_link"
    assert msg.episode_time == Duration(sec=1, nanosec=250_000_000)
    assert read_unsafe_event(msg) == event


def test_a_tip_overs_tilt_goes_out_in_radians():
    # the detectors give the tilt in degrees; the message's unit is the radian (REP-103)
    event = {"time": 3.5, "episode_time": 1.25, "cause": "tip_over", "value": 95.0}
    msg = round_trip(unsafe_event(event))
    assert msg.cause == UnsafeEvent.CAUSE_TIP_OVER
    assert msg.value == pytest.approx(math.radians(95.0))
    assert read_unsafe_event(msg)["value"] == pytest.approx(1.658, abs=1e-3)


@FUZZ
@given(hostile_strings, st.lists(hostile_floats, min_size=6, max_size=6), hostile_strings,
       hostile_times)
def test_hostile_active_policies_give_a_policy_or_input_error(cid, omega, model, at):
    msg = round_trip(ActivePolicy(candidate_id=cid, omega=omega, model_id=model,
                                  activated_at=at))
    try:
        active = read_active_policy(msg)
    except InputError:
        return
    assert len(active.candidate_id) <= 128 and all(math.isfinite(w) for w in active.omega)


@FUZZ
@given(hostile_times, hostile_durations, hostile_strings, hostile_floats)
def test_hostile_unsafe_events_give_an_event_or_input_error(t, et, cause, value):
    msg = round_trip(UnsafeEvent(header=Header(stamp=t), episode_time=et, cause=cause,
                                 value=value))
    try:
        event = read_unsafe_event(msg)
    except InputError:
        return
    json.dumps(event, allow_nan=False)


@FUZZ
@given(st.integers(min_value=0, max_value=255), hostile_floats, st.booleans())
def test_hostile_controller_states_give_a_reading_or_input_error(mode, pitch, saturated):
    msg = round_trip(ControllerState(mode=mode, pitch=pitch, saturated=saturated))
    try:
        read_controller_state(msg)
    except InputError:
        assert mode not in (0, 1, 2)


@pytest.mark.parametrize("kind", ["gaussian", "importance_sampling"])
def test_upper_policy_carries_the_whole_policy_and_a_summary(kind):
    policy = initial_policy(kind, OMEGA, STD)
    msg = round_trip(upper_policy(policy, 4))
    assert msg.kind == {"gaussian": UpperPolicy.KIND_LINEAR_GAUSSIAN,
                        "importance_sampling": UpperPolicy.KIND_IMPORTANCE_SAMPLING}[kind]
    assert msg.iteration == 4
    np.testing.assert_allclose(msg.mean, OMEGA)
    np.testing.assert_allclose(msg.std, STD)
    again = read_upper_policy(msg)
    assert again.to_dict() == policy.to_dict()
    assert json.loads(msg.document) == policy.to_dict()   # the policy file format


def test_a_fitted_particle_policy_has_the_spread_of_its_particles_and_kernel():
    from creps_ros.core.importance import ImportanceSamplingPolicy

    policy = ImportanceSamplingPolicy([[0.0] * 6, [2.0] * 6], [0.5, 0.5], np.eye(6) * 0.25)
    msg = upper_policy(policy, 0)
    np.testing.assert_allclose(msg.mean, [1.0] * 6)
    np.testing.assert_allclose(msg.std, [math.sqrt(1.0 + 0.25)] * 6)


@pytest.mark.parametrize("document", [
    "", "null", "[]", json.dumps({"format": "other"}), "x" * 100,
    "[" * 100_000 + "]" * 100_000,
    json.dumps(dict(initial_policy("gaussian", OMEGA, STD).to_dict(), kind="importance_sampling")),
])
def test_a_bad_policy_document_is_refused(document):
    with pytest.raises(InputError):
        read_upper_policy(UpperPolicy(kind=UpperPolicy.KIND_LINEAR_GAUSSIAN, document=document))


def test_a_document_of_another_kind_than_the_message_is_refused():
    msg = upper_policy(initial_policy("gaussian", OMEGA, STD), 0)
    msg.kind = UpperPolicy.KIND_IMPORTANCE_SAMPLING
    with pytest.raises(InputError, match="kind"):
        read_upper_policy(msg)


@FUZZ
@given(hostile_texts)
def test_hostile_policy_documents_give_a_policy_or_input_error(text):
    try:
        read_upper_policy(UpperPolicy(kind="linear_gaussian", document=text))
    except InputError:
        pass


def test_progress_messages_carry_the_fields_they_are_given():
    stamp = Time(sec=5, nanosec=7)
    msg = round_trip(learner_progress(stamp, LearnerProgress.PHASE_REQUEST_POLICY,
                                      iteration=2, attempt=3, candidate_id="it2-c4"))
    assert (msg.phase, msg.iteration, msg.attempt, msg.candidate_id) == (
        "request_policy", 2, 3, "it2-c4")
    assert msg.stamp == stamp and not msg.finished and msg.total == 0
    it = round_trip(learner_progress(stamp, LearnerProgress.PHASE_SIM, iteration=1,
                                     finished_iteration=True, mean_reward=np.float64(0.5),
                                     mean_constraints=np.array([0.9, 1.0]), status="optimal"))
    assert it.finished_iteration and it.mean_reward == 0.5
    assert [(c.name, c.value) for c in it.mean_constraints] == [("safety", 0.9),
                                                                ("within_limits", 1.0)]
    assert it.status == "optimal"
    failed = learner_progress(stamp, LearnerProgress.PHASE_SIM, finished=True,
                              failed="RuntimeError(" + "x" * 10_000 + ")")
    assert failed.finished and 0 < len(failed.failed) <= 2000
    with pytest.raises(TypeError):
        learner_progress(stamp, LearnerProgress.PHASE_SIM, service="request_policy")


@pytest.mark.skipif("why" not in LearnerProgress.get_fields_and_field_types(),
                    reason="the installed creps_ros_interfaces predates LearnerProgress's "
                           "update fields (make venv rebuilds it)")
def test_a_real_updates_record_goes_on_progress():
    from creps_ros.nodes.learner_messages import UPDATE_PROGRESS_FIELDS, update_progress

    summary = {"iteration": 3, "mean_reward": 0.98, "mean_constraints": [1.0, 1.0],
               "status": "noise_floor", "eta": 0.05, "weight_kl": 0.002, "policy_kl": 0.001,
               "mean_shift": 0.04, "reward_noise": 0.003, "eta_floor": 0.05,
               "step_cut": True, "why": "small step: ..."}
    msg = round_trip(learner_progress(Time(sec=1), LearnerProgress.PHASE_UPDATE,
                                      **update_progress(summary)))
    assert msg.phase == "update" and msg.finished_iteration and msg.step_cut
    for name in UPDATE_PROGRESS_FIELDS:
        assert getattr(msg, name) == summary[name]


def test_marker_array_of_the_controller_markers():
    out = ControlOutput(front=0.3, rear=0.1, mode=Mode.POLICY, reasons=(), pitch=0.0,
                        height_ahead=0.05)
    specs = controller_markers(out, MarkerGeometry())
    arr = round_trip(marker_array(specs, Header(frame_id="base_link"), "flipper_controller",
                                  lifetime=0.6))
    assert [m.id for m in arr.markers] == [s.id for s in specs]
    types = [m.type for m in arr.markers]
    assert types == [Marker.SPHERE, Marker.TEXT_VIEW_FACING, Marker.ARROW, Marker.ARROW]
    for m, spec in zip(arr.markers, specs, strict=True):
        assert m.header.frame_id == "base_link" and m.ns == "flipper_controller"
        assert m.action == Marker.ADD and m.pose.orientation.w == 1.0
        assert (m.lifetime.sec, m.lifetime.nanosec) == (0, 600_000_000)
        assert (m.color.r, m.color.g, m.color.b, m.color.a) == pytest.approx(spec.color)
        if m.type == Marker.ARROW:
            np.testing.assert_allclose([(p.x, p.y, p.z) for p in m.points], spec.points)
        else:
            assert (m.pose.position.x, m.pose.position.y, m.pose.position.z) == \
                pytest.approx(spec.points[0])
    assert arr.markers[1].text == "height +0.050 m"


def test_controller_diagnostics_carry_the_input_ages_and_counters():
    from creps_ros.nodes.topic_messages import controller_diagnostics

    out = ControlOutput(front=0.0, rear=0.0, mode=Mode.SAFE, reasons=("imu stale (0.31 s)",),
                        pitch=math.nan, height_ahead=math.nan,
                        ages=(("imu", 0.31), ("odom", 0.02), ("points", 0.1),
                              ("map_scan", math.nan)))
    (status,) = controller_diagnostics(out, "flipper_controller", Header(),
                                       extra=(("scans_with_nonfinite_points", "4"),)).status
    values = {v.key: v.value for v in status.values}
    assert (values["imu_age_s"], values["odom_age_s"], values["points_age_s"],
            values["map_scan_age_s"]) == ("0.310", "0.020", "0.100", "none")
    assert values["scans_with_nonfinite_points"] == "4"
    assert status.message == "safe: imu stale (0.31 s)"
