"""The ``rollout`` and ``render`` commands, and the obstacle presets behind ``--obstacle``.

The commands run as subprocesses, the way a user runs them: standard output must be one
JSON object (PyBullet's C-level prints moved away), bad input exit code 2 with a message
and no traceback.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from creps_ros.sim.obstacles import OBSTACLES, obstacle_config

FLAT = "0,0,0,0,0,0"
AGGRESSIVE = "-3,0,0.6,-3,0,0"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _cli(*args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "creps_ros", *args], capture_output=True,
                          text=True, timeout=timeout)


# ---------------------------------------------------------------------- obstacle presets


def test_every_obstacle_preset_builds_its_terrain():
    from creps_ros.sim.terrain import Terrain

    heights = {}
    for name in OBSTACLES:
        cfg = obstacle_config(name)
        heights[name] = Terrain.from_config(cfg.terrain, face_x=1.0).max_height()
    assert heights["pallet"] == pytest.approx(0.144)
    assert heights["double_pallet"] == pytest.approx(0.288)
    assert heights["step_60"] == pytest.approx(0.06)
    assert heights["flat"] == 0.0
    assert obstacle_config("pallet_yaw15").terrain.yaw == pytest.approx(np.radians(15))
    assert obstacle_config("pallet_across").terrain.along_length is False


def test_presets_change_only_the_terrain():
    base = obstacle_config("pallet")
    step = obstacle_config("step_100", base)
    assert step.terrain.kind == "step" and step.terrain.step_height == 0.1
    assert (step.rover, step.episode, step.safety, step.physics) == (
        base.rover, base.episode, base.safety, base.physics)


def test_unknown_obstacle_names_the_choices():
    with pytest.raises(ValueError, match="step_100"):
        obstacle_config("moon")


# ---------------------------------------------------------------------- rollout


def test_rollout_of_flat_flippers_stalls_safely_and_prints_only_json():
    proc = _cli("rollout", "--policy", FLAT)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)  # nothing but the JSON object on stdout
    assert out["policy"] == [0.0] * 6 and out["obstacle"] == "pallet" and out["seed"] == 0
    assert out["reward"] < 0.2 and out["safe"] is True
    assert out["first_unsafe"] is None and out["terminated"] == "stall"
    assert out["constraints"] == {"safe": 1.0, "within_limits": 1.0}
    assert {"tilt_deg", "hit"} <= set(out["peaks"]) and out["wall_time"] > 0


def test_rollout_reports_the_first_unsafe_event_and_takes_a_leading_minus():
    proc = _cli("rollout", "--policy", AGGRESSIVE, "--seed", "1")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["policy"][0] == -3.0 and out["seed"] == 1
    assert out["safe"] is False and out["constraints"]["safe"] == 0.0
    ev = out["first_unsafe"]
    assert ev["cause"] == "tip_over" and ev["value"] > 45.0 and 0.0 < ev["time"] < 30.0


def test_rollout_on_an_obstacle_preset():
    proc = _cli("rollout", "--policy", FLAT, "--obstacle", "step_60")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["obstacle"] == "step_60" and out["safe"] and out["reward"] > 0.85


@pytest.mark.slow
def test_rollout_full_runs_the_whole_episode():
    proc = _cli("rollout", "--policy", FLAT, "--full")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["terminated"] is None and out["sim_time"] == pytest.approx(30.0)
    assert out["early_termination"] is False and out["reward"] < 0.2


@pytest.mark.parametrize("args, message", [
    (["--policy", "1,2,3,4,5"], "needs 6 comma-separated numbers"),
    (["--policy", "1,2,3,4,5,6,7"], "needs 6 comma-separated numbers"),
    (["--policy", "0,0,nan,0,0,0"], "front_bias: must be finite"),
    (["--policy", "0,0,0,inf,0,0"], "rear_pitch_gain: must be finite"),
    (["--policy", "0,x,0,0,0,0"], "front_height_gain: 'x' is not a number"),
    (["--policy", "0,,0,0,0,0"], "needs 6 comma-separated numbers"),
    (["--policy", FLAT, "--obstacle", "moon"], "unknown obstacle 'moon'"),
    (["--policy", FLAT, "--seed", "one"], "--seed"),
    ([], "--policy"),
])
@pytest.mark.parametrize("command", ["rollout", "render"])
def test_bad_input_exits_2_with_a_message(command, args, message, tmp_path):
    extra = ["--out", str(tmp_path / "x.png")] if command == "render" else []
    proc = _cli(command, *args, *extra, timeout=60)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""


def test_help_documents_parameter_order_and_signs():
    proc = _cli("rollout", "--help", timeout=60)
    assert proc.returncode == 0
    text = proc.stdout
    order = ["W1 front pitch gain", "W2 front height-ahead gain", "W3 front bias",
             "W4 rear pitch gain", "W5 rear height-ahead gain", "W6 rear bias"]
    assert all(o in text for o in order)
    for phrase in ("raises the flipper tip", "positive = nose down", "pointing away from the body",
                   "step_100", "double_pallet"):
        assert phrase in text


def test_top_level_usage_lists_the_commands():
    proc = _cli(timeout=60)
    assert proc.returncode == 2
    assert all(c in proc.stdout for c in ("demo", "rollout", "render"))


def test_cautious_verdict_is_printed_as_json():
    proc = _cli("rollout", "--policy", FLAT, "--cautious", "--workers", "2", timeout=600)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert isinstance(out["cautious"]["safe"], bool) and "summary" in out


# ---------------------------------------------------------------------- render


def test_render_writes_a_png_contact_sheet(tmp_path):
    from PIL import Image

    path = tmp_path / "flat.png"
    proc = _cli("render", "--policy", FLAT, "--out", str(path), "--frames", "4",
                "--columns", "2", "--size", "160x120")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["frames"] == 4 and out["frames_rendered"] > 4 and out["safe"] is True
    assert path.read_bytes()[:8] == PNG_MAGIC
    with Image.open(path) as img:
        assert img.size == (2 * 160 + 1, 2 * 120 + 1)
        pixels = np.asarray(img.convert("RGB"))
    assert pixels.std() > 10  # a picture, not a blank canvas


def test_render_writes_an_animated_gif(tmp_path):
    from PIL import Image

    path = tmp_path / "flat.gif"
    proc = _cli("render", "--policy", FLAT, "--out", str(path), "--fps", "2",
                "--size", "160x120")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    with Image.open(path) as img:
        assert img.format == "GIF" and img.size == (160, 120)
        assert img.n_frames == out["frames"] > 1
    # 2 frames per simulated second over the 10 s of a stall, plus the first frame
    assert out["frames"] == pytest.approx(2 * out["sim_time"] + 1, abs=1)


@pytest.mark.parametrize("args, message", [
    (["--out", "x.jpg"], "must end in .png or .gif"),
    (["--out", "x.png", "--fps", "0"], "--fps"),
    (["--out", "x.png", "--size", "big"], "--size"),
])
def test_render_rejects_bad_output_options(args, message):
    proc = _cli("render", "--policy", FLAT, *args, timeout=60)
    assert proc.returncode == 2 and message in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.slow
def test_rendering_does_not_change_the_rollout():
    """The render loop drives SafeTraversalEpisode like run_policy: same outcome as rollout."""
    from creps_ros.sim.camera import Camera, render_rollout
    from creps_ros.sim.episode import rollout

    omega = np.array([0.0, 3.0, 0.5, 0.0, 0.0, 0.0])
    frames, res = render_rollout(omega, seed=2, fps=4, camera=Camera(width=64, height=48))
    assert res.same_outcome(rollout(omega, seed=2))
    assert frames[0].time == 0.0 and frames[-1].time == pytest.approx(res.sim_time)
    assert all(f.image.shape == (48, 64, 3) for f in frames)
