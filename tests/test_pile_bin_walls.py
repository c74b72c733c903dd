"""The bins' walls in the grasp planner's way (session 23): ``perceive`` keeps the points over
the bins apart (``SceneView.bins_W``: not objects, not table), and ``grasp_candidates`` keeps
the open hand off them. Hand-made scenes: a tower lying on its side 14 mm in front of the ell
bin's wall, where the pile's objects fall or are pushed (in the benchmark reports, 12 of the
15 grasps planned within 4 cm of a bin were blocked by a wall)."""

import dataclasses as dc

import numpy as np
import pytest
from pydrake.math import RigidTransform

from kiip_drake.motion import HsrIk
from kiip_drake.pile.config import PileConfig
from kiip_drake.pile.grasp import _box_hits, grasp_candidates
from kiip_drake.pile.perception import perceive
from kiip_drake.robot import HsrKinematics
from kiip_drake.task.motion_plan import perceive_pose, with_hand
from tests.test_pile_push import TABLE, TZ, box_points, scene

PILE = PileConfig()
ELL = PILE.bin_for("lego/ell")


def wall_points(b, step=0.004):
    """The four walls of bin ``b`` (outer faces, their tops): what the camera sees of them."""
    hx, hy = np.asarray(b.inner_size_m) / 2 + b.wall_thickness_m
    cx, cy = b.center_m
    zs = np.arange(0.006, b.wall_height_m + 1e-9, step)
    xs, ys = np.arange(-hx, hx + 1e-9, step), np.arange(-hy, hy + 1e-9, step)
    pts = ([[cx + x, cy + s * hy, TZ + z] for x in xs for s in (-1, 1) for z in zs]
           + [[cx + s * hx, cy + y, TZ + z] for y in ys for s in (-1, 1) for z in zs])
    return np.array(pts)


def lying_tower(step=0.003):
    """A tower on its side along x (48 x 16 mm, 16 mm tall), its +y face 14 mm from the ell
    bin's -y wall (the bins stand in a row at the table's +y side)."""
    wall_y = ELL.center_m[1] - ELL.inner_size_m[1] / 2 - ELL.wall_thickness_m
    return box_points(ELL.center_m[0], wall_y - 0.014 - 0.008, 0.024, 0.008, 0.016, step)


def test_perceive_keeps_the_points_over_a_bin_apart_from_the_objects_and_the_table():
    walls, tower = wall_points(ELL), lying_tower(step=0.001)
    half = np.asarray(ELL.inner_size_m) / 2
    table = TABLE[~np.all(np.abs(TABLE[:, :2] - ELL.center_m) <= half + 0.02, axis=1)]
    floor = np.array([[ELL.center_m[0] + x, ELL.center_m[1] + y, TZ]     # the bin's floor
                      for x in np.arange(-half[0], half[0], 0.005)
                      for y in np.arange(-half[1], half[1], 0.005)])
    cloud = np.vstack([table, floor, walls, tower])
    view = perceive(cloud, RigidTransform([0.1, 0.0, 1.0]), PILE)
    # The walls are bins_W, all of them (the bin's floor is at the table's height).
    assert len(view.bins_W) == len(walls) > 200
    assert np.all(np.abs(view.bins_W[:, :2] - ELL.center_m) <= half + 0.005)
    # The objects are the tower's points; the bin is neither object nor table (p_W).
    assert view.num_clusters == 1 and len(view.objects_W) == len(tower)
    over = np.all(np.abs(view.p_W[:, :2] - ELL.center_m) <= half + ELL.wall_thickness_m,
                  axis=1)
    assert not over.any()


@pytest.fixture(scope="module")
def ik():
    return HsrIk(HsrKinematics())


def _walls_hit(ik, g, walls) -> int:
    """Wall points inside the open hand's boxes at the grasp ``g``."""
    kin = ik.kin
    kin.set_measured(with_hand(g.q_grasp, g.hand_open_rad))
    return _box_hits(kin.gripper_boxes_G(), ik.X_WG(g.q_grasp), walls, 0.0)


def test_the_open_hand_keeps_off_a_bins_wall_beside_the_object(ik):
    walls = wall_points(ELL)
    seg, view = scene(lying_tower())
    q0 = perceive_pose(ik, PILE)
    blind = grasp_candidates(seg, view, ik, q0)
    # Without the walls in the view some of the planner's grasps put a finger on the wall
    # (the test could fail)...
    assert blind and any(_walls_hit(ik, g, walls) > 0 for g in blind)
    # ... with them none does, and grasps that keep off it are still found.
    seen = grasp_candidates(seg, dc.replace(view, bins_W=walls), ik, q0)
    assert seen and all(_walls_hit(ik, g, walls) == 0 for g in seen)
