"""The lock-step tick protocol of sim_rover (creps_ros.sim.lockstep), without ROS."""

from __future__ import annotations

import pytest

from creps_ros.sim.lockstep import Lockstep, Phase

TICK = 25_000_000


def answer(ls: Lockstep, front: float = 0.1, rear: float = 0.2) -> bool:
    return ls.on_answer(ls.stamp_ns, front, rear)


def test_a_step_waits_for_the_controllers_answer_to_the_last_tick():
    ls = Lockstep(TICK, settle_ticks=3, latency_ticks=0)
    ls.first_tick()
    assert not ls.can_step() and ls.stalled_on_answer
    assert not ls.on_answer(TICK, 0.0, 0.0)          # not this tick's answer
    assert answer(ls) and ls.can_step()
    assert not answer(ls)                             # a duplicate counts once
    assert ls.step() == (0.1, 0.2) and ls.stamp_ns == TICK
    assert not ls.can_step()


def test_after_the_settle_time_time_holds_until_a_drive_command_then_waits_for_each():
    ls = Lockstep(TICK, settle_ticks=2, latency_ticks=0)
    ls.first_tick()
    for _ in range(2):
        answer(ls)
        ls.step()
    answer(ls)
    assert ls.phase is Phase.WAIT_DRIVE and not ls.can_step()
    assert not ls.stalled_on_answer                   # a hold, not a stall
    ls.on_drive(0.3)
    assert ls.phase is Phase.DRIVING and ls.can_step()
    ls.step()
    answer(ls)
    assert not ls.can_step() and ls.stalled_on_answer   # the driver's answer is missing
    ls.on_drive(0.3)
    assert ls.can_step()
    ls.step()
    answer(ls)
    ls.on_drive(0.0)                                  # the stop holds time at once
    assert ls.phase is Phase.HELD and not ls.can_step()
    ls.on_reset()
    assert ls.phase is Phase.SETTLING and ls.can_step() and ls.since_reset == 0


def test_a_drive_command_while_settling_is_reported():
    ls = Lockstep(TICK, settle_ticks=4, latency_ticks=0)
    assert ls.on_drive(0.3) is not None and ls.phase is Phase.SETTLING
    assert ls.on_drive(0.0) is None


@pytest.mark.parametrize("latency", [0, 1, 3])
def test_the_answer_to_tick_k_is_applied_in_the_step_after_tick_k_plus_the_latency(latency):
    ls = Lockstep(TICK, settle_ticks=100, latency_ticks=latency)
    ls.first_tick()
    applied = []
    for k in range(8):
        ls.on_answer(ls.stamp_ns, float(k), 0.0)    # the answer to tick k
        cmd = ls.step()                              # the step from tick k to k + 1
        applied.append(None if cmd is None else int(cmd[0]))
    assert applied == [None] * latency + list(range(8 - latency))


def test_stamps_are_exact_multiples_of_the_tick():
    ls = Lockstep(TICK, settle_ticks=1000, latency_ticks=0)
    ls.first_tick()
    for _ in range(4000):
        answer(ls)
        ls.step()
    assert ls.stamp_ns == 4000 * TICK == 100_000_000_000
