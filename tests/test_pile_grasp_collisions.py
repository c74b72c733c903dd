"""The open hand's collision count of the grasp planner (``pile.grasp._box_hits``): points
inside the gripper's boxes, grown by the margin, within the hand's reach, on hand-placed
points; and the bounding-sphere shortcut and the column index (``PointIndex``) count exactly
what the plain test counts."""

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from kiip_drake.pile.grasp import PointIndex, _box_hits

# One box in G: 2 x 4 x 6 cm, centred 5 cm along z_G (the hand's reach centre).
BOX = [(RigidTransform([0.0, 0.0, 0.05]), np.array([0.01, 0.02, 0.03]))]
X_WG = RigidTransform(RollPitchYaw(0.3, -0.2, 1.1), [0.4, 0.1, 0.5])


def in_world(p_G):
    return X_WG.multiply(np.asarray(p_G, float).T).T


def test_points_inside_the_grown_box_are_counted_and_others_are_not():
    p_G = [[0.0, 0.0, 0.05],              # the centre
           [0.0095, 0.0, 0.05],           # inside, near the x face
           [0.0105, 0.0, 0.05],           # outside the box, inside the 1 mm margin
           [0.0115, 0.0, 0.05],           # outside the margin
           [0.0, 0.0205, 0.079],          # inside the margin on y and z
           [0.0, 0.0, 0.0815],            # 1.5 mm past the z face: out
           [0.2, 0.2, 0.2]]               # far away
    for points in (in_world(p_G), PointIndex(in_world(p_G))):     # the index counts the same
        assert _box_hits(BOX, X_WG, points, 0.001) == 4
        assert _box_hits(BOX, X_WG, points, 0.0) == 2
    assert _box_hits(BOX, X_WG, np.zeros((0, 3)), 0.001) == 0
    assert _box_hits([], X_WG, in_world(p_G), 0.001) == 0


def test_only_points_within_the_hands_reach_count():
    # A 40 cm long box: its points beyond 0.15 m of (0, 0, 0.05) in G do not count.
    long_box = [(RigidTransform([0.0, 0.0, 0.05]), np.array([0.01, 0.01, 0.2]))]
    p_G = [[0.0, 0.0, 0.19], [0.0, 0.0, 0.21], [0.0, 0.0, -0.09], [0.0, 0.0, -0.11]]
    assert _box_hits(long_box, X_WG, in_world(p_G), 0.0) == 2
    assert _box_hits(long_box, X_WG, PointIndex(in_world(p_G)), 0.0) == 2


def test_the_shortcut_counts_what_every_point_through_every_box_counts():
    rng = np.random.default_rng(4)
    boxes = [(RigidTransform(RollPitchYaw(*rng.uniform(-1, 1, 3)), rng.uniform(-0.05, 0.1, 3)),
              rng.uniform(0.005, 0.04, 3)) for _ in range(6)]
    points_W = X_WG.translation() + rng.uniform(-0.25, 0.25, (20000, 3))

    def plain(margin):
        X_GW = X_WG.inverse()
        p_G = points_W @ X_GW.rotation().matrix().T + X_GW.translation()
        near = p_G[np.linalg.norm(p_G - [0, 0, 0.05], axis=1) < 0.15]
        return sum(int(np.sum(np.all(np.abs((near - X.translation()) @ X.rotation().matrix())
                                      <= h + margin, axis=1))) for X, h in boxes)

    index = PointIndex(points_W)
    for margin in (0.0, 0.003):
        n = _box_hits(boxes, X_WG, points_W, margin)
        assert n == plain(margin) and n > 50
        assert _box_hits(boxes, X_WG, index, margin) == n


def test_the_column_index_returns_every_point_of_a_box_and_only_nearby_columns():
    # Points on a 5 mm grid over 10 x 10 x 4 cm: the box [2, 4.2] x [3, 3.5] x [1, 2] cm holds
    # x in {2.0, 2.5, .., 4.0} (5), y in {3.0, 3.5} (2), z in {1.0, 1.5, 2.0} (3): 30 points.
    g = np.arange(0.0, 0.1, 0.005)
    pts = np.array([[x, y, z] for x in g for y in g for z in g[:8]])
    index = PointIndex(pts)
    assert len(index) == len(pts)
    lo, hi = np.array([0.02, 0.03, 0.01]), np.array([0.042, 0.035, 0.02])
    got = index.in_box(lo, hi)
    inside = np.all((got >= lo - 1e-12) & (got <= hi + 1e-12), axis=1)
    assert inside.sum() == 30
    # z is cut exactly; x and y to the 1 cm cells the box touches (x 2-5 cm, y 3-4 cm).
    assert got[:, 2].min() >= 0.01 - 1e-12 and got[:, 2].max() <= 0.02 + 1e-12
    assert got[:, 0].min() >= 0.02 - 1e-9 and got[:, 0].max() < 0.05
    assert got[:, 1].min() >= 0.03 - 1e-9 and got[:, 1].max() < 0.04
    # A box off the cloud, and an empty cloud, give nothing.
    assert len(index.in_box(np.array([0.5, 0.5, 0.0]), np.array([0.6, 0.6, 0.1]))) == 0
    assert len(index.in_box(np.array([-0.2, -0.2, 0.0]), np.array([-0.1, -0.1, 0.1]))) == 0
    empty = PointIndex(np.zeros((0, 3)))
    assert len(empty) == 0 and len(empty.in_box(lo, hi)) == 0
    assert _box_hits(BOX, X_WG, empty, 0.001) == 0
