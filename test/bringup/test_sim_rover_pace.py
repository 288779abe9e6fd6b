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
