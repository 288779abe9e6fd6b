"""Headless pictures of a rollout: a side view following the robot, rendered with PyBullet's
TinyRenderer (CPU, works in DIRECT mode, no display or GPU needed).

Frames are taken *during* a normal episode, so what is drawn is exactly the rollout the
numbers describe (same seed, same early termination, same result as ``rollout``). To stay
exact while ``episode.py`` evolves, the episode is still driven by
``SafeTraversalEpisode.run_policy``; a subclass only hooks the public ``reset`` and
``step`` to take pictures after them. Relied on from ``SafeTraversalEpisode``:

* ``run_policy(policy, seed)`` calling ``reset(seed=...)`` once, then ``step(front, rear,
  ...)`` per control step, and returning ``result()``;
* attributes ``client`` (the episode's ``BulletClient``: ``getCameraImage``, colouring),
  ``rover`` (``body_id``, ``links.scanner``, ``origin_pose()``) and ``control_dt``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

#: Colours (RGBA) of the rendered parts; PyBullet draws collision shapes in white otherwise.
BODY_RGBA = (0.90, 0.50, 0.10, 1.0)
TRACK_RGBA = (0.18, 0.18, 0.18, 1.0)
SCANNER_RGBA = (0.10, 0.40, 0.90, 1.0)
OBSTACLE_RGBA = (0.76, 0.60, 0.40, 1.0)


@dataclass(frozen=True)
class Camera:
    """Side view from the robot's right (-y), looking at +y, so travel goes left to right."""

    width: int = 320
    height: int = 240
    distance: float = 2.4
    eye_height: float = 0.55
    target_height: float = 0.15
    #: The view centre leads the robot by this much [m], so the obstacle ahead is in view.
    lead: float = 0.35
    fov_deg: float = 40.0


@dataclass(frozen=True)
class Frame:
    """One rendered image (H, W, 3 uint8) and the state it shows."""

    time: float
    x: float
    pitch: float
    front: float
    rear: float
    image: np.ndarray = field(repr=False)
    unsafe: str | None = None


def _colour(env: object) -> None:
    """Paint the robot and the obstacle; body 0 (the ground plane) keeps its checkerboard,
    which makes the motion visible in a view that follows the robot."""
    c, rover = env.client, env.rover
    body = rover.body_id
    c.changeVisualShape(body, -1, rgbaColor=BODY_RGBA)
    for j in range(c.getNumJoints(body)):
        c.changeVisualShape(body, j, rgbaColor=TRACK_RGBA)
    c.changeVisualShape(body, rover.links.scanner, rgbaColor=SCANNER_RGBA)
    for k in range(c.getNumBodies()):
        uid = c.getBodyUniqueId(k)
        if uid not in (0, body):
            c.changeVisualShape(uid, -1, rgbaColor=OBSTACLE_RGBA)


def capture(env: object, camera: Camera) -> np.ndarray:
    """One TinyRenderer image of the current world, centred on the robot."""
    import pybullet as pb

    c = env.client
    pos, _ = env.rover.origin_pose()
    x, y = float(pos[0]) + camera.lead, float(pos[1])
    view = c.computeViewMatrix(
        cameraEyePosition=[x, y - camera.distance, camera.eye_height],
        cameraTargetPosition=[x, y, camera.target_height],
        cameraUpVector=[0.0, 0.0, 1.0])
    proj = c.computeProjectionMatrixFOV(fov=camera.fov_deg,
                                        aspect=camera.width / camera.height,
                                        nearVal=0.05, farVal=30.0)
    w, h, rgba, _, _ = c.getCameraImage(camera.width, camera.height, view, proj,
                                        renderer=pb.ER_TINY_RENDERER,
                                        lightDirection=[1.0, -2.0, 3.0], shadow=1)
    img = np.reshape(np.asarray(rgba, dtype=np.uint8), (h, w, 4))
    return np.ascontiguousarray(img[:, :, :3])


def _recording_episode_class() -> type:
    """``SafeTraversalEpisode`` that renders a frame after reset and every few steps.

    Built lazily so importing this module does not load PyBullet."""
    from creps_ros.sim.episode import SafeTraversalEpisode

    class RecordingEpisode(SafeTraversalEpisode):
        def __init__(self, config: object, height_source: object, camera: Camera,
                     fps: float) -> None:
            super().__init__(config, height_source)
            self.render_camera = camera
            #: Control steps per frame (the control period is the episode's own).
            self.render_every = max(1, round(1.0 / (fps * self.control_dt)))
            self.render_frames: list[Frame] = []
            self.render_steps = 0

        def _render(self, obs: object, front: float, rear: float) -> None:
            x = float(self.rover.origin_pose()[0][0])
            self.render_frames.append(Frame(obs.time, x, obs.pitch, front, rear,
                                            capture(self, self.render_camera)))

        def reset(self, *args: object, **kwargs: object) -> object:
            obs = super().reset(*args, **kwargs)
            _colour(self)
            self.render_frames, self.render_steps = [], 0
            self._render(obs, 0.0, 0.0)
            return obs

        def step(self, front: float, rear: float, *args: object, **kwargs: object
                 ) -> tuple[object, bool]:
            obs, done = super().step(front, rear, *args, **kwargs)
            self.render_steps += 1
            if done or self.render_steps % self.render_every == 0:
                self._render(obs, front, rear)
            return obs, done

    return RecordingEpisode


def render_rollout(omega: object, seed: int = 0, config: object | None = None,
                   fps: float = 5.0, camera: Camera | None = None,
                   height_source: object | None = None) -> tuple[list[Frame], object]:
    """Run one episode of ``omega`` and take a frame every ``1/fps`` s of simulated time.

    Returns the frames (the first at t = 0, the last at the end of the episode) and the
    :class:`RolloutResult`, equal to ``rollout(omega, seed, config)``'s. ``fps`` is frames
    per simulated second, rounded to a whole number of control steps per frame."""
    from creps_ros.core.flipper_policy import LinearFlipperPolicy
    from creps_ros.sim.config import load_config

    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be > 0, got {fps}")
    cfg = config if config is not None else load_config()
    cam = camera or Camera()
    policy = LinearFlipperPolicy(omega, front_limits=cfg.rover.flipper_limits,
                                 rear_limits=cfg.rover.flipper_limits)
    cls = _recording_episode_class()
    env = cls(cfg, height_source, cam, fps)
    try:
        result = env.run_policy(policy, seed=seed)
        frames = list(env.render_frames)
    finally:
        env.close()
    ev = result.first_unsafe
    if ev is not None:  # label every frame from the first unsafe event on
        frames = [dataclasses.replace(f, unsafe=ev.cause) if f.time >= ev.time - 1e-9 else f
                  for f in frames]
    return frames, result


def annotate(frame: Frame) -> np.ndarray:
    """The frame with a caption: time, x, pitch, commanded angles; red once unsafe."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(frame.image)
    draw = ImageDraw.Draw(img)
    deg = math.degrees
    text = (f"t {frame.time:5.2f} s  x {frame.x:5.2f} m  pitch {deg(frame.pitch):+5.1f}\n"
            f"cmd front {deg(frame.front):+5.1f}  rear {deg(frame.rear):+5.1f} deg")
    colour = (200, 0, 0) if frame.unsafe else (0, 0, 0)
    draw.multiline_text((4, 3), text, fill=colour, spacing=1)
    if frame.unsafe:
        draw.text((4, img.height - 14), f"UNSAFE: {frame.unsafe}", fill=(200, 0, 0))
    return np.asarray(img)


def pick_frames(frames: list[Frame], n: int) -> list[Frame]:
    """``n`` frames evenly spread over the episode, always the first and the last."""
    if n >= len(frames):
        return list(frames)
    if n == 1:
        return [frames[-1]]
    idx = np.unique(np.round(np.linspace(0, len(frames) - 1, n)).astype(int))
    return [frames[i] for i in idx]


def contact_sheet(frames: list[Frame], columns: int = 4) -> np.ndarray:
    """Annotated frames tiled row by row (a 1-pixel grey gap between tiles)."""
    images = [annotate(f) for f in frames]
    h, w = images[0].shape[:2]
    cols = max(1, min(columns, len(images)))
    rows = math.ceil(len(images) / cols)
    gap = 1
    sheet = np.full((rows * h + (rows - 1) * gap, cols * w + (cols - 1) * gap, 3), 128,
                    dtype=np.uint8)
    for i, im in enumerate(images):
        r, c = divmod(i, cols)
        sheet[r * (h + gap): r * (h + gap) + h, c * (w + gap): c * (w + gap) + w] = im
    return sheet


def save_png(frames: list[Frame], path: str, n_frames: int = 8, columns: int = 4) -> int:
    """Write a contact sheet of ``n_frames`` frames (1: just the last frame); returns the
    number of frames on it."""
    from PIL import Image

    chosen = pick_frames(frames, n_frames)
    Image.fromarray(contact_sheet(chosen, columns)).save(path, format="PNG")
    return len(chosen)


def save_gif(frames: list[Frame], path: str, fps: float) -> int:
    """Write an animated GIF playing at simulated-time speed; returns the frame count."""
    from PIL import Image

    images = [Image.fromarray(annotate(f)) for f in frames]
    duration = max(20, round(1000.0 / fps))  # ms per frame; GIF players floor at ~20 ms
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:],
                   duration=duration, loop=0, optimize=False)
    return len(images)
