"""Terrain as a list of boxes: flat ground plus an obstacle (EUR 1 pallet, stacked pallets,
a step), with an exact analytic height query for learning and for tests.

The world x axis is the travel direction; the obstacle's front face is at ``x = face_x``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from creps_ros.perception.synthetic_scan import EUR_PALLET_HEIGHT
from creps_ros.sim.config import TerrainConfig

#: PyBullet keeps only the first 16 children of ``createCollisionShapeArray``.
MAX_SHAPES_PER_BODY = 16

PALLET_HEIGHT = EUR_PALLET_HEIGHT  # 0.144 m


@dataclass(frozen=True)
class Box:
    """Axis-aligned box in a yawed frame: centre, half extents, yaw about z [rad]."""

    center: tuple[float, float, float]
    half: tuple[float, float, float]
    yaw: float = 0.0

    @property
    def top(self) -> float:
        return self.center[2] + self.half[2]

    def corners_xy(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        hx, hy = self.half[0], self.half[1]
        local = np.array([[hx, hy], [hx, -hy], [-hx, hy], [-hx, -hy]])
        rot = np.array([[c, -s], [s, c]])
        return local @ rot.T + np.array(self.center[:2])


def pallet_boxes(along_length: bool = True, z0: float = 0.0) -> list[Box]:
    """A EUR 1 pallet (1200 x 800 x 144 mm) centred at the origin, from its 20 parts.

    ``along_length``: the 1200 mm side (and the top boards) run along x, the travel
    direction; otherwise the pallet is turned by 90 degrees.
    """
    t = 0.022  # board thickness
    block_h = PALLET_HEIGHT - 3 * t  # 0.078
    widths = (0.145, 0.100, 0.145, 0.100, 0.145)
    gap = (0.800 - sum(widths)) / 4.0
    boxes: list[Box] = []
    y = -0.400
    for w in widths:  # top deck boards along the length
        boxes.append(Box((0.0, y + w / 2, z0 + PALLET_HEIGHT - t / 2), (0.600, w / 2, t / 2)))
        y += w + gap
    rows_x = (-0.600 + 0.0725, 0.0, 0.600 - 0.0725)
    for x in rows_x:  # cross boards (800 x 145 x 22) under the deck
        boxes.append(Box((x, 0.0, z0 + t + block_h + t / 2), (0.0725, 0.400, t / 2)))
    cols = ((-0.350, 0.050), (0.0, 0.0725), (0.350, 0.050))  # (y, half width)
    for x in rows_x:  # 9 blocks: 6 x 145x100, 3 x 145x145 in the middle row
        for yc, hw in cols:
            boxes.append(Box((x, yc, z0 + t + block_h / 2), (0.0725, hw, block_h / 2)))
    for yc, hw in cols:  # 3 bottom boards along the length
        boxes.append(Box((0.0, yc, z0 + t / 2), (0.600, hw, t / 2)))
    if not along_length:
        boxes = [Box((-b.center[1], b.center[0], b.center[2]), (b.half[1], b.half[0], b.half[2]))
                 for b in boxes]
    return boxes


def as_built(boxes: list[Box], tolerance: float, warp: float,
             rng: np.random.Generator) -> list[Box]:
    """The pallet of ``pallet_boxes`` as a real one is: every part's size and position off
    by up to ``tolerance`` (uniform), and the deck boards (the parts whose top is the
    pallet's) sagging towards the middle of the width by up to ``warp``, each also tilted
    along its length by up to ``warp`` over its run (a box cannot bend: a tilted box is
    modelled as a yawless box whose height follows the sag at its centre, plus one end
    raised by splitting it in two halves)."""
    if tolerance < 0.0 or warp < 0.0:
        raise ValueError(f"tolerance and warp must be >= 0, got {tolerance}, {warp}")
    top = max(b.top for b in boxes)
    half_w = max(abs(b.center[1]) + b.half[1] for b in boxes)
    out = []
    for b in boxes:
        d = rng.uniform(-tolerance, tolerance, size=6)
        cx, cy, cz = b.center[0] + d[0], b.center[1] + d[1], b.center[2]
        hx, hy, hz = (max(0.002, b.half[0] + d[3] / 2), max(0.002, b.half[1] + d[4] / 2),
                      max(0.002, b.half[2] + d[5] / 2))
        if abs(b.top - top) > 1e-9:  # under the deck: thickness moves the top, not the base
            out.append(Box((cx, cy, cz + (hz - b.half[2])), (hx, hy, hz), b.yaw))
            continue
        sag = warp * (1.0 - (cy / half_w) ** 2)  # 0 at the edges, warp in the middle
        tilt = rng.uniform(-warp, warp)          # one end of the board higher
        base_z = b.center[2] - b.half[2]
        for k in (-1, 1):                        # two halves along the board's run
            z_top = top + d[2] - sag + tilt * k / 2
            h = max(0.002, (z_top - base_z) / 2)
            out.append(Box((cx + k * hx / 2, cy, base_z + h), (hx / 2, hy, h), b.yaw))
    return out


def _place(boxes: list[Box], dx: float, yaw: float, pivot_x: float) -> list[Box]:
    """Translate by ``dx`` along x, then yaw by ``yaw`` about (pivot_x, 0)."""
    c, s = math.cos(yaw), math.sin(yaw)
    out = []
    for b in boxes:
        x, y = b.center[0] + dx - pivot_x, b.center[1]
        out.append(Box((pivot_x + c * x - s * y, s * x + c * y, b.center[2]), b.half, b.yaw + yaw))
    return out


class Terrain:
    """Ground plane plus obstacle boxes; ``exact_height`` is the analytic surface height."""

    def __init__(self, boxes: list[Box], friction: float = 1.0) -> None:
        self.boxes = list(boxes)
        self.friction = float(friction)
        if self.boxes:
            centers = np.array([b.center for b in self.boxes])
            self._c = centers
            self._h = np.array([b.half for b in self.boxes])
            self._cos = np.cos([b.yaw for b in self.boxes])
            self._sin = np.sin([b.yaw for b in self.boxes])
            self._top = self._c[:, 2] + self._h[:, 2]
            corners = np.concatenate([b.corners_xy() for b in self.boxes])
            self._scalar = [
                (b.center, b.half, math.cos(b.yaw), math.sin(b.yaw), b.top) for b in self.boxes
            ]
            self.x_near = float(corners[:, 0].min())
            self.x_far = float(corners[:, 0].max())
        else:
            self._scalar = []
            self.x_near = self.x_far = 0.0

    @classmethod
    def from_config(cls, cfg: TerrainConfig, face_x: float = 0.0) -> Terrain:
        """Obstacle variants; the unyawed front face is at ``face_x``."""
        if cfg.kind in ("pallet", "double_pallet"):
            boxes = pallet_boxes(cfg.along_length)
            if cfg.kind == "double_pallet":
                boxes += pallet_boxes(cfg.along_length, z0=PALLET_HEIGHT)
            if cfg.tolerance > 0.0 or cfg.warp > 0.0:
                boxes = as_built(boxes, cfg.tolerance, cfg.warp,
                                 np.random.default_rng(cfg.tolerance_seed))
        elif cfg.kind == "step":
            boxes = [Box((0.0, 0.0, cfg.step_height / 2),
                         (cfg.step_length / 2, cfg.step_width / 2, cfg.step_height / 2))]
        elif cfg.kind == "flat":
            boxes = []
        else:
            raise ValueError(f"unknown terrain kind {cfg.kind!r}")
        if boxes:
            near = min(float(b.corners_xy()[:, 0].min()) for b in boxes)
            boxes = _place(boxes, face_x - near, cfg.yaw, face_x)
        return cls(boxes, cfg.friction)

    def exact_height(self, x: float | np.ndarray, y: float | np.ndarray) -> float | np.ndarray:
        """Height of the terrain surface at (x, y) [m]: the highest box top above the point,
        0 for bare ground.  Vectorised over array inputs; scalars take a pure-Python path
        (called every control step, where numpy's per-call overhead dominates)."""
        if isinstance(x, (float, int)) and isinstance(y, (float, int)):
            return self._height_scalar(float(x), float(y))
        xa, ya = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        scalar = xa.ndim == 0 and ya.ndim == 0
        xa, ya = np.broadcast_arrays(np.atleast_1d(xa), np.atleast_1d(ya))
        if not self.boxes:
            out = np.zeros(xa.shape)
        else:
            dx = xa[..., None] - self._c[:, 0]
            dy = ya[..., None] - self._c[:, 1]
            lx = self._cos * dx + self._sin * dy
            ly = -self._sin * dx + self._cos * dy
            inside = (np.abs(lx) <= self._h[:, 0]) & (np.abs(ly) <= self._h[:, 1])
            out = np.max(np.where(inside, self._top, 0.0), axis=-1)
            out = np.maximum(out, 0.0)
        return float(out.reshape(-1)[0]) if scalar else out

    def _height_scalar(self, x: float, y: float) -> float:
        best = 0.0
        for (cx, cy, _cz), (hx, hy, _hz), c, s, top in self._scalar:
            dx, dy = x - cx, y - cy
            if top > best and abs(c * dx + s * dy) <= hx and abs(-s * dx + c * dy) <= hy:
                best = top
        return best

    def max_height(self) -> float:
        return float(self._top.max()) if self.boxes else 0.0

    def build(self, client: object) -> list[int]:
        """Create the ground and the boxes in ``client``; returns the body ids (ground first).

        Boxes go into compound bodies of at most 16 shapes, and each compound is checked
        to hold every shape it was given (PyBullet drops the rest silently)."""
        ground_shape = client.createCollisionShape(pb.GEOM_PLANE)
        ids = [client.createMultiBody(0.0, ground_shape, -1, [0, 0, 0])]
        for start in range(0, len(self.boxes), MAX_SHAPES_PER_BODY):
            chunk = self.boxes[start:start + MAX_SHAPES_PER_BODY]
            shape = client.createCollisionShapeArray(
                shapeTypes=[pb.GEOM_BOX] * len(chunk),
                halfExtents=[list(b.half) for b in chunk],
                collisionFramePositions=[list(b.center) for b in chunk],
                collisionFrameOrientations=[[0.0, 0.0, math.sin(b.yaw / 2), math.cos(b.yaw / 2)]
                                            for b in chunk],
            )
            body = client.createMultiBody(0.0, shape, -1, [0, 0, 0])
            n = len(client.getCollisionShapeData(body, -1))
            if n != len(chunk):
                raise RuntimeError(f"terrain compound holds {n} of {len(chunk)} shapes")
            ids.append(body)
        for body in ids:
            client.changeDynamics(body, -1, lateralFriction=self.friction)
        return ids
