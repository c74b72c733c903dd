"""Labelled pile scans: the grids the robot classified in pile episodes, each with the label of
the object it held -- the robot's own scans of the pile, to learn from ("calibrate on the
pile") and to judge classifiers on (``benchmarks.pile_scans``).

A bank is a folder of ``seed<S>_attempt<A>.npz`` files (``save_pile_scans``; ``benchmarks.pile
--save-scans DIR`` writes one per scan an episode made): ``occupancy`` (n, n, n) uint8, the
label of what was held (``true_label``: in simulation the object in the hand; "" when nothing
known was held), the episode's own answer (``predicted``, ``confidence``, ``unknown``), the
pile ``seed``, the ``attempt`` and the crop (``grid_origin_G``, ``voxel_size``).

Why the robot learns from these as well as from its kinematic training scans: the topmost
object of a pile is often one that leans or stands on an edge, and the pads' contact lets it
settle in the hand, so a pile pick holds it in ways the scans of objects picked from a bare
table rarely do (benchmarks/results/pile_scans_own.txt, and ``PILE_SCANS`` below).
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]

# The shipped bank: the robot's labelled scans of the piles of scenarios/lego_clutter.yaml
# seeds 20-35, 58-69 and 70-81 (200 grids; not the benchmark's seeds 0-9 and 120-129, nor 10-16
# where the crop was studied), made with `python -m benchmarks.pile --seeds ... --save-scans
# DIR` (data/pile_scans/README.md).
PILE_SCANS = ROOT / "data" / "pile_scans" / "lego_clutter"

_FIELDS = ("occupancy", "true_label", "predicted", "confidence", "unknown", "seed", "attempt",
           "grid_origin_G", "voxel_size")


class PileBankError(ValueError):
    """A bank folder or file that cannot be used (names the file and what is wrong)."""


def scan_name(seed: int, attempt: int) -> str:
    """The file stem of the scan of ``attempt`` in the episode of pile ``seed`` (on the robot:
    the run's number)."""
    return f"seed{int(seed)}_attempt{int(attempt)}"


def scans_of_seed(folder, seed: int) -> list[Path]:
    """The bank's files of pile ``seed`` (a second run with the same number would overwrite
    them)."""
    folder = Path(folder)
    return sorted(folder.glob(f"seed{int(seed)}_attempt*.npz")) if folder.is_dir() else []


def save_pile_scans(seed: int, scans, folder, protocol) -> int:
    """Writes the scans of one episode (``EpisodeResult.scans``: dicts with occupancy,
    true_label, predicted, confidence, unknown, attempt) of pile ``seed`` into ``folder``, the
    crop of ``protocol`` recorded; each file is written whole or not at all (a temporary file
    renamed). Returns how many."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    n = 0
    for sc in scans:
        path = folder / f"{scan_name(seed, sc['attempt'])}.npz"
        _write(path, occupancy=np.asarray(sc["occupancy"], np.uint8),
               true_label=str(sc["true_label"] or ""), predicted=str(sc["predicted"]),
               confidence=float(sc["confidence"]), unknown=bool(sc["unknown"]), seed=int(seed),
               attempt=int(sc["attempt"]),
               grid_origin_G=np.asarray(protocol.grid_origin_G, float),
               voxel_size=float(protocol.voxel_size_m))
        n += 1
    return n


def _write(path: Path, **fields) -> None:
    """One scan file, written whole or not at all (a temporary file renamed)."""
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    try:
        np.savez_compressed(tmp, **fields)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def label_pile_scans(folder, labels: dict) -> int:
    """Gives the scans of ``folder`` named in ``labels`` ({file stem, e.g. "seed3_attempt2":
    the label of the object that attempt held}) that label: on the robot a person tells what
    each scan held (``kiip run --save-scans`` saves them unlabelled). Every name and label is
    checked before any file changes (PileBankError naming the first bad one); each file is
    rewritten whole. Returns how many were labelled."""
    folder = Path(folder)
    todo = []
    for name, label in labels.items():
        path = folder / f"{name}.npz"
        if not path.is_file():
            raise PileBankError(f"{folder}: no scan {name!r} (its files: "
                                f"{[f.stem for f in sorted(folder.glob('seed*_attempt*.npz'))][:8]}"
                                "...)")
        if not isinstance(label, str) or not label.strip() or label != label.strip():
            raise PileBankError(f"{path}: label {label!r}: expected a class name such as "
                                "'lego/ell'")
        d = _load_one(path, old_ok=False)
        todo.append((path, {k: d[k] for k in _FIELDS}, label))
    for path, fields, label in todo:
        fields["true_label"] = label
        _write(path, **fields)
    return len(todo)


def _load_one(path: Path, old_ok: bool) -> dict:
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k].item() if z[k].ndim == 0 else z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise PileBankError(f"{path}: not a readable pile scan ({e})") from None
    missing = [k for k in _FIELDS if k not in d
               and not (old_ok and k in ("grid_origin_G", "voxel_size"))]
    if missing:
        raise PileBankError(f"{path}: missing {missing} (a pile scan has {list(_FIELDS)})")
    occ = np.asarray(d["occupancy"])
    if occ.ndim != 3 or len(set(occ.shape)) != 1:
        raise PileBankError(f"{path}: occupancy of shape {occ.shape}, expected a cube (n, n, n)")
    if "grid_origin_G" in d and (np.shape(d["grid_origin_G"]) != (3,)
                                 or not np.all(np.isfinite(d["grid_origin_G"]))
                                 or not float(d["voxel_size"]) > 0):
        raise PileBankError(f"{path}: crop grid_origin_G {d['grid_origin_G']}, voxel_size "
                            f"{d['voxel_size']}: expected a finite 3-vector and a size > 0")
    d["true_label"] = str(d["true_label"])
    d["name"] = path.stem
    return d


def load_pile_scans(folder, *, require_crop: bool = True) -> list[dict]:
    """The bank's scans that have a label (sorted by file name), checked: PileBankError naming
    the file for an unreadable one, a missing field, a grid that is not a cube or a bad crop,
    and for a folder without any labelled scan. ``require_crop=False`` also reads banks made
    before the crop was recorded (to be judged, not learned from)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise PileBankError(f"{folder}: no such folder of pile scans")
    bank = [d for d in (_load_one(f, not require_crop)
                        for f in sorted(folder.glob("seed*_attempt*.npz"))) if d["true_label"]]
    if not bank:
        raise PileBankError(f"{folder}: no pile scan with a label (benchmarks.pile "
                            "--save-scans DIR writes them)")
    return bank


def as_training_scan(d: dict) -> dict:
    """A labelled pile scan as a training scan dict (its label; its recorded crop)."""
    return dict(occupancy=d["occupancy"], label=d["true_label"], name=d["name"],
                grid_origin_G=d["grid_origin_G"], voxel_size=d["voxel_size"])
