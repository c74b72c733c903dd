"""Base placement round the table (``kiip_drake.pile.reach``): poses that face the table with
the wrist plane through the object, and paths that keep the base off the table."""

import math

import numpy as np
import pytest

from kiip_drake.pile.config import PileConfig
from kiip_drake.pile.reach import (base_path, facing_pose, forward_reach_m, min_clearance_m,
                                   reach_poses, side_of)

# A 0.4 x 0.6 m table from x 0.22 to 0.62 and y -0.3 to 0.3 (home is 0.22 off its edge).
PILE = PileConfig(table_center_m=[0.42, 0.0], table_size_m=[0.4, 0.6], bins=[],
                  drop_center_m=[0.42, 0.0])
HOME = np.zeros(3)


def wrist_plane_offset(pose, p_xy):
    """y of the point in the base frame minus the wrist plane's 0.078 m."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    d = np.asarray(p_xy) - pose[:2]
    return -s * d[0] + c * d[1] - 0.078


@pytest.mark.parametrize("side, expect", [
    ("near", [0.0, 0.05 - 0.078, 0.0]),               # 0.22 before x = 0.22
    ("right", [0.5 + 0.078, -0.52, math.pi / 2]),     # 0.22 off y = -0.3, facing +y
    ("far", [0.84, 0.05 + 0.078, math.pi]),           # 0.22 beyond x = 0.62, facing -x
    ("left", [0.5 - 0.078, 0.52, -math.pi / 2]),      # 0.22 off y = 0.3, facing -y
])
def test_facing_pose_puts_the_wrist_plane_through_the_point(side, expect):
    pose = facing_pose(side, (0.5, 0.05), PILE)
    assert np.allclose(pose, expect, atol=1e-9)
    assert wrist_plane_offset(pose, (0.5, 0.05)) == pytest.approx(0.0, abs=1e-9)
    assert side_of(pose, PILE) == side
    assert forward_reach_m(pose, (0.5, 0.05)) > 0.22     # in front of it, on the table


def test_reach_poses_prefer_home_then_the_nearest_side():
    # In the middle, near the home wrist plane: a short slide on the home side comes first.
    (side, pose), *_ = reach_poses((0.35, 0.1), PILE)
    assert side == "near" and pose[0] == 0.0 and pose[1] == pytest.approx(0.022)
    # At the far right corner, 0.55 m in front of home: out of reach from the near side.
    options = reach_poses((0.55, -0.25), PILE)
    assert [s for s, _ in options][:1] == ["right"]
    assert all(s != "near" for s, _ in options)
    for _, pose in options:
        assert 0.2 <= forward_reach_m(pose, (0.55, -0.25)) <= 0.5
    # A slide longer than max_shift_m on the home side is not offered (this one is 0.21 m).
    assert "near" in [s for s, _ in reach_poses((0.3, 0.29), PILE)]
    assert "near" not in [s for s, _ in reach_poses((0.3, 0.29), PILE, max_shift_m=0.2)]


@pytest.mark.parametrize("goal_side", ["near", "right", "far", "left"])
def test_paths_round_the_table_keep_the_base_off_it(goal_side):
    goal = facing_pose(goal_side, (0.5, 0.2), PILE)
    for a, b in ((HOME, goal), (goal, HOME)):
        path = base_path(a, b, PILE)
        assert np.allclose(path[0], a) and np.allclose(path[-1], b)
        # Never closer to the table than at the standoff (the base's radius).
        assert min_clearance_m(path, PILE) >= 0.22 - 1e-9
        # Turns happen in place, out on the lane (0.3 m off the table), never while driving.
        for p, q in zip(path[:-1], path[1:]):
            if not np.isclose(p[2], q[2]):
                assert np.allclose(p[:2], q[:2])
                assert min_clearance_m([p, q], PILE) >= 0.3 - 1e-9
    # Opposite sides: round the shorter way (near -> far via the left is 2 lane corners too,
    # but this point is nearer the left edge).
    path = base_path(HOME, facing_pose("far", (0.5, 0.2), PILE), PILE)
    assert all(w[1] >= -1e-9 for w in path), path
