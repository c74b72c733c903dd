"""Tests of models/hsr.urdf and kiip_drake.robot against /work/shared/hsr_kinematics.md.

The joint table below is copied from the fact sheet (sections 2-4), not read from the URDF, and an
independent numpy FK is built from it.
"""

from __future__ import annotations

import logging
import math
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.framework import DiagramBuilder

from kiip_drake.robot import (CAMERA_FRAME, GRIPPER_BODIES, GRIPPER_FRAME, HSR_URDF,
                              MEASURED_JOINTS, HsrCoupling, HsrKinematics, add_hsr,
                              measured_joint_limits)

PI, HPI = math.pi, math.pi / 2
# name: (type, parent, child, xyz, rpy, axis, lower, upper, velocity, effort)  -- the sheet's table
SHEET_JOINTS = {
    "arm_lift_joint": ("prismatic", "base_link", "arm_lift_link", (0, 0, 0.340), (0, 0, 0), (0, 0, 1), 0.0, 0.69, 0.2, 300),
    "arm_flex_joint": ("revolute", "arm_lift_link", "arm_flex_link", (0.141, 0.078, 0), (0, 0, 0), (0, -1, 0), -2.62, 0.0, 1.2, 100),
    "arm_roll_joint": ("revolute", "arm_flex_link", "arm_roll_link", (0.005, 0, 0.345), (0, 0, 0), (0, 0, 1), -2.09, 3.84, 2.0, 100),
    "wrist_flex_joint": ("revolute", "arm_roll_link", "wrist_flex_link", (0, 0, 0), (0, 0, 0), (0, -1, 0), -1.92, 1.22, 1.5, 100),
    "wrist_roll_joint": ("revolute", "wrist_flex_link", "wrist_roll_link", (0, 0, 0), (0, 0, 0), (0, 0, 1), -1.92, 3.67, 1.5, 100),
    "hand_palm_joint": ("fixed", "wrist_roll_link", "hand_palm_link", (0.012, 0, 0.1405), (0, 0, PI), None, None, None, None, None),
    "hand_camera_frame_joint": ("fixed", "hand_palm_link", "hand_camera_frame", (0.039, 0, -0.0045), (0, 0, 0), None, None, None, None, None),
    "torso_lift_joint": ("prismatic", "base_link", "torso_lift_link", (0, 0, 0.752), (0, 0, 0), (0, 0, 1), 0.0, 0.345, 0.1, 300),
    "head_pan_joint": ("revolute", "torso_lift_link", "head_pan_link", (0, 0, 0), (0, 0, 0), (0, 0, 1), -3.84, 1.75, 1.0, 100),
    "head_tilt_joint": ("revolute", "head_pan_link", "head_tilt_link", (0.02, 0, 0), (0, 0, 0), (0, -1, 0), -1.57, 0.52, 1.0, 100),
    "head_rgbd_sensor_joint": ("fixed", "head_tilt_link", "head_rgbd_sensor_link", (-0.079796, 0.022, 0.215172), (-HPI, 0, -HPI), None, None, None, None, None),
    "hand_motor_joint": ("revolute", "hand_palm_link", "hand_motor_dummy_link", (0, 0, 0), (0, 0, 0), (1, 0, 0), -0.798, 1.24, 1.0, 100),
}
for _s, _sy, _ax in (("l", -1, 1), ("r", 1, -1)):
    SHEET_JOINTS.update({
        f"hand_{_s}_proximal_joint": ("revolute", "hand_palm_link", f"hand_{_s}_proximal_link", (-0.01675, _sy * 0.0245, -0.0175), (0, 0, 0), (_ax, 0, 0), -0.798, 1.24, 1.0, 100),
        f"hand_{_s}_spring_proximal_joint": ("revolute", f"hand_{_s}_proximal_link", f"hand_{_s}_spring_proximal_link", (0, 0, 0), (0, 0, 0), (_ax, 0, 0), 0.0, 0.698, 1.0, 10),
        f"hand_{_s}_mimic_distal_joint": ("revolute", f"hand_{_s}_spring_proximal_link", f"hand_{_s}_mimic_distal_link", (0, 0, 0.07), (0, 0, 0), (_ax, 0, 0), -0.698, 0.0, 1.0, 100),
        f"hand_{_s}_distal_joint": ("revolute", f"hand_{_s}_mimic_distal_link", f"hand_{_s}_distal_link", (0, 0, 0), (0, 0, 0), (_ax, 0, 0), -1.24, 0.798, 1.0, 100),
        f"hand_{_s}_finger_tip_frame_joint": ("fixed", f"hand_{_s}_distal_link", f"hand_{_s}_finger_tip_frame", (0.01675, -_sy * 0.01865, 0.04289), (_ax * -HPI, 0, 0), None, None, None, None, None),
    })
# sheet section 5: follower -> (leader, multiplier, offset)
SHEET_MIMICS = {"torso_lift_joint": ("arm_lift_joint", 0.5, 0.0)}
for _s in ("l", "r"):
    SHEET_MIMICS.update({f"hand_{_s}_proximal_joint": ("hand_motor_joint", 1.0, 0.0),
                         f"hand_{_s}_distal_joint": ("hand_motor_joint", -1.0, -0.087),
                         f"hand_{_s}_mimic_distal_joint": (f"hand_{_s}_spring_proximal_joint", -1.0, 0.0)})

NEUTRAL = np.array([0, 0, 0, -1.57, 0, 0, 0, 0.0])   # sheet section 8 (+ hand_motor 0)
GO = np.array([0, 0, -1.57, -1.57, 0, 0, 0, 0.0])
ZERO = np.zeros(8)
HM = MEASURED_JOINTS.index("hand_motor_joint")


@pytest.fixture(scope="module")
def kin() -> HsrKinematics:
    return HsrKinematics()


def _box_corners(X: RigidTransform, half: np.ndarray) -> np.ndarray:
    """(8, 3) corners of a box with pose X (in some frame A) and half extents, in A."""
    signs = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)])
    return X.multiply((signs * half).T).T


# ------------------------------------------------------------------------------ (a) URDF vs table
def test_urdf_parses_without_warnings(caplog):
    plant = MultibodyPlant(time_step=0.0)
    with caplog.at_level(logging.WARNING):
        model = add_hsr(plant)
        plant.Finalize()
    assert [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING] == []
    assert plant.num_positions() == 3 + 17
    for i in plant.GetBodyIndices(model):   # no zero masses on moving links
        assert plant.get_body(i).default_mass() > 0, plant.get_body(i).name()
    assert (HSR_URDF.parent / "package.xml").is_file()
    assert "<name>kiip_hsr</name>" in (HSR_URDF.parent / "package.xml").read_text()
    assert "<mesh" not in HSR_URDF.read_text()


def test_joints_match_sheet_table(kin):
    plant, model = kin.plant, kin.model_instance
    drake_type = {"prismatic": "prismatic", "revolute": "revolute", "fixed": "weld"}
    urdf_joints = {j.get("name"): j for j in ET.parse(HSR_URDF).getroot().findall("joint")}
    for name, (jtype, parent, child, xyz, rpy, axis, lo, hi, vel, effort) in SHEET_JOINTS.items():
        joint = plant.GetJointByName(name, model)
        assert joint.type_name() == drake_type[jtype], name
        assert (joint.parent_body().name(), joint.child_body().name()) == (parent, child), name
        X_PF = joint.frame_on_parent().GetFixedPoseInBodyFrame()
        assert X_PF.IsNearlyEqualTo(RigidTransform(RollPitchYaw(rpy), xyz), 1e-9), name
        assert joint.frame_on_child().GetFixedPoseInBodyFrame().IsExactlyIdentity(), name
        if jtype == "fixed":
            continue
        drake_axis = joint.revolute_axis() if jtype == "revolute" else joint.translation_axis()
        np.testing.assert_allclose(drake_axis, axis, atol=1e-12, err_msg=name)
        np.testing.assert_allclose([joint.position_lower_limits()[0], joint.position_upper_limits()[0],
                                    joint.velocity_upper_limits()[0], -joint.velocity_lower_limits()[0]],
                                   [lo, hi, vel, vel], atol=1e-12, err_msg=name)
        # Drake keeps effort limits only on actuators; check the URDF text for every joint.
        assert float(urdf_joints[name].find("limit").get("effort")) == effort, name
        mimic = urdf_joints[name].find("mimic")
        if name in SHEET_MIMICS:
            leader, mult, off = SHEET_MIMICS[name]
            assert (mimic.get("joint"), float(mimic.get("multiplier")), float(mimic.get("offset"))) \
                == (leader, mult, off), name
        else:
            assert mimic is None, name
    base = plant.GetJointByName("base_planar_joint", model)
    assert base.type_name() == "planar" and base.parent_body().name() == "world"
    assert base.child_body().name() == "base_footprint"
    np.testing.assert_allclose(base.velocity_upper_limits(), [0.2, 0.2, 1.0])
    assert plant.GetJointByName("base_footprint_joint", model).type_name() == "weld"
    # One actuator per measured joint, with the sheet's effort limit.
    assert plant.num_actuators() == len(MEASURED_JOINTS)
    for name in MEASURED_JOINTS:
        actuator = plant.GetJointActuatorByName(f"{name}_actuator", model)
        assert actuator.joint().name() == name
        assert actuator.effort_limit() == SHEET_JOINTS[name][9]
    lower, upper, velocity = measured_joint_limits(plant, model)
    for i, name in enumerate(MEASURED_JOINTS):
        assert (lower[i], upper[i], velocity[i]) == SHEET_JOINTS[name][6:9]
    for name in GRIPPER_BODIES + (GRIPPER_FRAME, CAMERA_FRAME):
        assert plant.HasBodyNamed(name, model), name


# ------------------------------------------------------------------------------ (b) sheet FK table
def _R_B(kin, frame):
    return kin.X_AB("base_link", frame).rotation().matrix()


@pytest.mark.parametrize("q, frame, p_expected", [
    (ZERO, "arm_flex_link", (0.141, 0.078, 0.340)),
    (ZERO, "wrist_roll_link", (0.146, 0.078, 0.685)),
    (ZERO, "hand_palm_link", (0.158, 0.078, 0.8255)),
    (ZERO, "head_rgbd_sensor_link", (-0.0598, 0.0220, 0.9672)),
    (NEUTRAL, "hand_palm_link", (0.2865, 0.078, 0.6731)),
    (NEUTRAL, "hand_l_finger_tip_frame", (0.380, 0.080, 0.673)),
    (NEUTRAL, "hand_r_finger_tip_frame", (0.380, 0.076, 0.673)),
    (GO, "hand_palm_link", (0.146, -0.0625, 0.673)),
])
def test_sheet_fk_positions(kin, q, frame, p_expected):
    kin.set_measured(q)
    np.testing.assert_allclose(kin.X_AB("base_link", frame).translation(), p_expected, atol=1e-3)


def test_sheet_fk_orientations_and_heights(kin):
    x, y, z = np.eye(3)
    kin.set_measured(ZERO)
    for frame in ("arm_flex_link", "wrist_roll_link"):
        np.testing.assert_allclose(_R_B(kin, frame), np.eye(3), atol=1e-9)
    R = _R_B(kin, "hand_palm_link")                # palm z = +z_base, palm x = -x_base
    np.testing.assert_allclose([R[:, 2], R[:, 0]], [z, -x], atol=1e-9)
    R = _R_B(kin, "head_rgbd_sensor_link")         # optical z = +x_base, x = -y_base, y = -z_base
    np.testing.assert_allclose([R[:, 2], R[:, 0], R[:, 1]], [x, -y, -z], atol=1e-9)
    q = kin.X_AB("head_tilt_link", "head_rgbd_sensor_link").rotation().ToQuaternion()
    np.testing.assert_allclose(q.wxyz(), [0.5, -0.5, 0.5, -0.5], atol=1e-9)
    # "approx" (wrist_flex -1.57 is not exactly -pi/2): within 1e-3 rad
    kin.set_measured(NEUTRAL)
    R = _R_B(kin, "hand_palm_link")                # palm z = +x_base (forward), palm x = +z_base
    np.testing.assert_allclose([R[:, 2], R[:, 0]], [x, z], atol=1e-3)
    d = kin.X_AB("hand_l_finger_tip_frame", "hand_r_finger_tip_frame").translation()
    assert abs(np.linalg.norm(d) - 0.0044) < 1e-4                     # tips 4.4 mm apart
    kin.set_measured(GO)
    np.testing.assert_allclose(_R_B(kin, "hand_palm_link")[:, 2], -y, atol=1e-3)  # palm z = -y_base
    for lift in (0.0, 0.3, 0.69):                  # camera at (-0.0598, 0.022, 0.9672 + lift / 2)
        q = ZERO.copy()
        q[0] = lift
        kin.set_measured(q)
        np.testing.assert_allclose(kin.X_AB("base_link", CAMERA_FRAME).translation(),
                                   (-0.0598, 0.022, 0.9672 + lift / 2), atol=1e-3)
    q = NEUTRAL.copy()
    q[0] = 0.69
    kin.set_measured(q)                            # neutral + arm_lift 0.69: z 1.3631 / 1.3122
    assert abs(kin.X_AB("base_link", "hand_palm_link").translation()[2] - 1.3631) < 1e-3
    assert abs(kin.X_AB("base_link", CAMERA_FRAME).translation()[2] - 1.3122) < 1e-3


def test_sheet_derived_figures(kin):
    """Section 6's derived figures: head top 1.002 / 1.347 m, palm-to-fingertip 0.094 / 0.049 m."""
    inspector = kin.scene_graph.model_inspector()
    head = kin.plant.GetBodyByName("head_tilt_link", kin.model_instance)
    for lift, top in ((0.0, 1.002), (0.69, 1.347)):
        kin.set_measured(np.array([lift, 0, 0, 0, 0, 0, 0, 0]))
        X_B_head = kin.X_AB("base_link", "head_tilt_link")
        z_max = max(_box_corners(X_B_head @ inspector.GetPoseInFrame(g),
                                 0.5 * np.array([inspector.GetShape(g).width(), inspector.GetShape(g).depth(),
                                                 inspector.GetShape(g).height()]))[:, 2].max()
                    for g in kin.plant.GetCollisionGeometriesForBody(head))
        assert abs(z_max - top) < 1e-3
    for hand_motor, approach in ((0.0, 0.094), (1.2, 0.049)):   # closed / S7's open command
        kin.set_measured(np.r_[NEUTRAL[:HM], hand_motor])
        for tip in ("hand_l_finger_tip_frame", "hand_r_finger_tip_frame"):
            assert abs(kin.X_AB(GRIPPER_FRAME, tip).translation()[2] - approach) < 1e-3


# ------------------------------------------------------------------------------ (c) independent FK
def _rot(axis, angle):
    """Rodrigues rotation matrix about a unit axis."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _T(R=np.eye(3), p=(0, 0, 0)):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def _numpy_fk(q_joint: dict, link: str) -> np.ndarray:
    """4x4 pose of `link` in base_link from the sheet's joint table (URDF: R = Rz(y) Ry(p) Rx(r))."""
    by_child = {v[2]: (k, v) for k, v in SHEET_JOINTS.items()}
    T = np.eye(4)
    while link != "base_link":
        name, (jtype, parent, _, xyz, (r, p, y), axis, *_) = by_child[link]
        T_origin = _T(_rot((0, 0, 1), y) @ _rot((0, 1, 0), p) @ _rot((1, 0, 0), r), xyz)
        if jtype == "revolute":
            T_motion = _T(_rot(axis, q_joint[name]))
        elif jtype == "prismatic":
            T_motion = _T(p=q_joint[name] * np.asarray(axis, float))
        else:
            T_motion = np.eye(4)
        T = T_origin @ T_motion @ T
        link = parent
    return T


def _sheet_couplings(q_measured) -> dict:
    """All joint positions from the 8 measured ones: springs at 0, then the sheet's mimics."""
    q = dict(zip(MEASURED_JOINTS, q_measured))
    q.update({f"hand_{s}_spring_proximal_joint": 0.0 for s in ("l", "r")})
    for name, (leader, mult, off) in SHEET_MIMICS.items():
        q[name] = mult * q[leader] + off
    return q


def test_independent_numpy_fk_matches_drake(kin):
    rng = np.random.default_rng(20240601)
    lower, upper, _ = measured_joint_limits(kin.plant, kin.model_instance)
    frames = ("hand_palm_link", "head_rgbd_sensor_link", "hand_l_finger_tip_frame",
              "hand_r_finger_tip_frame")
    for _ in range(200):
        q = rng.uniform(lower, upper)
        kin.set_measured(q)
        q_joint = _sheet_couplings(q)
        for frame in frames:
            T = _numpy_fk(q_joint, frame)
            X = kin.X_AB("base_link", frame)
            assert np.linalg.norm(X.translation() - T[:3, 3]) < 1e-3, (frame, q)
            R_err = X.rotation().matrix().T @ T[:3, :3]
            angle = math.acos(np.clip((np.trace(R_err) - 1) / 2, -1, 1))
            assert angle < 1e-3, (frame, q)


# ------------------------------------------------------------------------------ (d) coupling
def test_coupling_full_positions_and_errors(kin):
    plant, model = kin.plant, kin.model_instance
    coupling = kin.coupling
    q = np.array([0.4, -1.0, 0.5, -0.3, 1.0, 0.2, -0.4, 0.7])
    full = coupling.full_positions(q)
    assert full.shape == (plant.num_positions(),)

    def at(name):
        return full[plant.GetJointByName(name, model).position_start()]

    for name, value in zip(MEASURED_JOINTS, q):
        assert at(name) == value
    assert at("torso_lift_joint") == pytest.approx(0.2)
    for s in ("l", "r"):
        assert at(f"hand_{s}_proximal_joint") == pytest.approx(0.7)
        assert at(f"hand_{s}_distal_joint") == pytest.approx(-0.787)
        assert at(f"hand_{s}_spring_proximal_joint") == 0.0
        assert at(f"hand_{s}_mimic_distal_joint") == 0.0
    base = plant.GetJointByName("base_planar_joint", model).position_start()
    np.testing.assert_array_equal(full[base:base + 3], 0.0)

    with pytest.raises(ValueError, match=r"shape.*\(7,\)"):
        coupling.full_positions(np.zeros(7))
    with pytest.raises(ValueError, match=r"shape.*\(2, 8\)"):
        coupling.full_positions(np.zeros((2, 8)))
    bad = q.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="wrist_flex_joint"):
        coupling.full_positions(bad)
    bad = q.copy()
    bad[1] = 0.03                                   # arm_flex upper limit is 0; slack 0.02
    with pytest.raises(ValueError, match=r"arm_flex_joint position 0\.03 .*by more than 0\.02"):
        coupling.full_positions(bad)
    bad = q.copy()
    bad[HM] = 1.27                                  # upper limit 1.24
    with pytest.raises(ValueError, match="hand_motor_joint"):
        kin.set_measured(bad)
    bad = q.copy()
    bad[0] = -0.006                                 # arm_lift: 5 mm slack below 0
    with pytest.raises(ValueError, match="arm_lift_joint"):
        coupling.full_positions(bad)
    ok = q.copy()
    ok[1] = 5e-7                                    # within the 1e-6 tolerance
    coupling.full_positions(ok)
    # An encoder a little past a limit (the hand closed on nothing, 5 mrad past its stop):
    # clamped to the limit for the kinematics, not a fault.
    lower, upper, _ = measured_joint_limits(kin.plant, kin.model_instance)
    near = q.copy()
    near[HM] = lower[HM] - 0.005
    near[1] = 0.01
    clamped = coupling.check_measured(near)
    assert clamped[HM] == lower[HM] and clamped[1] == 0.0
    np.testing.assert_array_equal(coupling.full_positions(near), coupling.full_positions(clamped))
    kin.set_measured(near)
    assert kin.q_measured[HM] == lower[HM]


def test_coupling_leaves_other_models_alone():
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    other = plant.AddModelInstance("object")
    plant.AddRigidBody("box", other, SpatialInertia.SolidBoxWithMass(0.1, 0.05, 0.05, 0.05))
    hsr = add_hsr(plant)
    plant.Finalize()
    coupling = HsrCoupling(plant, hsr)
    q_full = np.arange(plant.num_positions(), dtype=float)
    out = coupling.full_positions(ZERO, q_full)
    box_q = plant.GetPositionsFromArray(other, out)
    np.testing.assert_array_equal(box_q, plant.GetPositionsFromArray(other, q_full))
    default = coupling.full_positions(ZERO)         # q_full=None: other models at their defaults
    np.testing.assert_array_equal(plant.GetPositionsFromArray(other, default)[:4], [1, 0, 0, 0])
    with pytest.raises(ValueError, match="q_full"):
        coupling.full_positions(ZERO, np.zeros(3))


# ------------------------------------------------------------------------------ (e) add_hsr errors
def test_add_hsr_missing_or_unreadable(tmp_path):
    missing = tmp_path / "nowhere" / "hsr.urdf"
    with pytest.raises(FileNotFoundError, match=re.escape(str(missing))):
        add_hsr(MultibodyPlant(time_step=0.0), missing)
    broken = tmp_path / "broken.urdf"
    broken.write_text("<robot name='x'><link name='a'>")
    with pytest.raises(RuntimeError, match=re.escape(str(broken))):
        add_hsr(MultibodyPlant(time_step=0.0), broken)


# ------------------------------------------------------------------------------ (f) gripper opening
def _pad_gap(kin) -> float:
    """Gap along y_G between the inner faces of the two distal pads (the sheet's pad box 0.040 x
    0.010 x 0.032 at (0.020, +-0.014, 0.025) in hand_{l,r}_distal_link); left is at -y_G."""
    y = {}
    for s, sign in (("l", 1), ("r", -1)):
        X_G_pad = kin.X_AB(GRIPPER_FRAME, f"hand_{s}_distal_link") @ RigidTransform([0.020, sign * 0.014, 0.025])
        y[s] = _box_corners(X_G_pad, np.array([0.020, 0.005, 0.016]))[:, 1]
    return y["r"].min() - y["l"].max()


def test_fingertip_distance_formula_and_width_round_trip(kin):
    for hand_motor in (0.0, 0.2, 0.5, 0.8, 1.0, 1.2, 1.24):
        kin.set_measured(np.r_[NEUTRAL[:HM], hand_motor])
        d = np.linalg.norm(kin.X_AB("hand_l_finger_tip_frame", "hand_r_finger_tip_frame").translation())
        assert abs(d - (0.0044 + 0.14 * math.sin(hand_motor))) < 1e-3, hand_motor
    kin.set_measured(np.r_[NEUTRAL[:HM], 1.2])
    assert abs(np.linalg.norm(kin.X_AB("hand_l_finger_tip_frame", "hand_r_finger_tip_frame")
                              .translation()) - 0.135) < 1e-3    # sheet: 0.135 m at 1.2 rad
    state = kin.X_AB("base_link", "hand_l_distal_link")
    w_lo, w_hi = kin.pad_gap_range()
    calls = []
    gap = kin._pad_gap
    kin._pad_gap = lambda h: calls.append(h) or gap(h)
    for width in (w_lo, 0.001, 0.01, 0.03, 0.06, 0.1, 0.13, w_hi):
        calls.clear()
        hand_motor = kin.hand_motor_for_width(width)
        # Regula falsi: a few evaluations of the gap, not bisection's 60.
        assert len(calls) <= 16, (width, len(calls))
        # the solve leaves the measured state alone
        assert kin.X_AB("base_link", "hand_l_distal_link").IsExactlyEqualTo(state)
        kin.set_measured(np.r_[NEUTRAL[:HM], hand_motor])
        assert abs(_pad_gap(kin) - width) < 1e-9, width
        kin.set_measured(np.r_[NEUTRAL[:HM], 1.2])
    del kin._pad_gap
    for width in (0.2, -0.01, float("nan")):
        with pytest.raises(ValueError, match=r"width_m = .*achievable") as info:
            kin.hand_motor_for_width(width)
        assert str(width) in str(info.value)


# ------------------------------------------------------------------------------ (g) gripper boxes
def test_gripper_boxes_follow_hand_motor(kin):
    kin.set_measured(np.r_[NEUTRAL[:HM], 0.0])
    closed = kin.gripper_boxes_G()
    gap_closed = _pad_gap(kin)
    assert len(closed) == 1 + 2 * 3       # palm + per finger: spring_proximal, distal pad, distal body
    kin.set_measured(np.r_[GO[:HM], 1.0])   # another arm pose: the G-frame boxes must not care
    opened = kin.gripper_boxes_G()
    gap_open = _pad_gap(kin)
    palm = [(Xc, hc, Xo, ho) for (Xc, hc), (Xo, ho) in zip(closed, opened)
            if np.allclose(Xc.translation()[:2], 0)]
    assert len(palm) == 1
    Xc, hc, Xo, ho = palm[0]
    assert Xc.IsNearlyEqualTo(Xo, 1e-12) and np.array_equal(hc, ho)
    np.testing.assert_allclose(hc, [0.018, 0.030, 0.024])
    np.testing.assert_allclose(Xc.translation(), [0, 0, -0.024], atol=1e-12)
    moved = [np.linalg.norm(Xo.translation() - Xc.translation())
             for (Xc, _), (Xo, _) in zip(closed, opened)]
    assert sorted(moved)[0] < 1e-12 and sorted(moved)[1] > 0.01
    assert gap_open > gap_closed + 0.1
    # the returned boxes include the pads: each pad's corners appear among them
    for s, sign in (("l", 1), ("r", -1)):
        X_G_pad = kin.X_AB(GRIPPER_FRAME, f"hand_{s}_distal_link") @ RigidTransform([0.020, sign * 0.014, 0.025])
        assert any(X.IsNearlyEqualTo(X_G_pad, 1e-12) and np.allclose(h, [0.020, 0.005, 0.016])
                   for X, h in opened), s


# ------------------------------------------------------------------------------ (h) camera vs head
def _outside_frustum(corners_C: np.ndarray) -> bool:
    """True when a convex box (corners in the camera frame C) cannot be seen: entirely behind the
    lens, or entirely beyond one side plane of the 640x480, 60 deg horizontal-FOV frustum."""
    tx = math.tan(math.radians(30))
    ty = tx * 480 / 640
    x, y, z = corners_C.T
    return bool(np.all(z < 0) or np.all(x > tx * z) or np.all(x < -tx * z)
                or np.all(y > ty * z) or np.all(y < -ty * z))


def test_head_camera_cannot_see_the_head(kin):
    inspector = kin.scene_graph.model_inspector()
    plant, model = kin.plant, kin.model_instance

    def boxes(body_name):
        body = plant.GetBodyByName(body_name, model)
        ids = plant.GetCollisionGeometriesForBody(body) + plant.GetVisualGeometriesForBody(body)
        for g in ids:
            s = inspector.GetShape(g)
            yield body_name, inspector.GetPoseInFrame(g), 0.5 * np.array([s.width(), s.depth(), s.height()])

    for tilt in np.linspace(-1.57, 0.52, 8):
        kin.set_measured(np.array([0.2, 0, 0, 0, 0, 0, tilt, 0]))
        for name, X_body_box, half in [*boxes("head_tilt_link"), *boxes(CAMERA_FRAME),
                                       *boxes("head_pan_link")]:
            corners_C = _box_corners(kin.X_AB(CAMERA_FRAME, name) @ X_body_box, half)
            assert _outside_frustum(corners_C), (name, tilt)
