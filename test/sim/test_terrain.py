import math

import numpy as np
import pybullet as pb
import pytest
from pybullet_utils.bullet_client import BulletClient

from creps_ros.sim.config import TerrainConfig
from creps_ros.sim.terrain import PALLET_HEIGHT, Terrain, pallet_boxes


@pytest.fixture()
def client():
    c = BulletClient(connection_mode=pb.DIRECT)
    yield c
    c.disconnect()


def test_pallet_has_its_twenty_parts_and_eur1_size() -> None:
    boxes = pallet_boxes()
    assert len(boxes) == 5 + 3 + 9 + 3
    t = Terrain(boxes)
    assert t.max_height() == pytest.approx(PALLET_HEIGHT)
    assert t.x_far - t.x_near == pytest.approx(1.2)
    ys = np.concatenate([b.corners_xy()[:, 1] for b in boxes])
    assert ys.max() - ys.min() == pytest.approx(0.8)
    # Top deck: 3 x 145 + 2 x 100 mm boards, 22 mm thick.
    top = sorted(round(2 * b.half[1], 3) for b in boxes if b.top == pytest.approx(PALLET_HEIGHT))
    assert top == [0.1, 0.1, 0.145, 0.145, 0.145]


def test_pybullet_drops_shapes_past_sixteen(client) -> None:
    # Why Terrain.build chunks: a 20-shape compound silently keeps 16.
    boxes = pallet_boxes()
    shape = client.createCollisionShapeArray(
        shapeTypes=[pb.GEOM_BOX] * len(boxes),
        halfExtents=[list(b.half) for b in boxes],
        collisionFramePositions=[list(b.center) for b in boxes],
    )
    body = client.createMultiBody(0.0, shape, -1, [0, 0, 0])
    assert len(client.getCollisionShapeData(body, -1)) == 16


@pytest.mark.parametrize(
    "cfg",
    [
        TerrainConfig(),
        TerrainConfig(kind="double_pallet"),
        TerrainConfig(yaw=0.3),
        TerrainConfig(along_length=False),
        TerrainConfig(kind="step", step_height=0.2),
    ],
    ids=["pallet", "double", "yawed", "across", "step"],
)
def test_exact_height_matches_ray_casts(client, cfg: TerrainConfig) -> None:
    terrain = Terrain.from_config(cfg, face_x=1.0)
    ids = terrain.build(client)
    assert len(ids) == 1 + math.ceil(len(terrain.boxes) / 16)
    rng = np.random.default_rng(0)
    xs = rng.uniform(0.5, terrain.x_far + 0.3, 400)
    ys = rng.uniform(-0.7, 0.7, 400)
    hits = client.rayTestBatch([[x, y, 2.0] for x, y in zip(xs, ys, strict=True)],
                               [[x, y, -1.0] for x, y in zip(xs, ys, strict=True)])
    ray_z = np.array([h[3][2] for h in hits])
    exact = terrain.exact_height(xs, ys)
    np.testing.assert_allclose(exact, ray_z, atol=1e-6)
    # Scalar path agrees with the vectorised one.
    assert [terrain.exact_height(float(x), float(y)) for x, y in zip(xs[:50], ys[:50],
            strict=True)] == pytest.approx(list(exact[:50]))


def test_obstacle_face_is_where_asked() -> None:
    t = Terrain.from_config(TerrainConfig(kind="step", step_height=0.1), face_x=2.0)
    assert t.exact_height(1.999, 0.0) == 0.0
    assert t.exact_height(2.001, 0.0) == pytest.approx(0.1)
