"""User-defined objects in YAML: primitives with poses, LEGO bricks on the stud grid, or a mesh.

```yaml
name: my_block             # optional (default: the file name)
mass_kg: 0.05              # optional
color: [0.2, 0.6, 0.9, 1]  # optional RGBA
parts:                     # primitives, metres; poses in the object frame O
  - box: [0.04, 0.02, 0.03]
    xyz: [0, 0, 0]         # optional
    rpy_deg: [0, 0, 0]     # optional (roll, pitch, yaw)
  - cylinder: [0.01, 0.02] # radius, length (axis along the part's z)
  - sphere: 0.01
lego:                      # LEGO bricks (may be combined with parts)
  - size: [2, 4]           # studs along x, y
    at: [0, 0, 0]          # stud x, stud y, layer (whole numbers: bricks sit on the grid)
    plate: false           # optional: a 1/3-height plate
lego_tolerance_m: 0.0002   # optional assembly play
mesh: cup.obj              # or a watertight mesh (OBJ/STL), relative to this file
mesh_scale: 1.0            # optional
```
Every error names the file, the entry and the key.
"""

import math
from pathlib import Path

import numpy as np
import yaml
from pydrake.math import RigidTransform, RollPitchYaw

from kiip_drake.objects.lego import Brick, build_structure
from kiip_drake.objects.spec import ObjectModel, ObjectSpecError, Part, parse_object_spec

_TOP_KEYS = {"name", "mass_kg", "color", "parts", "lego", "lego_tolerance_m", "mesh",
             "mesh_scale"}
_PART_KEYS = {"box", "cylinder", "sphere", "xyz", "rpy_deg"}
_BRICK_KEYS = {"size", "at", "plate"}


def _floats(where, key, value, n):
    vals = value if isinstance(value, list) else [value]
    try:
        out = [float(v) for v in vals]
    except (TypeError, ValueError):
        raise ObjectSpecError(f"{where}: '{key}' = {value!r} is not a list of numbers") from None
    if len(out) != n or not all(math.isfinite(v) for v in out):
        raise ObjectSpecError(f"{where}: '{key}' = {value!r}: expected {n} finite number(s)")
    return out


def load_object_yaml(path) -> ObjectModel:
    """Reads a YAML object file into an ObjectModel (raises ObjectSpecError naming the
    problem)."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ObjectSpecError(f"object file {str(path)!r} not found") from None
    except yaml.YAMLError as e:
        raise ObjectSpecError(f"object file {path}: malformed YAML: {e}") from None
    if not isinstance(raw, dict):
        raise ObjectSpecError(f"object file {path}: expected a mapping with keys "
                              f"{sorted(_TOP_KEYS)}")
    unknown = sorted(set(raw) - _TOP_KEYS)
    if unknown:
        raise ObjectSpecError(f"object file {path}: unknown key(s) {unknown}; expected "
                              f"{sorted(_TOP_KEYS)}")
    name = str(raw.get("name", path.stem))
    spec = str(path)
    parts = []
    if "mesh" in raw:
        if "parts" in raw or "lego" in raw:
            raise ObjectSpecError(f"object file {path}: 'mesh' cannot be combined with 'parts' "
                                  f"or 'lego'")
        from kiip_drake.objects.mesh import load_mesh
        mesh_file = (path.parent / str(raw["mesh"])).resolve()
        try:
            data = load_mesh(str(mesh_file))
        except ObjectSpecError as e:
            raise ObjectSpecError(f"object file {path}: {e}") from None
        scale = _floats(f"object file {path}", "mesh_scale", raw.get("mesh_scale", 1.0), 1)[0]
        parts.append(Part("mesh", (scale,), RigidTransform(), data.path))
    for i, entry in enumerate(raw.get("parts") or []):
        where = f"object file {path}: parts[{i}]"
        if not isinstance(entry, dict):
            raise ObjectSpecError(f"{where}: expected a mapping like {{box: [a, b, c]}}")
        unknown = sorted(set(entry) - _PART_KEYS)
        if unknown:
            raise ObjectSpecError(f"{where}: unknown key(s) {unknown}; expected one of "
                                  f"box/cylinder/sphere plus xyz, rpy_deg")
        kinds = [k for k in ("box", "cylinder", "sphere") if k in entry]
        if len(kinds) != 1:
            raise ObjectSpecError(f"{where}: needs exactly one of box, cylinder, sphere; "
                                  f"got {kinds}")
        kind = kinds[0]
        dims = _floats(where, kind, entry[kind], {"box": 3, "cylinder": 2, "sphere": 1}[kind])
        try:
            parse_object_spec(f"{kind}:" + ",".join(repr(d) for d in dims))  # range checks
        except ObjectSpecError as e:
            raise ObjectSpecError(f"{where}: {e}") from None
        xyz = _floats(where, "xyz", entry.get("xyz", [0, 0, 0]), 3)
        rpy = _floats(where, "rpy_deg", entry.get("rpy_deg", [0, 0, 0]), 3)
        X = RigidTransform(RollPitchYaw(np.radians(rpy)), xyz)
        parts.append(Part(kind, tuple(dims), X))
    bricks = []
    for i, entry in enumerate(raw.get("lego") or []):
        where = f"object file {path}: lego[{i}]"
        if not isinstance(entry, dict) or "size" not in entry or "at" not in entry:
            raise ObjectSpecError(f"{where}: expected {{size: [nx, ny], at: [sx, sy, layer]}}")
        unknown = sorted(set(entry) - _BRICK_KEYS)
        if unknown:
            raise ObjectSpecError(f"{where}: unknown key(s) {unknown}; expected size, at, plate")
        size = _floats(where, "size", entry["size"], 2)
        at = _floats(where, "at", entry["at"], 3)
        if not all(float(v).is_integer() for v in size + at):
            raise ObjectSpecError(f"{where}: size {entry['size']} / at {entry['at']} are off "
                                  f"the stud grid: bricks take whole studs and layers")
        try:
            bricks.append(Brick(int(size[0]), int(size[1]), int(at[0]), int(at[1]),
                                int(at[2]), bool(entry.get("plate", False))))
        except ObjectSpecError as e:
            raise ObjectSpecError(f"{where}: {e}") from None
    if bricks:
        tol = _floats(f"object file {path}", "lego_tolerance_m",
                      raw.get("lego_tolerance_m", 0.0), 1)[0]
        try:
            parts += build_structure(name, bricks, tolerance_m=tol).parts
        except ObjectSpecError as e:
            raise ObjectSpecError(f"object file {path}: lego: {e}") from None
    if not parts:
        raise ObjectSpecError(f"object file {path}: no 'parts', 'lego' or 'mesh' given")
    mass = _floats(f"object file {path}", "mass_kg", raw.get("mass_kg", 0.1), 1)[0]
    if not 0 < mass <= 5:
        raise ObjectSpecError(f"object file {path}: mass_kg = {mass} must be in (0, 5] kg")
    model = ObjectModel(spec, parts, mass_kg=mass)
    if "color" in raw:
        model.color = tuple(_floats(f"object file {path}", "color", raw["color"], 4))
    return model


def dump_object_yaml(obj: ObjectModel, path) -> Path:
    """Writes ``obj`` (primitive parts only) as a YAML object file that loads back to the same
    parts."""
    entries = []
    for part in obj.parts:
        if part.shape == "mesh":
            raise ObjectSpecError("dump_object_yaml writes primitive parts only, not meshes")
        rpy = np.degrees(RollPitchYaw(part.X_OP.rotation()).vector())
        dims = list(part.dims) if part.shape != "sphere" else part.dims[0]
        entries.append({part.shape: dims, "xyz": [float(v) for v in part.X_OP.translation()],
                        "rpy_deg": [float(v) for v in rpy]})
    doc = {"name": obj.name, "mass_kg": float(obj.mass_kg), "color": list(obj.color),
           "parts": entries}
    path = Path(path)
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path
