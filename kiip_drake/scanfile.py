"""The scan file: one KIIP scan as an npz archive without pickles.

Arrays (see README "Scan files"):
  occupancy (n,n,n) uint8; counts (n,n,n) int32; voxel_size () float64, m;
  grid_origin_G (3,) float64, m, the corner of voxel (0,0,0) in the gripper frame;
  X_GO (4,4) float64, the true object pose in G (sim only; NaN on hardware);
  object () str, the object spec; label () str; wrist_poses (P,2) float64, measured
  [wrist_roll, wrist pitch offset] per view, rad; stamps (P,) float64, s;
  complete () bool, False for a scan that ended in a fault; faults (F,) str;
  protocol_digest () str.
Writes are atomic (temporary file + rename), so a crash never leaves a half-written scan, and
byte-for-byte reproducible (the same scan gives the same file and checksum), which
``np.savez_compressed`` is not: it stamps each member with the current time. So the archive is
written here with zipfile and ``np.lib.format.write_array`` and a fixed member timestamp; numpy
reads it as any npz.
"""

import io
import zipfile
from pathlib import Path

import numpy as np

from kiip_drake.atomic import write_atomic

_REQUIRED = {"occupancy": np.uint8, "counts": np.int32, "voxel_size": np.floating,
             "grid_origin_G": np.floating, "X_GO": np.floating, "object": np.str_,
             "label": np.str_, "wrist_poses": np.floating, "stamps": np.floating,
             "complete": np.bool_}


class ScanFileError(ValueError):
    """A scan file that is missing, unreadable or malformed."""


def save_scan(path, result) -> Path:
    """Writes a ScanResult to ``path`` atomically. Returns the path."""
    path = Path(path)
    X_GO = result.X_GO if result.X_GO is not None else np.full((4, 4), np.nan)
    arrays = dict(
        occupancy=np.asarray(result.occupancy, np.uint8),
        counts=np.asarray(result.counts, np.int32),
        voxel_size=np.float64(result.voxel_size_m),
        grid_origin_G=np.asarray(result.grid_origin_G, np.float64),
        X_GO=np.asarray(X_GO, np.float64),
        object=np.str_(result.object), label=np.str_(result.label),
        wrist_poses=np.asarray(result.wrist_poses, np.float64).reshape(-1, 2),
        stamps=np.asarray(result.stamps, np.float64),
        complete=np.bool_(result.complete),
        faults=np.array([str(f) for f in result.faults], dtype=np.str_),
        protocol_digest=np.str_(result.protocol_digest))
    return write_atomic(path, lambda f: write_npz(f, arrays))


def write_npz(f, arrays: dict) -> None:
    """A compressed npz of ``arrays`` (no pickles) with reproducible bytes."""
    with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, array in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asanyarray(array), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, buf.getvalue())


def file_sha256(path) -> str:
    import hashlib
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def load_scan(path) -> dict:
    """Reads a scan file into a dict of arrays (strings as str), validating names and shapes;
    raises ScanFileError naming the file and the problem."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ScanFileError(f"{path}: no such scan file") from None
    except Exception as e:  # noqa: BLE001 -- zip/npy errors of many kinds
        raise ScanFileError(f"{path}: not a readable scan file ({type(e).__name__}: {e})") from e
    missing = sorted(set(_REQUIRED) - set(data))
    if missing:
        raise ScanFileError(f"{path}: missing arrays {missing}")
    for key, kind in _REQUIRED.items():
        if not np.issubdtype(data[key].dtype, kind):
            raise ScanFileError(f"{path}: '{key}' has dtype {data[key].dtype}, expected {kind}")
    n = data["occupancy"].shape
    if len(n) != 3 or len(set(n)) != 1 or data["counts"].shape != n:
        raise ScanFileError(f"{path}: occupancy {n} / counts {data['counts'].shape} must be "
                            "equal cubes")
    if data["grid_origin_G"].shape != (3,) or data["X_GO"].shape != (4, 4):
        raise ScanFileError(f"{path}: grid_origin_G must be (3,) and X_GO (4, 4)")
    for key in ("object", "label", "protocol_digest"):
        if key in data:
            data[key] = str(data[key])
    data["voxel_size"] = float(data["voxel_size"])
    data["complete"] = bool(data["complete"])
    data["faults"] = [str(f) for f in data.get("faults", [])]
    return data
