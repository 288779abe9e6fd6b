"""The short fault campaign end to end: every class reports 0 failures.

Runs ``python -m test.faults --short`` in a subprocess (real node processes on
ROS domain 232) and reads its table; no timing thresholds. The cases on the gate's
``safety_gate/evaluate`` action ran: its fuzzed goals, the learner's hostile results, and
in class 5 the 1 MB goals against the gate's memory and the signed goals amid a flood of
unsigned ones.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

#: the checkout: the campaign is a test harness (``test.faults``), not package code
REPO = Path(__file__).resolve().parents[2]
CLASSES = ("1 fuzz", "2 certificates", "3 parameters", "4 kills", "5 burst", "6 soak",
           "7 clocks", "8 disk")


@pytest.mark.slow
def test_short_campaign_reports_no_failures(tmp_path):
    out = tmp_path / "faults.md"
    proc = subprocess.run([sys.executable, "-m", "test.faults", "--short", "--out", str(out)],
                          capture_output=True, text=True, timeout=900, cwd=REPO)
    report = proc.stdout + proc.stderr
    assert proc.returncode in (0, 1), report      # 2: the campaign itself could not run
    rows = dict(re.findall(r"^\| (\d [a-z]+) \| \d+ \| (\d+) \|$", out.read_text(), re.M))
    assert set(rows) == set(CLASSES), report
    assert {name: int(n) for name, n in rows.items()} == dict.fromkeys(CLASSES, 0), report
    for figure in ("- gate evaluate goals: ", "- learner evaluate results: ",
                   "- hostile goal memory: ", "- goal flood: ", "- recorder memory ("):
        assert figure in out.read_text(), report
    assert proc.returncode == 0, report


def test_the_document_to_rewrite_is_an_argument_checked_before_the_campaign(tmp_path):
    """No path computed from the package's location (an installed package has no docs/):
    without --doc nothing is rewritten, and a --doc that does not exist is refused before
    any node starts."""
    from test.faults import __main__ as faults

    assert not hasattr(faults, "DOC")
    with pytest.raises(SystemExit) as exc:
        faults.main(["--doc", str(tmp_path / "absent.md")])
    assert exc.value.code == 2
