"""The embedded robot (sim.robot.SimulatedRobot): commands clipped to what it can do."""

from __future__ import annotations

import math

import numpy as np
import pytest

from creps_ros.sim.robot import SimulatedRobot


@pytest.fixture(scope="module")
def robot():
    r = SimulatedRobot(world="nominal", max_speed=0.5, max_accel=1.0)
    yield r
    r.close()


def test_flipper_commands_are_clipped_to_the_joint_limits(robot):
    lo, hi = robot.flipper_limits
    reason = robot.command_flippers(1e308, -1e308)
    assert reason is not None and "clipped" in reason
    for _ in range(120):  # 3 s: unclipped, both pairs would pass their limits by ~1 rad
        robot.step()
    angles = np.array(list(robot.joint_angles().values()))
    assert np.all(angles <= hi + 0.05) and np.all(angles >= lo - 0.05)
    assert robot.command_flippers(0.0, 0.0) is None


def test_speed_commands_are_clipped_and_a_non_finite_one_stops(robot):
    robot.reset()
    assert "clipped" in robot.command_speed(1e300)
    for _ in range(int(1.0 / robot.control_dt)):  # 1 m/s^2: at the limit after 0.5 s
        robot.command_speed(1e300)
        robot.step()
    assert robot.speed == 0.5
    assert "not finite" in robot.command_speed(math.nan)
    for _ in range(int(1.0 / robot.control_dt)):
        robot.step()
    assert robot.speed == 0.0


def test_time_runs_on_across_resets_and_the_imu_feels_gravity(robot):
    t = robot.time
    robot.reset()
    assert robot.time == pytest.approx(t)
    robot.step()
    robot.imu()
    robot.step()
    assert robot.imu().specific_force_body[2] == pytest.approx(9.81, abs=1.0)
    assert robot.time > t
