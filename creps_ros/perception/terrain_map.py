"""Terrain height ahead of the robot body from an octomap built online from laser scans.

The Safe Traversal policy (paper, section IV-A) sees two states: body pitch and "the height
of the terrain approximately 20 cm in front of the robot body, read from an octomap built
online from laser scans". This module is that second state, identical on the robot (fed
by the ROS node) and in the simulator (fed by simulated scans), so the policy sees in
simulation what it will see on the rover.

Definitions
-----------
Base pose
    The robot base frame's pose in the world (map / odom) frame: ``(position, quaternion
    (x, y, z, w))``, REP-103 axes (x forward, z up). See :mod:`creps_ros.perception.frames`.
Probe point
    ``front_offset + lookahead`` metres ahead of the base origin along the body's *heading*
    (yaw only: the body x axis projected on the horizontal plane), so pitching the body
    never moves the probe sideways or closer. ``front_offset`` is the distance from the base
    origin to the body's front edge (0.25 m), ``lookahead`` the distance beyond it (0.20 m).
Reference height
    The ground plane under the robot (``base_footprint`` z): by default the base pose's
    z minus ``ProbeConfig.base_height`` (0 when the pose given *is* base_footprint), or an
    explicit ``reference_z``.
Height ahead
    Of the voxel columns whose centres lie within ``footprint_radius`` of the probe point
    (at least the column containing it), take in each the *centre* of the highest occupied
    voxel inside the window ``[reference - max_drop, reference + max_rise]``; reduce over
    the columns (``max`` by default: the obstacle is seen as soon as it enters the
    footprint) and subtract the reference. Positive for an obstacle, negative for a drop.
    Voxel centres rather than tops, because a surface inside a voxel is anywhere in it:
    the error is at most half a voxel plus the quantisation of the scan.
Unknown terrain
    Never a silent 0: ``height`` is NaN and ``status`` says why -- ``UNKNOWN`` (no cell of
    the window was ever observed) or ``NO_SURFACE`` (cells were observed free but none is
    occupied: a drop deeper than ``max_drop``, or a floor the beams skimmed). ``clipped``
    marks a result taken from the top layer of the window (the terrain may be higher).
"""

from __future__ import annotations

import abc
import enum
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal, Protocol, runtime_checkable

import numpy as np
import octomap
from numpy.typing import ArrayLike

from .frames import Pose, as_points, as_position, transform_points, yaw_from_quaternion

#: Octree depth of octomap's OcTree (keys are 16 bit per axis).
_TREE_DEPTH = 16
#: Pruning removes whole subtrees of this many levels (16 voxels = 0.32 m a side at 2 cm).
_PRUNE_LEVELS = 4


def _collapse(tree: octomap.OcTree, node: octomap.OcTreeNode) -> None:
    """Turn ``node`` into a leaf, freeing everything below it (octomap's ``pruneNode`` frees
    8 equal leaf children and their array; missing children are created for it)."""
    for i in range(8):
        if node.childExists(i):
            child = tree.getNodeChild(node, i)
            if child.hasChildren():
                _collapse(tree, child)
        else:
            child = tree.createNodeChild(node, i)
        child.setLogOdds(0.0)
    if not tree.pruneNode(node):
        raise RuntimeError("octomap refused to collapse a node with 8 equal leaf children")


class HeightStatus(enum.Enum):
    """Why a height query returned what it did."""

    OK = "ok"
    UNKNOWN = "unknown"
    NO_SURFACE = "no_surface"


@dataclass(frozen=True)
class HeightQuery:
    """Result of a terrain height query; ``height`` is NaN unless ``status`` is OK."""

    height: float
    status: HeightStatus
    n_cells: int
    n_known: int
    n_columns: int
    n_columns_hit: int
    clipped: bool
    x: float
    y: float
    reference_z: float

    @property
    def ok(self) -> bool:
        return self.status is HeightStatus.OK

    def value_or(self, default: float) -> float:
        """The height if known, else ``default`` -- the caller decides what unknown means."""
        return self.height if self.ok else default


@dataclass(frozen=True)
class ProbeConfig:
    """Where and how the height ahead is measured (see the module docstring).

    ``front_offset``: base origin to body front [m]; ``lookahead``: beyond the body front
    [m]; ``footprint_radius``: half-width of the probed column [m]; ``max_rise`` /
    ``max_drop``: vertical search window above / below the reference [m]; ``reduce``:
    ``"max"`` or ``"median"`` over the footprint's columns; ``base_height``: height of the
    base pose's origin above the ground plane [m] (0 if the pose is base_footprint).
    """

    front_offset: float = 0.25
    lookahead: float = 0.20
    footprint_radius: float = 0.04
    max_rise: float = 0.40
    max_drop: float = 0.30
    reduce: Literal["max", "median"] = "max"
    base_height: float = 0.0

    def __post_init__(self) -> None:
        for name in ("front_offset", "lookahead", "base_height"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        for name in ("footprint_radius", "max_rise", "max_drop"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if self.max_rise + self.max_drop <= 0.0:
            raise ValueError("the vertical search window (max_rise + max_drop) is empty")
        if self.reduce not in ("max", "median"):
            raise ValueError(f"reduce must be 'max' or 'median', got {self.reduce!r}")


def probe_point(base_pose: Pose | tuple, front_offset: float, lookahead: float) -> np.ndarray:
    """World (x, y) of the point ``front_offset + lookahead`` ahead of the base along its yaw."""
    position = as_position(base_pose[0], "base position")
    yaw = yaw_from_quaternion(base_pose[1])
    dist = front_offset + lookahead
    return position[:2] + dist * np.array([math.cos(yaw), math.sin(yaw)])


@runtime_checkable
class HeightSource(Protocol):
    """Anything that can tell the policy the terrain height ahead of the body.

    :class:`TerrainMap` (octomap from scans, robot and simulator alike) and
    :class:`ExactHeightSource` (a known heightfield, fast, for learning) implement it.
    """

    def height_ahead(
        self,
        base_pose: Pose | tuple,
        *,
        lookahead: float | None = None,
        front_offset: float | None = None,
        reference_z: float | None = None,
    ) -> HeightQuery:
        """Height of the terrain ahead of the body relative to the ground under the robot."""
        ...


class _ProbingSource(abc.ABC):
    """Shared probe geometry: turns a base pose into a column query (``height_at``)."""

    probe: ProbeConfig

    @abc.abstractmethod
    def height_at(
        self,
        x: float,
        y: float,
        reference_z: float,
        *,
        footprint_radius: float | None = None,
        max_rise: float | None = None,
        max_drop: float | None = None,
    ) -> HeightQuery:
        """Height of the terrain column around world (x, y) relative to ``reference_z``."""

    def height_ahead(
        self,
        base_pose: Pose | tuple,
        *,
        lookahead: float | None = None,
        front_offset: float | None = None,
        reference_z: float | None = None,
    ) -> HeightQuery:
        """Terrain height at the probe point ahead of the body, relative to the ground.

        ``lookahead`` / ``front_offset`` override the :class:`ProbeConfig` values;
        ``reference_z`` overrides ``base z - base_height``.
        """
        la = self.probe.lookahead if lookahead is None else float(lookahead)
        fo = self.probe.front_offset if front_offset is None else float(front_offset)
        xy = probe_point(base_pose, fo, la)
        if reference_z is None:
            reference_z = float(as_position(base_pose[0], "base position")[2])
            reference_z -= self.probe.base_height
        return self.height_at(float(xy[0]), float(xy[1]), float(reference_z))

    def _window(
        self,
        footprint_radius: float | None,
        max_rise: float | None,
        max_drop: float | None,
    ) -> tuple[float, float, float]:
        p = replace(
            self.probe,
            footprint_radius=self.probe.footprint_radius
            if footprint_radius is None
            else footprint_radius,
            max_rise=self.probe.max_rise if max_rise is None else max_rise,
            max_drop=self.probe.max_drop if max_drop is None else max_drop,
        )
        return p.footprint_radius, p.max_rise, p.max_drop


def _reduce(values: np.ndarray, how: str) -> float:
    return float(np.max(values) if how == "max" else np.median(values))


class ExactHeightSource(_ProbingSource):
    """Height ahead from a known heightfield ``height_fn(x, y) -> z`` (vectorised, NaN = unknown).

    Same probe geometry, footprint, window and reduction as :class:`TerrainMap`, without
    the sensing: for fast learning in simulation, and as ground truth for the map. The
    footprint is sampled on a grid of ``sample_spacing`` within ``footprint_radius``.
    Terrain above the window reads ``max_rise`` with ``clipped`` set (the map sees the face
    cells there, or nothing over a solid top: UNKNOWN); terrain below it is NO_SURFACE.
    The exact source has no voxel quantisation: the map differs by up to about one voxel.
    """

    def __init__(
        self,
        height_fn: Callable[[np.ndarray, np.ndarray], np.ndarray],
        probe: ProbeConfig | None = None,
        sample_spacing: float = 0.01,
    ) -> None:
        if not (sample_spacing > 0.0):
            raise ValueError("sample_spacing must be > 0")
        self.height_fn = height_fn
        self.probe = probe or ProbeConfig()
        self.sample_spacing = float(sample_spacing)

    def height_at(
        self,
        x: float,
        y: float,
        reference_z: float,
        *,
        footprint_radius: float | None = None,
        max_rise: float | None = None,
        max_drop: float | None = None,
    ) -> HeightQuery:
        """Exact terrain height in the footprint around (x, y), relative to ``reference_z``."""
        radius, rise, drop = self._window(footprint_radius, max_rise, max_drop)
        n = int(math.floor(radius / self.sample_spacing))
        offs = np.arange(-n, n + 1) * self.sample_spacing
        ox, oy = np.meshgrid(offs, offs, indexing="ij")
        inside = ox**2 + oy**2 <= radius**2 + 1e-12
        xs, ys = x + ox[inside], y + oy[inside]
        z = np.asarray(self.height_fn(xs, ys), dtype=float).reshape(xs.shape) - reference_z
        known = np.isfinite(z)
        in_window = known & (z >= -drop)
        n_hit = int(np.count_nonzero(in_window))
        common = dict(
            n_cells=n_hit,
            n_known=int(np.count_nonzero(known)),
            n_columns=int(xs.size),
            n_columns_hit=n_hit,
            x=float(x),
            y=float(y),
            reference_z=float(reference_z),
        )
        if n_hit == 0:
            status = HeightStatus.NO_SURFACE if known.any() else HeightStatus.UNKNOWN
            return HeightQuery(height=math.nan, status=status, clipped=False, **common)
        vals = z[in_window]
        clipped = bool(np.any(vals > rise))
        return HeightQuery(
            height=_reduce(np.minimum(vals, rise), self.probe.reduce),
            status=HeightStatus.OK,
            clipped=clipped,
            **common,
        )


@dataclass(frozen=True)
class TerrainMapConfig:
    """Octomap and probe parameters.

    ``max_range``: beams longer than this are cut there (free space up to ``max_range``, no
    hit), octomap's semantics; ``None`` = unlimited. ``prob_hit`` / ``prob_miss`` /
    ``clamping_min`` / ``clamping_max`` / ``occupancy_threshold``: octomap's sensor model.
    ``local_box_half_extents``: when set, the map is confined to an axis-aligned box of these
    half extents (x, y, z) [m] centred on the sensor: points whose (range-cut) end lies
    outside are ignored, beams update only cells inside, and cells left outside as the robot
    moves are deleted (every ``prune_distance`` of sensor travel), so memory and insertion
    time stay bounded on long runs. ``None`` keeps everything (octomap's default behaviour).
    """

    resolution: float = 0.02
    max_range: float | None = 4.0
    prob_hit: float = 0.7
    prob_miss: float = 0.4
    clamping_min: float = 0.12
    clamping_max: float = 0.97
    occupancy_threshold: float = 0.5
    local_box_half_extents: tuple[float, float, float] | None = (1.0, 1.0, 0.75)
    prune_distance: float = 0.25
    probe: ProbeConfig = field(default_factory=ProbeConfig)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.resolution) and self.resolution > 0.0):
            raise ValueError(f"resolution must be > 0, got {self.resolution}")
        if self.max_range is not None and not (self.max_range > 0.0):
            raise ValueError(f"max_range must be > 0 or None, got {self.max_range}")
        if not (0.5 < self.prob_hit < 1.0):
            raise ValueError(f"prob_hit must be in (0.5, 1), got {self.prob_hit}")
        if not (0.0 < self.prob_miss < 0.5):
            raise ValueError(f"prob_miss must be in (0, 0.5), got {self.prob_miss}")
        if not (0.0 < self.clamping_min < self.occupancy_threshold < self.clamping_max < 1.0):
            raise ValueError(
                "need 0 < clamping_min < occupancy_threshold < clamping_max < 1, got "
                f"{self.clamping_min}, {self.occupancy_threshold}, {self.clamping_max}"
            )
        if self.local_box_half_extents is not None:
            half = np.asarray(self.local_box_half_extents, dtype=float)
            if half.shape != (3,) or not np.all(np.isfinite(half)) or np.any(half <= 0.0):
                raise ValueError(
                    f"local_box_half_extents must be 3 positive numbers or None, got {half}"
                )
        if not (self.prune_distance >= 0.0):
            raise ValueError("prune_distance must be >= 0")


@dataclass(frozen=True)
class InsertStats:
    """What happened to one scan: how many points went in and why the others did not."""

    n_points: int
    n_inserted: int
    n_nonfinite: int
    n_out_of_bounds: int
    n_outside_box: int
    seconds: float
    pruned: bool


class TerrainMap(_ProbingSource):
    """An occupancy octree built online from laser scans, queried for the height ahead.

    Not thread-safe: the ROS node must serialise ``insert_scan`` and queries (one callback
    group, or a lock).
    """

    def __init__(self, config: TerrainMapConfig | None = None) -> None:
        self.config = config or TerrainMapConfig()
        self.probe = self.config.probe
        self.resolution = float(self.config.resolution)
        self._tree = self._new_tree()
        # Octree keys cover [-res * 2^15, res * 2^15) per axis; stay clear of the edge.
        self._coord_limit = self.resolution * (2 ** (_TREE_DEPTH - 1) - 2)
        self.reset()

    def _new_tree(self) -> octomap.OcTree:
        c = self.config
        tree = octomap.OcTree(self.resolution)
        tree.setProbHit(c.prob_hit)
        tree.setProbMiss(c.prob_miss)
        tree.setClampingThresMin(c.clamping_min)
        tree.setClampingThresMax(c.clamping_max)
        tree.setOccupancyThres(c.occupancy_threshold)
        return tree

    def reset(self) -> None:
        """Forget everything (e.g. after the robot was carried to a new start)."""
        self._tree.clear()
        self._tree.useBBXLimit(False)
        self._prune_center: np.ndarray | None = None
        self.n_scans = 0
        self.total_nonfinite_dropped = 0
        self.last_insert: InsertStats | None = None

    @property
    def octree(self) -> octomap.OcTree:
        """The underlying ``octomap.OcTree`` (e.g. to publish or save it).

        Scans are inserted with lazy evaluation: call :meth:`update_inner_occupancy` before
        using inner-node occupancy (leaf queries, as used here, do not need it).
        """
        return self._tree

    def update_inner_occupancy(self) -> None:
        """Bring inner nodes up to date (needed only for coarse-depth queries or export)."""
        self._tree.updateInnerOccupancy()

    def num_nodes(self) -> int:
        """Number of octree nodes (inner + leaf): the map's memory footprint, ~40-80 B each."""
        return int(self._tree.calcNumNodes())

    def local_box(self, sensor_origin: ArrayLike) -> tuple[np.ndarray, np.ndarray] | None:
        """The (min, max) corners of the local map box around ``sensor_origin``, or None."""
        if self.config.local_box_half_extents is None:
            return None
        o = as_position(sensor_origin, "sensor origin")
        half = np.asarray(self.config.local_box_half_extents, dtype=float)
        return o - half, o + half

    def insert_scan(self, points_world: ArrayLike, sensor_origin_world: ArrayLike) -> InsertStats:
        """Integrate one scan: (N, 3) world points seen from ``sensor_origin_world`` (3,).

        Beams are ray-cast (free space along, hit at the end) by octomap's batch insertion.
        NaN/inf points are dropped and counted, never inserted; a wrong shape or a
        non-finite origin is a ``ValueError``.
        """
        t0 = time.perf_counter()
        pts = as_points(points_world, "points_world")
        origin = as_position(sensor_origin_world, "sensor_origin_world")
        if np.any(np.abs(origin) >= self._coord_limit):
            raise ValueError(f"sensor origin {origin.tolist()} is outside the octree's range")
        n_points = pts.shape[0]
        # One pass: NaN and inf fail the comparison, so this also filters non-finite rows.
        with np.errstate(invalid="ignore"):
            good = np.all(np.abs(pts) < self._coord_limit, axis=1)
        bad = pts[~good]
        n_nonfinite = int(np.count_nonzero(~np.all(np.isfinite(bad), axis=1)))
        n_out_of_bounds = int(bad.shape[0] - n_nonfinite)
        pts = pts[good]

        n_outside_box = 0
        pruned = False
        box = self.local_box(origin)
        if box is not None:
            lo, hi = box
            ends = pts
            if self.config.max_range is not None and pts.shape[0]:
                rel = pts - origin
                range_sq = np.einsum("ij,ij->i", rel, rel)
                far = range_sq > self.config.max_range**2
                if np.any(far):
                    # A beam cut at max_range ends inside the box if its cut end does.
                    ends = pts.copy()
                    scale = self.config.max_range / np.sqrt(range_sq[far])
                    ends[far] = origin + rel[far] * scale[:, None]
            inside = np.all((ends >= lo) & (ends <= hi), axis=1)
            n_outside_box = int(pts.shape[0] - np.count_nonzero(inside))
            pts = pts[inside]
            self._tree.setBBXMin(lo)
            self._tree.setBBXMax(hi)
            self._tree.useBBXLimit(True)
            if self._prune_center is None:
                self._prune_center = origin
            elif np.linalg.norm(origin - self._prune_center) > self.config.prune_distance:
                self._prune_outside(lo, hi)
                self._prune_center = origin
                pruned = True

        if pts.shape[0]:
            self._tree.insertPointCloud(
                np.ascontiguousarray(pts, dtype=np.float64),
                np.ascontiguousarray(origin, dtype=np.float64),
                maxrange=-1.0 if self.config.max_range is None else float(self.config.max_range),
                lazy_eval=True,
            )
        self.n_scans += 1
        self.total_nonfinite_dropped += n_nonfinite
        stats = InsertStats(
            n_points=n_points,
            n_inserted=int(pts.shape[0]),
            n_nonfinite=n_nonfinite,
            n_out_of_bounds=n_out_of_bounds,
            n_outside_box=n_outside_box,
            seconds=time.perf_counter() - t0,
            pruned=pruned,
        )
        self.last_insert = stats
        return stats

    def insert_scan_sensor_frame(
        self, points_sensor: ArrayLike, sensor_pose_world: Pose | tuple
    ) -> InsertStats:
        """Integrate a scan given in the sensor frame, with the sensor's pose in the world."""
        pts = transform_points(points_sensor, sensor_pose_world)
        return self.insert_scan(pts, sensor_pose_world[0])

    def _prune_outside(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """Delete subtrees (>= 2^_PRUNE_LEVELS voxels a side) lying entirely outside the box.

        octomap's ``deleteNode`` frees the node it deletes but none of its descendants, so
        the map would leak every subtree it drops (~50 MB per 300 scans). Each doomed subtree
        is instead collapsed bottom-up with ``pruneNode``, which frees children and their
        child arrays, and the remaining leaf is deleted: octomap's node count
        (``OcTree.size()``) stays equal to the nodes actually in the tree.
        """
        tree = self._tree
        if tree.size() == 0:        # (the binding's getRoot() wraps a null pointer then)
            return
        root = tree.getRoot()
        max_depth = _TREE_DEPTH - _PRUNE_LEVELS
        lx, ly, lz = (float(v) for v in lo)
        hx, hy, hz = (float(v) for v in hi)

        def outside(x: float, y: float, z: float, h: float) -> bool:
            return (x + h <= lx or y + h <= ly or z + h <= lz
                    or x - h >= hx or y - h >= hy or z - h >= hz)

        def inside(x: float, y: float, z: float, h: float) -> bool:
            return (x - h >= lx and y - h >= ly and z - h >= lz
                    and x + h <= hx and y + h <= hy and z + h <= hz)

        def visit(node: octomap.OcTreeNode, x: float, y: float, z: float, h: float,
                  depth: int) -> bool:
            """Prune below ``node`` (centre x, y, z, half size h); True: delete ``node``."""
            if outside(x, y, z, h):
                if node.hasChildren():
                    _collapse(tree, node)
                return True
            if depth == max_depth or not node.hasChildren() or inside(x, y, z, h):
                return False
            q = 0.5 * h
            for i in range(8):      # octomap's child index: bit 0 x, bit 1 y, bit 2 z
                if node.childExists(i) and visit(
                        tree.getNodeChild(node, i), x + (q if i & 1 else -q),
                        y + (q if i & 2 else -q), z + (q if i & 4 else -q), q, depth + 1):
                    tree.deleteNodeChild(node, i)
            if node.hasChildren():
                return False
            # Every child it had lay outside: an inner node with no children would read as
            # a coarse leaf over the box. Free its child array and let the parent delete it.
            _collapse(tree, node)
            return True

        if visit(root, 0.0, 0.0, 0.0, self.resolution * 2 ** (_TREE_DEPTH - 1), 0):
            tree.clear()

    def occupied_voxels(self) -> np.ndarray:
        """Centres (M, 3) of all occupied voxels, e.g. for visualisation or tests."""
        occupied, _free = self._tree.extractPointCloud()
        return np.asarray(occupied, dtype=float).reshape(-1, 3)

    def height_at(
        self,
        x: float,
        y: float,
        reference_z: float,
        *,
        footprint_radius: float | None = None,
        max_rise: float | None = None,
        max_drop: float | None = None,
    ) -> HeightQuery:
        """Mapped terrain height around world (x, y), relative to ``reference_z``.

        The window's layers are the voxels containing ``reference_z - max_drop`` up to
        ``reference_z + max_rise``, so a clipped result can exceed ``max_rise`` by up to
        one voxel. Costs ~2 us per cell probed (about 1 ms with the defaults).
        """
        radius, rise, drop = self._window(footprint_radius, max_rise, max_drop)
        if not all(math.isfinite(v) for v in (x, y, reference_z)):
            raise ValueError(f"query point must be finite, got ({x}, {y}, {reference_z})")
        res = self.resolution
        common = dict(x=float(x), y=float(y), reference_z=float(reference_z))
        lim = self._coord_limit
        if max(abs(x) + radius, abs(y) + radius, abs(reference_z) + rise + drop) >= lim:
            return HeightQuery(math.nan, HeightStatus.UNKNOWN, 0, 0, 0, 0, False, **common)
        # Voxel index i covers [i * res, (i + 1) * res), as octomap's keys do.
        ix = np.arange(math.floor((x - radius) / res), math.floor((x + radius) / res) + 1)
        iy = np.arange(math.floor((y - radius) / res), math.floor((y + radius) / res) + 1)
        cx, cy = np.meshgrid((ix + 0.5) * res, (iy + 0.5) * res, indexing="ij")
        in_disc = (cx - x) ** 2 + (cy - y) ** 2 <= radius**2 + 1e-12
        in_disc[math.floor(x / res) - ix[0], math.floor(y / res) - iy[0]] = True  # own column
        cx, cy = cx[in_disc], cy[in_disc]
        iz = np.arange(
            math.floor((reference_z - drop) / res), math.floor((reference_z + rise) / res) + 1
        )
        cz = (iz + 0.5) * res
        n_col, n_lay = cx.size, cz.size
        cells = np.empty((n_col, n_lay, 3), dtype=np.float64)
        cells[:, :, 0] = cx[:, None]
        cells[:, :, 1] = cy[:, None]
        cells[:, :, 2] = cz[None, :]
        labels = np.asarray(self._tree.getLabels(cells.reshape(-1, 3))).reshape(n_col, n_lay)
        occupied = labels == 1
        n_cells = int(np.count_nonzero(occupied))
        n_known = int(np.count_nonzero(labels >= 0))
        hit_cols = occupied.any(axis=1)
        n_hit = int(np.count_nonzero(hit_cols))
        if n_hit == 0:
            status = HeightStatus.NO_SURFACE if n_known else HeightStatus.UNKNOWN
            return HeightQuery(math.nan, status, n_cells, n_known, n_col, 0, False, **common)
        # Highest occupied layer per column (argmax on the reversed layer axis).
        top_layer = n_lay - 1 - np.argmax(occupied[:, ::-1], axis=1)
        tops = cz[top_layer[hit_cols]]
        clipped = bool(np.any(top_layer[hit_cols] == n_lay - 1))
        return HeightQuery(
            height=_reduce(tops, self.probe.reduce) - reference_z,
            status=HeightStatus.OK,
            n_cells=n_cells,
            n_known=n_known,
            n_columns=n_col,
            n_columns_hit=n_hit,
            clipped=clipped,
            **common,
        )
