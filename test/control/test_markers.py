"""The controller's visualisation markers as plain data (no ROS)."""

from __future__ import annotations

import math

import pytest

from creps_ros.control.flipper_loop import ControlOutput, Mode
from creps_ros.control.markers import (
    ARROW,
    FRONT_FLIPPER_ID,
    HEIGHT_TEXT_ID,
    PROBE_ID,
    REAR_FLIPPER_ID,
    SPHERE,
    TEXT,
    MarkerGeometry,
    controller_markers,
)

GEOMETRY = MarkerGeometry(front_offset=0.25, lookahead=0.20, base_height=0.1, axle_x=0.25,
                          flipper_length=0.35)


def output(front=0.0, rear=0.0, pitch=0.0, height=0.0, mode=Mode.POLICY) -> ControlOutput:
    return ControlOutput(front=front, rear=rear, mode=mode, reasons=(), pitch=pitch,
                         height_ahead=height)


def by_id(out: ControlOutput) -> dict:
    specs = controller_markers(out, GEOMETRY)
    assert len({s.id for s in specs}) == len(specs) == 4
    return {s.id: s for s in specs}


def test_level_robot_probe_on_the_terrain_ahead_and_flippers_at_their_angles():
    m = by_id(output(front=math.pi / 2, rear=0.0, height=0.12))
    probe, text = m[PROBE_ID], m[HEIGHT_TEXT_ID]
    assert probe.kind == SPHERE and text.kind == TEXT
    assert probe.points[0] == pytest.approx((0.45, 0.0, 0.12 - 0.1))
    assert text.points[0][0] == pytest.approx(0.45) and text.points[0][2] > 0.02
    assert text.text == "height +0.120 m"
    front, rear = m[FRONT_FLIPPER_ID], m[REAR_FLIPPER_ID]
    assert front.kind == rear.kind == ARROW
    assert front.points[0] == (0.25, 0.0, 0.0)
    assert front.points[1] == pytest.approx((0.25, 0.0, 0.35))       # straight up
    assert rear.points[0] == (-0.25, 0.0, 0.0)
    assert rear.points[1] == pytest.approx((-0.60, 0.0, 0.0))        # in the track plane
    assert front.color == rear.color


def test_a_raised_rear_flipper_points_up_and_back():
    rear = by_id(output(rear=0.5))[REAR_FLIPPER_ID]
    assert rear.points[1] == pytest.approx(
        (-0.25 - 0.35 * math.cos(0.5), 0.0, 0.35 * math.sin(0.5)))


def test_a_pitched_robot_sees_level_ground_ahead_tilted_in_its_frame():
    """Nose down (positive pitch, REP-103): the level ground ahead lies higher in the
    body's frame than straight below its x axis."""
    pitch = 0.2
    probe = by_id(output(pitch=pitch, height=0.0))[PROBE_ID].points[0]
    c, s = math.cos(pitch), math.sin(pitch)
    assert probe == pytest.approx((c * 0.45 + s * 0.1, 0.0, s * 0.45 - c * 0.1))
    # the distance to the base origin does not change with the pitch
    assert math.hypot(probe[0], probe[2]) == pytest.approx(math.hypot(0.45, 0.1))


def test_unknown_height_and_the_safe_pose_look_different():
    known = by_id(output(height=0.05))
    unknown = by_id(output(height=math.nan, pitch=math.nan, mode=Mode.SAFE))
    assert unknown[HEIGHT_TEXT_ID].text == "height unknown"
    assert unknown[PROBE_ID].points[0] == pytest.approx((0.45, 0.0, -0.1))  # on the ground
    assert unknown[PROBE_ID].color != known[PROBE_ID].color
    assert unknown[FRONT_FLIPPER_ID].color != known[FRONT_FLIPPER_ID].color


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_values_give_finite_markers(bad):
    for spec in controller_markers(output(front=bad, rear=bad, pitch=bad, height=bad),
                                   GEOMETRY):
        assert all(math.isfinite(v) for p in spec.points for v in p)
