"""The built-in objects: five household objects and five LEGO structures (each with a "rebuilt"
variant: same structure, different pieces), all compounds of primitives.

Names: ``household/<name>``, ``lego/<name>`` and ``lego/<name>@rebuilt``. ``get_object`` also
accepts the primitive specs (``box:a,b,c`` ...) and paths of YAML object files, so every place
that takes an object takes all three.
"""

import math
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from kiip_drake.objects.lego import Brick as B
from kiip_drake.objects.lego import build_structure
from kiip_drake.objects.spec import ObjectModel, ObjectSpecError, Part, parse_object_spec

# Assembly play of a built structure: each brick sits up to this far off its nominal place.
ASSEMBLY_TOLERANCE_M = 0.0002


def _ring(r_out, wall, z0, h, n=16):
    """A thin-walled tube of n flat staves (outer radius r_out, z from z0 to z0 + h)."""
    r_mid = r_out - wall / 2
    width = 2 * r_out * math.tan(math.pi / n) * 1.02
    return [Part("box", (wall, width, h),
                 RigidTransform(RotationMatrix.MakeZRotation(2 * math.pi * k / n),
                                [r_mid * math.cos(2 * math.pi * k / n),
                                 r_mid * math.sin(2 * math.pi * k / n), z0 + h / 2]))
            for k in range(n)]


def _cyl(r, z0, h, x=0.0, y=0.0):
    return Part("cylinder", (r, h), RigidTransform([x, y, z0 + h / 2]))


def _centred(spec, parts, mass_kg, color):
    lo = np.min([p.X_OP.translation() - _extent(p) for p in parts], axis=0)
    hi = np.max([p.X_OP.translation() + _extent(p) for p in parts], axis=0)
    c = 0.5 * (lo + hi)
    parts = [Part(p.shape, p.dims, RigidTransform(p.X_OP.rotation(), p.X_OP.translation() - c))
             for p in parts]
    return ObjectModel(spec, parts, mass_kg=mass_kg, color=color)


def _extent(part):
    R = np.abs(part.X_OP.rotation().matrix())
    return R @ part.half_extents_P()


def mug():
    h, r, wall = 0.080, 0.032, 0.004
    parts = _ring(r, wall, 0.0, h, n=18) + [_cyl(r - 0.001, 0.0, 0.006)]
    # The handle: two arms and a grip on the +x side.
    parts += [Part("box", (0.022, 0.012, 0.007), RigidTransform([r + 0.009, 0, 0.064])),
              Part("box", (0.022, 0.012, 0.007), RigidTransform([r + 0.009, 0, 0.016])),
              Part("box", (0.007, 0.012, 0.055), RigidTransform([r + 0.0165, 0, 0.040]))]
    return _centred("household/mug", parts, 0.30, (0.9, 0.9, 0.85, 1.0))


def paper_cup():
    h, r0, r1, wall, levels = 0.090, 0.026, 0.036, 0.0015, 6
    parts = []
    for k in range(levels):
        r = r0 + (r1 - r0) * (k + 0.5) / levels
        parts += _ring(r, wall, h * k / levels, h / levels, n=16)
    parts += [_cyl(r0, 0.0, 0.002), _cyl(r1 + 0.0015, h - 0.003, 0.003)]  # base, rolled rim
    return _centred("household/paper_cup", parts, 0.012, (0.95, 0.95, 1.0, 1.0))


def soda_can():
    parts = [_cyl(0.026, 0.0, 0.005), _cyl(0.033, 0.005, 0.105), _cyl(0.0275, 0.110, 0.005)]
    return _centred("household/soda_can", parts, 0.36, (0.8, 0.05, 0.05, 1.0))


def small_bottle():
    parts = [_cyl(0.028, 0.0, 0.075), _cyl(0.022, 0.075, 0.012), _cyl(0.015, 0.087, 0.010),
             _cyl(0.0125, 0.097, 0.016), _cyl(0.0145, 0.113, 0.013)]
    return _centred("household/small_bottle", parts, 0.25, (0.3, 0.6, 0.9, 1.0))


def juice_box():
    parts = [Part("box", (0.063, 0.040, 0.105), RigidTransform([0, 0, 0.0525])),
             Part("cylinder", (0.0025, 0.045),
                  RigidTransform(RollPitchYaw(0.0, 0.35, 0.0), [0.018, 0.008, 0.118]))]
    return _centred("household/juice_box", parts, 0.21, (0.95, 0.75, 0.1, 1.0))


# LEGO structures: (original bricks, rebuilt bricks). Brick(nx, ny, sx, sy, layer).
LEGO_STRUCTURES = {
    "tower": (
        [B(2, 2, 0, 0, k) for k in range(4)],
        [b for k in range(4) for b in ((B(1, 2, 0, 0, k), B(1, 2, 1, 0, k)) if k % 2 == 0
                                       else (B(2, 1, 0, 0, k), B(2, 1, 0, 1, k)))]),
    "pyramid": (
        [B(6, 2, 0, 0, 0), B(4, 2, 1, 0, 1), B(2, 2, 2, 0, 2)],
        [B(4, 2, 0, 0, 0), B(2, 2, 4, 0, 0), B(2, 2, 1, 0, 1), B(2, 2, 3, 0, 1),
         B(1, 2, 2, 0, 2), B(1, 2, 3, 0, 2)]),
    "ell": (
        [B(6, 2, 0, 0, 0), B(2, 2, 0, 0, 1), B(2, 2, 0, 0, 2), B(2, 2, 0, 0, 3)],
        [B(3, 2, 0, 0, 0), B(3, 2, 3, 0, 0), B(1, 2, 0, 0, 1), B(1, 2, 1, 0, 1),
         B(2, 1, 0, 0, 2), B(2, 1, 0, 1, 2), B(1, 2, 0, 0, 3), B(1, 2, 1, 0, 3)]),
    "cross": (
        [B(6, 2, 0, 2, 0), B(2, 6, 2, 0, 1)],
        [B(2, 2, 0, 2, 0), B(4, 2, 2, 2, 0), B(2, 3, 2, 0, 1), B(2, 3, 2, 3, 1)]),
    "bridge": (
        [B(2, 2, 0, 0, 0), B(2, 2, 4, 0, 0), B(2, 2, 0, 0, 1), B(2, 2, 4, 0, 1),
         B(6, 2, 0, 0, 2)],
        [B(2, 1, 0, 0, 0), B(2, 1, 0, 1, 0), B(2, 1, 4, 0, 0), B(2, 1, 4, 1, 0),
         B(1, 2, 0, 0, 1), B(1, 2, 1, 0, 1), B(1, 2, 4, 0, 1), B(1, 2, 5, 0, 1),
         B(2, 2, 0, 0, 2), B(4, 2, 2, 0, 2)]),
}
LEGO_COLORS = {"tower": (0.85, 0.1, 0.1, 1.0), "pyramid": (0.1, 0.35, 0.85, 1.0),
               "ell": (0.95, 0.8, 0.1, 1.0), "cross": (0.1, 0.65, 0.25, 1.0),
               "bridge": (0.95, 0.95, 0.95, 1.0)}


def lego(name: str, rebuilt: bool = False) -> ObjectModel:
    original, new = LEGO_STRUCTURES[name]
    spec = f"lego/{name}" + ("@rebuilt" if rebuilt else "")
    return build_structure(spec, new if rebuilt else original,
                           tolerance_m=ASSEMBLY_TOLERANCE_M, seed=1 if rebuilt else 0,
                           color=LEGO_COLORS[name])


HOUSEHOLD = {"mug": mug, "paper_cup": paper_cup, "soda_can": soda_can,
             "small_bottle": small_bottle, "juice_box": juice_box}


def catalogue_names() -> list[str]:
    names = [f"household/{n}" for n in HOUSEHOLD]
    for n in LEGO_STRUCTURES:
        names += [f"lego/{n}", f"lego/{n}@rebuilt"]
    return names


def category_of(name: str) -> str:
    """The class label of a catalogue object: a rebuilt LEGO structure is still its structure."""
    return name.split("@", 1)[0]


def get_object(name: str) -> ObjectModel:
    """A catalogue name, a primitive spec (``box:a,b,c`` ...) or a YAML object file path."""
    if name.startswith("household/"):
        key = name.split("/", 1)[1]
        if key in HOUSEHOLD:
            return HOUSEHOLD[key]()
    elif name.startswith("lego/"):
        key, _, variant = name.split("/", 1)[1].partition("@")
        if key in LEGO_STRUCTURES and variant in ("", "rebuilt"):
            return lego(key, rebuilt=variant == "rebuilt")
    elif name.endswith((".yaml", ".yml")):
        from kiip_drake.objects.yaml_object import load_object_yaml
        return load_object_yaml(Path(name))
    elif ":" in name:
        return parse_object_spec(name)
    raise ObjectSpecError(f"unknown object {name!r}: expected one of {catalogue_names()}, a "
                          f"primitive spec (box:a,b,c | cylinder:r,h | sphere:r, metres) or a "
                          f"YAML object file (.yaml)")


def bounding_box_m(obj: ObjectModel) -> np.ndarray:
    """Axis-aligned size of the object in O, m."""
    lo = np.min([p.X_OP.translation() - _extent(p) for p in obj.parts], axis=0)
    hi = np.max([p.X_OP.translation() + _extent(p) for p in obj.parts], axis=0)
    return hi - lo
