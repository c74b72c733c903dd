"""Mesh objects: a watertight OBJ/STL file, read with Open3D.

Open3D does what we need of a mesh here — reading OBJ/STL, the watertightness test, volume,
uniform surface sampling with normals, and inside/outside queries (RaycastingScene) — so no
mesh code of our own. Drake's renderer and Convex collision shape read OBJ, so an STL is
converted once to an OBJ beside a cache of converted meshes.
"""

import dataclasses as dc
import functools
import hashlib
import os
import tempfile
from pathlib import Path

import numpy as np

from kiip_drake.objects.errors import ObjectSpecError


@dc.dataclass
class MeshData:
    path: str                # the OBJ that Drake reads
    vertices: np.ndarray     # (V, 3), m
    triangles: np.ndarray    # (T, 3)
    volume_m3: float
    _scene: object = None

    def sample_surface(self, spacing_m: float):
        import open3d as o3d
        mesh = _o3d_mesh(self.vertices, self.triangles)
        n = int(np.clip(mesh.get_surface_area() / spacing_m ** 2, 100, 200_000))
        pcd = mesh.sample_points_uniformly(number_of_points=n, use_triangle_normal=True)
        return np.asarray(pcd.points), np.asarray(pcd.normals)

    def contains(self, p: np.ndarray, tol: float = 0.0) -> np.ndarray:
        import open3d as o3d
        if self._scene is None:
            self._scene = o3d.t.geometry.RaycastingScene()
            self._scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(
                _o3d_mesh(self.vertices, self.triangles)))
        q = o3d.core.Tensor(np.asarray(p, np.float32))
        inside = self._scene.compute_occupancy(q).numpy() > 0.5
        if tol > 0:
            inside &= self._scene.compute_distance(q).numpy() > tol
        return inside


def _o3d_mesh(vertices, triangles):
    import open3d as o3d
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices),
                                     o3d.utility.Vector3iVector(triangles))
    mesh.compute_triangle_normals()
    return mesh


@functools.lru_cache(maxsize=32)
def load_mesh(path: str) -> MeshData:
    """Reads and checks a mesh file; raises ObjectSpecError naming the file when it is missing,
    unreadable, empty or not watertight (a scan's ground truth needs a closed surface)."""
    import open3d as o3d
    src = Path(path)
    if not src.is_file():
        raise ObjectSpecError(f"mesh file {str(src)!r} not found")
    if src.suffix.lower() not in (".obj", ".stl"):
        raise ObjectSpecError(f"mesh file {str(src)!r}: expected an .obj or .stl file")
    mesh = o3d.io.read_triangle_mesh(str(src))
    if len(mesh.triangles) == 0:
        raise ObjectSpecError(f"mesh file {str(src)!r} has no triangles (unreadable or empty)")
    mesh.remove_duplicated_vertices()
    if not mesh.is_watertight():
        raise ObjectSpecError(f"mesh file {str(src)!r} is not watertight (it has open edges "
                              f"or is non-manifold); a held object needs a closed surface")
    obj_path = src
    if src.suffix.lower() == ".stl":
        digest = hashlib.sha256(src.read_bytes()).hexdigest()[:16]
        cache = Path(tempfile.gettempdir()) / "kiip_meshes"
        cache.mkdir(exist_ok=True)
        obj_path = cache / f"{src.stem}-{digest}.obj"
        if not obj_path.exists():
            # A temporary of this process's own: parallel test workers convert the same mesh.
            tmp = obj_path.with_suffix(f".{os.getpid()}.tmp.obj")
            o3d.io.write_triangle_mesh(str(tmp), mesh, write_triangle_uvs=False)
            tmp.replace(obj_path)
    return MeshData(str(obj_path), np.asarray(mesh.vertices).copy(),
                    np.asarray(mesh.triangles).copy(), float(mesh.get_volume()))
