"""The controller's inputs in lock-step (creps_ros.control.lockstep_inputs): the answer to a tick
does not depend on the order the transport delivers the tick's messages in."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from creps_ros.control.flipper_loop import FlipperLoop, LoopConfig
from creps_ros.control.lockstep_inputs import LockstepFeed
from creps_ros.safety.certificate import CertificateVerifier, issue_certificate

TICK = 25_000_000
KEY = b"k" * 32
OMEGA = [0.5, 2.0, 0.3, 0.0, 1.0, -0.2]
KINDS = ("odom", "points", "imu")


def _loop() -> FlipperLoop:
    loop = FlipperLoop(LoopConfig(), CertificateVerifier(KEY))
    ok, why = loop.offer_certificate(issue_certificate(
        KEY, OMEGA, candidate_id="c0", now=0.0, validity_s=60.0, model_id="m"), 0.0)
    assert ok, why
    return loop


def _scan(x: float) -> np.ndarray:
    """Ground ahead of the laser (0.16 m up), and a step 0.1 m high beyond ``x``."""
    xs, ys = np.meshgrid(np.linspace(0.3, 1.2, 40), np.linspace(-0.3, 0.3, 15))
    z = np.where(xs > x, -0.06, -0.16)
    return np.column_stack([xs.ravel(), ys.ravel(), z.ravel()])


def _messages(k: int) -> list[tuple]:
    """Tick k's messages: odometry, a scan every 4th tick, the IMU (pitch grows)."""
    t = k * TICK
    pitch = 0.01 * k
    quat = (0.0, np.sin(pitch / 2), 0.0, np.cos(pitch / 2))
    msgs = [("odom", t, (0.01 * k, 0.0, 0.092), (0.0, 0.0, 0.0, 1.0))]
    if k % 4 == 0:
        msgs.append(("points", t, _scan(0.8 - 0.01 * k)))
    msgs.append(("imu", t, quat))
    return msgs


def _run(order: tuple[str, ...]) -> list[tuple]:
    """Feed 12 ticks, each tick's messages in ``order`` of their kinds, each followed by a
    late duplicate of its IMU (a resend); the answers."""
    feed = LockstepFeed(_loop())
    outputs = []
    for k in range(12):
        msgs = sorted(_messages(k), key=lambda m: order.index(m[0]))
        for kind, *args in [*msgs, msgs[-1]]:
            outputs += getattr(feed, f"on_{kind}")(*args)
    return [(o.stamp_ns, o.output.front, o.output.rear, o.output.mode, o.output.reasons)
            for o in outputs]


def test_every_imu_gets_one_answer_stamped_with_it():
    out = _run(KINDS)
    assert [s for s, *_ in out] == [k * TICK for k in range(12)]


@pytest.mark.parametrize("order", list(itertools.permutations(KINDS)))
def test_the_answers_do_not_depend_on_the_delivery_order(order):
    reference = _run(KINDS)
    assert _run(order) == reference
    assert any(mode == "policy" for *_, mode, _r in reference)


def test_an_imu_waits_for_the_odometry_of_its_tick():
    feed = LockstepFeed(_loop())
    assert feed.on_imu(0, (0.0, 0.0, 0.0, 1.0)) == []
    out = feed.on_odom(0, (0.0, 0.0, 0.092), (0.0, 0.0, 0.0, 1.0))
    assert [o.stamp_ns for o in out] == [0]
