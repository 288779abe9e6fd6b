"""The octomap benchmark runs end to end and its long drive reports a map that frees what it
prunes (nodes in the tree equal to the nodes octomap counts as allocated)."""

from __future__ import annotations

import re

from creps_ros.bench import octomap_update


def test_the_long_drive_prunes_and_reports_no_unreachable_nodes(capsys) -> None:
    octomap_update.main(["--scans", "3", "--points", "1000", "--drive-scans", "60"])
    out = capsys.readouterr().out
    assert "long drive: 60 scans" in out
    pruned = re.search(r"scans that pruned: (\d+)", out)
    assert pruned and int(pruned.group(1)) >= 4, out          # 1.8 m: a prune per ~0.25 m
    nodes = re.search(r"nodes in the tree (\d+), allocated as octomap counts them (\d+)", out)
    assert nodes and int(nodes.group(1)) > 0 and nodes.group(1) == nodes.group(2), out
