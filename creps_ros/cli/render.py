"""``python -m creps_ros render``: a rollout as pictures, headless.

A side view that follows the robot, rendered with PyBullet's TinyRenderer in DIRECT mode
(no display, no GPU): ``.png`` gives a contact sheet of frames spread over the episode
(``--frames 1``: one frame, the end), ``.gif`` an animation at simulated-time speed.
Seeing *how* a policy fails (nose-dive, flip backwards, grinding at the face) is what the
numbers of ``rollout`` cannot show. The rollout's JSON summary goes to stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from creps_ros.cli.common import (
    POLICY_HELP,
    add_common_arguments,
    build_sim_config,
    join_negative_policy,
    result_to_dict,
)

FORMATS = (".png", ".gif")


def build_parser() -> argparse.ArgumentParser:
    from creps_ros.sim.obstacles import describe_obstacles

    parser = argparse.ArgumentParser(
        prog="python -m creps_ros render",
        description="Render one rollout headless (PyBullet TinyRenderer) to a PNG contact "
                    "sheet or an animated GIF; print the rollout result as JSON.",
        epilog=POLICY_HELP + "obstacles (--obstacle):\n" + describe_obstacles(),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_arguments(parser)
    parser.add_argument("--out", required=True, type=Path, metavar="FILE.png|FILE.gif",
                        help="output image; the suffix picks the format")
    parser.add_argument("--fps", type=float, default=5.0,
                        help="frames per simulated second (default 5; GIF plays in real time)")
    parser.add_argument("--frames", type=int, default=8,
                        help="PNG only: frames on the contact sheet (default 8; 1 = last frame)")
    parser.add_argument("--columns", type=int, default=4, help="PNG only: sheet columns")
    parser.add_argument("--size", default="320x240", metavar="WxH",
                        help="frame size in pixels (default 320x240)")
    return parser


def _parse_size(parser: argparse.ArgumentParser, text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        parser.error(f"--size: expected WxH, e.g. 320x240, got {text!r}")
    if not (16 <= w <= 1920 and 16 <= h <= 1080):
        parser.error(f"--size: {w}x{h} is outside 16x16 .. 1920x1080")
    return w, h


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(join_negative_policy(sys.argv[1:] if argv is None else argv))
    suffix = args.out.suffix.lower()
    if suffix not in FORMATS:
        parser.error(f"--out: the file name must end in .png or .gif, got {args.out.name!r}")
    if not (args.fps > 0 and args.fps <= 40):
        parser.error(f"--fps must be in (0, 40] (the control rate), got {args.fps}")
    if args.frames < 1 or args.columns < 1:
        parser.error("--frames and --columns must be >= 1")
    width, height = _parse_size(parser, args.size)
    cfg = build_sim_config(parser, args)

    from creps_ros.sim.camera import Camera, render_rollout, save_gif, save_png
    from creps_ros.sim.quiet import c_stdout_redirected

    t0 = time.perf_counter()
    with c_stdout_redirected():
        frames, res = render_rollout(args.policy, seed=args.seed, config=cfg, fps=args.fps,
                                     camera=Camera(width=width, height=height))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".gif":
        n = save_gif(frames, str(args.out), args.fps)
    else:
        n = save_png(frames, str(args.out), args.frames, args.columns)
    out = {"policy": args.policy.tolist(), "obstacle": args.obstacle, "seed": args.seed,
           "early_termination": not args.full, **result_to_dict(res),
           "image": str(args.out), "frames": n, "frames_rendered": len(frames),
           "render_wall_time": time.perf_counter() - t0}
    print(json.dumps(out, indent=2, allow_nan=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
