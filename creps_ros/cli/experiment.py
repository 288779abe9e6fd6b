"""``python -m creps_ros experiment``: the paper's simulation-phase experiment, resumable.

    python -m creps_ros experiment --profile quick|paper|full --out DIR [--arms A,B] [--seeds N]
        [--executor serial|process|ray] [--workers N] [--ray-address ADDR] [--motion N]
        [--no-context] [--report]

What it runs, what it writes and how it resumes: :mod:`creps_ros.experiments`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from creps_ros.common.yaml_config import ConfigError
from creps_ros.experiments.campaign import report_only, run_experiment
from creps_ros.experiments.design import load_experiment
from creps_ros.learning.creps_config import EXECUTOR_KINDS


def parse(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m creps_ros experiment",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--profile", required=True, help="a profile of config/experiment.yaml")
    ap.add_argument("--out", type=Path, required=True, help="results (resumes if present)")
    ap.add_argument("--arms", default=None, help="comma-separated arms (default: profile)")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per arm (default: profile)")
    ap.add_argument("--config", type=Path, default=None, help="another experiment.yaml")
    ap.add_argument("--executor", choices=EXECUTOR_KINDS, default="process")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--ray-address", default=None)
    ap.add_argument("--report", action="store_true",
                    help="only rewrite the report from the runs' saved states (no learning; "
                         "Fig. 6's rollouts of the final policy files run again; safe while "
                         "another process continues the runs)")
    ap.add_argument("--motion", type=int, default=10,
                    help="rollouts per policy of the final motion comparison and of Fig. 6 "
                         "(0: skip)")
    ap.add_argument("--compare", type=Path, default=None,
                    help="another experiment directory (another learning-reward setting): "
                         "the report sets its claims beside these")
    ap.add_argument("--no-context", dest="context", action="store_false",
                    help="skip the profile's contextual part (--arms and --seeds apply to "
                         "the arms only; the part has its own seeds)")
    args = ap.parse_args(argv)
    if args.motion < 0:
        ap.error(f"--motion must be >= 0, got {args.motion}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    try:
        exp = load_experiment(args.profile, args.config,
                              args.arms.split(",") if args.arms else None, args.seeds)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.report:
        return report_only(args.out, exp, args.motion, args.compare)
    return run_experiment(args.out, exp, args.executor, args.workers, args.ray_address,
                          args.context, args.motion, args.compare)


if __name__ == "__main__":
    raise SystemExit(main())
