"""The scan pose: arm joints from the protocol, head aimed at the crop centre by Drake IK."""

import numpy as np
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import Solve

from kiip_drake.robot import BODY_JOINTS, CAMERA_FRAME, GRIPPER_FRAME

HEAD_PAN, HEAD_TILT = 5, 6  # indices in MEASURED_JOINTS


def aim_head(kinematics, q_measured, target_G, *, cone_half_angle_rad=1e-3):
    """Returns (head_pan, head_tilt) (rad) that put ``target_G`` (a point in the gripper frame,
    m) on the head camera's optical axis, with every other joint held at ``q_measured``.

    Uses Drake's InverseKinematics with a gaze-target constraint on the kinematics plant; all
    joints but the two head joints are pinned by their bounds. Raises RuntimeError naming the
    target when the head cannot look at it within its joint limits.
    """
    plant = kinematics.plant
    q_full = kinematics.coupling.full_positions(np.asarray(q_measured, float))
    ik = InverseKinematics(plant, with_joint_limits=True)
    q = ik.q()
    head_idx = [plant.GetJointByName(n, kinematics.model_instance).position_start()
                for n in BODY_JOINTS[HEAD_PAN:]]
    pinned = [i for i in range(plant.num_positions()) if i not in head_idx]
    prog = ik.get_mutable_prog()
    prog.AddBoundingBoxConstraint(q_full[pinned], q_full[pinned], q[pinned])
    ik.AddGazeTargetConstraint(
        frameA=plant.GetFrameByName(CAMERA_FRAME), p_AS=np.zeros(3), n_A=np.array([0, 0, 1.0]),
        frameB=plant.GetFrameByName(GRIPPER_FRAME), p_BT=np.asarray(target_G, float),
        cone_half_angle=cone_half_angle_rad)
    prog.SetInitialGuess(q, q_full)
    result = Solve(prog)
    if not result.is_success():
        raise RuntimeError(f"the head cannot aim at p_G={list(target_G)} from arm pose "
                           f"{list(np.round(q_measured[:5], 3))} within its joint limits "
                           f"({result.get_solver_id().name()}: {result.get_solution_result()})")
    sol = result.GetSolution(q)
    return float(sol[head_idx[0]]), float(sol[head_idx[1]])


def scan_start_q(protocol, kinematics, hand_motor_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """(q0 (8,), body_targets (P, 7)): the measured-joint start state at the first wrist pose
    and every pose's commanded body joints, with the head aimed at the crop centre at each
    pose. Raises ValueError naming the pose when one is outside the joint limits."""
    poses = protocol.wrist_poses()
    targets = protocol.body_targets()
    digest = protocol.digest()   # once: it dumps the protocol to YAML (~10 ms)
    for i, row in enumerate(targets):
        q = np.r_[row, hand_motor_rad]
        try:
            kinematics.coupling.full_positions(q)
        except ValueError as e:
            raise ValueError(f"wrist pose {i} (roll {poses[i, 0]:.3f} rad, pitch offset "
                             f"{poses[i, 1]:.3f} rad) is outside the joint limits: {e}") from e
        key = (digest, i)
        if key not in _AIM_CACHE:
            _AIM_CACHE[key] = aim_head(kinematics, q, protocol.crop_center_G_m)
        targets[i, HEAD_PAN], targets[i, HEAD_TILT] = _AIM_CACHE[key]
    return np.r_[targets[0], hand_motor_rad], targets


# Head aims depend on the protocol only (the crop centre is fixed in G), not on the object.
_AIM_CACHE: dict = {}
