"""Which crop a classifier's grids come from: the corner of voxel (0, 0, 0) in the gripper
frame and the voxel size. A network trained on one crop's grids cannot judge another's (the
same object lands on other voxels), so a model records the crop of its training scans
(``TrainedModel.crop``, kept in its checkpoint) and a pile run checks it against its
scenario's protocol before the robot moves (issue "The pile, for real": the pile's crop is
not the paper's)."""

from __future__ import annotations

import numpy as np

TOLERANCE_M = 1e-6


def crop_of_protocol(protocol) -> dict:
    """{"grid_origin_G_m": [x, y, z], "voxel_size_m": v} of a KiipProtocol."""
    return {"grid_origin_G_m": [float(v) for v in protocol.grid_origin_G],
            "voxel_size_m": float(protocol.voxel_size_m)}


def crop_of_scans(scans) -> dict:
    """The crop of scan dicts (``grid_origin_G``, ``voxel_size``); ValueError naming two
    scans that disagree."""
    if not scans:
        raise ValueError("no scans")
    crops = [{"grid_origin_G_m": [float(v) for v in np.asarray(d["grid_origin_G"], float)],
              "voxel_size_m": float(d["voxel_size"])} for d in scans]
    for d, c in zip(scans, crops):
        if not same_crop(c, crops[0]):
            raise ValueError(f"scans of different crops: {_name(scans[0])} has {describe(crops[0])}"
                             f", {_name(d)} {describe(c)} (scanned with other protocols)")
    return crops[0]


def check_crop(model_crop: dict | None, protocol, what: str) -> None:
    """ValueError when a model trained on ``model_crop`` cannot judge grids of ``protocol``
    (None: a model that does not know its crop, e.g. an older checkpoint, is taken as is)."""
    if model_crop is None:
        return
    want = crop_of_protocol(protocol)
    if not same_crop(model_crop, want):
        raise ValueError(f"{what}: grids of {describe(model_crop)}, but the scenario's "
                         f"protocol makes {describe(want)}: a classifier must learn from scans "
                         "made with the protocol (crop_center_G_m, crop_edge_m, grid_size) of "
                         "the grids it judges")


def same_crop(a: dict, b: dict) -> bool:
    return (np.allclose(a["grid_origin_G_m"], b["grid_origin_G_m"], atol=TOLERANCE_M, rtol=0)
            and abs(a["voxel_size_m"] - b["voxel_size_m"]) <= TOLERANCE_M)


def validate_crop(crop) -> dict:
    """A crop read back from a file: ValueError unless it has the two fields, finite, with a
    positive voxel size."""
    try:
        origin = [float(v) for v in crop["grid_origin_G_m"]]
        voxel = float(crop["voxel_size_m"])
    except (TypeError, KeyError, ValueError):
        raise ValueError(f"crop {crop!r}: expected {{'grid_origin_G_m': [x, y, z], "
                         "'voxel_size_m': v}") from None
    if len(origin) != 3 or not np.all(np.isfinite(origin)) or not (np.isfinite(voxel)
                                                                  and voxel > 0):
        raise ValueError(f"crop {crop!r}: the origin must be 3 finite numbers and the voxel "
                         "size > 0")
    return {"grid_origin_G_m": origin, "voxel_size_m": voxel}


def describe(crop: dict) -> str:
    o = np.asarray(crop["grid_origin_G_m"]) * 100
    return (f"a crop from ({o[0]:.1f}, {o[1]:.1f}, {o[2]:.1f}) cm in the gripper frame, "
            f"{crop['voxel_size_m'] * 1000:.2f} mm voxels")


def _name(d) -> str:
    return str(d.get("path") or d.get("object") or "a scan")
