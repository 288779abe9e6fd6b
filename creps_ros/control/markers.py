"""What the flipper controller shows in a visualiser (no ROS): the probe point ahead with
the terrain height measured there, and the commanded flipper angles.

:func:`controller_markers` turns one command
(:class:`~creps_ros.control.flipper_loop.ControlOutput`) and the robot's geometry into
plain :class:`MarkerSpec` values in the robot's base frame (x forward, y left, z up,
pitched with the body); the node turns them into
``visualization_msgs/Marker`` messages. Geometry:

* the probe point lies ``front_offset + lookahead`` ahead of the base origin along the
  heading, level, and the terrain there is ``height_ahead`` above the ground under the
  robot, which is ``base_height`` below the base origin; both are rotated into the body's
  frame by its pitch (REP-103, positive = nose down), so on a slope the marker still sits
  on the terrain;
* the flipper axles are ``axle_x`` ahead of and behind the base origin at its height;
  angle 0 lies in the track plane pointing away from the body, a positive angle raises
  the tip (front and rear alike, mirrored), as the commands do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from creps_ros.control.flipper_loop import ControlOutput, Mode

#: marker kinds (the node maps them to visualization_msgs/Marker types)
SPHERE, TEXT, ARROW = "sphere", "text", "arrow"

#: the marker ids, stable so that each update replaces the previous marker
PROBE_ID, HEIGHT_TEXT_ID, FRONT_FLIPPER_ID, REAR_FLIPPER_ID = 0, 1, 2, 3

Point = tuple[float, float, float]
Color = tuple[float, float, float, float]

#: colours (r, g, b, a): a measured height, an unknown one; flippers under the policy,
#: in the safe pose
MEASURED: Color = (0.1, 0.8, 0.2, 0.9)
UNKNOWN: Color = (0.6, 0.6, 0.6, 0.6)
POLICY: Color = (0.1, 0.5, 1.0, 1.0)
SAFE: Color = (1.0, 0.55, 0.0, 1.0)
WHITE: Color = (1.0, 1.0, 1.0, 1.0)


@dataclass(frozen=True)
class MarkerGeometry:
    """Where things are on the robot, in its base frame [m]."""

    front_offset: float = 0.25
    lookahead: float = 0.20
    base_height: float = 0.092
    axle_x: float = 0.25
    flipper_length: float = 0.35


@dataclass(frozen=True)
class MarkerSpec:
    """One marker: ``points`` is the position of a sphere or a text, the start and the
    end of an arrow; ``scale`` as in visualization_msgs/Marker (a sphere's diameters, a
    text's height in ``z``, an arrow's shaft and head diameters and head length)."""

    id: int
    kind: str
    points: tuple[Point, ...]
    scale: Point
    color: Color
    text: str = ""


def _body(x: float, z: float, pitch: float) -> Point:
    """A point ``x`` ahead of and ``z`` above the base origin in the level heading frame,
    in the base frame pitched by ``pitch`` (REP-103: about y, positive nose down)."""
    c, s = math.cos(pitch), math.sin(pitch)
    return (c * x - s * z, 0.0, s * x + c * z)


def _flipper_tip(geometry: MarkerGeometry, angle: float, front: bool) -> Point:
    reach = geometry.axle_x + geometry.flipper_length * math.cos(angle)
    return ((reach if front else -reach), 0.0, geometry.flipper_length * math.sin(angle))


def controller_markers(out: ControlOutput, geometry: MarkerGeometry) -> list[MarkerSpec]:
    """The probe sphere, the height text and the two flipper arrows of one command.

    A height that is not finite (unknown: no map yet, stale input) puts a grey sphere on
    the ground at the probe point and says "height unknown"; a pitch that is not finite
    counts as level; a commanded angle that is not finite (never sent: the loop commands
    finite angles) is drawn at 0."""
    pitch = out.pitch if math.isfinite(out.pitch) else 0.0
    distance = geometry.front_offset + geometry.lookahead
    known = math.isfinite(out.height_ahead)
    height = out.height_ahead if known else 0.0
    probe = _body(distance, height - geometry.base_height, pitch)
    label = _body(distance, height - geometry.base_height + 0.08, pitch)
    color = POLICY if out.mode is Mode.POLICY else SAFE
    specs = [
        MarkerSpec(PROBE_ID, SPHERE, (probe,), (0.05, 0.05, 0.05),
                   MEASURED if known else UNKNOWN),
        MarkerSpec(HEIGHT_TEXT_ID, TEXT, (label,), (0.0, 0.0, 0.04), WHITE,
                   f"height {height:+.3f} m" if known else "height unknown"),
    ]
    for marker_id, angle, front in ((FRONT_FLIPPER_ID, out.front, True),
                                    (REAR_FLIPPER_ID, out.rear, False)):
        angle = angle if math.isfinite(angle) else 0.0
        axle = ((geometry.axle_x if front else -geometry.axle_x), 0.0, 0.0)
        specs.append(MarkerSpec(marker_id, ARROW, (axle, _flipper_tip(geometry, angle, front)),
                                (0.02, 0.04, 0.05), color))
    return specs


__all__ = ["ARROW", "FRONT_FLIPPER_ID", "HEIGHT_TEXT_ID", "MarkerGeometry", "MarkerSpec",
           "PROBE_ID", "REAR_FLIPPER_ID", "SPHERE", "TEXT", "controller_markers"]
