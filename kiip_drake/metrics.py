"""How well a scan's grid matches the true object: precision and recall on surface voxels."""

import numpy as np

from kiip_drake.systems.voxel_accumulator import voxel_counts


def dilate(grid: np.ndarray, radius: int = 1) -> np.ndarray:
    """Binary dilation by a (2r+1)^3 cube (Chebyshev distance <= r), no wrap-around."""
    g = np.asarray(grid, bool)
    out = g.copy()
    n = g.shape
    for dx in range(-radius, radius + 1):
        for dy in range(-radius, radius + 1):
            for dz in range(-radius, radius + 1):
                src = tuple(slice(max(0, -d), n[a] - max(0, d)) for a, d in enumerate((dx, dy, dz)))
                dst = tuple(slice(max(0, d), n[a] - max(0, -d)) for a, d in enumerate((dx, dy, dz)))
                out[dst] |= g[src]
    return out


def truth_surface_voxels(object_model, X_GO, *, grid_origin_G, voxel_size_m, grid_size,
                         exclude_boxes_G=(), exclude_margin_m=0.0) -> np.ndarray:
    """Boolean grid of the voxels the true object surface passes through, inside the grid.

    ``X_GO`` (RigidTransform or 4x4): object pose in G. Surface points inside any of
    ``exclude_boxes_G`` [(X_GB, half_extents)] grown by ``exclude_margin_m`` are left out: the
    cropper removes them by design (they are where the gripper is), so no scan can see them.
    """
    X = np.asarray(X_GO.GetAsMatrix4() if hasattr(X_GO, "GetAsMatrix4") else X_GO, float)
    p_O = object_model.sample_surface_O(voxel_size_m / 4)
    p_G = p_O @ X[:3, :3].T + X[:3, 3]
    keep = np.ones(len(p_G), bool)
    for X_GB, half in exclude_boxes_G:
        p_B = (p_G - X_GB.translation()) @ X_GB.rotation().matrix()
        keep &= ~np.all(np.abs(p_B) <= np.asarray(half) + exclude_margin_m, axis=1)
    return voxel_counts(p_G[keep], grid_origin_G, voxel_size_m, grid_size) > 0


def precision_recall(occupancy: np.ndarray, truth: np.ndarray, tolerance_voxels: int = 1):
    """(precision, recall, strict_recall).

    precision: fraction of occupied voxels within ``tolerance_voxels`` of a true surface voxel.
    recall: fraction of true surface voxels with an occupied voxel within the tolerance.
    strict_recall: fraction of true surface voxels that are themselves occupied.
    Empty sets give 0.
    """
    occ = np.asarray(occupancy) > 0
    truth = np.asarray(truth, bool)
    n_occ, n_true = int(occ.sum()), int(truth.sum())
    precision = float((occ & dilate(truth, tolerance_voxels)).sum() / n_occ) if n_occ else 0.0
    recall = float((truth & dilate(occ, tolerance_voxels)).sum() / n_true) if n_true else 0.0
    strict = float((truth & occ).sum() / n_true) if n_true else 0.0
    return precision, recall, strict
