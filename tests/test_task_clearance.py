"""task.clearance: the height map of the table from a look, the clearance of a joint path over
it, and the lowest raise of the arm lift that keeps a path clear (hand-made scenes)."""

import numpy as np
import pytest

from kiip_drake.motion import HsrIk
from kiip_drake.pile.config import PileConfig
from kiip_drake.task.clearance import (CELL_M, PATH_CLEARANCE_M, PATH_RAISES_M, TableTops,
                                       gripper_points_G, held_points_G, lowest_raise,
                                       path_clearance_m)
from kiip_drake.task.motion_plan import perceive_pose, scan_raised_q as raised, with_hand
from tests.test_pile_push import TZ, box_points

PILE = PileConfig()


@pytest.fixture(scope="module")
def ik():
    return HsrIk()


def test_the_map_holds_the_table_the_walls_and_the_seen_points_and_nothing_off_the_table():
    tops = TableTops.of(PILE, np.array([[0.43, 0.06, 0.47]]))
    b = PILE.bins[0]
    wall_top = TZ + b.wall_height_m
    x_wall = b.center_m[0] - b.inner_size_m[0] / 2 - b.wall_thickness_m / 2
    got = tops.top([[0.43, 0.06, 1.0],            # the seen point
                    [0.43 + CELL_M, 0.06, 1.0],   # the cell beside it (dilated)
                    [0.43 + 3 * CELL_M, 0.06, 1.0],
                    [x_wall, b.center_m[1], 1.0],
                    [0.45, -0.05, 1.0],           # bare table
                    [0.0, 0.0, 1.0]])             # the robot's side: off the table
    assert got[:2] == pytest.approx([0.47, 0.47])
    assert got[2] == pytest.approx(TZ)
    assert got[3] == pytest.approx(wall_top)
    assert got[4] == pytest.approx(TZ)
    assert got[5] == -np.inf


def test_a_held_object_hangs_down_to_the_table_as_it_was_seen(ik):
    """Seen from above as a 16 mm square top 50 mm over the table, the object held by a grasp
    at its top is its top and columns under it to the table: 5 cm below the top in W."""
    q = perceive_pose(ik, PILE)
    X_WG = ik.X_WG(q)
    top = box_points(0.43, 0.06, 0.008, 0.008, 0.05)
    top = top[top[:, 2] > TZ + 0.049]
    p_G = held_points_G(ik, q, top, TZ)
    p_W = X_WG.multiply(p_G.T).T
    assert p_W[:, 2].max() == pytest.approx(TZ + 0.05, abs=0.003)
    assert p_W[:, 2].min() == pytest.approx(TZ, abs=0.006)
    assert len(held_points_G(ik, q, np.zeros((0, 3)), TZ)) == 0


# Over the ell bin, 20 cm above its walls, the hand leaning towards it (a carry pose of
# motion_plan.place_poses), with the lift lowered to 0.55 m: gripper and forearm over the table.
OVER_TABLE_Q = np.array([0.55, -2.24, 0.93, -1.13, 1.03, -0.33, -0.94, 0.2])


def sheet(z):
    """Seen points at height ``z`` over the whole table and beyond its edges."""
    return np.array([[x, y, z] for x in np.arange(0.18, 0.72, 0.005)
                     for y in np.arange(-0.25, 0.37, 0.005)])


def test_the_clearance_of_a_path_is_its_lowest_point_over_what_lies_under_it(ik):
    """The lift moves the whole arm straight up: along a path up the lowest point is at the
    start, and a sheet of seen points (above the bins' walls) 1 cm higher takes exactly 1 cm
    off it."""
    q0, q1 = OVER_TABLE_Q, raised(ik, OVER_TABLE_Q, 0.2)       # capped at 0.69
    assert q1[0] == pytest.approx(0.69) and np.allclose(q1[1:], q0[1:])
    assert raised(ik, q0, 5.0)[0] == pytest.approx(ik.q_upper[0])
    pts = np.concatenate([gripper_points_G(ik, q0), [[0.0, 0.0, 0.10]]])
    low = path_clearance_m(ik, [q0, q0], pts, TableTops.of(PILE, sheet(TZ + 0.05)))
    assert 0.0 < low < 0.3
    assert path_clearance_m(ik, [q0, q1], pts, TableTops.of(PILE, sheet(TZ + 0.05))) \
        == pytest.approx(low)
    assert path_clearance_m(ik, [q1, q0], pts, TableTops.of(PILE, sheet(TZ + 0.06))) \
        == pytest.approx(low - 0.01)


def test_the_lowest_raise_is_the_least_of_the_raises_that_clears_what_lies_under(ik):
    """A pose whose lowest point is ``low`` over a sheet: with the sheet 7 cm less clear than
    PATH_CLEARANCE_M the raise is 0.1 m (0.05 is not enough); with nothing seen, none; with
    the sheet higher than the highest raise clears, the highest."""
    q = OVER_TABLE_Q
    pts = np.concatenate([gripper_points_G(ik, q), [[0.0, 0.0, 0.10]]])

    def legs(r):
        return [(None, [raised(ik, q, r), raised(ik, q, r)])]

    low = path_clearance_m(ik, [q, q], pts, TableTops.of(PILE, sheet(TZ + 0.05)))
    up = TZ + 0.05 + low - PATH_CLEARANCE_M + 0.07
    assert lowest_raise(ik, legs, pts, TableTops.of(PILE, sheet(up))) == 0.1
    assert lowest_raise(ik, legs, pts, TableTops.of(PILE, np.zeros((0, 3)))) == 0.0
    assert lowest_raise(ik, legs, pts, TableTops.of(PILE, sheet(up + 0.5))) == PATH_RAISES_M[-1]
    ik.base_pose = np.array([0.0, 0.06, 0.0])
    lowest_raise(ik, lambda r: [(np.zeros(3), [q, q])], pts, TableTops.of(PILE, sheet(up)))
    assert np.allclose(ik.base_pose, [0.0, 0.06, 0.0])       # put back as it was
    ik.base_pose = np.zeros(3)
