"""Tracked rover with four position-controlled flippers, built with ``createMultiBody``.

Track model ("treadmill belts"): PyBullet exposes no conveyor-belt contact velocity, so
each straight run of track is a thin *belt slab* on a prismatic joint, driven by a
velocity motor at the track speed and reset to joint position 0 after every physics
step (velocity kept).  Bullet's own implicit Coulomb friction then sees the belt
surface moving at track speed relative to the body: traction, slip and stiction come
out of the contact solver, with a handful of contacts instead of dozens of wheels.
The round ends, where the belt turns, are driven wheels instead (four sprockets on the
main axes, four flipper-tip wheels), because a translating slab cannot represent a surface
that turns; the flipper side plates between them are frictionless caps.  Why, and what
this gets wrong: docs/simulator.md.
"""

from __future__ import annotations

import functools
import hashlib
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as pb

from creps_ros.common.fileio import atomic_write_text
from creps_ros.sim.config import RoverConfig

FLIPPER_JOINTS = (
    "front_left_flipper_j",
    "front_right_flipper_j",
    "rear_left_flipper_j",
    "rear_right_flipper_j",
)


def _quat_y(angle: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of a rotation by ``angle`` about +y."""
    return (0.0, math.sin(angle / 2.0), 0.0, math.cos(angle / 2.0))


def _quat_mul(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


YAW_PI = (0.0, 0.0, 1.0, 0.0)
CYL_ALONG_Y = (math.sin(math.pi / 4.0), 0.0, 0.0, math.cos(math.pi / 4.0))


@dataclass(frozen=True)
class FlipperGeometry:
    """Tapered flipper outline in its own frame (x from pivot to tip, z up when flat)."""

    #: Lower tangent of the pivot and tip circles: unit outward normal (x, z).
    normal: tuple[float, float]
    #: Tangent points on the pivot and tip circles (x, z).
    t_pivot: tuple[float, float]
    t_tip: tuple[float, float]

    @property
    def length(self) -> float:
        return math.hypot(self.t_tip[0] - self.t_pivot[0], self.t_tip[1] - self.t_pivot[1])

    @property
    def angle(self) -> float:
        """Inclination of the underside above the flipper axis [rad] (tip side higher)."""
        return math.atan2(self.t_tip[1] - self.t_pivot[1], self.t_tip[0] - self.t_pivot[0])


def flipper_geometry(cfg: RoverConfig) -> FlipperGeometry:
    r1, r2, length = cfg.wheel_radius, cfg.flipper_tip_radius, cfg.flipper_length
    nx = (r1 - r2) / length
    nz = -math.sqrt(1.0 - nx * nx)
    return FlipperGeometry(
        normal=(nx, nz),
        t_pivot=(r1 * nx, r1 * nz),
        t_tip=(length + r2 * nx, r2 * nz),
    )


def _flipper_hull_vertices(cfg: RoverConfig, n: int = 8) -> list[list[float]]:
    """Vertices of the tapered stadium (pivot circle + tip circle), extruded in y.  Both
    circles are 3 mm inside the driven wheels there, so a wheel, not the cap, takes an edge."""
    verts = []
    half_w = cfg.flipper_width / 2.0
    for cx, r in ((0.0, cfg.wheel_radius - 0.003),
                  (cfg.flipper_length, cfg.flipper_tip_radius - 0.003)):
        for k in range(n):
            a = 2.0 * math.pi * k / n
            for y in (-half_w, half_w):
                verts.append([cx + r * math.cos(a), y, r * math.sin(a)])
    return verts


@dataclass(frozen=True)
class LinkMap:
    """Link indices of the multibody (``-1`` is the base).  The left and right parts of a
    track, sprocket axle or flipper pair are one link (they are always driven alike)."""

    scanner: int
    #: both main-track belt slabs
    track_belts: int
    #: front and rear sprocket axles
    wheels: tuple[int, int]
    #: front and rear flipper pairs; their belt slabs and tip-wheel axles
    flippers: tuple[int, int]
    flipper_belts: tuple[int, int]
    tips: tuple[int, int]

    @property
    def belts(self) -> tuple[int, ...]:
        return (self.track_belts, *self.flipper_belts)


def _box_inertia(m: float, size: tuple[float, float, float]) -> np.ndarray:
    x, y, z = size
    return m / 12.0 * np.array([y * y + z * z, x * x + z * z, x * x + y * y])


def _cylinder_y_inertia(m: float, r: float, h: float) -> np.ndarray:
    """Solid cylinder with its axis along y."""
    side = m / 12.0 * (3.0 * r * r + h * h)
    return np.array([side, 0.5 * m * r * r, side])


def _pair_inertia(single: np.ndarray, m: float, y: float) -> np.ndarray:
    """Principal inertia of two equal parts of mass m at +-y about their common centre."""
    return 2.0 * single + 2.0 * m * y * y * np.array([1.0, 0.0, 1.0])


def _hull_mesh_file(vertices: list[list[float]]) -> str:
    """A Wavefront OBJ of the convex hull of ``vertices`` (``createCollisionShapeArray``
    takes meshes only as files), written once per geometry to the temporary directory."""
    from scipy.spatial import ConvexHull

    text = "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in vertices)
    text += "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in ConvexHull(vertices).simplices)
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    path = Path(tempfile.gettempdir()) / f"creps_ros_flipper_hull_{digest}.obj"
    if not path.exists():
        atomic_write_text(path, text)
    return str(path)


class Rover:
    """The rover in one ``BulletClient`` world: built once, then driven every step."""

    def __init__(
        self,
        client: object,
        cfg: RoverConfig,
        position: tuple[float, float, float],
        yaw: float = 0.0,
    ) -> None:
        self.client = client
        self.cfg = cfg
        self.geometry = flipper_geometry(cfg)
        self._com_local = (cfg.com_offset[0], cfg.com_offset[1], cfg.body_z + cfg.com_offset[2])
        self.body_id, self.links = self._build(position, yaw)
        #: Belt speed signs: +1 where the belt's local x points forward (bottom runs back).
        self._belt_sign = np.array([-1.0, -1.0, 1.0])
        self._belt_joints = list(self.links.belts)
        self._zero_pos = [[0.0]] * len(self._belt_joints)
        # recentre_belts runs every physics step: positional calls skip PyBullet's keyword
        # parsing (BulletClient keeps its server id in ``_client``).
        self._cid = client._client
        self._belt_states = functools.partial(pb.getJointStates, self.body_id,
                                              self._belt_joints, self._cid)
        self._belt_reset = functools.partial(pb.resetJointStatesMultiDof, self.body_id,
                                             self._belt_joints, self._zero_pos)
        # Bound once: BulletClient.__getattr__ costs more than the call itself.
        self._get_joint_states = client.getJointStates
        self._get_base_pose = client.getBasePositionAndOrientation
        self._matrix = client.getMatrixFromQuaternion
        self._set_motors = client.setJointMotorControlArray
        self._flipper_joints = list(self.links.flippers)
        # Two flippers per link: twice one flipper's torque.
        self._flipper_forces = [2.0 * cfg.flipper_torque] * 2
        self._flipper_gains = [cfg.flipper_position_gain] * 2
        self._flipper_velocity_gains = [1.0] * 2
        self.track_speed = 0.0
        self._configure_dynamics()
        self.set_track_speed(0.0)

    # ------------------------------------------------------------------ building
    def _build(self, position: tuple[float, float, float], yaw: float) -> tuple[int, LinkMap]:
        """One multibody of 10 links.  Each left/right pair (main belts, sprocket axle,
        flipper, flipper belt, tip-wheel axle) is one link with a two-part compound shape:
        the pairs always get the same command, and a Featherstone step costs roughly the
        square of the joint count (docs/simulator.md, "Speed")."""
        c, cfg = self.client, self.cfg
        bx, by, bz = cfg.body_size
        r = cfg.wheel_radius
        body_shape = c.createCollisionShape(
            pb.GEOM_BOX, halfExtents=[bx / 2, by / 2, bz / 2],
            collisionFramePosition=[0, 0, cfg.body_z],
        )

        def pair(shape_type: int, y: float, orn=(0.0, 0.0, 0.0, 1.0), z: float = 0.0,
                 **dims: object) -> int:
            """A compound of two equal parts at +-y."""
            kw = {k: [v, v] for k, v in dims.items()}
            return c.createCollisionShapeArray(
                shapeTypes=[shape_type] * 2,
                collisionFramePositions=[[0.0, y, z], [0.0, -y, z]],
                collisionFrameOrientations=[list(orn)] * 2, **kw)

        # Main track: one belt slab between the axes per side; the ends are driven sprocket
        # wheels wide enough to carry the flipper's pivot end too.
        track_belt_h = 2 * r + cfg.belt_protrusion
        track_belt_half = [cfg.axis_x, cfg.track_width / 2, track_belt_h / 2]
        track_belt_shape = pair(pb.GEOM_BOX, cfg.track_y, z=-cfg.belt_protrusion / 2,
                                halfExtents=track_belt_half)
        wheel_y0 = cfg.track_y - cfg.track_width / 2
        wheel_y1 = cfg.flipper_y + cfg.flipper_width / 2
        wheel_h = wheel_y1 - wheel_y0
        wheel_yc = (wheel_y0 + wheel_y1) / 2
        wheel_shape = pair(pb.GEOM_CYLINDER, wheel_yc, CYL_ALONG_Y, radii=r, lengths=wheel_h)
        hull_vertices = _flipper_hull_vertices(cfg)
        hull_shape = pair(pb.GEOM_MESH, cfg.flipper_y, fileNames=_hull_mesh_file(hull_vertices),
                          meshScales=[1.0, 1.0, 1.0])
        g = self.geometry
        fbelt_half = [g.length / 2, cfg.flipper_width / 2, cfg.belt_thickness / 2]
        flipper_belt_shape = pair(pb.GEOM_BOX, cfg.flipper_y, halfExtents=fbelt_half)
        tip_shape = pair(pb.GEOM_CYLINDER, cfg.flipper_y, CYL_ALONG_Y,
                         radii=cfg.flipper_tip_radius, lengths=cfg.flipper_width)
        sx, sy, sz = cfg.scanner_size
        scanner_shape = c.createCollisionShape(pb.GEOM_BOX, halfExtents=[sx / 2, sy / 2, sz / 2])

        # Principal inertias of the pairs (Bullet would take a compound's bounding box).
        hv = np.asarray(hull_vertices)
        inertia = {
            "track": _pair_inertia(_box_inertia(cfg.track_mass, tuple(2 * np.asarray(
                track_belt_half))), cfg.track_mass, cfg.track_y),
            "wheel": _pair_inertia(_cylinder_y_inertia(cfg.wheel_mass, r, wheel_h),
                                   cfg.wheel_mass, wheel_yc),
            "flipper": _pair_inertia(_box_inertia(cfg.flipper_mass, tuple(np.ptp(hv, axis=0))),
                                     cfg.flipper_mass, cfg.flipper_y),
            "fbelt": _pair_inertia(_box_inertia(cfg.belt_mass, tuple(2 * np.asarray(
                fbelt_half))), cfg.belt_mass, cfg.flipper_y),
            "tip": _pair_inertia(_cylinder_y_inertia(cfg.tip_wheel_mass, cfg.flipper_tip_radius,
                                                     cfg.flipper_width),
                                 cfg.tip_wheel_mass, cfg.flipper_y),
        }
        masses, shapes, pos, orn, parents, types, axes = [], [], [], [], [], [], []
        link_inertia: list[np.ndarray | None] = []

        def add(mass, shape, p, o, parent, jtype, axis, inert=None) -> int:
            masses.append(mass)
            shapes.append(shape)
            pos.append(list(p))
            orn.append(list(o))
            parents.append(parent)
            types.append(jtype)
            axes.append(list(axis))
            link_inertia.append(inert)
            return len(masses) - 1  # link index

        scanner = add(
            cfg.scanner_mass, scanner_shape, [cfg.scanner_x, 0, cfg.body_z + bz / 2 + sz / 2],
            (0, 0, 0, 1), 0, pb.JOINT_FIXED, (0, 0, 1),
        )
        belts = add(2 * cfg.track_mass, track_belt_shape, [0, 0, 0], (0, 0, 0, 1), 0,
                    pb.JOINT_PRISMATIC, (1, 0, 0), inertia["track"])
        wheels = tuple(
            add(2 * cfg.wheel_mass, wheel_shape, [x, 0, 0], (0, 0, 0, 1), 0,
                pb.JOINT_REVOLUTE, (0, 1, 0), inertia["wheel"])
            for x in (cfg.axis_x, -cfg.axis_x))
        # Belt slab centre in the flipper frame: bottom face on the lower tangent, proud
        # of it by the protrusion.
        nx, nz = g.normal
        off = cfg.belt_protrusion - cfg.belt_thickness / 2
        mid = ((g.t_pivot[0] + g.t_tip[0]) / 2 + nx * off,
               (g.t_pivot[1] + g.t_tip[1]) / 2 + nz * off)
        belt_orn = _quat_y(-g.angle)
        flippers, fbelts, tips = [], [], []
        for front in (True, False):
            x = cfg.axis_x if front else -cfg.axis_x
            o = (0, 0, 0, 1) if front else YAW_PI
            j = add(2 * cfg.flipper_mass, hull_shape, [x, 0, 0], o, 0, pb.JOINT_REVOLUTE,
                    (0, -1, 0), inertia["flipper"])
            flippers.append(j)
            fbelts.append(add(2 * cfg.belt_mass, flipper_belt_shape, [mid[0], 0, mid[1]],
                              belt_orn, j + 1, pb.JOINT_PRISMATIC, (1, 0, 0), inertia["fbelt"]))
            # Tip wheels: axis along the flipper frame's y, which is body -y for the
            # (yawed) rear flippers, hence the sign, so one positive speed drives all.
            tips.append(add(2 * cfg.tip_wheel_mass, tip_shape, [cfg.flipper_length, 0, 0],
                            (0, 0, 0, 1), j + 1, pb.JOINT_REVOLUTE,
                            (0, 1, 0) if front else (0, -1, 0), inertia["tip"]))
        n = len(masses)
        quat = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
        body = c.createMultiBody(
            baseMass=cfg.body_mass,
            baseCollisionShapeIndex=body_shape,
            baseVisualShapeIndex=-1,
            basePosition=list(position),
            baseOrientation=list(quat),
            baseInertialFramePosition=[cfg.com_offset[0], cfg.com_offset[1],
                                       cfg.body_z + cfg.com_offset[2]],
            linkMasses=masses,
            linkCollisionShapeIndices=shapes,
            linkVisualShapeIndices=[-1] * n,
            linkPositions=pos,
            linkOrientations=orn,
            linkInertialFramePositions=[[0, 0, 0]] * n,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
            linkParentIndices=parents,
            linkJointTypes=types,
            linkJointAxis=axes,
            flags=pb.URDF_USE_SELF_COLLISION,
        )
        for link, inert in enumerate(link_inertia):
            if inert is not None:
                c.changeDynamics(body, link, localInertiaDiagonal=[float(v) for v in inert])
        links = LinkMap(
            scanner=scanner,
            wheels=wheels,
            tips=tuple(tips),
            track_belts=belts,
            flippers=tuple(flippers),
            flipper_belts=tuple(fbelts),
        )
        # Self-collision: on for every pair except parts that overlap by construction.
        # Left and right halves of one link never collide with each other.
        off_pairs = [(scanner, -1), (belts, -1)]
        for wh, fl, fb, tp in zip(wheels, flippers, fbelts, tips, strict=True):
            off_pairs += [(wh, belts), (wh, fl), (wh, fb), (fl, fb), (wh, -1),
                          (tp, fl), (tp, fb)]
        for a, b in off_pairs:
            c.setCollisionFilterPair(body, body, a, b, enableCollision=0)
        return body, links

    def _configure_dynamics(self) -> None:
        c, cfg, b, L = self.client, self.cfg, self.body_id, self.links
        c.changeDynamics(b, -1, lateralFriction=cfg.body_friction)
        c.changeDynamics(b, L.scanner, lateralFriction=cfg.scanner_friction)
        for link in L.flippers:
            c.changeDynamics(b, link, lateralFriction=cfg.cap_friction)
        for link in L.belts + L.wheels:
            c.changeDynamics(b, link, lateralFriction=cfg.belt_friction)
        for link in L.tips:
            c.changeDynamics(b, link, lateralFriction=cfg.tip_friction)
        for link in range(c.getNumJoints(b)):
            c.changeDynamics(b, link, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0)
        c.changeDynamics(b, -1, linearDamping=0.0, angularDamping=0.0)
        # Joints are created with a velocity motor of small force; flippers get theirs
        # in set_flipper_targets, belts in set_track_speed.
        for j in L.flippers:
            c.resetJointState(b, j, 0.0)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Flipper joint names in link order (createMultiBody cannot name joints)."""
        return FLIPPER_JOINTS

    def joint_index(self, name: str) -> int:
        """The link that carries the named flipper (one link per front / rear pair)."""
        return self.links.flippers[FLIPPER_JOINTS.index(name) // 2]

    # ------------------------------------------------------------------ actuation
    def set_track_speed(self, speed: float) -> None:
        """Drive all belts at ``speed`` [m/s] (forward positive), force-limited."""
        self.track_speed = float(speed)
        c, cfg = self.client, self.cfg
        # Per link: both sides' force.
        forces = [2.0 * cfg.track_max_force] + [2.0 * cfg.flipper_belt_max_force] * 2
        c.setJointMotorControlArray(
            self.body_id,
            self._belt_joints,
            pb.VELOCITY_CONTROL,
            targetVelocities=list(self._belt_sign * self.track_speed),
            forces=forces,
        )
        c.setJointMotorControlArray(
            self.body_id,
            list(self.links.wheels + self.links.tips),
            pb.VELOCITY_CONTROL,
            targetVelocities=[self.track_speed / cfg.wheel_radius] * 2
            + [self.track_speed / cfg.flipper_tip_radius] * 2,
            forces=[2.0 * cfg.wheel_max_force * cfg.wheel_radius] * 2
            + [2.0 * cfg.wheel_max_force * cfg.flipper_tip_radius] * 2,
        )

    def recentre_belts(self) -> None:
        """Put every belt slab back to joint position 0, keeping its velocity: called after
        each physics step so the slab never leaves its track outline."""
        self._belt_reset([[s[1]] for s in self._belt_states()], self._cid)

    def set_flipper_targets(self, front: float, rear: float) -> None:
        """Position-control the flipper pairs; the caller rate-limits the targets."""
        self._set_motors(
            self.body_id,
            self._flipper_joints,
            pb.POSITION_CONTROL,
            targetPositions=[front, rear],
            forces=self._flipper_forces,
            positionGains=self._flipper_gains,
            velocityGains=self._flipper_velocity_gains,
        )

    def set_flipper_angles(self, front: float, rear: float) -> None:
        """Teleport the flippers (for placement before an episode starts)."""
        for j, a in zip(self.links.flippers, (front, rear), strict=True):
            self.client.resetJointState(self.body_id, j, a)

    # ------------------------------------------------------------------ state
    def flipper_angles(self) -> np.ndarray:
        """Angles of the four flippers in ``joint_names`` order (pairs move together)."""
        (f, *_), (r, *_) = self._get_joint_states(self.body_id, self._flipper_joints)
        return np.array([f, f, r, r])

    def origin_pose(self) -> tuple[np.ndarray, tuple[float, float, float, float]]:
        """``base_link`` origin and orientation (PyBullet reports the centre of mass)."""
        com, quat = self._get_base_pose(self.body_id)
        lx, ly, lz = self._com_local
        if lx == 0.0 and ly == 0.0 and lz == 0.0:
            return np.array(com), quat
        m = self._matrix(quat)
        return np.array([
            com[0] - (m[0] * lx + m[1] * ly + m[2] * lz),
            com[1] - (m[3] * lx + m[4] * ly + m[5] * lz),
            com[2] - (m[6] * lx + m[7] * ly + m[8] * lz),
        ]), quat

    def footprint_offset(self) -> float:
        """Height of ``base_link`` above the ground it stands on, when level [m]."""
        return self.cfg.wheel_radius + self.cfg.belt_protrusion

    def flat_tip_reach(self) -> float:
        """Front flipper tip x (flat flippers) ahead of the base origin [m]."""
        return flat_tip_reach(self.cfg)


def flat_tip_reach(rc: RoverConfig) -> float:
    """How far the flipper tips (flat flippers, tip wheels included) reach ahead of, and
    behind, the base origin [m]."""
    return rc.axis_x + rc.flipper_length + rc.flipper_tip_radius
