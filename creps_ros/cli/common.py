"""Pieces shared by the ``rollout`` and ``render`` commands: policy parsing, help text,
JSON conversion.

Bad input must end in a one-line message and exit code 2 (argparse's convention), never
a traceback, because these commands are what a user types first; so every check here
raises ``argparse.ArgumentTypeError`` or returns a message for ``parser.error``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import re
from collections.abc import Sequence
from typing import Any

import numpy as np

from creps_ros.core.flipper_policy import N_PARAMS, PARAM_NAMES

#: The parameter order and sign conventions of ``creps_ros.core.flipper_policy``, short.
POLICY_HELP = """\
policy parameters (--policy W1,W2,W3,W4,W5,W6; units rad/rad, rad/m, rad):
  W1 front pitch gain   W2 front height-ahead gain   W3 front bias
  W4 rear pitch gain    W5 rear height-ahead gain    W6 rear bias
  front_angle = W1*pitch + W2*height_ahead + W3   (rear: W4, W5, W6)
  clipped to the joint limits (-60..+90 deg); "within limits" counts unclipped steps.
conventions:
  flipper angle 0    flipper in the track plane pointing away from the body
  positive angle     raises the flipper tip, for the front and the rear pair alike
  pitch (REP-103)    positive = nose down; climbing onto an obstacle gives negative pitch
  height_ahead [m]   terrain height 0.20 m in front of the body relative to the ground
                     under the robot; positive for an obstacle, negative for a drop
  a leading minus sign works: --policy -3,0,0.6,-3,0,0
examples:
  FLAT (stalls at the pallet)  0,0,0,0,0,0
  CLIMB (crosses it)           0,3,0.5,0,0,0
  AGGRESSIVE (tips over)       -3,0,0.6,-3,0,0
"""

_NUMBER_START = re.compile(r"-[\d.]")


def parse_policy(text: str) -> np.ndarray:
    """``"W1,...,W6"`` -> finite float array of shape (6,); argparse ``type=`` function."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != N_PARAMS or any(p == "" for p in parts):
        raise argparse.ArgumentTypeError(
            f"needs {N_PARAMS} comma-separated numbers ({', '.join(PARAM_NAMES)}), "
            f"got {len([p for p in parts if p])}: {text!r}")
    values = []
    for name, part in zip(PARAM_NAMES, parts, strict=True):
        try:
            v = float(part)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: {part!r} is not a number") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{name}: must be finite, got {part!r}")
        values.append(v)
    return np.array(values)


def join_negative_policy(argv: Sequence[str]) -> list[str]:
    """Turn ``--policy -3,0,...`` into ``--policy=-3,0,...``.

    argparse takes a value starting with ``-`` for an option unless it is a plain
    negative number, and a policy with a negative first gain is common."""
    out: list[str] = []
    items = list(argv)
    i = 0
    while i < len(items):
        tok = items[i]
        if tok == "--policy" and i + 1 < len(items) and _NUMBER_START.match(items[i + 1]):
            out.append(f"--policy={items[i + 1]}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """--policy, --obstacle, --seed, --full (the same meaning in every command)."""
    from creps_ros.sim.obstacles import OBSTACLES

    parser.add_argument("--policy", required=True, type=parse_policy, metavar="W1,...,W6",
                        help="the 6 flipper-policy parameters (order below)")
    parser.add_argument("--obstacle", default="pallet", metavar="NAME",
                        help=f"obstacle preset: {', '.join(OBSTACLES)} (default: pallet)")
    parser.add_argument("--seed", type=int, default=0,
                        help="episode seed: drives the start-pose jitter only (default 0)")
    parser.add_argument("--full", action="store_true",
                        help="run the whole 30 s episode (no early termination at a "
                             "stall or a clear crossing)")
    parser.add_argument("--sim-config", type=str, default=None, metavar="YAML",
                        help="simulator model (default: the package's config/sim.yaml)")


def to_jsonable(obj: Any, drop: frozenset[str] = frozenset({"traces"})) -> Any:
    """Plain JSON types from results of any shape (dataclasses, numpy, nested containers).

    Used for verdicts whose exact class is not fixed yet (the cautious evaluator); fields
    named in ``drop`` (per-step traces: thousands of numbers) are left out, and non-finite
    floats become ``None`` so the output stays strict JSON."""
    if obj is None or isinstance(obj, bool | str):
        return obj
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist(), drop)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name), drop)
                for f in dataclasses.fields(obj) if f.name not in drop}
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v, drop) for k, v in obj.items() if k not in drop}
    if isinstance(obj, list | tuple | set | frozenset):
        return [to_jsonable(v, drop) for v in obj]
    for method in ("as_dict", "to_dict"):
        fn = getattr(obj, method, None)
        if callable(fn):
            return to_jsonable(fn(), drop)
    return str(obj)


def result_to_dict(res: Any) -> dict[str, Any]:
    """A :class:`RolloutResult` as the JSON object the commands print (no traces)."""
    ev = res.first_unsafe
    return {
        "reward": float(res.reward),
        "distance": float(res.distance),
        "safe": bool(res.safe),
        "constraints": {"safe": float(res.constraints[0]),
                        "within_limits": float(res.constraints[1])},
        "first_unsafe": None if ev is None else {
            "time": float(ev.time), "cause": ev.cause, "value": float(ev.value)},
        "terminated": res.terminated,
        "sim_time": float(res.sim_time),
        "peaks": {k: float(v) for k, v in sorted(res.peaks.items())},
        "wall_time": float(res.wall_time),
    }


def build_sim_config(parser: argparse.ArgumentParser, args: argparse.Namespace) -> Any:
    """The simulator model with the chosen obstacle; bad names or files -> ``parser.error``
    (exit 2 with the reason, no traceback)."""
    import yaml

    from creps_ros.sim.config import load_config
    from creps_ros.sim.obstacles import obstacle_config

    try:
        base = load_config(args.sim_config)
    except (OSError, ValueError, TypeError, yaml.YAMLError) as exc:
        parser.error(f"simulator model {args.sim_config or '(config/sim.yaml)'}: {exc}")
    try:
        cfg = obstacle_config(args.obstacle, base)
    except ValueError as exc:
        parser.error(f"--obstacle: {exc}")
    if args.full:
        cfg = cfg.replace(episode={"early_termination": False})
    return cfg
