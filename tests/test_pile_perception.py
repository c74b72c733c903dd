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


def _box_surface(lo, hi, step=0.002, faces=("top", "+x", "-x", "+y", "-y")):
    """Points and outward normals on the visible faces of an axis-aligned box [lo, hi]."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    pts, nrm = [], []
    for face in faces:
        axis = {"top": 2, "+x": 0, "-x": 0, "+y": 1, "-y": 1}[face]
        sign = -1.0 if face.startswith("-") else 1.0
        others = [a for a in range(3) if a != axis]
        g = np.stack(np.meshgrid(*[np.arange(lo[a], hi[a] + 1e-9, step) for a in others]),
                     -1).reshape(-1, 2)
        p = np.zeros((len(g), 3))
        p[:, others] = g
        p[:, axis] = hi[axis] if sign > 0 else lo[axis]
        n = np.zeros(3)
        n[axis] = sign
        pts.append(p)
        nrm.append(np.tile(n, (len(p), 1)))
    return np.concatenate(pts), np.concatenate(nrm)


def test_an_upright_ell_is_gripped_by_its_tower_along_its_base():
    """An upright ell on a bare table (lego/ell: a 2 x 2 tower of three bricks on one end of
    a 6 x 2 brick). The pads squeeze only what stands at least min_pad_overlap_m above their
    lower edge: the base, 9.6 mm tall, passes under them. Counted, it made a 50 mm grasp along
    the base whose far pad met 2 mm of the base's end (the wide ell grasps that fell out in the
    pile reports). So the best grasp holds the tower, 18 mm, closing along the base: the
    weight, over the base beside the tower, then hangs along the pads' axis and cannot turn
    the ell between them. Across the base, its lever about the pads' axis costs
    GraspConfig.lever_weight_per_m per m of score."""
    import dataclasses as dc

    from pydrake.math import RigidTransform

    from kiip_drake.motion import HsrIk
    from kiip_drake.pile.grasp_config import GraspConfig
    from kiip_drake.pile.perception import SceneView, Segment

    table_z, x0, y0 = 0.40, 0.41, 0.05
    # The tower (x0..x0+16 mm) and the base beyond it (to x0+48 mm), both 16 mm across y.
    tower = _box_surface([x0, y0, table_z + 0.0096], [x0 + 0.016, y0 + 0.016, table_z + 0.0384],
                         faces=("top", "+x", "-x", "+y", "-y"))
    base = _box_surface([x0, y0, table_z], [x0 + 0.048, y0 + 0.016, table_z + 0.0096],
                        faces=("top", "+x", "-x", "+y", "-y"))
    keep = ~((base[0][:, 0] < x0 + 0.016) & (base[0][:, 2] > table_z + 0.0095))  # under the tower
    p = np.concatenate([tower[0], base[0][keep]])
    n = np.concatenate([tower[1], base[1][keep]])
    seg = Segment(p, n, 0, float(p[:, 2].max()))
    table = top_face((0.45, 0.06), (0.3, 0.3), table_z, step=0.004)
    table = table[~((table[:, 0] > x0 - 0.002) & (table[:, 0] < x0 + 0.05)
                    & (table[:, 1] > y0 - 0.002) & (table[:, 1] < y0 + 0.018))]
    view = SceneView(p_W=np.concatenate([table, p]), objects_W=p, normals_W=n,
                     labels=np.zeros(len(p), int), table_z_m=table_z, X_WC=RigidTransform())
    ik = HsrIk()
    q = ik.kin.q_measured.copy()

    def candidates(weight):
        return grasp_candidates(seg, view, ik, q, config=dc.replace(
            GraspConfig(), lever_weight_per_m=weight, max_feasible=10))

    weight = GraspConfig().lever_weight_per_m
    cands = candidates(weight)
    g = cands[0]
    assert abs(g.closing_W[0]) > 0.95, g.describe()           # along the base (x)
    assert g.width_m < 0.025, g.describe()                    # the tower's 16 mm
    assert x0 < g.p_W[0] < x0 + 0.016 and y0 < g.p_W[1] < y0 + 0.016, g.describe()
    # The pads go up until the open finger over the base clears it (6 mm steps): their lower
    # edge above the base's top.
    assert g.p_W[2] - 0.016 > table_z + 0.0096, g.describe()
    assert not any(c.width_m > 0.03 for c in cands), [c.describe() for c in cands]
    # The lever term, by hand: the centroid of the segment's points, its distance from each
    # candidate's closing line, times the weight.
    com = seg.p_W[:, :2].mean(axis=0)
    def key(c):
        return tuple(np.round(np.r_[c.closing_W[:2], c.p_W], 6))

    plain = {key(c): c.score for c in candidates(0.0)}
    across = 0
    for c in cands:
        b = np.array([-c.closing_W[1], c.closing_W[0]])
        lever = abs((com - c.p_W[:2]) @ b)
        assert abs(plain[key(c)] - c.score - weight * lever) < 1e-6, c.describe()
        across += abs(c.closing_W[1]) > 0.9 and lever > 0.005
    assert weight > 0 and across >= 1
