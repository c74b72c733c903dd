"""The object catalogue: every object scans into a grid that matches its own geometry; rebuilt
LEGO structures differ from the originals by less than the grasp-to-grasp variation."""

import numpy as np
import pytest

from kiip_drake.objects.catalogue import (LEGO_STRUCTURES, bounding_box_m, catalogue_names,
                                          category_of, get_object)
from kiip_drake.objects.lego import BRICK_HEIGHT_M, STUD_PITCH_M, Brick, structure_cells
from kiip_drake.scan import build_sim_scan, run_scan, score_scan

_CACHE = {}


def scan(name, seed, grasp=None):
    key = (name, seed, grasp is not None)
    if key not in _CACHE:
        obj = get_object(name)
        s = build_sim_scan(object_model=obj, grasp_seed=seed, grasp=grasp)
        _CACHE[key] = (s, run_scan(s))
    return _CACHE[key]


def test_catalogue_lists_every_object_with_real_sizes():
    names = catalogue_names()
    assert len([n for n in names if n.startswith("household/")]) == 5
    assert len([n for n in names if n.startswith("lego/") and "@" not in n]) == 5
    assert all(f"{n}@rebuilt" in names for n in names if n.startswith("lego/") and "@" not in n)
    for n in names:
        size = bounding_box_m(get_object(n))
        assert np.all(size > 0.01) and np.all(size < 0.15), (n, size)
    assert category_of("lego/tower@rebuilt") == "lego/tower"


def test_lego_bricks_have_real_dimensions():
    body, *studs = Brick(2, 4, 0, 0, 0).parts()
    np.testing.assert_allclose(body.dims, [0.0158, 0.0318, 0.0096])
    assert len(studs) == 8 and studs[0].dims == (0.0024, 0.0017)
    # stud pitch 8 mm, studs on top of the 9.6 mm brick
    np.testing.assert_allclose(studs[1].X_OP.translation() - studs[0].X_OP.translation(),
                               [0, STUD_PITCH_M, 0])
    assert studs[0].X_OP.translation()[2] == pytest.approx(BRICK_HEIGHT_M + 0.00085)


@pytest.mark.parametrize("name", list(LEGO_STRUCTURES))
def test_rebuilt_structures_keep_the_structure_and_change_the_pieces(name):
    original, rebuilt = LEGO_STRUCTURES[name]
    assert structure_cells(original) == structure_cells(rebuilt)
    assert sorted((b.nx, b.ny) for b in original) != sorted((b.nx, b.ny) for b in rebuilt)
    a, b = get_object(f"lego/{name}"), get_object(f"lego/{name}@rebuilt")
    np.testing.assert_allclose(bounding_box_m(a), bounding_box_m(b), atol=0.0006)


@pytest.mark.parametrize("name", catalogue_names())
def test_each_catalogue_object_scans_into_its_own_geometry(name):
    s, r = scan(name, 0)
    assert r.complete, r.faults
    precision, recall, strict = score_scan(s, r)
    assert precision >= 0.9 and recall >= 0.6 and strict >= 0.5, (precision, recall, strict)


def voxels_in_O(result):
    """Occupied voxel centres mapped into the object frame with the true grasp, (N, 3)."""
    idx = np.argwhere(result.occupancy > 0)
    p_G = result.grid_origin_G + (idx + 0.5) * result.voxel_size_m
    X_OG = np.linalg.inv(result.X_GO)
    return p_G @ X_OG[:3, :3].T + X_OG[:3, 3]


def chamfer_m(a, b):
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    return 0.5 * (d.min(axis=1).mean() + d.min(axis=0).mean())


@pytest.mark.parametrize("name", list(LEGO_STRUCTURES))
def test_rebuilt_differs_less_than_grasp_to_grasp(name):
    s0, orig0 = scan(f"lego/{name}", 0)
    _, orig1 = scan(f"lego/{name}", 1)
    _, rebuilt0 = scan(f"lego/{name}@rebuilt", 0, grasp=s0.grasp)  # same grasp as orig0
    rebuild_change = chamfer_m(voxels_in_O(orig0), voxels_in_O(rebuilt0))
    grasp_change = chamfer_m(voxels_in_O(orig0), voxels_in_O(orig1))
    assert rebuild_change < grasp_change, (rebuild_change, grasp_change)
