"""Object models as compounds of primitives, and the ``box:a,b,c`` style spec strings.

An ``ObjectModel`` is a list of ``Part``s (box, cylinder, sphere) posed in the object frame O.
Primitives give exact collision geometry and exact ground truth (surface samples) for checking a
scan against the object it came from.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
from pydrake.geometry import Box, Cylinder, Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.tree import SpatialInertia, UnitInertia

from kiip_drake.objects.errors import ObjectSpecError

_SHAPES = {"box": 3, "cylinder": 2, "sphere": 1}
SPEC_FORMS = "box:a,b,c | cylinder:r,h | sphere:r (metres)"
# Sizes outside this range are almost certainly in the wrong unit for a hand-held object.
_MIN_DIM_M, _MAX_DIM_M = 0.001, 0.5


@dc.dataclass(frozen=True)
class Part:
    """One primitive of an object. ``dims``: box (a, b, c) edge lengths along x, y, z;
    cylinder (r, h) with its axis along z; sphere (r,). Metres. ``X_OP``: pose in O."""

    shape: str
    dims: tuple[float, ...]
    X_OP: RigidTransform = dc.field(default_factory=RigidTransform)
    # shape == "mesh": a watertight OBJ file (see objects/mesh.py); dims = (scale,).
    mesh_path: str | None = None

    def _mesh(self):
        from kiip_drake.objects.mesh import load_mesh
        return load_mesh(self.mesh_path)

    def drake_shape(self):
        if self.shape == "mesh":
            from pydrake.geometry import Mesh
            return Mesh(self.mesh_path, self.dims[0])
        if self.shape == "box":
            return Box(*self.dims)
        if self.shape == "cylinder":
            return Cylinder(*self.dims)
        return Sphere(self.dims[0])

    def volume_m3(self) -> float:
        if self.shape == "mesh":
            return self._mesh().volume_m3 * self.dims[0] ** 3
        if self.shape == "box":
            return float(np.prod(self.dims))
        if self.shape == "cylinder":
            r, h = self.dims
            return math.pi * r * r * h
        return 4.0 / 3.0 * math.pi * self.dims[0] ** 3

    def half_extents_P(self) -> np.ndarray:
        """Half extents of the part's bounding box in its own frame P (about P's origin)."""
        if self.shape == "mesh":
            return np.max(np.abs(self._mesh().vertices), axis=0) * self.dims[0]
        if self.shape == "box":
            return 0.5 * np.asarray(self.dims)
        if self.shape == "cylinder":
            r, h = self.dims
            return np.array([r, r, 0.5 * h])
        return np.full(3, self.dims[0])

    def contains_P(self, p_PQ: np.ndarray, tol: float = 0.0) -> np.ndarray:
        """Boolean mask of points (N, 3) in P that lie inside the part (shrunk by ``tol``)."""
        if self.shape == "mesh":
            return self._mesh().contains(p_PQ / self.dims[0], tol / self.dims[0])
        if self.shape == "box":
            return np.all(np.abs(p_PQ) < 0.5 * np.asarray(self.dims) - tol, axis=1)
        if self.shape == "cylinder":
            r, h = self.dims
            return ((np.hypot(p_PQ[:, 0], p_PQ[:, 1]) < r - tol)
                    & (np.abs(p_PQ[:, 2]) < 0.5 * h - tol))
        return np.linalg.norm(p_PQ, axis=1) < self.dims[0] - tol

    def sample_surface_P(self, spacing_m: float) -> np.ndarray:
        """Points on the part's surface on a grid of about ``spacing_m``, (N, 3) in P."""
        return self.sample_surface_normals_P(spacing_m)[0]

    def sample_surface_normals_P(self, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
        """(points, outward unit normals), each (N, 3) in P, about ``spacing_m`` apart."""
        s = spacing_m
        if self.shape == "mesh":
            p, n = self._mesh().sample_surface(spacing_m / self.dims[0])
            return p * self.dims[0], n
        if self.shape == "box":
            pts, nrm = [], []
            for axis in range(3):
                others = [i for i in range(3) if i != axis]
                u_len, v_len = self.dims[others[0]], self.dims[others[1]]
                u = np.linspace(-u_len / 2, u_len / 2, max(2, int(math.ceil(u_len / s)) + 1))
                v = np.linspace(-v_len / 2, v_len / 2, max(2, int(math.ceil(v_len / s)) + 1))
                uu, vv = np.meshgrid(u, v, indexing="ij")
                for sign in (-1.0, 1.0):
                    p = np.zeros((uu.size, 3))
                    p[:, axis] = sign * self.dims[axis] / 2
                    p[:, others[0]] = uu.ravel()
                    p[:, others[1]] = vv.ravel()
                    n = np.zeros_like(p)
                    n[:, axis] = sign
                    pts.append(p)
                    nrm.append(n)
            return np.concatenate(pts), np.concatenate(nrm)
        if self.shape == "cylinder":
            r, h = self.dims
            n_theta = max(8, int(math.ceil(2 * math.pi * r / s)))
            theta = np.linspace(0, 2 * math.pi, n_theta, endpoint=False)
            z = np.linspace(-h / 2, h / 2, max(2, int(math.ceil(h / s)) + 1))
            tt, zz = np.meshgrid(theta, z, indexing="ij")
            radial = np.stack([np.cos(tt).ravel(), np.sin(tt).ravel(), np.zeros(tt.size)], 1)
            side = r * radial
            side[:, 2] = zz.ravel()
            pts, nrm = [side], [radial]
            for ri in np.arange(0.0, r + 1e-12, s):
                n = max(1, int(math.ceil(2 * math.pi * ri / s)))
                th = np.linspace(0, 2 * math.pi, n, endpoint=False)
                for zc in (-h / 2, h / 2):
                    pts.append(np.stack([ri * np.cos(th), ri * np.sin(th), np.full(n, zc)], 1))
                    nrm.append(np.tile([0.0, 0.0, math.copysign(1.0, zc)], (n, 1)))
            return np.concatenate(pts), np.concatenate(nrm)
        r = self.dims[0]
        n = max(20, int(4 * math.pi * r * r / (s * s)))
        # Fibonacci sphere: near-uniform surface points.
        i = np.arange(n) + 0.5
        phi = np.arccos(1 - 2 * i / n)
        theta = math.pi * (1 + 5 ** 0.5) * i
        unit = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi),
                         np.cos(phi)], 1)
        return r * unit, unit


@dc.dataclass
class ObjectModel:
    """A rigid object made of primitive parts, in its frame O. ``spec`` is how it was named."""

    spec: str
    parts: list[Part]
    mass_kg: float = 0.1
    color: tuple = (0.8, 0.3, 0.2, 1.0)   # RGBA for display

    @property
    def name(self) -> str:
        return self.spec

    def volume_m3(self) -> float:
        return sum(p.volume_m3() for p in self.parts)

    def contains_O(self, p_OQ: np.ndarray, tol: float = 0.0) -> np.ndarray:
        """Mask of points (N, 3) in O inside any part (each part shrunk by ``tol``)."""
        inside = np.zeros(len(p_OQ), bool)
        for part in self.parts:
            X_PO = part.X_OP.inverse()
            inside |= part.contains_P(_apply(X_PO, p_OQ), tol)
        return inside

    def sample_surface_O(self, spacing_m: float = 0.001) -> np.ndarray:
        """Points on the object's outer surface (parts' surfaces not buried in another part)."""
        return self.sample_surface_normals_O(spacing_m)[0]

    def sample_surface_normals_O(self, spacing_m: float = 0.001):
        """(points, outward normals) on the outer surface, each (N, 3) in O."""
        pts, nrms = [], []
        for k, part in enumerate(self.parts):
            p_P, n_P = part.sample_surface_normals_P(spacing_m)
            p_O = _apply(part.X_OP, p_P)
            n_O = n_P @ part.X_OP.rotation().matrix().T
            others = [q for j, q in enumerate(self.parts) if j != k]
            if others:
                keep = ~ObjectModel(self.spec, others).contains_O(p_O, tol=1e-6)
                p_O, n_O = p_O[keep], n_O[keep]
            pts.append(p_O)
            nrms.append(n_O)
        return np.concatenate(pts), np.concatenate(nrms)

    def add_to_plant(self, plant, name: str = "object", color=None):
        """Adds the object as one rigid body with a collision and a visual geometry per part.
        Returns the body. Inertia: the parts' solid inertias at uniform density."""
        instance = plant.AddModelInstance(name)
        density = self.mass_kg / self.volume_m3()
        # Uniform-density compound inertia about O (parallel-axis theorem per part).
        inertia = None
        for part in self.parts:
            m = density * part.volume_m3()
            if part.shape == "mesh":
                # Bounding-box inertia: the scan never depends on it (kinematic fidelity).
                unit = UnitInertia.SolidBox(*(2 * part.half_extents_P()))
            elif part.shape == "box":
                unit = UnitInertia.SolidBox(*part.dims)
            elif part.shape == "cylinder":
                unit = UnitInertia.SolidCylinder(part.dims[0], part.dims[1], [0, 0, 1])
            else:
                unit = UnitInertia.SolidSphere(part.dims[0])
            M_PPo = SpatialInertia(m, np.zeros(3), unit)
            M_OOo = M_PPo.ReExpress(part.X_OP.rotation()).Shift(-part.X_OP.translation())
            if inertia is None:
                inertia = M_OOo
            else:
                inertia += M_OOo
        body = plant.AddRigidBody(name, instance, inertia)
        for k, part in enumerate(self.parts):
            shape = part.drake_shape()
            plant.RegisterCollisionGeometry(body, part.X_OP, shape, f"{name}_c{k}",
                                            _friction())
            plant.RegisterVisualGeometry(body, part.X_OP, shape, f"{name}_v{k}",
                                         np.asarray(color or self.color))
        return body

    def support_extent(self, direction_O: np.ndarray) -> float:
        """max over the object of p . d for a unit direction d in O (the support function)."""
        d = np.asarray(direction_O, float)
        best = -np.inf
        for part in self.parts:
            R = part.X_OP.rotation().matrix()
            d_P = R.T @ d
            c = part.X_OP.translation() @ d
            if part.shape == "mesh":
                ext = float(np.max(part._mesh().vertices @ d_P)) * part.dims[0]
            elif part.shape == "box":
                ext = float(np.abs(d_P) @ (0.5 * np.asarray(part.dims)))
            elif part.shape == "cylinder":
                r, h = part.dims
                ext = r * math.hypot(d_P[0], d_P[1]) + 0.5 * h * abs(d_P[2])
            else:
                ext = part.dims[0] * np.linalg.norm(d_P)
            best = max(best, c + ext)
        return best


def _friction():
    from pydrake.multibody.plant import CoulombFriction
    return CoulombFriction(0.8, 0.6)


def _apply(X: RigidTransform, p: np.ndarray) -> np.ndarray:
    return p @ X.rotation().matrix().T + X.translation()


def parse_object_spec(spec: str) -> ObjectModel:
    """Parses ``box:a,b,c``, ``cylinder:r,h`` or ``sphere:r`` (metres) into an ObjectModel.

    Raises ObjectSpecError naming the spec and the expected forms on anything else.
    """
    if not isinstance(spec, str) or ":" not in spec:
        raise ObjectSpecError(f"object spec {spec!r} is not of the form {SPEC_FORMS}")
    kind, _, args = spec.partition(":")
    kind = kind.strip().lower()
    if kind not in _SHAPES:
        raise ObjectSpecError(f"object spec {spec!r}: unknown shape {kind!r}; expected "
                              f"{SPEC_FORMS}")
    try:
        dims = tuple(float(a) for a in args.split(","))
    except ValueError:
        raise ObjectSpecError(f"object spec {spec!r}: {args!r} is not a comma-separated list "
                              f"of numbers; expected {SPEC_FORMS}") from None
    if len(dims) != _SHAPES[kind]:
        raise ObjectSpecError(f"object spec {spec!r}: {kind} takes {_SHAPES[kind]} "
                              f"dimension(s), got {len(dims)}; expected {SPEC_FORMS}")
    for d in dims:
        if not (math.isfinite(d) and _MIN_DIM_M <= d <= _MAX_DIM_M):
            raise ObjectSpecError(
                f"object spec {spec!r}: dimension {d!r} is outside "
                f"[{_MIN_DIM_M}, {_MAX_DIM_M}] m (dimensions are in metres)")
    canonical = f"{kind}:" + ",".join(f"{d:g}" for d in dims)
    return ObjectModel(canonical, [Part(kind, dims)])
