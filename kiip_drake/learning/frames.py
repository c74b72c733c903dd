"""The frame a classifier sees a grid in, its training augmentation and its test-time views.

A KIIP grid is in the gripper frame G. How an object sits in G depends on the grasp: which
antipodal axis the fingers closed on (y_G), the roll about it and the insertion depth. Two
input frames handle that variation, each with the augmentation that matches it:

* ``gripper``: the grid as scanned. Training grids are varied by ``GraspVariation`` (a random
  roll about the closing axis through the occupied centroid, insertion shifts, the finger swap
  and mirror); a prediction averages the softmax over 8 rolls x 2 finger swaps of the test grid.
  Right for objects larger than the 10 cm crop (the household set): their grid is a window of
  the object whose edges are the crop's, so only G itself is a stable frame.
* ``canonical``: the grid resampled into the principal-axes frame of its occupied voxels
  (centroid at the grid centre, axes ordered by spread, each axis' sign set by the third moment
  along it, right-handed). This removes the grasp (which face the fingers closed on, the roll)
  from the input, so one scan per class generalizes to other grasps (LEGO: 47% -> 82% with one
  grasp per structure). The axis signs are unreliable for nearly symmetric shapes, so training
  grids get a random one of the four proper sign flips, a small random tilt and a one-voxel
  shift, and a prediction averages the four flips. Only right for objects that fit in the crop:
  a truncated object's principal axes are the crop window's.
* ``auto`` (the default for training) picks ``canonical`` when fewer than half of the training
  grids are cut by the crop's sides or far end (``touches_crop_border``: more than a few
  voxels on them), else ``gripper``.

Resampling uses torch's ``affine_grid`` + ``grid_sample`` (nearest neighbour, from the output
side so that thin walls stay closed; a batch at once) rather than a hand-written loop.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from kiip_drake.learning.augment import GraspVariation

FRAMES = ("gripper", "canonical")
CHOICES = FRAMES + ("auto",)

# The four proper rotations that flip the signs of two principal axes (and the identity).
SIGN_FLIPS = np.array([np.diag(d) for d in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1))],
                      dtype=float)
_REVERSE = np.eye(3)[::-1]  # grid index order (i, j, k) <-> grid_sample's (x=k, y=j, z=i)


# How much of a grid on the crop's border makes it "cut by the crop" (``touches_crop_border``).
MIN_SIDE_VOXELS = 8
MIN_FAR_END_VOXELS = 30


def touches_crop_border(grid, *, min_side_voxels: int = MIN_SIDE_VOXELS,
                        min_far_end_voxels: int = MIN_FAR_END_VOXELS) -> bool:
    """True when the object was cut by the crop: at least ``min_side_voxels`` occupied voxels
    on the grid's x or y sides, or ``min_far_end_voxels`` on its far z end (the palm end,
    k = 0, is where an object never is). A few voxels there do not count: depth speckle and a
    stud grazing a side give 1-3 (LEGO scans: 90% have <= 1 on the sides), and an object held
    at the fingertips -- as a pick from a table holds a flat one -- reaches the far end with
    a sliver (LEGO top-down scans: median 13, at most 55 voxels there; its canonical frame is
    still right: 0.95 vs 0.50 accuracy on such scans), while a household object cut by the
    crop has ~80 voxels on the sides (82-88% of the scans >= 8)."""
    g = np.asarray(grid) > 0
    side = int(g[[0, -1]].sum() + g[:, [0, -1]].sum())
    return bool(side >= min_side_voxels or int(g[:, :, -1].sum()) >= min_far_end_voxels)


def choose_frame(grids) -> str:
    """``canonical`` when fewer than half of ``grids`` touch the crop border, else
    ``gripper`` (see the module docstring)."""
    grids = np.asarray(grids)
    touching = np.mean([touches_crop_border(g) for g in grids]) if len(grids) else 1.0
    return "canonical" if touching < 0.5 else "gripper"


def warp(grids, rotations, sources=None) -> np.ndarray:
    """Resampled grids: ``out[b](p) = grids[b](R_b (p - c) + s_b)`` for voxel centres p (index
    units, c the grid centre), nearest neighbour, zero outside. ``rotations`` (B, 3, 3) or
    (3, 3) in index space; ``sources`` (B, 3): the source point that lands on the grid centre
    (default: the centre). Returns uint8 (B, n, n, n)."""
    g = np.asarray(grids)
    if g.ndim == 3:
        g = g[None]
    b, n = len(g), g.shape[1]
    rot = np.broadcast_to(np.asarray(rotations, float), (b, 3, 3))
    src = np.full((b, 3), n / 2.0) if sources is None else np.asarray(sources, float)
    theta = np.zeros((b, 3, 4))
    theta[:, :, :3] = _REVERSE @ rot @ _REVERSE
    theta[:, :, 3] = ((src - n / 2.0) * 2.0 / n)[:, ::-1]
    x = torch.from_numpy((g > 0).astype(np.float32))[:, None]
    grid = F.affine_grid(torch.from_numpy(theta).float(), (b, 1, n, n, n), align_corners=False)
    out = F.grid_sample(x, grid, mode="nearest", padding_mode="zeros", align_corners=False)
    return out[:, 0].numpy().astype(np.uint8)


def principal_frame(grid):
    """(centroid (3,), axes (3, 3) as columns) of the occupied voxels in index units: axes by
    decreasing spread, signs by the third moment, right-handed. None for fewer than 4 voxels."""
    p = np.argwhere(np.asarray(grid) > 0) + 0.5
    if len(p) < 4:
        return None
    c = p.mean(axis=0)
    d = p - c
    _, v = np.linalg.eigh(d.T @ d / len(d))
    v = v[:, ::-1].copy()
    skew = np.mean((d @ v) ** 3, axis=0)
    v *= np.where(skew < 0, -1.0, 1.0)
    if np.linalg.det(v) < 0:
        v[:, 2] *= -1.0
    return c, v


def canonical_grids(grids) -> np.ndarray:
    """Each grid resampled into its principal frame (``principal_frame``); grids with fewer
    than 4 occupied voxels are returned unchanged."""
    g = np.asarray(grids)
    single = g.ndim == 3
    g = g[None] if single else g
    out = (g > 0).astype(np.uint8)
    frames = [principal_frame(x) for x in g]
    idx = [i for i, f in enumerate(frames) if f is not None]
    if idx:
        out[idx] = warp(g[idx], np.stack([frames[i][1] for i in idx]),
                        np.stack([frames[i][0] for i in idx]))
    return out[0] if single else out


def _axis_angle(axis, angle) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


# Proper rotations exchanging principal axes 0 and 1, and 1 and 2 (the third axis reversed).
SWAP_01 = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])
SWAP_12 = np.array([[-1.0, 0, 0], [0, 0, 1], [0, 1, 0]])


def spreads(grid) -> np.ndarray:
    """The principal spreads (3,) of the occupied voxels, decreasing (zeros if < 4)."""
    p = np.argwhere(np.asarray(grid) > 0).astype(float)
    if len(p) < 4:
        return np.zeros(3)
    return np.sqrt(np.maximum(np.sort(np.linalg.eigvalsh(np.cov(p.T)))[::-1], 0.0))


class CanonicalVariation:
    """Training augmentation of canonical grids: for a grid whose two largest (or two
    smallest) spreads are within ``swap_ratio`` of each other -- so that another grasp may put
    them in the other order -- those axes are exchanged with probability 1/2; then a random
    sign flip (``SIGN_FLIPS``), a tilt by up to ``max_tilt_rad`` about a random axis and
    integer shifts up to ``max_shift_voxels``. (The exchange raised LEGO with one grasp per
    structure from 71% to 73% and with 16 from 95% to 96.5%, over two datasets.)"""

    def __init__(self, max_tilt_rad: float = np.radians(12.0), max_shift_voxels: int = 1,
                 swap_ratio: float = 0.85):
        if max_tilt_rad < 0 or max_shift_voxels < 0 or not 0 < swap_ratio <= 1:
            raise ValueError(f"augmentation ranges must be >= 0 and the swap ratio in (0, 1] "
                             f"(tilt {max_tilt_rad} rad, shift {max_shift_voxels} voxels, "
                             f"swap ratio {swap_ratio})")
        self.max_tilt, self.max_shift = float(max_tilt_rad), int(max_shift_voxels)
        self.swap_ratio = float(swap_ratio)
        # Spreads of the grids seen so far: training varies the same few grids thousands of
        # times, and their eigen-decomposition does not change.
        self._spreads: dict = {}

    def _spreads_of(self, grid) -> np.ndarray:
        key = hash(np.ascontiguousarray(grid).tobytes())
        if key not in self._spreads:
            self._spreads[key] = spreads(grid)
        return self._spreads[key]

    def __call__(self, grids: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        b, n = len(grids), grids.shape[1]
        rot = []
        for g in grids:
            s = self._spreads_of(g)
            r = np.eye(3)
            if s[1] > self.swap_ratio * s[0] and rng.random() < 0.5:
                r = SWAP_01 @ r
            if s[2] > self.swap_ratio * s[1] and rng.random() < 0.5:
                r = SWAP_12 @ r
            rot.append(SIGN_FLIPS[rng.integers(4)] @ _axis_angle(
                rng.normal(size=3), rng.uniform(-self.max_tilt, self.max_tilt)) @ r)
        rot = np.stack(rot)
        shift = rng.integers(-self.max_shift, self.max_shift + 1, (b, 3))
        return warp(grids, rot, n / 2.0 + shift).astype(grids.dtype)


class InputFrame:
    """``prepare`` maps scanned grids into the frame, ``variation`` is the training
    augmentation (a callable (grids, rng) -> grids), ``views`` the test-time copies of
    prepared grids whose softmax a prediction averages."""

    def __init__(self, name: str):
        if name not in FRAMES:
            raise ValueError(f"input frame {name!r}; expected one of {FRAMES}")
        self.name = name

    def prepare(self, grids) -> np.ndarray:
        g = (np.asarray(grids) > 0).astype(np.uint8)
        return canonical_grids(g) if self.name == "canonical" else g

    def variation(self, grid_size: int, *, wide_shifts: bool = True):
        """The training augmentation. ``wide_shifts`` (gripper frame): insertion shifts of
        up to 5 voxels along k and 3 along i instead of GraspVariation's 3 and 1 -- household
        objects are grasped anywhere along their 10-12 cm (OL-E2E on household: 87% -> 92%);
        FG-OL, which trains on a few fixed varied copies, keeps the narrow ones."""
        if self.name == "canonical":
            return CanonicalVariation()
        if wide_shifts:
            return GraspVariation(grid_size, max_shift_k_voxels=5, max_shift_i_voxels=3)
        return GraspVariation(grid_size)

    def views(self, grids: np.ndarray, *, rolls: bool = True):
        """Yields test-time copies of prepared ``grids`` (B, n, n, n). Gripper frame without
        ``rolls``: none (the grid as it is) -- for networks that trained on a few fixed varied
        copies (FG-OL) or none (FG), to which the rolled copies are new inputs (on the
        three-shape test problem they lowered FG-OL from 9/9 to 7/9)."""
        if self.name == "canonical":
            for flip in SIGN_FLIPS:
                yield warp(grids, flip)
            return
        if not rolls:
            return
        roll = GraspVariation(grids.shape[1])
        for k in range(8):
            rolled = np.stack([roll.one(g, k * np.pi / 4, 0, 0) for g in grids])
            yield rolled
            yield np.ascontiguousarray(np.flip(rolled, (1, 2)))  # fingers swapped
