"""The bins' walls in the grasp planner's way (session 23): ``perceive`` keeps the points over
the bins apart (``SceneView.bins_W``: not objects, not table), and ``grasp_candidates`` keeps
the open hand off them. Hand-made scenes: a tower lying on its side 14 mm in front of the ell
bin's wall, where the pile's objects fall or are pushed (in the benchmark reports, 12 of the
15 grasps planned within 4 cm of a bin were blocked by a wall). And at the release over a bin
(session 25): the held object's footprint, from its grid, is put inside the bin's walls."""

import dataclasses as dc
from pathlib import Path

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
ROOT = Path(__file__).resolve().parent.parent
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


def held_bar_G(length_m=0.048, pads_z_m=0.0757, voxel=0.0033):
    """A held ell, as its grid holds it: a 16 x 16 mm arm between the pads, from 12 mm above
    their centre (``pads_z_m`` along z_G) to 16 mm past it, and the other arm past the
    fingertips (16-28 mm past the pads' centre), 16 mm wide and ``length_m`` long along the
    closing axis y_G from the held arm's side: voxel centres in G."""
    def box(x, y, z):
        return [[a, b, c] for a in np.arange(*x, voxel) for b in np.arange(*y, voxel)
                for c in np.arange(*z, voxel)]
    z = pads_z_m
    return np.array(box((-0.008, 0.008), (-0.008, 0.008), (z - 0.012, z + 0.016))
                    + box((-0.008, 0.008), (-0.008, length_m - 0.008), (z + 0.016, z + 0.028)))


def footprint(ik, q, held_G):
    return ik.X_WG(q).multiply(held_G.T).T[:, :2]


def test_the_release_centres_the_held_objects_footprint_in_the_bin_and_turns_it_for_room(ik):
    """An ell held by one arm, its other arm (56 mm) along the closing axis past the
    fingertips (the ell bin is 66 x 100 mm inside): held as the release without a grid holds
    it (pads over the bin's centre, closing along x), part of it lies beyond the inner walls;
    with the grid it fits, centred, and the gripper goes no deeper into a wall than without
    the grid. Without a grid the poses are the old ones, and so they are for a small object."""
    from kiip_drake.pile.grasp_config import pad_center_G
    from kiip_drake.task.motion_plan import (PLACE_MAX_RAISE_M, PLACE_MIN_ROOM_M,
                                             PLACE_WALL_TOL_M, gripper_wall_depth,
                                             wall_boxes, place_poses)
    from kiip_drake.scan_pose import scan_start_q
    from kiip_drake.protocol import KiipProtocol

    kin = HsrKinematics()
    q0, _ = scan_start_q(KiipProtocol(), kin, 0.5)
    point_G = pad_center_G(kin, 0.12)
    held = held_bar_G(0.056, point_G[2])
    old = place_poses(ik, PILE, ELL, point_G, q0, 0.12)
    assert old.room_m is None and old.shift_m == (0.0, 0.0) and not old.turned
    c, half = np.asarray(ELL.center_m), np.asarray(ELL.inner_size_m) / 2
    p_old = footprint(ik, old.release, held)
    assert np.any(np.abs(p_old - c) > half), "the test's bar fits the bin as it is"
    new = place_poses(ik, PILE, ELL, point_G, q0, 0.12, held_G=held)
    p = footprint(ik, new.release, held)
    lo, hi = p.min(axis=0), p.max(axis=0)
    assert np.allclose((lo + hi) / 2, c, atol=0.003), (lo + hi) / 2
    assert np.all(np.abs(p - c) <= half), "the footprint leaves the inner box"
    assert new.room_m > 0.0, new
    # The pads 2.5 cm over the walls' top (and as much higher as keeps the gripper out of
    # the walls), the carry 20 cm over them, with one closing direction.
    X_r, X_c = ik.X_WG(new.release), ik.X_WG(new.carry)
    top = PILE.table_height_m + ELL.wall_height_m
    assert 0.0 <= new.raised_m <= PLACE_MAX_RAISE_M
    assert abs(X_r.multiply(point_G)[2] - top - 0.025 - new.raised_m) < 0.003
    walls = wall_boxes(PILE)
    hands = (0.12, 0.56, 1.0)
    assert gripper_wall_depth(ik, new.release, hands, walls) <= max(
        gripper_wall_depth(ik, old.release, hands, walls), PLACE_WALL_TOL_M) + 1e-9
    assert abs(X_c.multiply(point_G)[2] - top - 0.20) < 0.003
    assert X_r.rotation().matrix()[:, 1] @ X_c.rotation().matrix()[:, 1] > np.cos(0.4)
    # An object already clear of the walls by PLACE_MIN_ROOM_M is held as without the grid.
    small = held_bar_G(0.016, point_G[2])
    kept = place_poses(ik, PILE, ELL, point_G, q0, 0.12, held_G=small)
    assert not kept.turned and kept.shift_m == (0.0, 0.0) and kept.raised_m == 0.0
    assert kept.room_m >= PLACE_MIN_ROOM_M
    np.testing.assert_array_equal(kept.release, old.release)


def test_an_ell_the_old_release_held_over_the_wall_is_turned_into_its_bin(ik):
    """A real pile grid from the shipped bank (seed 77's fifth attempt, an ell, rightly
    named): held as the release without a grid held it, it lay 10.7 mm beyond the ell bin's
    inner wall on the 66 mm side. With the grid the wrist is turned, and its footprint lies
    inside the bin."""
    from kiip_drake.pile.grasp_config import pad_center_G
    from kiip_drake.scan_pose import scan_start_q
    from kiip_drake.scenario import load_scenario
    from kiip_drake.task.motion_plan import occupied_points_G, place_poses

    sc = load_scenario(ROOT / "scenarios" / "lego_clutter.yaml")
    d = np.load(ROOT / "data" / "pile_scans" / "lego_clutter" / "seed77_attempt5.npz")
    assert str(d["true_label"]) == str(d["predicted"]) == "lego/ell"
    kin = HsrKinematics()
    q0, _ = scan_start_q(sc.protocol, kin, 0.5)
    point_G, held = pad_center_G(kin, 0.12), occupied_points_G(sc.protocol, d["occupancy"])
    b = sc.pile.bin_for("lego/ell")
    c, half = np.asarray(b.center_m), np.asarray(b.inner_size_m) / 2
    old = place_poses(ik, sc.pile, b, point_G, q0, 0.12)
    beyond = np.max(np.abs(footprint(ik, old.release, held) - c) - half)
    assert 0.010 < beyond < 0.012, beyond
    new = place_poses(ik, sc.pile, b, point_G, q0, 0.12, held_G=held)
    p = footprint(ik, new.release, held)
    assert new.turned and np.all(np.abs(p - c) <= half), new
