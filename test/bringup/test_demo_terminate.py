"""A SIGTERM to the demo (a supervisor stopping it, ``kill``) stops its whole graph: no
node, recorder or map process is left running."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from test.nodes.harness import REPO, next_domain_id

pytestmark = pytest.mark.slow


def processes_naming(text: str) -> list[str]:
    out = subprocess.run(["pgrep", "-af", text], capture_output=True, text=True).stdout
    return [line for line in out.splitlines() if "pgrep" not in line]


def test_sigterm_stops_the_demo_graph(tmp_path):
    out = tmp_path / "demo"
    log = open(tmp_path / "demo.log", "w")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    demo = subprocess.Popen(
        [sys.executable, "-m", "creps_ros", "demo", "--out", str(out), "--no-render",
         "--domain-id", str(next_domain_id()), "--episodes", "2", "--iterations", "0"],
        cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        end = time.monotonic() + 240
        while "[batch 0]" not in (tmp_path / "demo.log").read_text():
            assert demo.poll() is None, (tmp_path / "demo.log").read_text()
            assert time.monotonic() < end, (tmp_path / "demo.log").read_text()
            time.sleep(0.2)
        # the graph runs: its nodes name the demo's directory on their command lines
        assert len(processes_naming(str(out))) >= 4, processes_naming(str(out))
        demo.send_signal(signal.SIGTERM)
        assert demo.wait(120) != 0
        end = time.monotonic() + 60
        while processes_naming(str(out)) and time.monotonic() < end:
            time.sleep(0.5)
        assert processes_naming(str(out)) == [], (tmp_path / "demo.log").read_text()
    finally:
        if demo.poll() is None:
            demo.kill()
        for line in processes_naming(str(out)):
            os.kill(int(line.split()[0]), signal.SIGKILL)
        log.close()
