"""Triangle meshes for FG pretraining: the OFF reader (ModelNet's format), primitive meshes and
the 3D ShapeNets-style surface voxelization to a 30^3 grid.

3D ShapeNets (Wu et al. 2015) voxelizes a mesh into 30^3 as 24^3 voxels for the object plus 3
voxels of padding on every side: the mesh's bounding box is centred and scaled so that its
largest side spans 24 voxels. We mark the voxels the mesh *surface* passes through, which is
what a KIIP grid holds (summed depth points lie on surfaces).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


class MeshError(ValueError):
    """A mesh file that cannot be read, or an empty mesh."""


def read_off(path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, triangles (T, 3) int64) of an OFF file. Polygons are
    triangulated as fans; per-face colours are ignored; '#' comments are skipped. ModelNet's
    headers with the counts glued to the keyword ("OFF490 518 0") are accepted. Raises
    MeshError naming the file and line."""
    path = Path(path)
    try:
        text = path.read_text(errors="replace")
    except OSError as e:
        raise MeshError(f"{path}: cannot read ({e})") from e
    lines = [(n + 1, ln.split("#", 1)[0].strip()) for n, ln in enumerate(text.splitlines())]
    lines = [(n, ln) for n, ln in lines if ln]
    if not lines or not lines[0][1].upper().startswith("OFF"):
        raise MeshError(f"{path}: not an OFF file (the first line must start with 'OFF')")
    head = lines[0][1][3:].split()
    rest = lines[1:]
    try:
        if not head:
            head, rest = rest[0][1].split(), rest[1:]
        nv, nf = int(head[0]), int(head[1])
    except (IndexError, ValueError):
        raise MeshError(f"{path}: bad OFF header (expected vertex, face and edge counts)") \
            from None
    if nv < 3 or nf < 1 or len(rest) < nv + nf:
        raise MeshError(f"{path}: OFF header says {nv} vertices and {nf} faces but the file "
                        f"has {len(rest)} data lines")
    try:
        verts = np.array([[float(x) for x in ln.split()[:3]] for _, ln in rest[:nv]])
    except ValueError as e:
        raise MeshError(f"{path}: bad vertex line ({e})") from None
    if verts.shape != (nv, 3) or not np.all(np.isfinite(verts)):
        raise MeshError(f"{path}: vertices must be 3 finite numbers each")
    tris = []
    for lineno, ln in rest[nv:nv + nf]:
        try:
            vals = [int(x) for x in ln.split()[:1]]
            k = vals[0]
            idx = [int(x) for x in ln.split()[1:1 + k]]
        except (ValueError, IndexError):
            raise MeshError(f"{path}:{lineno}: bad face line {ln!r}") from None
        if k < 3 or len(idx) != k or min(idx) < 0 or max(idx) >= nv:
            raise MeshError(f"{path}:{lineno}: face {ln!r} needs >= 3 vertex indices in "
                            f"[0, {nv})")
        tris.extend([idx[0], idx[i], idx[i + 1]] for i in range(1, k - 1))
    return verts, np.asarray(tris, np.int64)


def write_off(path, vertices, triangles) -> Path:
    """Writes an OFF file (the tests' and users' small meshes)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    v, t = np.asarray(vertices, float), np.asarray(triangles, int)
    lines = ["OFF", f"{len(v)} {len(t)} 0"]
    lines += [" ".join(f"{x:.6g}" for x in row) for row in v]
    lines += ["3 " + " ".join(str(i) for i in row) for row in t]
    path.write_text("\n".join(lines) + "\n")
    return path


def box_mesh(center, size):
    """Closed box mesh: ``center`` (3,), edge lengths ``size`` (3,)."""
    c, h = np.asarray(center, float), 0.5 * np.asarray(size, float)
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    faces = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
             [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    return c + corners * h, np.array(faces)


def cylinder_mesh(center, radius, height, segments=16):
    """Closed cylinder mesh with its axis along z."""
    a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a)], 1)
    v = np.vstack([np.c_[ring, np.full(segments, -height / 2)],
                   np.c_[ring, np.full(segments, height / 2)],
                   [[0, 0, -height / 2], [0, 0, height / 2]]]) + np.asarray(center, float)
    f = []
    for i in range(segments):
        j = (i + 1) % segments
        f += [[i, j, segments + j], [i, segments + j, segments + i],
              [2 * segments, j, i], [2 * segments + 1, segments + i, segments + j]]
    return v, np.array(f)


def merge_meshes(meshes):
    """One (vertices, triangles) from a list of them."""
    vs, ts, n = [], [], 0
    for v, t in meshes:
        vs.append(v)
        ts.append(t + n)
        n += len(v)
    return np.vstack(vs), np.vstack(ts)


def surface_points(vertices, triangles, spacing: float) -> np.ndarray:
    """Points covering every triangle at most ``spacing`` apart (same units as vertices):
    a barycentric lattice per triangle, finer for longer triangles."""
    v = np.asarray(vertices, float)[np.asarray(triangles)]  # (T, 3, 3)
    if len(v) == 0:
        return np.zeros((0, 3))
    edge = np.max(np.linalg.norm(v - np.roll(v, 1, axis=1), axis=2), axis=1)
    steps = np.maximum(1, np.ceil(edge / spacing)).astype(int)
    out = [v.reshape(-1, 3)]
    for m in np.unique(steps):
        tri = v[steps == m]
        i, j = np.meshgrid(np.arange(m + 1), np.arange(m + 1), indexing="ij")
        keep = i + j <= m
        a, b = i[keep] / m, j[keep] / m
        w = np.stack([1 - a - b, a, b], 1)  # (P, 3)
        out.append(np.einsum("pk,tkd->tpd", w, tri).reshape(-1, 3))
    return np.vstack(out)


def voxelize_surface(vertices, triangles, *, grid_size: int = 30, object_voxels: float = 24.0,
                     center_voxel=None, rotation=None) -> np.ndarray:
    """(grid_size,)*3 uint8 surface occupancy of a mesh, 3D ShapeNets style: the bounding box
    (after ``rotation`` (3, 3), if given) is centred on ``center_voxel`` (default: the grid
    centre) and scaled so that its largest side spans ``object_voxels`` voxels (24 of 30 by
    default, leaving 3 voxels of padding)."""
    v = np.asarray(vertices, float)
    if len(v) == 0 or len(triangles) == 0:
        raise MeshError("empty mesh")
    if rotation is not None:
        v = v @ np.asarray(rotation, float).T
    lo, hi = v.min(0), v.max(0)
    extent = float(np.max(hi - lo))
    if not np.isfinite(extent) or extent <= 0:
        raise MeshError(f"degenerate mesh (bounding box {lo} .. {hi})")
    s = object_voxels * (1 - 1e-9) / extent  # the far faces stay inside the last voxel
    c = np.full(3, grid_size / 2.0) if center_voxel is None else np.asarray(center_voxel, float)
    v = (v - (lo + hi) / 2) * s + c
    p = surface_points(v, triangles, spacing=0.5)
    idx = np.floor(p).astype(np.int64)
    idx = idx[np.all((idx >= 0) & (idx < grid_size), axis=1)]
    grid = np.zeros((grid_size,) * 3, np.uint8)
    grid[idx[:, 0], idx[:, 1], idx[:, 2]] = 1
    return grid


def read_modelnet(root, *, split: str = "train", max_per_class: int | None = None,
                  grid_size: int = 30):
    """Voxelized ModelNet10 (or 40) from ``root``/<class>/<split>/*.off: (grids (N, n, n, n)
    uint8, labels (N,) int64, class names). Classes are the sorted sub-folders that have a
    ``split`` folder with OFF files. Raises MeshError for a folder with none, or naming a bad
    file."""
    root = Path(root)
    if not root.is_dir():
        raise MeshError(f"{root}: no such ModelNet folder")
    classes = sorted(d.name for d in root.iterdir()
                     if (d / split).is_dir() and any((d / split).glob("*.off")))
    if not classes:
        raise MeshError(f"{root}: no <class>/{split}/*.off files (expected the ModelNet10 "
                        "layout, e.g. chair/train/chair_0001.off)")
    grids, labels = [], []
    for k, name in enumerate(classes):
        files = sorted((root / name / split).glob("*.off"))[:max_per_class]
        for f in files:
            v, t = read_off(f)
            try:
                grids.append(voxelize_surface(v, t, grid_size=grid_size))
            except MeshError as e:
                raise MeshError(f"{f}: {e}") from None
            labels.append(k)
    return np.stack(grids), np.array(labels, np.int64), classes
