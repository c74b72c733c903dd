"""A grasp's two ways round (session 27): the closing axis's two signs put the pads on the same
faces, but the IK reaches them with different tilts and joint travel. ``grasp._ways_round``
orders them by 0.5 * tilt + TRAVEL_WEIGHT_PER_S * travel, the travel timed as the planner's
joint paths are (``motion.segment_duration_s``) from the pile view on to the scan's first
pose."""

import numpy as np
import pytest

from kiip_drake.motion import GRASP_CENTER_G, HsrIk
from kiip_drake.pile.grasp import TRAVEL_WEIGHT_PER_S, _ways_round, travel_s
from kiip_drake.protocol import KiipProtocol
from kiip_drake.robot import HsrKinematics
from kiip_drake.scan_pose import scan_start_q
from kiip_drake.task.motion_plan import perceive_pose
from tests.test_pile_bin_walls import PILE


@pytest.fixture(scope="module")
def ik():
    return HsrIk(HsrKinematics())


def test_travel_is_the_slowest_joints_time_at_its_limit_leg_by_leg(ik):
    v = ik.v_upper
    q0 = np.zeros(8)
    q1 = q0.copy()
    q1[0] = 0.2                         # the lift, 0.2 m at 0.2 m/s: 1.5 * 0.2 / 0.2 = 1.5 s
    q1[1] = -0.6                        # arm flex, 0.6 rad at 1.2 rad/s: 0.75 s (not the slowest)
    assert v[0] == pytest.approx(0.2) and v[1] == pytest.approx(1.2)
    assert travel_s(ik, q0, q1) == pytest.approx(1.5)
    q2 = q1.copy()
    q2[4] += 3.0                        # the wrist roll, 3 rad at 1.5 rad/s: 3 s more
    assert travel_s(ik, q0, q1, q2) == pytest.approx(1.5 + 1.5 * 3.0 / v[4])
    q3 = q1.copy()
    q3[7] = 1.0                         # the hand is not the arm's travel
    q3[5] = 0.5                         # nor the head
    assert travel_s(ik, q0, q3) == pytest.approx(1.5)


def test_the_way_round_with_less_tilt_and_travel_comes_first(ik):
    q_view = perceive_pose(ik, PILE)
    q_scan, _ = scan_start_q(KiipProtocol(), HsrKinematics(), 0.5)
    seed = q_view.copy()
    p = np.array([0.46, 0.02, 0.416])
    c = np.array([np.cos(np.radians(342)), np.sin(np.radians(342)), 0.0])
    ways = _ways_round(ik, p, (c, -c), GRASP_CENTER_G, seed, q_view, q_scan)
    assert len(ways) == 2 and {round(float(w[1] @ c)) for w in ways} == {1, -1}

    def cost(g):
        return 0.5 * g.angle_error_rad + TRAVEL_WEIGHT_PER_S * travel_s(ik, q_view, g.q,
                                                                        q_scan)
    (g1, _), (g2, _) = ways
    assert cost(g1) <= cost(g2)
    # The two ways differ by more than a rounding: this axis is a real choice.
    assert abs(cost(g1) - cost(g2)) > 0.01
    # Each solution holds the pads' centre at p with the closing axis it was asked for.
    for g, cw in ways:
        X = ik.X_WG(g.q)
        assert np.all(np.abs(X.multiply(GRASP_CENTER_G) - p) <= 0.002 + 1e-6)  # the IK's box
        assert X.rotation().matrix()[:, 1] @ cw > np.cos(0.1) - 1e-6
    # One way only: one solution, that way.
    (only,) = _ways_round(ik, p, (-c,), GRASP_CENTER_G, seed, q_view, q_scan)
    assert only[1] @ c < 0
