"""The 6-parameter lower-level flipper policy: order, signs, limits, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from creps_ros.core.flipper_policy import (
    DEFAULT_LIMITS,
    N_PARAMS,
    PARAM_NAMES,
    LinearFlipperPolicy,
    validate_omega,
)


def test_parameter_order_front_then_rear():
    pol = LinearFlipperPolicy([1.0, 2.0, 0.1, -1.0, -2.0, -0.1])
    front, rear = pol.raw(pitch=0.2, height_ahead=0.05)
    assert front == pytest.approx(1.0 * 0.2 + 2.0 * 0.05 + 0.1)
    assert rear == pytest.approx(-1.0 * 0.2 - 2.0 * 0.05 - 0.1)
    assert len(PARAM_NAMES) == N_PARAMS == 6


def test_clipping_reports_saturation():
    lo, hi = DEFAULT_LIMITS
    pol = LinearFlipperPolicy([0, 0, 5.0, 0, 0, -5.0])
    cmd = pol.command(0.0, 0.0)
    assert cmd.front == hi and cmd.rear == lo
    assert cmd.front_saturated and cmd.rear_saturated and cmd.saturated
    inside = LinearFlipperPolicy([0, 0, 0.3, 0, 0, -0.2]).command(0.0, 0.0)
    assert not inside.saturated and inside.front == pytest.approx(0.3)


@pytest.mark.parametrize("omega", [[1, 2, 3], np.zeros((2, 3)), [0, 0, 0, 0, 0, np.nan],
                                   [0, 0, 0, 0, np.inf, 0]])
def test_malformed_omega_is_rejected(omega):
    with pytest.raises(ValueError, match="flipper policy"):
        validate_omega(omega)


def test_non_finite_inputs_are_rejected_not_guessed():
    pol = LinearFlipperPolicy(np.zeros(6))
    with pytest.raises(ValueError, match="finite"):
        pol.command(float("nan"), 0.0)
    with pytest.raises(ValueError, match="finite"):
        pol.command(0.0, float("inf"))


def test_bad_limits_and_read_only_parameters():
    with pytest.raises(ValueError, match="limits"):
        LinearFlipperPolicy(np.zeros(6), front_limits=(1.0, -1.0))
    pol = LinearFlipperPolicy(np.zeros(6))
    with pytest.raises(ValueError):
        pol.omega[0] = 1.0
