"""Unit tests of the KIIP systems on hand-computable inputs."""

import numpy as np
import pytest
import torch
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.perception import BaseField, DepthImageToPointCloud, Fields, PointCloud
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource
from pydrake.systems.sensors import PixelType

from kiip_drake.robot import CAMERA_FRAME, GRIPPER_FRAME, MEASURED_JOINTS, HsrKinematics
from kiip_drake.systems.classifier import Classifier
from kiip_drake.systems.crop_window import CropWindow
from kiip_drake.systems.depth_window_to_cloud import DepthWindowToPointCloud
from kiip_drake.systems.gripper_frame_cropper import GripperFrameCropper
from kiip_drake.systems import joint_state
from kiip_drake.systems.joint_state import make_state, split_state
from kiip_drake.systems.voxel_accumulator import VoxelAccumulator, voxel_counts
from kiip_drake.systems.wrist_sequencer import WristSequencer
from kiip_drake.protocol import KiipProtocol
from kiip_drake.station.sim import camera_info_of, head_camera_config
from tests.helpers import SMALL_CAMERA, TimedState, depth_image, simulate

P = KiipProtocol()
Q_SCAN = np.array([0.2, -1.57, -1.57, -1.57, 0.0, -0.28, -0.99, 0.3])


@pytest.fixture(scope="module")
def kin():
    return HsrKinematics()


def cloud_of(p):
    p = np.asarray(p, float).reshape(-1, 3)
    cloud = PointCloud(len(p), Fields(BaseField.kXYZs))
    cloud.mutable_xyzs()[:] = p.T
    return cloud


# --- joint state layout ---

def test_split_state_names_bad_size():
    q, v, t = split_state(make_state(np.arange(8), -np.arange(8), 2.5))
    assert q[3] == 3 and v[3] == -3 and t == 2.5
    with pytest.raises(ValueError, match=r"\(16,\)"):
        split_state(np.zeros(16))


# --- DepthWindowToPointCloud ---

NAN, INF = np.nan, np.inf


def test_window_cloud_hand_computed():
    # SMALL_CAMERA: 8x6, fx = fy = 10, (cx, cy) = (3.5, 2.5). The window [2, 1, 5, 3) holds
    # pixels u = 2..4 of rows v = 1..2; only the three with a depth become points.
    to_cloud = DepthWindowToPointCloud(SMALL_CAMERA)
    ctx = to_cloud.CreateDefaultContext()
    to_cloud.depth_input.FixValue(ctx, depth_image([[1.0, NAN, 2.0], [0.0, INF, 4.0]]))
    to_cloud.roi_input.FixValue(ctx, [2, 1, 5, 3])
    xyz = to_cloud.point_cloud_output_port().Eval(ctx).xyzs()
    # x = z (u - 3.5) / 10, y = z (v - 2.5) / 10, in row-major pixel order.
    np.testing.assert_allclose(xyz.T, [[-0.15, -0.15, 1.0], [0.1, -0.3, 2.0],
                                       [0.2, -0.2, 4.0]], rtol=1e-6)


def test_window_cloud_is_bit_identical_to_drakes(kin):
    info = camera_info_of(head_camera_config())
    rng = np.random.default_rng(7)
    depth = rng.uniform(0.3, 3.0, (480, 640)).astype(np.float32)
    kind = rng.integers(0, 6, depth.shape)
    for code, value in enumerate([0.0, INF, NAN, -0.5], start=1):
        depth[kind == code] = value
    drake = DepthImageToPointCloud(info, PixelType.kDepth32F, 1.0, BaseField.kXYZs)
    drake_ctx = drake.CreateDefaultContext()
    drake.depth_image_input_port().FixValue(drake_ctx, depth_image(depth))
    drake_xyz = drake.point_cloud_output_port().Eval(drake_ctx).xyzs().reshape(3, 480, 640)
    ours = DepthWindowToPointCloud(info)
    # An interior window, one at the image's bottom-right corner, the whole image.
    for u0, v0, u1, v1 in [(250, 190, 397, 331), (600, 440, 640, 480), (0, 0, 640, 480)]:
        window = depth[v0:v1, u0:u1]
        expect = drake_xyz[:, v0:v1, u0:u1].reshape(3, -1)
        expect = expect[:, np.isfinite(expect[2])]
        got = ours.deproject(window, (u0, v0, u1, v1))
        np.testing.assert_array_equal(got.view(np.uint32), expect.view(np.uint32))


def test_window_cloud_of_an_empty_window():
    to_cloud = DepthWindowToPointCloud(SMALL_CAMERA)
    assert to_cloud.deproject(np.zeros((0, 0), np.float32), (3, 2, 3, 2)).shape == (3, 0)


def test_window_cloud_names_a_bad_window():
    to_cloud = DepthWindowToPointCloud(SMALL_CAMERA)
    with pytest.raises(ValueError, match=r"is 3x2, but roi_px \[2, 1, 4, 3\] is 2x2"):
        to_cloud.deproject(np.ones((2, 3), np.float32), (2, 1, 4, 3))
    with pytest.raises(ValueError, match=r"roi_px \[6, 0, 9, 2\] is not a window"):
        to_cloud.deproject(np.ones((2, 3), np.float32), (6, 0, 9, 2))


def test_joint_state_indices_name_their_joints():
    assert joint_state.NUM_MEASURED == len(MEASURED_JOINTS)
    for index, name in ((joint_state.WRIST_FLEX, "wrist_flex_joint"),
                        (joint_state.WRIST_ROLL, "wrist_roll_joint"),
                        (joint_state.HAND, "hand_motor_joint")):
        assert MEASURED_JOINTS[index] == name


# --- GripperFrameCropper ---

def make_cropper(kin):
    return GripperFrameCropper(kin, crop_min_G=P.crop_min_G, crop_max_G=P.crop_max_G,
                               gripper_margin_m=0.004)


def test_cropper_moves_points_into_G_and_crops(kin):
    cropper = make_cropper(kin)
    kin.set_measured(Q_SCAN)
    X_CG = kin.X_AB(CAMERA_FRAME, GRIPPER_FRAME)
    inside_G = np.array([[0.0, 0.0, 0.05], [0.03, -0.04, 0.09]])   # in the crop, off the fingers
    outside_G = np.array([[0.0, 0.0, 0.12], [0.06, 0.0, 0.05], [0.0, 0.0, -0.01]])
    p_C = np.array([X_CG.multiply(p) for p in np.vstack([inside_G, outside_G])])
    p_C = np.vstack([p_C, [np.nan, np.nan, np.nan], [np.inf, 0, np.inf]])  # pixels w/o depth
    ctx = cropper.CreateDefaultContext()
    cropper.cloud_input.FixValue(ctx, cloud_of(p_C))
    cropper.joint_positions_input.FixValue(ctx, Q_SCAN)
    out = cropper.cloud_output.Eval(ctx).xyzs().T
    np.testing.assert_allclose(np.sort(out, 0), np.sort(inside_G, 0), atol=1e-6)  # float32


def test_cropper_removes_points_on_the_fingers(kin):
    cropper = make_cropper(kin)
    kin.set_measured(Q_SCAN)
    (X_GB, half) = kin.gripper_boxes_G()[-1]
    on_finger_G = np.array([X_GB.translation(), X_GB.multiply(half * 0.9)])
    keep = cropper.crop_points(
        np.array([kin.X_AB(CAMERA_FRAME, GRIPPER_FRAME).multiply(p) for p in on_finger_G]).T,
        Q_SCAN)
    in_crop = np.all((on_finger_G >= P.crop_min_G) & (on_finger_G < P.crop_max_G), axis=1)
    assert in_crop.any()  # the test is meaningful only if some finger point is in the crop
    assert len(keep) == 0


def test_cropper_follows_the_measured_finger_angle(kin):
    # A point just inside the left pad's inner face when the hand is nearly closed is off the
    # finger once the hand is open: removal uses the measured hand_motor angle.
    cropper = make_cropper(kin)
    q_closed, q_open = Q_SCAN.copy(), Q_SCAN.copy()
    q_closed[7], q_open[7] = 0.05, 1.0
    kin.set_measured(q_closed)
    X_GB, half = kin.gripper_boxes_G()[-1]
    p_G = X_GB.translation()
    for q, expect in [(q_closed, 0), (q_open, 1)]:
        kin.set_measured(q)
        p_C = kin.X_AB(CAMERA_FRAME, GRIPPER_FRAME).multiply(p_G)
        assert len(cropper.crop_points(p_C.reshape(3, 1), q)) == expect


@pytest.mark.parametrize("hands", [(None,), (0.05, 1.0, 0.05, None)],
                         ids=["scan hand", "one cropper as the hand moves"])
def test_cropper_matches_a_point_by_point_reference(kin, hands):
    # Random points around the gripper (many on the fingers and the palm) against the test
    # written out point by point: in the half-open crop box, outside every grown gripper box.
    # The cropper keeps the boxes of the last hand angle: one cropper, the hand moving between
    # calls (and back), must give each angle's own answer.
    cropper = make_cropper(kin)
    for hand in hands:
        q = Q_SCAN.copy()
        if hand is not None:
            q[7] = hand
        kin.set_measured(q)
        X_CG = kin.X_AB(CAMERA_FRAME, GRIPPER_FRAME)
        rng = np.random.default_rng(3)
        p_G = rng.uniform(np.asarray(P.crop_min_G) - 0.02, np.asarray(P.crop_max_G) + 0.02,
                          (4000, 3))
        boxes = kin.gripper_boxes_G()
        on_box = [X_GB.multiply(rng.uniform(-1.1, 1.1, 3) * half) for X_GB, half in boxes
                  for _ in range(100)]
        p_G = np.vstack([p_G, on_box])
        p_C = X_CG.multiply(p_G.T)
        expect = []
        for p in X_CG.inverse().multiply(p_C).T:
            in_crop = np.all(p >= P.crop_min_G) and np.all(p < P.crop_max_G)
            on_gripper = any(np.all(np.abs(X_GB.inverse().multiply(p)) <= half + 0.004)
                             for X_GB, half in boxes)
            if in_crop and not on_gripper:
                expect.append(p)
        got = cropper.crop_points(p_C, q)
        assert 1000 < len(expect) < len(p_G) - 300    # both the crop and the gripper removed some
        np.testing.assert_allclose(got, np.array(expect), atol=1e-12)


def test_empty_crop_gives_empty_cloud(kin):
    cropper = make_cropper(kin)
    ctx = cropper.CreateDefaultContext()
    cropper.cloud_input.FixValue(ctx, cloud_of(np.full((5, 3), np.nan)))
    cropper.joint_positions_input.FixValue(ctx, Q_SCAN)
    assert cropper.cloud_output.Eval(ctx).size() == 0


def test_cropper_rejects_bad_box(kin):
    with pytest.raises(ValueError, match="min < max"):
        GripperFrameCropper(kin, crop_min_G=[0, 0, 0], crop_max_G=[0.1, 0.1, 0])


# --- CropWindow ---

def test_crop_window_contains_the_projected_crop(kin):
    info = camera_info_of(head_camera_config())
    cw = CropWindow(kin, info, crop_min_G=P.crop_min_G, crop_max_G=P.crop_max_G, margin_px=0)
    u0, v0, u1, v1 = cw.window(Q_SCAN)
    kin.set_measured(Q_SCAN)
    p_C = kin.X_AB(CAMERA_FRAME, GRIPPER_FRAME).multiply(P.crop_center_G_m)
    u = 554.4 * p_C[0] / p_C[2] + 319.5
    v = 554.4 * p_C[1] / p_C[2] + 239.5
    assert u0 < u < u1 and v0 < v < v1
    # A 10 cm cube at ~0.6 m spans at most 10 cm * sqrt(3) * 554.4 / 0.55 m ~ 175 px.
    assert 40 < u1 - u0 < 180 and 40 < v1 - v0 < 180
    ctx = cw.CreateDefaultContext()
    cw.state_input.FixValue(ctx, make_state(Q_SCAN, np.zeros(8), 0.0))
    np.testing.assert_array_equal(cw.roi_output.Eval(ctx), [u0, v0, u1, v1])


def test_crop_window_is_whole_image_when_the_crop_is_behind_the_camera(kin):
    info = camera_info_of(head_camera_config())
    cw = CropWindow(kin, info, crop_min_G=P.crop_min_G, crop_max_G=P.crop_max_G)
    q = Q_SCAN.copy()
    q[5] = 3.1 - 6.28  # head_pan turned to look backwards (-3.18 rad, within limits)
    np.testing.assert_array_equal(cw.window(q), [0, 0, 640, 480])


# --- VoxelAccumulator ---

def test_voxel_counts_hand_computed():
    origin, s = np.array([0.0, 0.0, 0.0]), 0.01
    pts = [[0.005, 0.005, 0.005]] * 3 + [[0.015, 0.005, 0.025], [0.5, 0, 0], [-0.001, 0, 0]]
    c = voxel_counts(np.array(pts), origin, s, 4)
    assert c[0, 0, 0] == 3 and c[1, 0, 2] == 1 and c.sum() == 4 and c.dtype == np.int32
    # Edges: x = 0.04 is past the last voxel [0.03, 0.04); NaN and inf points are dropped; a
    # transposed (3, N) array gives the same counts.
    edge = np.array([[0.0, 0.0, 0.0], [0.0399, 0.0, 0.0], [0.04, 0.0, 0.0],
                     [NAN, 0.0, 0.0], [0.0, INF, 0.0], [0.0, 0.0, -INF]])
    c = voxel_counts(edge, origin, s, 4)
    assert c[0, 0, 0] == 1 and c[3, 0, 0] == 1 and c.sum() == 2
    np.testing.assert_array_equal(voxel_counts(np.ascontiguousarray(edge.T).T, origin, s, 4),
                                  c)


class Trigger(LeafSystem):
    """views_completed stepping through ``values`` at 0.1 s intervals."""

    def __init__(self, values):
        super().__init__()
        self.values = values
        self.DeclareVectorOutputPort(
            "views", 1, lambda c, o: o.SetAtIndex(
                0, self.values[min(int(round(c.get_time() / 0.1)), len(self.values) - 1)]),
            prerequisites_of_calc={self.time_ticket()})


def run_accumulator(values, cloud, until_s):
    b = DiagramBuilder()
    acc = b.AddSystem(VoxelAccumulator(grid_origin_G=[0, 0, 0], voxel_size_m=0.01, grid_size=4,
                                       min_points=2, period_s=0.1))
    trig = b.AddSystem(Trigger(values))
    b.Connect(trig.get_output_port(), acc.views_input)
    b.ExportInput(acc.cloud_input, "cloud")
    b.ExportInput(acc.joint_positions_input, "q")
    b.ExportInput(acc.view_stamp_input, "stamp")
    _, sim = simulate(b, until_s, {"cloud": AbstractValue.Make(cloud), "q": np.arange(8.0),
                                   "stamp": [1.5]})
    return acc, acc.GetMyContextFromRoot(sim.get_context())


def test_accumulator_sums_views_and_thresholds():
    cloud = cloud_of([[0.005, 0.005, 0.005], [0.015, 0.005, 0.005], [0.015, 0.005, 0.005]])
    # views_completed 0, 1, 1, 2: two integrations of the same cloud.
    acc, ctx = run_accumulator([0, 1, 1, 2], cloud, 0.35)
    counts = acc.counts_output.Eval(ctx)
    assert counts[0, 0, 0] == 2 and counts[1, 0, 0] == 4 and counts.sum() == 6
    occ = acc.occupancy_output.Eval(ctx)
    assert occ.dtype == np.uint8 and occ[0, 0, 0] == 1 and occ[1, 0, 0] == 1 and occ.sum() == 2
    assert acc.views_integrated_output.Eval(ctx)[0] == 2
    log = acc.view_log_output.Eval(ctx)
    assert log[0].num_points == 3 and log[1].stamp_s == 1.5 and log[1].q[7] == 7.0
    # min_points = 2: a single view of [0,0,0] (1 point) is below the threshold.
    acc1, ctx1 = run_accumulator([0, 1], cloud, 0.15)
    assert acc1.occupancy_output.Eval(ctx1)[0, 0, 0] == 0


def test_accumulator_resets_when_the_view_count_goes_back():
    cloud = cloud_of([[0.005, 0.005, 0.005]])
    acc, ctx = run_accumulator([0, 1, 2, 0, 1], cloud, 0.45)
    assert acc.counts_output.Eval(ctx).sum() == 1
    assert acc.views_integrated_output.Eval(ctx)[0] == 1
    acc.ResetGrid(ctx)
    assert acc.counts_output.Eval(ctx).sum() == 0


def test_accumulator_counts_empty_views():
    acc, ctx = run_accumulator([0, 1, 2], cloud_of(np.zeros((0, 3))), 0.25)
    assert acc.empty_views_output.Eval(ctx)[0] == 2


# --- WristSequencer ---

class PerfectArm(LeafSystem):
    """Jumps to the commanded body position each tick (v = 0 afterwards): a settled arm."""

    def __init__(self):
        super().__init__()
        self.cmd = self.DeclareVectorInputPort("cmd", 7)
        self._x = self.DeclareDiscreteState(17)
        self.DeclareStateOutputPort("state", self._x)
        self.DeclarePeriodicDiscreteUpdateEvent(0.01, 0.0, self._update)

    def _update(self, context, xd):
        q = np.r_[self.cmd.Eval(context), 0.0]
        xd.get_mutable_vector(self._x).SetFromVector(make_state(q, np.zeros(8),
                                                                context.get_time()))


class ViewCounter(LeafSystem):
    """Completes a view on every tick during which capture is enabled (like a 1-frame filter)."""

    def __init__(self, period_s=0.05):
        super().__init__()
        self.capture = self.DeclareVectorInputPort("capture", 1)
        self._x = self.DeclareDiscreteState(1)
        self.DeclareStateOutputPort("views", self._x)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)

    def _update(self, context, xd):
        n = context.get_discrete_state(self._x).get_value()[0]
        xd.get_mutable_vector(self._x).SetAtIndex(0, n + (self.capture.Eval(context)[0] > 0.5))


TARGETS = np.array([[0.1 * i, -1.0, 0, -1.0, 0.5 * i, 0, -0.5] for i in range(3)])


def test_sequencer_visits_every_pose_once_and_finishes():
    b = DiagramBuilder()
    seq = b.AddSystem(WristSequencer(TARGETS, settle_time_s=0.05, pose_timeout_s=1.0))
    arm, counter = b.AddSystem(PerfectArm()), b.AddSystem(ViewCounter())
    b.Connect(seq.command_output, arm.cmd)
    b.Connect(arm.get_output_port(), seq.state_input)
    b.Connect(seq.capture_output, counter.capture)
    b.Connect(counter.get_output_port(), seq.views_input)
    diagram = b.Build()
    from pydrake.systems.analysis import Simulator
    sim = Simulator(diagram)
    ctx = seq.GetMyContextFromRoot(sim.get_context())
    seen = []
    for t in np.arange(0.0, 1.0, 0.01):
        sim.AdvanceTo(t)
        seen.append(int(seq.pose_index_output.Eval(ctx)[0]))
    assert seq.done_output.Eval(ctx)[0] == 1.0
    assert seq.fault_output.Eval(ctx) == ""
    assert sorted(set(seen)) == [0, 1, 2]
    assert seen == sorted(seen)  # in order
    counter_ctx = counter.GetMyContextFromRoot(sim.get_context())
    # One view per pose: capture closes as soon as the view count grows.
    assert counter.get_output_port().Eval(counter_ctx)[0] == 3
    np.testing.assert_array_equal(seq.command_output.Eval(ctx), TARGETS[2])


def test_sequencer_waits_for_settling_and_faults_naming_the_joint():
    b = DiagramBuilder()
    seq = b.AddSystem(WristSequencer(TARGETS, pose_timeout_s=0.5,
                                     joint_names=[f"j{i}" for i in range(7)]))
    q_far = TARGETS[0].copy()
    q_far[4] += 0.3  # wrist roll stuck 0.3 rad away
    arm = b.AddSystem(TimedState(np.r_[q_far, 0.0], np.zeros(8)))
    views = b.AddSystem(ConstantVectorSource([0.0]))
    b.Connect(arm.get_output_port(), seq.state_input)
    b.Connect(views.get_output_port(), seq.views_input)
    b.ExportOutput(seq.capture_output, "capture")
    diagram, sim = simulate(b, 0.4)
    ctx = seq.GetMyContextFromRoot(sim.get_context())
    assert seq.capture_output.Eval(ctx)[0] == 0 and seq.phase_name(ctx) == "moving"
    sim.AdvanceTo(0.7)
    assert seq.phase_name(ctx) == "fault" and seq.done_output.Eval(ctx)[0] == 0
    fault = seq.fault_output.Eval(ctx)
    assert "wrist pose 0" in fault and "j4" in fault and "0.3000" in fault


def test_sequencer_faults_when_no_view_arrives():
    b = DiagramBuilder()
    seq = b.AddSystem(WristSequencer(TARGETS, pose_timeout_s=0.3, settle_time_s=0.0))
    arm = b.AddSystem(TimedState(np.r_[TARGETS[0], 0.0], np.zeros(8)))
    views = b.AddSystem(ConstantVectorSource([0.0]))
    b.Connect(arm.get_output_port(), seq.state_input)
    b.Connect(views.get_output_port(), seq.views_input)
    diagram, sim = simulate(b, 0.1)
    ctx = seq.GetMyContextFromRoot(sim.get_context())
    assert seq.capture_output.Eval(ctx)[0] == 1
    sim.AdvanceTo(0.6)
    assert "no depth view" in seq.fault_output.Eval(ctx)


def test_sequencer_rejects_bad_targets():
    with pytest.raises(ValueError, match=r"\(3, 6\)"):
        WristSequencer(np.zeros((3, 6)))


# --- Classifier ---

def shell(kind, offset):
    """A 30^3 grid with the surface of a cube (half edge 7) or a sphere (radius 8)."""
    i, j, k = np.indices((30, 30, 30)) - (15 + np.asarray(offset))[:, None, None, None]
    if kind == "cube":
        d = np.maximum(np.maximum(abs(i), abs(j)), abs(k))
        return (d == 7).astype(np.uint8)
    r = np.sqrt(i * i + j * j + k * k)
    return (abs(r - 8) < 0.7).astype(np.uint8)


def test_classifier_runs_a_trained_module():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    data = [(shell(kind, rng.integers(-3, 4, 3)), label)
            for _ in range(12) for label, kind in enumerate(["cube", "sphere"])]
    module = torch.nn.Sequential(torch.nn.Conv3d(1, 4, 5, stride=3), torch.nn.ReLU(),
                                 torch.nn.Flatten(), torch.nn.Linear(4 * 9 ** 3, 2))
    x = torch.tensor(np.stack([d for d, _ in data])[:, None], dtype=torch.float32)
    y = torch.tensor([lab for _, lab in data])
    opt = torch.optim.Adam(module.parameters(), lr=1e-2)
    for _ in range(40):
        opt.zero_grad()
        torch.nn.functional.cross_entropy(module(x), y).backward()
        opt.step()
    clf = Classifier(module, ["cube", "sphere"])
    ctx = clf.CreateDefaultContext()
    for kind, offset in [("cube", [2, -1, 0]), ("sphere", [-2, 1, 1])]:
        clf.occupancy_input.FixValue(ctx, AbstractValue.Make(shell(kind, offset)))
        assert clf.label_output.Eval(ctx) == kind
        p = clf.probabilities_output.Eval(ctx)
        assert p.sum() == pytest.approx(1.0) and max(p) > 0.5
    clf.occupancy_input.FixValue(ctx, AbstractValue.Make(np.zeros((30, 30, 30), np.uint8)))
    assert clf.label_output.Eval(ctx) == ""
    with pytest.raises(ValueError, match=r"\(20, 20, 20\)"):
        clf.predict(np.zeros((20, 20, 20)))
