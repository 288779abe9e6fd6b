"""sim_rover says how fast it really runs, and the demo reads it from the log."""

from __future__ import annotations

import re
import time

from creps_ros.bringup.demo import _pace
from test.nodes.harness import NodeProcess, next_domain_id


def test_sim_rover_logs_the_real_time_factor_it_reaches(tmp_path):
    proc = NodeProcess("creps_ros.nodes.sim_rover", next_domain_id(), tmp_path, [
        "--params-file", "config/sim_rover.yaml", "-p", "pace_period:=1.0",
        "-p", "real_time_factor:=2.0", "-p", "world:=nominal"])
    try:
        end = time.monotonic() + 90
        while len(re.findall(r"x[0-9.]+ real time \(asked x2\)", proc.log())) < 2:
            assert proc.alive() and time.monotonic() < end, proc.log()
            time.sleep(0.2)
    finally:
        proc.stop()
    pace = _pace(proc.log_path)
    assert pace is not None and pace["windows"] >= 2
    # it ran: some simulated time per wall second, and not faster than asked (+ jitter)
    assert 0.0 < pace["lowest"] <= pace["median"] <= 2.0 * 1.2


def test_in_lock_step_without_a_controller_time_stands_still_and_the_log_says_why(tmp_path):
    """Lock-step: no answer, no step; after stall_grace the log names what is missing."""
    proc = NodeProcess("creps_ros.nodes.sim_rover", next_domain_id(), tmp_path, [
        "--params-file", "config/sim_rover.yaml", "-p", "lockstep:=true",
        "-p", "stall_grace:=1.0", "-p", "world:=nominal"])
    try:
        end = time.monotonic() + 90
        while "waiting" not in proc.log():
            assert proc.alive() and time.monotonic() < end, proc.log()
            time.sleep(0.2)
        log = proc.log()
    finally:
        proc.stop()
    assert re.search(r"lock-step: simulated time stands at 0\.000 s waiting \d+ s \(wall\) "
                     r"for the controller's answer to tick 0", log), log


def test_in_lock_step_the_reset_answers_with_the_time_it_placed_the_robot(tmp_path):
    """The settle time runs from the reset at once (a controller answering every tick), so
    a caller's own clock may be ticks later when the answer comes: the answer says when.
    Was: a Trigger whose caller read its clock after the call, later on a busy machine."""
    from creps_ros_interfaces.msg import ControllerState
    from creps_ros_interfaces.srv import ResetRobot
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Imu

    from test.nodes.harness import RosDriver

    domain = next_domain_id()
    proc = NodeProcess("creps_ros.nodes.sim_rover", domain, tmp_path, [
        "--params-file", "config/sim_rover.yaml", "-p", "lockstep:=true",
        "-p", "world:=nominal", "-p", "settle_time:=0.5", "-p", "real_time_factor:=4.0"])
    ros = RosDriver(domain)
    stamps: list[int] = []
    answer = ros.node.create_publisher(ControllerState, "flipper_controller/state", 10)

    def on_imu(msg: Imu) -> None:   # the controller: answer every tick at once
        stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        answer.publish(ControllerState(header=msg.header))

    ros.node.create_subscription(Imu, "imu", on_imu, qos_profile_sensor_data)
    client = ros.node.create_client(ResetRobot, "sim_rover/reset")
    try:
        # start-up: tick 0, 20 settle ticks of 25 ms, then time holds for a drive command
        assert ros.pump(90, until=lambda: stamps and stamps[-1] == 500_000_000), proc.log()
        assert not ros.pump(1.0, until=lambda: stamps[-1] > 500_000_000)   # it holds
        assert ros.pump(30, until=client.service_is_ready)
        future = client.call_async(ResetRobot.Request())
        assert ros.pump(30, until=future.done)
        resp = future.result()
        assert resp.success
        assert (resp.stamp.sec, resp.stamp.nanosec) == (0, 500_000_000)
        assert ros.pump(30, until=lambda: stamps[-1] == 1_000_000_000), stamps[-5:]
        assert not ros.pump(1.0, until=lambda: stamps[-1] > 1_000_000_000)
    finally:
        ros.close()
        proc.stop()


def test_reliable_and_sensor_data_subscribers_both_get_the_sensors(tmp_path):
    """REP-2003: sim_rover publishes imu, odom and points with the system default QoS, so
    a reliable subscriber (RViz's default, ``ros2 topic echo``) gets them as a best-effort
    one does (was: best-effort publishers, "incompatible QoS" for a reliable subscriber)."""
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import Imu, PointCloud2

    from test.nodes.harness import RosDriver

    domain = next_domain_id()
    proc = NodeProcess("creps_ros.nodes.sim_rover", domain, tmp_path, [
        "--params-file", "config/sim_rover.yaml", "-p", "world:=nominal"])
    ros = RosDriver(domain)
    got: dict[tuple[str, str], int] = {}
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    for kind, qos in (("reliable", reliable), ("sensor", qos_profile_sensor_data)):
        for topic, msg_type in (("imu", Imu), ("odom", Odometry), ("points", PointCloud2)):
            got[(kind, topic)] = 0

            def count(_msg, key=(kind, topic)) -> None:
                got[key] += 1

            ros.node.create_subscription(msg_type, topic, count, qos)
    try:
        assert ros.pump(90, until=lambda: all(n >= 3 for n in got.values())), (
            got, proc.log())
    finally:
        ros.close()
        proc.stop()
