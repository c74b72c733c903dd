"""Perceiving the pile from the head camera: the scene cloud in the world frame, table
removal, clusters of the above-table points, and the topmost object's segment.

Only robot-side data is used: depth images from the station's ``head.depth_image_32f`` port,
the measured joints from ``arm.state_measured``, forward kinematics on the robot's own model
(``robot.HsrKinematics``), and the table's nominal place from the scenario (the robot's map).
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import open3d as o3d
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.perception import BaseField, DepthImageToPointCloud
from pydrake.systems.sensors import ImageDepth32F, PixelType

from kiip_drake.pile.config import PileConfig
from kiip_drake.robot import CAMERA_FRAME, HsrKinematics
from kiip_drake.systems.depth_median_filter import median_of_valid


@dc.dataclass
class PerceptionConfig:
    """Scene segmentation settings (m, rad)."""

    frames: int = 5                     # depth frames per scene view (median of valid samples)
    min_valid_samples: int = 3
    table_margin_m: float = 0.01        # points this close to the table's edges are ignored
    above_table_m: float = 0.004        # points this far above the fitted table are objects
    max_height_m: float = 0.25          # ... and at most this far
    bin_margin_m: float = 0.012         # points over a bin (and this margin) are ignored
    normal_radius_m: float = 0.006
    cluster_eps_m: float = 0.003
    cluster_min_points: int = 15
    min_object_points: int = 40
    # Region growing inside the topmost cluster: neighbours within this radius join when the
    # surface between them is convex or flat (concave creases separate touching objects).
    grow_radius_m: float = 0.004
    concavity_tol: float = 0.15


@dc.dataclass
class SceneView:
    """One perceived scene: the world-frame cloud of the table area (``p_W``, (N, 3)), its
    points above the table (``objects_W``) with normals (``normals_W``), their cluster labels
    (``labels``, -1 = noise), the fitted table height, and the camera pose."""

    p_W: np.ndarray
    objects_W: np.ndarray
    normals_W: np.ndarray
    labels: np.ndarray
    table_z_m: float
    X_WC: RigidTransform
    # The median depth image it came from (NaN: no depth) and the intrinsics (fx, fy, cx, cy):
    # what the camera could not see (space behind the observed surfaces) is known from it.
    depth: np.ndarray | None = None
    intrinsics: tuple | None = None
    # What the camera saw above the table over the bins (their walls and what lies in them):
    # not objects to pick, and not in ``p_W`` (no set-down spot or table point there), but
    # in the way of a hand or a push beside a bin (grasp_candidates, push_candidates).
    bins_W: np.ndarray = dc.field(default_factory=lambda: np.zeros((0, 3)))

    def occluded(self, p_W: np.ndarray, margin_m: float = 0.003):
        """For points (N, 3): a mask of those behind the observed surface (hidden from the
        camera), and the observed surface points in front of them (N, 3; NaN if not)."""
        n = len(p_W)
        hidden = np.zeros(n, bool)
        front = np.full((n, 3), np.nan)
        if self.depth is None or not n:
            return hidden, front
        fx, fy, cx, cy = self.intrinsics
        X_CW = self.X_WC.inverse()
        p_C = p_W @ X_CW.rotation().matrix().T + X_CW.translation()
        z = p_C[:, 2]
        ok = z > 0.05
        u = np.full(n, -1)
        v = np.full(n, -1)
        u[ok] = np.round(fx * p_C[ok, 0] / z[ok] + cx).astype(int)
        v[ok] = np.round(fy * p_C[ok, 1] / z[ok] + cy).astype(int)
        h, w = self.depth.shape
        ok &= (u >= 0) & (u < w) & (v >= 0) & (v < h)
        d = np.full(n, np.nan)
        d[ok] = self.depth[v[ok], u[ok]]
        ok &= np.isfinite(d) & (d > 0)
        hidden[ok] = z[ok] > d[ok] + margin_m
        q = np.flatnonzero(hidden)
        ray = p_C[q] / z[q, None]
        obs_C = ray * d[q, None]
        front[q] = obs_C @ self.X_WC.rotation().matrix().T + self.X_WC.translation()
        return hidden, front

    @property
    def num_clusters(self) -> int:
        return int(self.labels.max() + 1) if len(self.labels) else 0

    def cluster(self, k: int) -> np.ndarray:
        return self.objects_W[self.labels == k]


class DepthToWorldCloud:
    """Drake's DepthImageToPointCloud with the camera pose as input: depth image + X_WC ->
    world-frame points (a standalone system evaluated on its own context)."""

    def __init__(self, camera_info):
        self.system = DepthImageToPointCloud(camera_info, PixelType.kDepth32F, 1.0,
                                             BaseField.kXYZs)
        self.context = self.system.CreateDefaultContext()
        self._w, self._h = camera_info.width(), camera_info.height()

    def __call__(self, depth: np.ndarray, X_WC: RigidTransform) -> np.ndarray:
        image = ImageDepth32F(self._w, self._h)
        image.mutable_data[:, :, 0] = depth
        self.system.depth_image_input_port().FixValue(self.context, image)
        self.system.camera_pose_input_port().FixValue(self.context,
                                                      AbstractValue.Make(X_WC))
        xyz = self.system.point_cloud_output_port().Eval(self.context).xyzs().T
        return xyz[np.all(np.isfinite(xyz), axis=1)]


def median_depth(frames) -> np.ndarray:
    return median_of_valid(np.stack([np.asarray(f, np.float32) for f in frames]),
                           min_valid=max(1, (len(frames) + 1) // 2))


def camera_pose_W(kinematics: HsrKinematics, q_measured, X_WB=RigidTransform()):
    """X_WC from forward kinematics at the measured joints (X_WB: the base's pose)."""
    kinematics.set_measured(q_measured)
    return X_WB @ kinematics.X_AB("world", CAMERA_FRAME)


def perceive(p_W: np.ndarray, X_WC: RigidTransform, pile: PileConfig,
             config: PerceptionConfig | None = None, *, ignore_boxes_W=(), depth=None,
             camera_info=None) -> SceneView:
    """Table removal and clustering of a world-frame cloud of the scene.

    The table's height is re-fitted (RANSAC plane, Open3D) from the points near its nominal
    height; points over the table top (minus ``table_margin_m``) from ``above_table_m`` to
    ``max_height_m`` above it, not over a bin or inside ``ignore_boxes_W`` ((lo, hi) pairs),
    are the objects. They get normals (Open3D, oriented to the camera) and DBSCAN clusters.
    ``depth`` (the median image) and ``camera_info`` let the view tell hidden space apart.
    The points over the bins (and ``bin_margin_m`` round them) above the table are kept
    apart, as ``bins_W``."""
    cfg = config or PerceptionConfig()
    intr = None if camera_info is None else (camera_info.focal_x(), camera_info.focal_y(),
                                             camera_info.center_x(), camera_info.center_y())
    c, s = np.asarray(pile.table_center_m), np.asarray(pile.table_size_m)
    inside = np.all(np.abs(p_W[:, :2] - c) <= s / 2 - cfg.table_margin_m, axis=1)
    over_bin = np.zeros(len(p_W), bool)
    for b in pile.bins:
        bc, bs = np.asarray(b.center_m), np.asarray(b.inner_size_m)
        over_bin |= np.all(np.abs(p_W[:, :2] - bc) <= bs / 2 + b.wall_thickness_m
                           + cfg.bin_margin_m, axis=1)
    band = ((p_W[:, 2] > pile.table_height_m - 0.05)
            & (p_W[:, 2] < pile.table_height_m + cfg.max_height_m))
    inside &= ~over_bin
    for lo, hi in ignore_boxes_W:
        inside &= ~np.all((p_W >= lo) & (p_W <= hi), axis=1)
    pts = p_W[inside & band]
    table_z = _fit_table(pts, pile.table_height_m)
    above = pts[pts[:, 2] > table_z + cfg.above_table_m]
    bins = p_W[over_bin & band & (p_W[:, 2] > table_z + cfg.above_table_m)]
    if len(above) < cfg.cluster_min_points:
        return SceneView(pts, above, np.zeros_like(above), np.full(len(above), -1), table_z,
                         X_WC, depth, intr, bins)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(above))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(cfg.normal_radius_m, 30))
    pcd.orient_normals_towards_camera_location(X_WC.translation())
    labels = np.asarray(pcd.cluster_dbscan(cfg.cluster_eps_m, cfg.cluster_min_points))
    # Small clusters are noise (speckle, edge fragments).
    for k in range(labels.max() + 1 if len(labels) else 0):
        if np.sum(labels == k) < cfg.min_object_points:
            labels[labels == k] = -1
    labels = _relabel(labels)
    return SceneView(pts, above, np.asarray(pcd.normals), labels, table_z, X_WC, depth, intr,
                     bins)


def _relabel(labels):
    out = np.full_like(labels, -1)
    for new, k in enumerate(sorted(set(labels[labels >= 0]))):
        out[labels == k] = new
    return out


def _fit_table(pts, nominal_z):
    """The table top's height: a least-squares plane through the points near the nominal
    height, re-fitted twice on the points within 3 mm of it (a deterministic trimmed fit;
    the pile's points are the outliers). Returns the plane's height at the inliers' centre,
    or the nominal height if the fit is not a level plane."""
    near = pts[np.abs(pts[:, 2] - nominal_z) < 0.015]
    if len(near) < 100:
        return float(nominal_z)
    inl = near
    for _ in range(3):
        A = np.c_[inl[:, :2], np.ones(len(inl))]
        coef, *_ = np.linalg.lstsq(A, inl[:, 2], rcond=None)
        resid = near[:, 2] - np.c_[near[:, :2], np.ones(len(near))] @ coef
        inl = near[np.abs(resid) < 0.003]
        if len(inl) < 50:
            return float(nominal_z)
    if np.hypot(*coef[:2]) > 0.05:      # more than ~3 deg from level
        return float(nominal_z)
    return float(np.median(inl[:, 2]))


# Points this far below a segment's top are its top face (grasp centres, Segment.top_face_xy).
TOP_FACE_M = 0.012


@dc.dataclass
class Segment:
    """The topmost object's points (``p_W``, normals ``n_W``), its cluster index, the height
    of its highest point, and which of the view's ``objects_W`` it holds (``mask``)."""

    p_W: np.ndarray
    n_W: np.ndarray
    cluster: int
    top_z_m: float
    mask: np.ndarray | None = None

    def top_face(self) -> np.ndarray:
        """The points within TOP_FACE_M below ``top_z_m`` (at least the highest one, when
        ``top_z_m`` is above them all, as in a hand-made segment)."""
        top = self.p_W[self.p_W[:, 2] > self.top_z_m - TOP_FACE_M]
        return top if len(top) else self.p_W[[int(np.argmax(self.p_W[:, 2]))]]

    def top_face_xy(self) -> np.ndarray:
        """(x, y) centroid of ``top_face``: the top face's middle, where the grasps are
        centred. It is where the object is from one look to the next; the highest point is
        not (on a flat top, such as a tower lying on its side, the depth noise puts it
        anywhere along the face)."""
        return self.top_face()[:, :2].mean(axis=0)


def topmost_segment(view: SceneView, config: PerceptionConfig | None = None, *,
                    near_xy=None, near_radius_m: float = 0.04) -> Segment | None:
    """The topmost object: the cluster holding the highest above-table point (its 99th
    percentile, robust to stray points), refined by region growing from that point through
    convex or flat connections only, so that an object lying on another one is separated
    from it at the concave crease between them. None when nothing is above the table.
    With ``near_xy`` only clusters with a point within ``near_radius_m`` of it (in x, y) count
    (the object the robot came closer to pick)."""
    cfg = config or PerceptionConfig()
    if view.num_clusters == 0:
        return None
    tops = [np.percentile(view.cluster(k)[:, 2], 99) for k in range(view.num_clusters)]
    if near_xy is not None:
        for k in range(view.num_clusters):
            d = np.linalg.norm(view.cluster(k)[:, :2] - np.asarray(near_xy)[:2], axis=1)
            if d.min() > near_radius_m:
                tops[k] = -np.inf
        if not np.isfinite(max(tops)):
            return None
    k = int(np.argmax(tops))
    mask = view.labels == k
    p, n = view.objects_W[mask], view.normals_W[mask]
    keep = _grow_convex(p, n, seed=int(np.argmax(p[:, 2])), cfg=cfg)
    if keep.sum() >= cfg.min_object_points:
        p, n = p[keep], n[keep]
        idx = np.flatnonzero(mask)
        mask = np.zeros_like(mask)
        mask[idx[keep]] = True
    return Segment(p, n, k, float(np.percentile(p[:, 2], 99)), mask)


def _grow_convex(p, n, seed, cfg) -> np.ndarray:
    """Region growing over a radius graph; an edge (i, j) is kept when
    (n_i - n_j) . (p_i - p_j) >= -concavity_tol * |p_i - p_j| (convex or flat)."""
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    tree = o3d.geometry.KDTreeFlann(pcd)
    # Seed from a robust top point: the highest point with enough neighbours.
    order = np.argsort(-p[:, 2])
    for cand in order[:50]:
        _, idx, _ = tree.search_radius_vector_3d(p[cand], cfg.grow_radius_m)
        if len(idx) >= 5:
            seed = int(cand)
            break
    visited = np.zeros(len(p), bool)
    visited[seed] = True
    stack = [seed]
    while stack:
        i = stack.pop()
        _, idx, _ = tree.search_radius_vector_3d(p[i], cfg.grow_radius_m)
        idx = np.asarray(idx)
        idx = idx[~visited[idx]]
        if not len(idx):
            continue
        d = p[idx] - p[i]
        conv = np.einsum("ij,ij->i", n[i] - n[idx], -d)
        ok = conv >= -cfg.concavity_tol * np.linalg.norm(d, axis=1)
        visited[idx[ok]] = True
        stack.extend(idx[ok].tolist())
    return visited


def bin_voxels(p_W: np.ndarray, pile: PileConfig, label: str, *, voxel_m: float = 0.005,
               wall_margin_m: float = 0.004, above_floor_m: float = 0.006) -> set:
    """The occupied voxels (``voxel_m`` cubes, as integer-triple keys) of the cloud inside bin
    ``label``: over its inner footprint (shrunk by ``wall_margin_m`` off the walls), from
    ``above_floor_m`` over the table top (the bin's floor) to 8 cm over its walls. Comparing
    the sets before and after a drop tells whether something new landed in the bin."""
    b = pile.bin_for(label)
    c, s = np.asarray(b.center_m), np.asarray(b.inner_size_m)
    z0 = pile.table_height_m
    ok = np.all(np.abs(p_W[:, :2] - c) <= s / 2 - wall_margin_m, axis=1)
    ok &= (p_W[:, 2] > z0 + above_floor_m) & (p_W[:, 2] < z0 + b.wall_height_m + 0.08)
    keys = np.floor(p_W[ok] / voxel_m).astype(np.int64)
    return set(map(tuple, keys.tolist()))


def new_voxels(before: set, after: set, *, dilate: int = 1) -> int:
    """How many voxels of ``after`` are not within ``dilate`` voxels of one of ``before``
    (depth noise moves a surface's voxels by one)."""
    if not before:
        return len(after)
    grown = _dilate(before, dilate)
    return sum(k not in grown for k in after)


# --- Pile accounting: what left the pile with a pick ---------------------------------------
# Two objects can come up together (one wedged against or lying on the one between the
# fingers) and land in the bin with it. Comparing what the head camera sees on the table
# before the pick and after the placement tells this apart: besides the picked object's own
# segment, an object-sized cluster of the pile's surface is gone, and no new surface of that
# size has appeared on the table (an object pushed aside or uncovered shows up somewhere).


def voxel_keys(p_W: np.ndarray, voxel_m: float = 0.005) -> set:
    """Occupied ``voxel_m`` voxels of a cloud (integer-triple keys, as ``bin_voxels``)."""
    return set(map(tuple, np.floor(np.asarray(p_W) / voxel_m).astype(np.int64).tolist()))


def _dilate(keys: set, r: int = 1) -> set:
    offs = [(a, b, c) for a in range(-r, r + 1) for b in range(-r, r + 1)
            for c in range(-r, r + 1)]
    return {(k[0] + a, k[1] + b, k[2] + c) for k in keys for a, b, c in offs}


def voxel_components(keys: set, *, gap: int = 1) -> list[set]:
    """Connected components of a voxel set (neighbours within ``gap`` voxels in each axis)."""
    left = set(keys)
    offs = [(a, b, c) for a in range(-gap, gap + 1) for b in range(-gap, gap + 1)
            for c in range(-gap, gap + 1) if (a, b, c) != (0, 0, 0)]
    out = []
    while left:
        seed = left.pop()
        comp, stack = {seed}, [seed]
        while stack:
            k = stack.pop()
            for a, b, c in offs:
                n = (k[0] + a, k[1] + b, k[2] + c)
                if n in left:
                    left.remove(n)
                    comp.add(n)
                    stack.append(n)
        out.append(comp)
    return out


@dc.dataclass
class VanishedCluster:
    """Part of the pile's surface gone after a pick, beyond the picked object's segment:
    its centroid (W, m, at the time of the look before the pick) and its size in voxels."""

    centroid_W: np.ndarray
    voxels: int


def _xy_footprint(keys, grow: int) -> set:
    return {(k[0] + a, k[1] + b) for k in keys for a in range(-grow, grow + 1)
            for b in range(-grow, grow + 1)}


def vanished_objects(before_W: np.ndarray, after_W: np.ndarray, target_W: np.ndarray, *,
                     voxel_m: float = 0.005, min_voxels: int = 15,
                     reappear_fraction: float = 0.5) -> list[VanishedCluster]:
    """Objects that left the table with a pick (carried along with the target).

    ``before_W``: the above-table object points of the look before the pick (a SceneView's
    ``objects_W``); ``after_W``: those of the look after the placement (same base pose);
    ``target_W``: the picked segment's points. Voxels seen before and not after (a voxel of
    slack for depth noise), and not within two voxels of the target's, are grouped into
    connected components; a component of at least ``min_voxels`` is an object that left,
    unless a new surface of at least ``reappear_fraction`` of its size appeared elsewhere on
    the table (the object was pushed there, or fell there on the way). New surface under the
    target's or a gone component's footprint (in x, y, with a margin) was uncovered, not
    moved, and explains nothing."""
    before, after = voxel_keys(before_W, voxel_m), voxel_keys(after_W, voxel_m)
    target = voxel_keys(target_W, voxel_m)
    gone = before - _dilate(after, 1) - _dilate(target, 2)
    comps = sorted((c for c in voxel_components(gone) if len(c) >= min_voxels), key=len,
                   reverse=True)
    if not comps:
        return []
    covered = _xy_footprint(target, 3).union(*(_xy_footprint(c, 2) for c in comps))
    moved = voxel_components({k for k in after - _dilate(before, 1) if k[:2] not in covered})
    sizes = sorted((len(m) for m in moved), reverse=True)
    out = []
    for comp in comps:
        # The largest new surface elsewhere explains the largest gone cluster, and so on.
        if sizes and sizes[0] >= reappear_fraction * len(comp):
            sizes.pop(0)
            continue
        c = (np.array(sorted(comp), float) + 0.5).mean(axis=0) * voxel_m
        out.append(VanishedCluster(c, len(comp)))
    return out
