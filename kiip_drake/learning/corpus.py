"""A procedural 10-class corpus of furniture-like shapes (ModelNet10's classes), for pretraining
the FG when no ModelNet10 folder is given.

Each class is a parametric assembly of boxes and cylinders (z up, metres-like units) whose
proportions are drawn at random around typical furniture sizes; each instance is then turned by
a random yaw (and a small tilt), stretched by up to +-15 % per axis and voxelized as a surface
with ``meshes.voxelize_surface``. Unlike 3D ShapeNets' fixed 24-voxel size, instances span a
random 12..24 voxels at a random position, closer to how a held object fills a KIIP grid.
"""

from __future__ import annotations

import numpy as np

from kiip_drake.learning.meshes import box_mesh, cylinder_mesh, merge_meshes, voxelize_surface

CLASSES = ("bathtub", "bed", "chair", "desk", "dresser", "monitor", "night_stand", "sofa",
           "table", "toilet")


def _legs(rng, w, d, h, t, inset=0.0):
    return [box_mesh([sx * (w / 2 - t / 2 - inset), sy * (d / 2 - t / 2 - inset), h / 2],
                     [t, t, h]) for sx in (-1, 1) for sy in (-1, 1)]


def _bathtub(rng):
    w, d, h, t = rng.uniform(1.4, 1.9), rng.uniform(0.6, 0.9), rng.uniform(0.45, 0.65), 0.06
    return [box_mesh([0, 0, t / 2], [w, d, t]),
            box_mesh([0, d / 2 - t / 2, h / 2], [w, t, h]), box_mesh([0, -d / 2 + t / 2, h / 2],
                                                                     [w, t, h]),
            box_mesh([w / 2 - t / 2, 0, h / 2], [t, d, h]), box_mesh([-w / 2 + t / 2, 0, h / 2],
                                                                     [t, d, h])]


def _bed(rng):
    w, l, leg = rng.uniform(0.9, 1.8), rng.uniform(1.9, 2.2), rng.uniform(0.1, 0.3)
    m = rng.uniform(0.2, 0.4)
    parts = [box_mesh([0, 0, leg + m / 2], [w, l, m])] + _legs(rng, w, l, leg, 0.08)
    head = leg + m + rng.uniform(0.3, 0.8)
    parts.append(box_mesh([0, l / 2, head / 2], [w, 0.08, head]))
    return parts


def _chair(rng):
    w, h, t = rng.uniform(0.4, 0.55), rng.uniform(0.4, 0.5), rng.uniform(0.03, 0.06)
    back = rng.uniform(0.35, 0.6)
    return [box_mesh([0, 0, h], [w, w, t]), box_mesh([0, w / 2 - t / 2, h + back / 2],
                                                    [w, t, back])] + _legs(rng, w, w, h, t)


def _desk(rng):
    w, d, h = rng.uniform(1.0, 1.6), rng.uniform(0.5, 0.8), rng.uniform(0.7, 0.78)
    side = rng.uniform(0.3, 0.5)
    return [box_mesh([0, 0, h], [w, d, 0.04]), box_mesh([-w / 2 + 0.02, 0, h / 2], [0.04, d, h]),
            box_mesh([w / 2 - side / 2, 0, h / 2], [side, d, h]),
            box_mesh([0, d / 2 - 0.02, h * 0.6], [w, 0.02, h * 0.5])]


def _dresser(rng):
    w, d, h = rng.uniform(0.8, 1.6), rng.uniform(0.4, 0.6), rng.uniform(0.8, 1.3)
    n = int(rng.integers(3, 6))
    parts = [box_mesh([0, 0, h / 2 + 0.05], [w, d, h])]
    for i in range(n):
        z = 0.05 + (i + 0.5) * h / n
        parts.append(box_mesh([0, -d / 2 - 0.01, z], [w * 0.9, 0.03, h / n * 0.8]))
    return parts + _legs(rng, w, d, 0.05, 0.05)


def _monitor(rng):
    w, h = rng.uniform(0.5, 0.8), rng.uniform(0.3, 0.5)
    neck = rng.uniform(0.1, 0.2)
    return [box_mesh([0, 0, neck + h / 2], [w, 0.04, h]), box_mesh([0, 0.03, neck / 2],
                                                                    [0.05, 0.04, neck]),
            box_mesh([0, 0.03, 0.01], [w * 0.4, 0.2, 0.02])]


def _night_stand(rng):
    w, d, h = rng.uniform(0.4, 0.6), rng.uniform(0.35, 0.5), rng.uniform(0.45, 0.65)
    return [box_mesh([0, 0, h / 2 + 0.08], [w, d, h]),
            box_mesh([0, -d / 2 - 0.01, h * 0.75 + 0.08], [w * 0.8, 0.03, h * 0.3])] + \
        _legs(rng, w, d, 0.08, 0.04)


def _sofa(rng):
    w, d, seat = rng.uniform(1.6, 2.4), rng.uniform(0.8, 1.0), rng.uniform(0.35, 0.45)
    back, arm = rng.uniform(0.3, 0.5), rng.uniform(0.12, 0.25)
    return [box_mesh([0, 0, seat / 2], [w, d, seat]),
            box_mesh([0, d / 2 - 0.1, seat + back / 2], [w, 0.2, back]),
            box_mesh([w / 2 - arm / 2, 0, seat + 0.1], [arm, d, 0.2]),
            box_mesh([-w / 2 + arm / 2, 0, seat + 0.1], [arm, d, 0.2])]


def _table(rng):
    h = rng.uniform(0.45, 0.78)
    if rng.uniform() < 0.4:
        r = rng.uniform(0.4, 0.7)
        return [cylinder_mesh([0, 0, h], r, 0.04), cylinder_mesh([0, 0, h / 2], 0.05, h),
                cylinder_mesh([0, 0, 0.02], r * 0.5, 0.04)]
    w, d = rng.uniform(0.8, 1.8), rng.uniform(0.6, 1.0)
    return [box_mesh([0, 0, h], [w, d, 0.04])] + _legs(rng, w, d, h, 0.06, inset=0.03)


def _toilet(rng):
    r, h = rng.uniform(0.18, 0.24), rng.uniform(0.38, 0.45)
    return [cylinder_mesh([0, 0, h / 2], r, h), cylinder_mesh([0, 0, h / 2], r * 0.6, h * 0.3),
            box_mesh([0, r + 0.08, h + 0.2], [2 * r * 1.1, 0.18, 0.4]),
            box_mesh([0, 0, h + 0.01], [2 * r, 2 * r, 0.02])]


_MAKERS = dict(zip(CLASSES, (_bathtub, _bed, _chair, _desk, _dresser, _monitor, _night_stand,
                             _sofa, _table, _toilet)))


def _rotation(rng, max_tilt_rad=0.15):
    yaw, tilt = rng.uniform(0, 2 * np.pi), rng.uniform(0, max_tilt_rad)
    axis = rng.uniform(0, 2 * np.pi)
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    k = np.array([np.cos(axis), np.sin(axis), 0.0])
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    Rt = np.eye(3) + np.sin(tilt) * K + (1 - np.cos(tilt)) * K @ K
    return Rt @ Rz


def make_instance(name: str, rng: np.random.Generator, grid_size: int = 30) -> np.ndarray:
    """One voxelized instance of class ``name`` (grid_size^3 uint8)."""
    if name not in _MAKERS:
        raise ValueError(f"unknown corpus class {name!r}; expected one of {CLASSES}")
    v, t = merge_meshes(_MAKERS[name](rng))
    v = v * rng.uniform(0.85, 1.15, 3)
    size = rng.uniform(0.4, 0.8) * grid_size
    half = size / 2
    c = rng.uniform(half + 1, grid_size - half - 1, 3) if size < grid_size - 2 else None
    return voxelize_surface(v, t, grid_size=grid_size, object_voxels=size, center_voxel=c,
                            rotation=_rotation(rng))


def make_corpus(per_class: int = 60, *, seed: int = 0, grid_size: int = 30, classes=CLASSES):
    """(grids (10 * per_class, n, n, n) uint8, labels, class names), deterministic in seed."""
    rng = np.random.default_rng(seed)
    if per_class < 1:
        raise ValueError(f"per_class must be >= 1, got {per_class}")
    grids, labels = [], []
    for _ in range(per_class):
        for k, name in enumerate(classes):
            grids.append(make_instance(name, rng, grid_size))
            labels.append(k)
    return np.stack(grids), np.array(labels, np.int64), list(classes)
