"""The 6-parameter linear lower-level flipper policy of the Safe Traversal task.

Parameter order (``omega``, length 6)::

    omega[0]  front pair: weight on body pitch          [rad / rad]
    omega[1]  front pair: weight on terrain height ahead [rad / m]
    omega[2]  front pair: bias                           [rad]
    omega[3]  rear pair:  weight on body pitch          [rad / rad]
    omega[4]  rear pair:  weight on terrain height ahead [rad / m]
    omega[5]  rear pair:  bias                           [rad]

    front_angle = omega[0] * pitch + omega[1] * height_ahead + omega[2]
    rear_angle  = omega[3] * pitch + omega[4] * height_ahead + omega[5]

Conventions
-----------
* Flipper angle 0: the flipper lies in the track plane, pointing away from the
  body (front flippers forward, rear flippers backward).
* Positive flipper angle raises the flipper *tip* (away from the ground), for the
  front and the rear pair alike, so equal angles give a mirror-symmetric pose.
  In the body frame (x forward, z up) that is a rotation about -y for the front
  joints and about +y for the rear joints.
* Pitch follows REP-103: rotation about the body y axis (pointing left), so a
  *positive pitch is nose down* and a robot climbing onto an obstacle has
  negative pitch.
* Height ahead: terrain height [m] at the look-ahead point (default 0.20 m in
  front of the body), relative to the ground plane under the robot
  (``base_footprint``); positive for an obstacle, negative for a drop.

Commands outside the joint limits are clipped; ``saturated`` says so, which is
what the mechanical-limit constraint of CREPS measures.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_PARAMS = 6
PARAM_NAMES = (
    "front_pitch_gain",
    "front_height_gain",
    "front_bias",
    "rear_pitch_gain",
    "rear_height_gain",
    "rear_bias",
)

#: Default joint limits [rad] for both pairs: 60 deg tip down to 90 deg tip up.
DEFAULT_LIMITS = (-np.pi / 3.0, np.pi / 2.0)


@dataclass(frozen=True)
class FlipperCommand:
    """Flipper angles for one control step, after clipping to the joint limits."""

    front: float
    rear: float
    front_saturated: bool
    rear_saturated: bool

    @property
    def saturated(self) -> bool:
        return self.front_saturated or self.rear_saturated


def validate_omega(omega: object) -> np.ndarray:
    """Return ``omega`` as a float array of shape (6,) or raise ``ValueError``."""
    arr = np.asarray(omega, dtype=float)
    if arr.shape != (N_PARAMS,):
        raise ValueError(
            f"flipper policy needs {N_PARAMS} parameters {PARAM_NAMES}, got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"flipper policy parameters must be finite, got {arr.tolist()}")
    return arr


def _validate_limits(limits: tuple[float, float], name: str) -> tuple[float, float]:
    lo, hi = float(limits[0]), float(limits[1])
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise ValueError(f"{name} flipper limits must be finite with lower < upper, got {limits}")
    return lo, hi


class LinearFlipperPolicy:
    """Linear map (pitch, height ahead) -> (front, rear) flipper angles."""

    def __init__(
        self,
        omega: object,
        front_limits: tuple[float, float] = DEFAULT_LIMITS,
        rear_limits: tuple[float, float] = DEFAULT_LIMITS,
    ) -> None:
        self.omega = validate_omega(omega)
        self.front_limits = _validate_limits(front_limits, "front")
        self.rear_limits = _validate_limits(rear_limits, "rear")
        self.omega.flags.writeable = False

    def raw(self, pitch: float, height_ahead: float) -> tuple[float, float]:
        """Unclipped (front, rear) angles [rad]."""
        w = self.omega
        front = w[0] * pitch + w[1] * height_ahead + w[2]
        rear = w[3] * pitch + w[4] * height_ahead + w[5]
        return float(front), float(rear)

    def command(self, pitch: float, height_ahead: float) -> FlipperCommand:
        """Clipped command for one step; inputs must be finite (the caller's watchdog
        decides what to do with bad sensor values, the policy never guesses)."""
        if not (np.isfinite(pitch) and np.isfinite(height_ahead)):
            raise ValueError(
                f"policy inputs must be finite, got pitch={pitch}, height_ahead={height_ahead}"
            )
        front, rear = self.raw(pitch, height_ahead)
        flo, fhi = self.front_limits
        rlo, rhi = self.rear_limits
        return FlipperCommand(
            front=min(max(front, flo), fhi),
            rear=min(max(rear, rlo), rhi),
            front_saturated=not (flo <= front <= fhi),
            rear_saturated=not (rlo <= rear <= rhi),
        )

    def __repr__(self) -> str:
        params = ", ".join(f"{v:.4g}" for v in self.omega)
        return f"LinearFlipperPolicy([{params}])"
