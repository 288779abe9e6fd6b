"""Fixtures of the simulator tests: the reference model and the reference policies
(``creps_ros.sim.references``)."""

from __future__ import annotations

import pytest

from creps_ros.sim.config import SimConfig, load_config
from creps_ros.sim.references import AGGRESSIVE, CLIMB, FLAT

__all__ = ["AGGRESSIVE", "CLIMB", "FLAT", "config"]


@pytest.fixture(scope="session")
def config() -> SimConfig:
    return load_config()
