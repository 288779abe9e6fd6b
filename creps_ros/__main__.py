"""``python -m creps_ros COMMAND``: command-line entry points of the package."""

from __future__ import annotations

import sys

#: Command -> (module with ``main(argv)``, one-line summary).  Modules are imported only
#: when their command runs, so ``--help`` does not load PyBullet or matplotlib.
COMMANDS = {
    "demo": ("creps_ros.bringup.demo", "the whole ROS graph on the simulated rover, recorded "
             "(make demo)"),
    "learn": ("creps_ros.cli.learn", "CREPS learning run in the rover simulator, no ROS"),
    "experiment": ("creps_ros.cli.experiment", "the paper's simulation-phase experiment: "
                   "CREPS, REPS and CMA-ES arms over seeds, resumable"),
    "rollout": ("creps_ros.cli.rollout", "roll out one flipper policy, print the result as JSON"),
    "render": ("creps_ros.cli.render", "render a rollout headless to a PNG contact sheet or GIF"),
    "frames": ("creps_ros.cli.bag_frames", "draw a recorded bag's frames, cloud and robot model as "
               "RViz would (matplotlib)"),
}


def usage() -> str:
    lines = ["usage: python -m creps_ros {" + ",".join(COMMANDS) + "} [options]"]
    width = max(map(len, COMMANDS))
    lines += [f"  {name:<{width}} {summary}" for name, (_, summary) in COMMANDS.items()]
    lines.append("'python -m creps_ros COMMAND --help' describes a command's options.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        if argv and argv[0] not in ("-h", "--help"):
            print(f"error: unknown command {argv[0]!r}", file=sys.stderr)
        print(usage())
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    import importlib

    module = importlib.import_module(COMMANDS[argv[0]][0])
    return int(module.main(argv[1:]) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
