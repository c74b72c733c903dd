"""LEGO bricks of real dimensions, and structures built from them.

Dimensions (LEGO's system, mm): stud pitch 8.0, brick height 9.6 (a plate is 3.2), stud
diameter 4.8 and height 1.7, and each brick 0.2 mm smaller than its pitch cells (0.1 mm play
on each side). A brick is placed by whole studs and layers: ``Brick(nx, ny, sx, sy, layer)``
covers stud cells [sx, sx+nx) x [sy, sy+ny) of ``layer`` (in brick heights; plates count thirds).
"""

import dataclasses as dc

import numpy as np
from pydrake.math import RigidTransform

from kiip_drake.objects.spec import ObjectModel, ObjectSpecError, Part

STUD_PITCH_M = 0.008
BRICK_HEIGHT_M = 0.0096
PLATE_HEIGHT_M = 0.0032
STUD_DIAMETER_M = 0.0048
STUD_HEIGHT_M = 0.0017
PLAY_M = 0.0001          # per side
BRICK_DENSITY_KG_M3 = 600.0  # hollow ABS bricks: ~1.05 g/cm3 plastic, ~55% solid


@dc.dataclass(frozen=True)
class Brick:
    """``nx`` x ``ny`` studs at stud cell (``sx``, ``sy``) of ``layer``; ``plate`` for 1/3
    height (layer then counts plate heights)."""

    nx: int
    ny: int
    sx: int
    sy: int
    layer: int
    plate: bool = False

    def __post_init__(self):
        for name in ("nx", "ny", "sx", "sy", "layer"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool)):
                raise ObjectSpecError(f"LEGO brick {name}={v!r}: bricks sit on the stud grid, "
                                      f"so positions and sizes are whole studs and layers")
        if self.nx < 1 or self.ny < 1 or self.layer < 0:
            raise ObjectSpecError(f"LEGO brick {self}: sizes must be >= 1 stud and layer >= 0")

    @property
    def height_m(self) -> float:
        return PLATE_HEIGHT_M if self.plate else BRICK_HEIGHT_M

    @property
    def z0_m(self) -> float:
        return self.layer * self.height_m

    def cells(self) -> set:
        """Occupied (stud x, stud y, plate-height level) cells: the structure, without pieces."""
        thirds = 1 if self.plate else 3
        return {(x, y, self.layer * thirds + t) for x in range(self.sx, self.sx + self.nx)
                for y in range(self.sy, self.sy + self.ny) for t in range(thirds)}

    def parts(self, jitter_xy_m=(0.0, 0.0)) -> list[Part]:
        """The brick body and its studs in structure coordinates (m)."""
        jx, jy = jitter_xy_m
        cx = (self.sx + self.nx / 2) * STUD_PITCH_M + jx
        cy = (self.sy + self.ny / 2) * STUD_PITCH_M + jy
        body = Part("box", (self.nx * STUD_PITCH_M - 2 * PLAY_M,
                            self.ny * STUD_PITCH_M - 2 * PLAY_M, self.height_m),
                    RigidTransform([cx, cy, self.z0_m + self.height_m / 2]))
        studs = [Part("cylinder", (STUD_DIAMETER_M / 2, STUD_HEIGHT_M),
                      RigidTransform([(self.sx + i + 0.5) * STUD_PITCH_M + jx,
                                      (self.sy + j + 0.5) * STUD_PITCH_M + jy,
                                      self.z0_m + self.height_m + STUD_HEIGHT_M / 2]))
                 for i in range(self.nx) for j in range(self.ny)]
        return [body] + studs


def structure_cells(bricks) -> set:
    cells = set()
    for b in bricks:
        c = b.cells()
        if cells & c:
            raise ObjectSpecError(f"LEGO brick {b} overlaps another brick at cells "
                                  f"{sorted(cells & c)[:3]}")
        cells |= c
    return cells


def build_structure(name: str, bricks, *, tolerance_m: float = 0.0, seed: int = 0,
                    color=None) -> ObjectModel:
    """An ObjectModel of the bricks, centred on its bounding box. ``tolerance_m``: each brick is
    displaced by up to this much in x and y (assembly play, seeded). Studs covered by a brick
    above are dropped (they are inside it)."""
    bricks = list(bricks)
    if not bricks:
        raise ObjectSpecError(f"LEGO structure {name!r} has no bricks")
    cells = structure_cells(bricks)
    rng = np.random.default_rng(seed)
    parts = []
    volume = 0.0
    for b in bricks:
        jitter = rng.uniform(-tolerance_m, tolerance_m, 2) if tolerance_m else (0.0, 0.0)
        body, *studs = b.parts(jitter)
        thirds = 1 if b.plate else 3
        top = (b.layer + 1) * thirds
        kept = [s for i, s in enumerate(studs)
                if (b.sx + i // b.ny, b.sy + i % b.ny, top) not in cells]
        parts += [body] + kept
        volume += body.volume_m3() + sum(s.volume_m3() for s in kept)
    lo = np.min([p.X_OP.translation() - p.half_extents_P() for p in parts], axis=0)
    hi = np.max([p.X_OP.translation() + p.half_extents_P() for p in parts], axis=0)
    centre = 0.5 * (lo + hi)
    parts = [dc.replace(p, X_OP=RigidTransform(p.X_OP.translation() - centre)) for p in parts]
    return ObjectModel(name, parts, mass_kg=BRICK_DENSITY_KG_M3 * volume,
                       color=color or (0.85, 0.1, 0.1, 1.0))
