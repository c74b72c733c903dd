"""User-defined objects in YAML and meshes: loading, round trips, and errors naming the value."""

import numpy as np
import open3d as o3d
import pytest

from kiip_drake.objects.catalogue import get_object
from kiip_drake.objects.grasp import GraspError, sample_grasp
from kiip_drake.objects.spec import ObjectSpecError
from kiip_drake.objects.yaml_object import dump_object_yaml, load_object_yaml
from kiip_drake.robot import HsrKinematics

YAML = """
name: block_with_peg
mass_kg: 0.05
parts:
  - box: [0.04, 0.02, 0.03]
  - cylinder: [0.006, 0.03]
    xyz: [0, 0, 0.025]
    rpy_deg: [10, 20, 30]
  - sphere: 0.008
    xyz: [0.02, 0, 0]
lego:
  - size: [2, 2]
    at: [0, 0, 0]
  - size: [1, 2]
    at: [0, 0, 3]        # plates count layers in plate heights: on top of the brick
    plate: true
"""


def write(tmp_path, text, name="obj.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_yaml_object_loads_and_round_trips(tmp_path):
    obj = get_object(str(write(tmp_path, YAML)))
    assert obj.mass_kg == 0.05
    kinds = [p.shape for p in obj.parts]
    assert kinds[:3] == ["box", "cylinder", "sphere"] and kinds.count("box") == 3  # + two brick bodies
    again = load_object_yaml(dump_object_yaml(obj, tmp_path / "dumped.yaml"))
    assert len(again.parts) == len(obj.parts)
    for a, b in zip(obj.parts, again.parts):
        assert a.shape == b.shape
        np.testing.assert_allclose(a.dims, b.dims, rtol=1e-12)
        np.testing.assert_allclose(a.X_OP.GetAsMatrix4(), b.X_OP.GetAsMatrix4(), atol=1e-12)
    p = np.random.default_rng(0).uniform(-0.03, 0.03, (500, 3))
    np.testing.assert_array_equal(obj.contains_O(p), again.contains_O(p))


@pytest.mark.parametrize("text, fragment", [
    ("lego:\n  - size: [2, 2]\n    at: [0.5, 0, 0]\n", "off the stud grid"),
    ("lego:\n  - size: [2, 2.5]\n    at: [0, 0, 0]\n", "off the stud grid"),
    ("lego:\n  - size: [2, 2]\n    at: [0, 0, 0]\n  - size: [1, 1]\n    at: [1, 1, 0]\n",
     "overlaps another brick"),
    ("parts:\n  - cube: [1, 1, 1]\n", "unknown key(s) ['cube']"),
    ("parts:\n  - box: [0.01, 0.02]\n", "'box' = [0.01, 0.02]: expected 3"),
    ("parts:\n  - box: [1, 2, 3]\n", "outside"),
    ("partz: []\n", "unknown key(s) ['partz']"),
    ("name: nothing\n", "no 'parts', 'lego' or 'mesh'"),
    ("mesh: missing.obj\n", "missing.obj' not found"),
    ("parts: [\n", "malformed YAML"),
])
def test_bad_yaml_object_is_named(tmp_path, text, fragment):
    path = write(tmp_path, text)
    with pytest.raises(ObjectSpecError) as e:
        load_object_yaml(path)
    assert fragment in str(e.value) and str(path) in str(e.value)


def test_missing_yaml_object_file_is_named(tmp_path):
    with pytest.raises(ObjectSpecError, match="nope.yaml"):
        get_object(str(tmp_path / "nope.yaml"))


def test_unknown_catalogue_name_is_named():
    with pytest.raises(ObjectSpecError, match="unknown object 'lego/towr'"):
        get_object("lego/towr")


def test_watertight_mesh_object_loads_from_stl(tmp_path):
    mesh = o3d.geometry.TriangleMesh.create_cylinder(0.02, 0.06)
    mesh.compute_vertex_normals()
    o3d.io.write_triangle_mesh(str(tmp_path / "cyl.stl"), mesh)
    obj = load_object_yaml(write(tmp_path, "mesh: cyl.stl\nmass_kg: 0.2\n"))
    assert obj.parts[0].shape == "mesh" and obj.parts[0].mesh_path.endswith(".obj")
    assert obj.volume_m3() == pytest.approx(np.pi * 0.02 ** 2 * 0.06, rel=0.02)
    assert obj.support_extent([1.0, 0, 0]) == pytest.approx(0.02, abs=1e-4)
    inside = obj.contains_O(np.array([[0, 0, 0], [0.03, 0, 0], [0, 0, 0.031]]))
    np.testing.assert_array_equal(inside, [True, False, False])
    grasp = sample_grasp(obj, HsrKinematics(), np.random.default_rng(0))
    assert grasp.width_m in (pytest.approx(0.04, abs=1e-3), pytest.approx(0.06, abs=1e-3))


def test_open_mesh_is_refused(tmp_path):
    mesh = o3d.geometry.TriangleMesh.create_box(0.03, 0.03, 0.03)
    mesh.triangles = o3d.utility.Vector3iVector(np.asarray(mesh.triangles)[:-2])  # open box
    mesh.compute_vertex_normals()
    o3d.io.write_triangle_mesh(str(tmp_path / "open.obj"), mesh)
    with pytest.raises(ObjectSpecError, match="open.obj' is not watertight"):
        load_object_yaml(write(tmp_path, "mesh: open.obj\n"))


def test_object_that_does_not_fit_between_the_fingers(tmp_path):
    obj = load_object_yaml(write(tmp_path, "parts:\n  - box: [0.2, 0.16, 0.18]\n"))
    with pytest.raises(GraspError, match="does not fit the HSR gripper"):
        sample_grasp(obj, HsrKinematics(), np.random.default_rng(0))
