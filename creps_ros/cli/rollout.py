"""``python -m creps_ros rollout``: one simulated Safe Traversal episode of one policy, as JSON.

The quickest way to ask the simulator "what does this omega do?": reward, distance, the
safety verdict with the first unsafe event (time, cause, value), the constraint vector
CREPS sees, the peak of every monitored signal and the wall time. Standard output is
only the JSON object (PyBullet's own prints are moved to stderr), so it can be piped
into ``jq`` or read by a script.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from creps_ros.cli.common import (
    POLICY_HELP,
    add_common_arguments,
    build_sim_config,
    join_negative_policy,
    result_to_dict,
    to_jsonable,
)


def build_parser() -> argparse.ArgumentParser:
    from creps_ros.sim.obstacles import describe_obstacles

    parser = argparse.ArgumentParser(
        prog="python -m creps_ros rollout",
        description="Roll out one flipper policy in the PyBullet simulator and print the "
                    "result as JSON.",
        epilog=POLICY_HELP + "obstacles (--obstacle):\n" + describe_obstacles(),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_arguments(parser)
    parser.add_argument("--cautious", action="store_true",
                        help="evaluate with the cautious worst-case evaluator "
                             "(creps_ros.sim.cautious.evaluate_cautious) and print its verdict")
    parser.add_argument("--workers", type=int, default=1,
                        help="with --cautious: processes for the variant rollouts "
                             "(default 1: in this process)")
    parser.add_argument("--indent", type=int, default=2, help="JSON indent (default 2)")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(join_negative_policy(sys.argv[1:] if argv is None else argv))
    if args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    cfg = build_sim_config(parser, args)

    from creps_ros.sim.quiet import c_stdout_redirected

    out: dict[str, Any] = {
        "policy": args.policy.tolist(),
        "obstacle": args.obstacle,
        "seed": args.seed,
        "early_termination": not args.full,
    }
    if args.cautious:
        from creps_ros.sim.cautious import evaluate_cautious

        with c_stdout_redirected():
            if args.workers > 1:
                from creps_ros.sim.executors import make_executor

                with make_executor("process", args.workers) as ex:
                    verdict = evaluate_cautious(args.policy, ex, seed=args.seed, config=cfg)
            else:
                verdict = evaluate_cautious(args.policy, seed=args.seed, config=cfg)
        out["summary"] = verdict.summary()
        out["cautious"] = to_jsonable(verdict)
    else:
        from creps_ros.sim.episode import rollout

        with c_stdout_redirected():
            res = rollout(args.policy, seed=args.seed, config=cfg)
        out.update(result_to_dict(res))
    print(json.dumps(out, indent=args.indent or None, allow_nan=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
