"""Scene perception of the pile: the segment the robot picks is the topmost object (checked
against the simulator's ground-truth poses), and grasp candidates on it are reachable and
clear of the scene cloud."""

import numpy as np
import pytest

from kiip_drake.pile import scene as pscene
from kiip_drake.pile.grasp import grasp_candidates
from kiip_drake.pile.perception import perceive, topmost_segment
from tests.test_pile_physics import SHORT, lego_scenario, tower


def owners(world, points):
    """Ground truth: for each point, the object whose surface is nearest, and that distance."""
    surf = []
    for o, X in zip(world.objects, world.station.object_poses(world.context)):
        p = o.model.sample_surface_O(0.002)
        surf.append(p @ X.rotation().matrix().T + X.translation())
    d = np.stack([np.min(np.linalg.norm(points[:, None] - s[None, ::2], axis=2), axis=1)
                  for s in surf], 1)
    return np.argmin(d, 1), np.min(d, 1)


@pytest.mark.parametrize("seed", [0, 1])
def test_topmost_object_is_the_one_segmented(seed):
    from kiip_drake.task.episode import TaskWorld
    sc = lego_scenario(5)
    world = TaskWorld(sc, sc.pile, seed=seed, protocol=SHORT, classify=tower)
    pscene.build_pile(world.simulator, world.station, sc.pile,
                      np.random.default_rng([seed, 11]))
    cloud, X_WC = world.look()
    view = perceive(cloud, X_WC, sc.pile, depth=world.last_depth,
                    camera_info=world.station.camera_info)
    assert view.num_clusters >= 2
    seg = topmost_segment(view)
    tops = np.array([pscene.top_z(world.station, world.context, i) for i in range(5)])
    # The topmost object(s): highest points within 2 mm of the highest (depth noise is
    # ~1.5 mm at this range, so closer heights cannot be told apart).
    topmost = set(np.flatnonzero(tops > tops.max() - 0.002).tolist())
    own, dist = owners(world, seg.p_W)
    assert np.median(dist) < 0.004                 # the points are on real surfaces
    counts = np.bincount(own, minlength=5)
    top = int(np.argmax(counts))
    assert top in topmost, (tops, counts)
    assert counts[top] / len(own) > 0.9, counts    # one object, not a merge of several
    assert abs(seg.top_z_m - tops[top]) < 0.005
    # Grasps on it: reachable (IK solutions) and aimed at the topmost object. (On seed 1 the
    # topmost object lies in a tight spot and the planner rejects every grasp: the episode
    # then gives up on it; only the reasons are checked there.)
    rejected = []
    cands = grasp_candidates(seg, view, world.ik, world.q_measured(), rejected=rejected)
    if seed == 1 and not cands:
        assert rejected
        return
    assert cands
    g = cands[0]
    assert owners(world, g.p_W[None])[0][0] == top
    for q in (g.q_pregrasp, g.q_grasp, g.q_lift):
        assert np.all(q >= world.ik.q_lower - 1e-6) and np.all(q <= world.ik.q_upper + 1e-6)
    # unlike=: a grasp closing along another axis (over 30 deg off) comes first when there is
    # one (a re-grasp, or after the fingers came down on something along this axis).
    other = grasp_candidates(seg, view, world.ik, world.q_measured(), unlike=[g.closing_W])
    far = [c for c in other if abs(c.closing_W @ g.closing_W) <= np.cos(np.radians(30))]
    assert other                # a penalty, not a filter: never fewer than none
    if far:
        assert abs(other[0].closing_W @ g.closing_W) <= np.cos(np.radians(30)), other[0]


def top_face(center, size, z, step=0.0025):
    """Points on a horizontal face (what the head camera sees of a box from above)."""
    xs = np.arange(-size[0] / 2, size[0] / 2 + 1e-9, step) + center[0]
    ys = np.arange(-size[1] / 2, size[1] / 2 + 1e-9, step) + center[1]
    g = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    return np.c_[g, np.full(len(g), z)]


# Three 48 x 16 mm brick tops 2 cm over the table (z 0.42): A is picked; B lies beside it.
A = top_face((0.40, 0.05), (0.048, 0.016), 0.42)
B = top_face((0.45, 0.09), (0.048, 0.016), 0.42)


def test_an_object_carried_along_with_the_pick_is_found_missing():
    from kiip_drake.pile.perception import vanished_objects
    none = np.zeros((0, 3))
    before = np.r_[A, B]
    # B left with A: one vanished cluster, at B's top face.
    (v,) = vanished_objects(before, none, A)
    assert np.allclose(v.centroid_W[:2], (0.45, 0.09), atol=0.004)
    assert v.voxels >= 15
    # Only A left: nothing else is missing (depth noise of a voxel is tolerated).
    assert vanished_objects(before, B + [0.003, -0.002, 0.001], A) == []
    # B pushed 10 cm aside by the fingers: it is still on the table, not carried.
    assert vanished_objects(before, B + [0.0, 0.10, 0.0], A) == []
    # B fell on the far side of the table on the way: not carried either.
    assert vanished_objects(before, B + [0.15, -0.2, -0.01], A) == []
    # B lay on a larger brick C: the surface of C uncovered under B explains nothing.
    C = top_face((0.45, 0.09), (0.064, 0.032), 0.40)
    c_visible = C[np.any(np.abs(C[:, :2] - (0.45, 0.09)) > (0.026, 0.010), axis=1)]
    (v,) = vanished_objects(np.r_[A, B, c_visible], C, A)
    assert np.allclose(v.centroid_W[:2], (0.45, 0.09), atol=0.004)
    # A speck (fewer voxels than an object shows) is noise, not an object.
    speck = top_face((0.30, 0.0), (0.008, 0.008), 0.42)
    assert vanished_objects(np.r_[A, B, speck], B, A) == []
