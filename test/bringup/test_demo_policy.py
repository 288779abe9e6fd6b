"""``python -m creps_ros demo --initial-policy``: a policy it cannot start from is a clear
error before any process starts."""

from __future__ import annotations

import numpy as np
import pytest

from creps_ros.bringup.demo import main
from creps_ros.core.gaussian import LinearGaussianPolicy


def test_a_contextual_starting_policy_is_a_clear_error(tmp_path, capsys):
    path = tmp_path / "contextual.json"
    LinearGaussianPolicy(np.zeros(6), np.eye(6), gain=np.zeros((6, 1))).save(path)
    with pytest.raises(SystemExit) as exc:
        main(["--initial-policy", str(path), "--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    assert "1 context feature" in capsys.readouterr().err
    assert not (tmp_path / "out" / "bag").exists()
