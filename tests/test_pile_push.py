"""Pushes (``pile.push``) on hand-made scenes: the swept footprint and the table test by hand,
a push that goes away from the neighbours with the fingers coming down clear of them, along
the only free way between two neighbours, another way once one was tried, fingers that do not
sweep into objects beside the path, a push over the block an object lies on; none for an
object at the table's edge, out of reach, or too flat for the fingers."""

import dataclasses as dc
import math

import numpy as np
import pytest
from pydrake.math import RigidTransform

from kiip_drake.motion import HsrIk
from kiip_drake.pile.config import PileConfig
from kiip_drake.pile.grasp import _collisions
from kiip_drake.pile.grasp_config import pad_center_G
from kiip_drake.pile.perception import SceneView, Segment
from kiip_drake.pile.push import PushConfig, on_table, push_candidates, swept_hits
from kiip_drake.robot import HsrKinematics
from kiip_drake.task.motion_plan import perceive_pose

PILE = PileConfig()
TZ = PILE.table_height_m


def box_points(cx, cy, hx, hy, h, step=0.003):
    """The visible surface of an upright box on the table: its top and four sides."""
    xs = np.arange(-hx, hx + 1e-9, step)
    ys = np.arange(-hy, hy + 1e-9, step)
    zs = np.arange(0.006, h + 1e-9, step)
    top = [[cx + x, cy + y, TZ + h] for x in xs for y in ys]
    sides = ([[cx + x, cy + y, TZ + z] for x in xs for y in (-hy, hy) for z in zs]
             + [[cx + x, cy + y, TZ + z] for y in ys for x in (-hx, hx) for z in zs])
    return np.array(top + sides)


TABLE = np.array([[x, y, TZ] for x in np.arange(0.25, 0.66, 0.005)
                  for y in np.arange(-0.15, 0.28, 0.005)])


def scene(target, *neighbours):
    objs = np.vstack([target, *neighbours]) if neighbours else target
    mask = np.zeros(len(objs), bool)
    mask[:len(target)] = True
    view = SceneView(np.vstack([TABLE, objs]), objs, np.zeros_like(objs),
                     np.zeros(len(objs), int), TZ, RigidTransform())
    return Segment(target, np.zeros_like(target), 0, float(target[:, 2].max()), mask), view


@pytest.fixture(scope="module")
def ik():
    return HsrIk(HsrKinematics())


@pytest.fixture(scope="module")
def q0(ik):
    return perceive_pose(ik, PILE)


def test_swept_footprint_counts_only_what_lies_ahead_by_hand():
    seg = np.array([[0.0, 0.0]])
    others = np.array([[0.02, 0.0], [0.0, 0.02], [-0.02, 0.0], [0.06, 0.0], [0.049, 0.004]])
    # Along +x, 5 cm, 5 mm voxels grown by one: (0.02, 0) and (0.049, 0.004) lie ahead;
    # (0, 0.02) is beside, (-0.02, 0) behind, (0.06, 0) beyond the push.
    assert swept_hits(seg, others, np.array([1.0, 0.0, 0.0]), 0.05, 0.005) == 2
    assert swept_hits(seg, others, np.array([0.0, 1.0, 0.0]), 0.05, 0.005) == 1
    assert swept_hits(seg, others[:0], np.array([1.0, 0.0, 0.0]), 0.05, 0.005) == 0


def test_on_table_refuses_the_edge_and_the_bins():
    c = np.asarray(PILE.table_center_m)
    assert on_table(np.array([c]), PILE, 0.03)
    edge = c + [PILE.table_size_m[0] / 2 - 0.01, 0.0]
    assert not on_table(np.array([c, edge]), PILE, 0.03)
    b = PILE.bins[0]
    assert not on_table(np.array([b.center_m]), PILE, 0.0)


def check_plan(plan, ik, seg, view, cfg=PushConfig()):
    """The plan's waypoints put the pads where it says, low over the table, clear of the
    scene where the fingers come down; the push covers the clearance and the distance."""
    point_G = pad_center_G(ik.kin, plan.hand_rad)
    p_start = ik.X_WG(plan.q_start).multiply(point_G)
    p_end = ik.X_WG(plan.q_path[-1]).multiply(point_G)
    assert np.linalg.norm(p_start - plan.start_W) < 0.004
    assert np.linalg.norm(p_end - plan.end_W) < 0.004
    travel = float((plan.end_W - plan.start_W) @ plan.direction_W)
    assert travel == pytest.approx(cfg.clearance_m + cfg.distance_m, abs=1e-9)
    # The fingertips: above the table, below the object's top.
    pts = []
    for X_GB, half in ik.kin.gripper_boxes_G():
        corners = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)])
        pts.append((ik.X_WG(plan.q_start) @ X_GB).multiply((corners * half).T).T)
    low = float(np.concatenate(pts)[:, 2].min())
    assert TZ + 0.003 < low < seg.top_z_m - 0.006
    assert _collisions(ik, plan.q_start, view.p_W, 0.0) == 0
    assert _collisions(ik, plan.q_above, view.p_W, 0.0) == 0
    # Each step along the push is small: no jump of the arm near the table.
    qs = [plan.q_start, *plan.q_path]
    assert max(np.max(np.abs(b - a)[:5]) for a, b in zip(qs, qs[1:])) < 0.25


def test_a_push_goes_away_from_the_neighbour_and_comes_down_clear_of_it(ik, q0):
    """A 16 mm tower with a long brick 6.4 cm to its left (+y, edge to edge): the tower is
    pushed away from the brick, the fingers coming down between them."""
    seg, view = scene(box_points(0.43, 0.06, 0.008, 0.008, 0.038),
                      box_points(0.43, 0.14, 0.03, 0.008, 0.019))
    (plan,) = push_candidates(seg, view, ik, q0, PILE)
    assert plan.direction_W[1] < -0.8, plan.describe()       # away from the brick
    assert plan.start_W[1] > 0.06 and plan.swept == 0
    check_plan(plan, ik, seg, view)


def test_a_push_is_not_aimed_into_a_neighbour(ik, q0):
    """The brick 2 cm to the tower's left: the pushes to the left would run into it."""
    seg, view = scene(box_points(0.43, 0.06, 0.008, 0.008, 0.038),
                      box_points(0.43, 0.09, 0.03, 0.008, 0.019))
    rejected = []
    plans = push_candidates(seg, view, ik, q0, PILE, rejected=rejected)
    assert all(p.direction_W[1] < 0.5 for p in plans)
    assert {d for d, r in rejected if "points of other objects in the way" in r} >= {
        "60 deg", "90 deg", "120 deg"}


def test_the_only_free_way_between_two_neighbours_is_taken(ik, q0):
    """Bricks 4.5 cm ahead of and behind the tower (x): pushing along x would run into
    them; a push across (y) is what is left."""
    seg, view = scene(box_points(0.43, 0.06, 0.008, 0.008, 0.038),
                      box_points(0.475, 0.06, 0.008, 0.03, 0.019),
                      box_points(0.385, 0.06, 0.008, 0.03, 0.019))
    (plan,) = push_candidates(seg, view, ik, q0, PILE)
    assert abs(plan.direction_W[1]) > 0.8, plan.describe()
    check_plan(plan, ik, seg, view)
    # Pushed that way once already: the next push goes another way (30 deg off at least).
    again = push_candidates(seg, view, ik, q0, PILE, tried=[plan.direction_W])
    for p in again:
        assert p.direction_W @ plan.direction_W < math.cos(math.radians(30))


def test_no_push_for_an_object_at_the_edge_or_out_of_reach(ik, q0):
    rejected = []
    seg, view = scene(box_points(0.66, -0.18, 0.008, 0.008, 0.038))     # the right corner
    assert push_candidates(seg, view, ik, q0, PILE, rejected=rejected) == []
    assert any(r == "it would go off the table or over a bin" for _, r in rejected)
    assert all(r == "it would go off the table or over a bin" or r.startswith("no IK")
               for _, r in rejected), rejected
    far = PileConfig(table_center_m=[0.75, 0.06], table_size_m=[0.9, 0.52])
    rejected = []
    seg, view = scene(box_points(0.95, 0.06, 0.008, 0.008, 0.038))      # 0.95 m ahead
    assert push_candidates(seg, view, ik, q0, far, rejected=rejected) == []
    assert rejected and all(r.startswith("no IK") for _, r in rejected), rejected


def test_an_object_too_flat_for_the_fingers_is_not_pushed(ik, q0):
    """A 5 mm plate: the fingertips (6 mm over the table) would pass over it."""
    rejected = []
    seg, view = scene(box_points(0.43, 0.06, 0.016, 0.016, 0.005, step=0.002))
    assert push_candidates(seg, view, ik, q0, PILE, rejected=rejected) == []
    assert rejected == [("every direction", "too flat to push: its top is 5 mm over the table")]


def test_the_fingers_do_not_sweep_into_objects_beside_the_path(ik, q0):
    """Bricks beside the tower's path along x (their edges 2.4 cm either side of its
    centre): the fingers' 66 mm broad side would run into them, their 40 mm narrow side
    fits between."""
    seg, view = scene(box_points(0.43, 0.06, 0.008, 0.008, 0.038),
                      box_points(0.40, 0.098, 0.03, 0.006, 0.019),
                      box_points(0.40, 0.022, 0.03, 0.006, 0.019))
    (plan,) = push_candidates(seg, view, ik, q0, PILE)
    others = view.objects_W[~seg.mask]
    for q in (plan.q_start, *plan.q_path):
        assert _collisions(ik, q, others, 0.0) == 0, plan.describe()
    # Along x, between the bricks: with the fingers' narrow side (closing axis along the
    # push, 40 mm across).
    assert abs(plan.direction_W[0]) > 0.95 and abs(plan.closing_W @ plan.direction_W) > 0.95


def test_an_object_lying_on_another_is_pushed_above_it(ik, q0):
    """A tower on a 3 cm block (wider than it): the fingertips go over the block's top, not
    down to the table, where they would shove the block."""
    block = box_points(0.43, 0.06, 0.03, 0.03, 0.03)
    top = box_points(0.43, 0.06, 0.008, 0.008, 0.038)
    top[:, 2] += 0.03
    seg, view = scene(top[top[:, 2] > TZ + 0.036], block)
    (plan,) = push_candidates(seg, view, ik, q0, PILE)
    low = min(float(np.min(p[:, 2])) for p in [
        (ik.X_WG(plan.q_start) @ X).multiply((np.array(
            [[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)]) * h).T).T
        for X, h in ik.kin.gripper_boxes_G()])
    assert low > TZ + 0.03, (low, plan.describe())


def _lowest_finger(ik, q):
    corners = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)])
    return min(float(np.min((ik.X_WG(q) @ X).multiply((corners * h).T).T[:, 2]))
               for X, h in ik.kin.gripper_boxes_G())


def test_an_object_seen_only_from_above_on_another_is_met_below_its_top(ik, q0):
    """A brick (11 mm: 9.6 mm and its studs) lying on a 2 cm block, seen only from above (its
    top face; the block's top around it): the fingertips go 8 mm below the brick's top, over
    the block's top (at 63fbba0 they went 4 mm below, over the studs and the body's edge, and
    4 of 6 such pushes moved nothing)."""
    block = box_points(0.43, 0.06, 0.03, 0.03, 0.02)
    hx, hy = 0.016, 0.008
    hidden = (np.abs(block[:, 0] - 0.43) < hx) & (np.abs(block[:, 1] - 0.06) < hy)
    brick = np.array([[0.43 + x, 0.06 + y, TZ + 0.031] for x in np.arange(-hx, hx + 1e-9, 0.003)
                      for y in np.arange(-hy, hy + 1e-9, 0.003)])
    seg, view = scene(brick, block[~hidden])
    seg = dc.replace(seg, n_W=np.tile([0.0, 0.0, 1.0], (len(brick), 1)))     # its top face
    (plan,) = push_candidates(seg, view, ik, q0, PILE)
    low = _lowest_finger(ik, plan.q_start)
    assert TZ + 0.021 < low < TZ + 0.031 - 0.006, (low - TZ, plan.describe())


def test_an_object_whose_sides_are_seen_on_another_is_pushed_well_over_it(ik, q0):
    """The same brick with its sides seen (the scene's normals are zero: near-horizontal), on
    a 2 cm block: the fingertips go 6 mm over its lowest seen point, not 9 mm under its top,
    1-2 mm over the block, where they would shove it."""
    block = box_points(0.43, 0.06, 0.03, 0.03, 0.02)
    hx, hy = 0.016, 0.008
    hidden = (np.abs(block[:, 0] - 0.43) < hx) & (np.abs(block[:, 1] - 0.06) < hy) & (
        block[:, 2] > TZ + 0.019)
    brick = box_points(0.43, 0.06, hx, hy, 0.016) + [0.0, 0.0, 0.015]   # sides seen from 1 mm
    brick = brick[brick[:, 2] > TZ + 0.02]                               # over the block up
    seg, view = scene(brick, block[~hidden])
    (plan,) = push_candidates(seg, view, ik, q0, PILE)
    low = _lowest_finger(ik, plan.q_start)
    assert low > TZ + 0.02 + 0.004, (low - TZ, plan.describe())


def nest(y_front=0.082):
    """A 16 mm tower hemmed in on three sides by bricks 4 mm away (+x, -x, and +y at
    ``y_front``): every way out runs into a brick or starts the fingers on one."""
    return scene(box_points(0.43, 0.06, 0.008, 0.008, 0.038),
                 box_points(0.452, 0.08, 0.008, 0.03, 0.019),
                 box_points(0.408, 0.08, 0.008, 0.03, 0.019),
                 box_points(0.43, y_front, 0.012, 0.008, 0.019))


def test_a_nest_gets_no_push_but_a_spreading_one_into_the_neighbours(ik, q0):
    seg, view = nest()
    rejected = []
    assert push_candidates(seg, view, ik, q0, PILE, rejected=rejected) == []
    assert any("points of other objects in the way" in r for _, r in rejected)
    (plan,) = push_candidates(seg, view, ik, q0, PILE, spread=True)
    # Into the brick ahead (+y), the fingers coming down on the open side behind the tower.
    assert plan.direction_W[1] > 0.8, plan.describe()
    assert plan.swept > PushConfig().max_swept_points
    assert plan.start_W[1] < 0.06 - 0.008
    check_plan(plan, ik, seg, view)


def test_a_spreading_push_does_not_shove_a_neighbour_into_a_bin(ik, q0):
    """The same nest 4 cm from the pyramid bin's wall: the tower pushed 5 cm towards it stays
    3 cm inside the table's free part, but the bricks beside it, 2 cm longer, would go over
    the wall."""
    b = PILE.bins[1]
    wall_y = b.center_m[1] - b.inner_size_m[1] / 2 - b.wall_thickness_m
    shift = wall_y - 0.15
    seg, view = scene(*(p + [0.0, shift, 0.0] for p in (
        box_points(0.43, 0.06, 0.008, 0.008, 0.038), box_points(0.452, 0.08, 0.008, 0.03, 0.019),
        box_points(0.408, 0.08, 0.008, 0.03, 0.019), box_points(0.43, 0.082, 0.012, 0.008, 0.019))))
    rejected = []
    plans = push_candidates(seg, view, ik, q0, PILE, spread=True, rejected=rejected)
    assert all(p.direction_W[1] < 0.5 for p in plans), [p.describe() for p in plans]
    assert ("90 deg", "it would push other objects off the table or into a bin") in rejected
