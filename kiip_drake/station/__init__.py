"""Station backends. Every backend exports the same ports (see ``STATION_PORTS``), so the
perception systems and the task planner never branch on simulation versus hardware.

The arm and the head are commanded on separate ports, as the HSR has a controller for each
(``/hsrb/arm_trajectory_controller``, ``/hsrb/head_trajectory_controller``); the measured
state of all eight joints comes back on one port (``/hsrb/joint_states``)."""

from pydrake.systems.primitives import Demultiplexer, Multiplexer

# Port names every station exports, with their kinds.
ARM_POSITION_COMMANDED = "arm.position_commanded"     # vector 5: ARM_JOINTS
HEAD_POSITION_COMMANDED = "head.position_commanded"   # vector 2: head pan, head tilt
HAND_POSITION_COMMANDED = "hand.position_commanded"   # vector 1: hand_motor_joint
ARM_STATE_MEASURED = "arm.state_measured"             # vector 17: q(8), v(8), stamp
DEPTH_IMAGE = "head.depth_image_32f"                  # abstract ImageDepth32F, metres
DEPTH_STAMP = "head.depth_stamp"                      # vector 1: s

STATION_PORTS = (ARM_POSITION_COMMANDED, HEAD_POSITION_COMMANDED, HAND_POSITION_COMMANDED,
                 ARM_STATE_MEASURED, DEPTH_IMAGE, DEPTH_STAMP)

# The ports of a station that serves the whole pick-observe-classify task (the dynamic
# simulation today): the omni base, and the gripper's grasp action.
BASE_POSE_COMMANDED = "base.pose_commanded"           # vector 3: x, y (m), yaw (rad) in W
BASE_ODOMETRY = "base.odometry"                       # vector 7: x, y, yaw, vx, vy, wz, stamp
HAND_EFFORT_COMMANDED = "hand.effort_commanded"       # vector 1: grasp effort N*m, 0 = position
HAND_STATE_MEASURED = "hand.state_measured"           # vector 4: q rad, v rad/s, effort N*m, stamp

TASK_PORTS = STATION_PORTS + (BASE_POSE_COMMANDED, BASE_ODOMETRY, HAND_EFFORT_COMMANDED,
                              HAND_STATE_MEASURED)

# Ground truth, exported by simulated stations only. Nothing on the robot's side (the task
# planner, perception, the KIIP systems) may read these: tests/test_task_structure.py walks
# the built task Diagram and fails if one of them feeds such a system.
CHEAT_X_GO = "X_GO"                                   # abstract RigidTransform
CHEAT_LABEL = "object_label"                          # abstract str
TRUTH_BODY_POSES = "truth.body_poses"                 # abstract list of RigidTransform
TRUTH_BODY_VELOCITIES = "truth.body_spatial_velocities"
TRUTH_PLANT_STATE = "truth.plant_state"               # vector: the simulation plant's [q; v]
TRUTH_HELD_OBJECT = "truth.held_object"               # vector 1: index of the squeezed object
QUERY_OBJECT = "query_object"                         # SceneGraph queries (visualisation)

SIM_ONLY_PORTS = (CHEAT_X_GO, CHEAT_LABEL, TRUTH_BODY_POSES, TRUTH_BODY_VELOCITIES,
                  TRUTH_PLANT_STATE, TRUTH_HELD_OBJECT, QUERY_OBJECT)


def export_body_command_inputs(builder, body_input) -> None:
    """Exports ``arm.position_commanded`` (5) and ``head.position_commanded`` (2) of a station
    whose driver takes the 7 body joints on one vector input ``body_input``: a Multiplexer
    puts the two together in BODY_JOINTS order."""
    mux = builder.AddNamedSystem("body_command_mux", Multiplexer([5, 2]))
    builder.Connect(mux.get_output_port(0), body_input)
    builder.ExportInput(mux.get_input_port(0), ARM_POSITION_COMMANDED)
    builder.ExportInput(mux.get_input_port(1), HEAD_POSITION_COMMANDED)


def connect_body_command(builder, body_output, station) -> None:
    """Connects a 7-vector of body joint commands (BODY_JOINTS: arm 5, head 2) to a station's
    ``arm.position_commanded`` and ``head.position_commanded``."""
    demux = builder.AddSystem(Demultiplexer([5, 2]))
    builder.Connect(body_output, demux.get_input_port(0))
    builder.Connect(demux.get_output_port(0), station.GetInputPort(ARM_POSITION_COMMANDED))
    builder.Connect(demux.get_output_port(1), station.GetInputPort(HEAD_POSITION_COMMANDED))
