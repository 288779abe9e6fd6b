"""``python -m creps_ros rollout``: one simulated Safe Traversal episode of one policy, as JSON.

The quickest way to ask the simulator "what does this omega do?": reward, distance, the
safety verdict with the first unsafe event (time, cause, value), the constraint vector
CREPS sees, the peak of every monitored signal and the wall time. Standard output is
only the JSON object (PyBullet's own prints are moved to stderr), so it can be piped
into ``jq`` or read by a script.
"""

from __future__ import annotations

import argparse
import inspect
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


def _cautious_evaluator() -> Any | None:
    """``evaluate_cautious`` if this checkout has it, else None.

    Only a missing ``creps_ros.sim.cautious`` module or function means "not available";
    an import error *inside* that module is a real bug and propagates."""
    import importlib

    try:
        cautious = importlib.import_module("creps_ros.sim.cautious")
    except ModuleNotFoundError as exc:
        if exc.name == "creps_ros.sim.cautious":
            return None
        raise
    return getattr(cautious, "evaluate_cautious", None)


def _call_cautious(fn: Any, omega: Any, seed: int, config: Any, workers: int) -> Any:
    """Pass seed, config and a process pool only if the evaluator takes them (its signature
    is not fixed yet)."""
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        params = {}
    kwargs: dict[str, Any] = {}
    if "seed" in params:
        kwargs["seed"] = seed
    if "config" in params:
        kwargs["config"] = config
    if workers > 1 and "executor" in params:
        from creps_ros.sim.executors import make_executor

        with make_executor("process", workers) as ex:
            return fn(omega, executor=ex, **kwargs)
    return fn(omega, **kwargs)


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
        fn = _cautious_evaluator()
        if fn is None:
            print("error: --cautious needs creps_ros.sim.cautious.evaluate_cautious, which "
                  "this installation does not have yet; run without --cautious for a plain "
                  "rollout", file=sys.stderr)
            return 1
        with c_stdout_redirected():
            verdict = _call_cautious(fn, args.policy, args.seed, cfg, args.workers)
        summary = getattr(verdict, "summary", None)
        if callable(summary):
            out["summary"] = summary()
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
