"""The node graphs the package runs, defined once for the ROS launch file and the runner.

* ``rover`` — on the robot: flipper_controller + safety_gate + learner;
* ``demo`` — the same plus ``sim_rover``, the embedded simulated robot (sim time).

``launch_scripts/creps.launch.py`` turns these into ``launch_ros`` Node actions on
a ROS install; :mod:`creps_ros.bringup.runner` starts the same nodes as processes
from the pip environment, where ``ros2 launch`` does not exist.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path


@dataclass(frozen=True)
class NodeSpec:
    name: str                     # node name == executable (console script) name
    module: str                   # python -m module (pip environment)
    params_file: str              # config/<file>
    parameters: dict = field(default_factory=dict)   # overrides set by the graph
    needs_key: bool = False       # gets key_file := the shared gate key (the gate signs
                                  # certificates and verdicts with it, the learner its
                                  # candidates, the controller checks certificates)


def graph(profile: str) -> list[NodeSpec]:
    """Nodes of ``profile`` ('rover' or 'demo'), in start order."""
    sim_time = profile == "demo"
    common = {"use_sim_time": sim_time}
    nodes = [
        NodeSpec("flipper_controller", "creps_ros.nodes.flipper_controller",
                 "flipper_controller.yaml", dict(common), needs_key=True),
        NodeSpec("safety_gate", "creps_ros.nodes.safety_gate", "safety_gate.yaml",
                 dict(common), needs_key=True),
        NodeSpec("learner", "creps_ros.nodes.learner", "learner.yaml",
                 dict(common, **({"reset_service": "sim_rover/reset"} if sim_time else {})),
                 needs_key=True),  # signs its candidates, checks verdicts
    ]
    if profile == "demo":
        nodes.insert(0, NodeSpec("sim_rover", "creps_ros.nodes.sim_rover", "sim_rover.yaml",
                                 {"use_sim_time": False}))
    elif profile != "rover":
        raise ValueError(f"unknown graph profile {profile!r} (rover | demo)")
    return nodes


def run_parameters(run_dir: str | PathLike[str]) -> dict[str, dict[str, str]]:
    """The per-run state files of a graph started in ``run_dir`` (the runner's and the
    launch file's): the learner's state, and the controller's accepted certificate nonces,
    persisted so that a certificate captured before a controller restart is refused after
    it (a replay; without the file the controller's memory starts empty)."""
    run = Path(run_dir)
    return {"learner": {"state_dir": str(run / "learner_state")},
            "flipper_controller": {"nonce_file": str(run / "controller_nonces.json")}}
