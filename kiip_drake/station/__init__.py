"""Station backends. Every backend exports the same ports (see ``STATION_PORTS``), so the
perception systems never branch on simulation versus hardware."""

# Port names every station exports, with their kinds. Simulation also exports the "cheat" ports
# (ground truth), which perception never reads.
ARM_POSITION_COMMANDED = "arm.position_commanded"     # vector 7: BODY_JOINTS
HAND_POSITION_COMMANDED = "hand.position_commanded"   # vector 1: hand_motor_joint
ARM_STATE_MEASURED = "arm.state_measured"             # vector 17: q(8), v(8), stamp
DEPTH_IMAGE = "head.depth_image_32f"                  # abstract ImageDepth32F, metres
DEPTH_STAMP = "head.depth_stamp"                      # vector 1: s
CHEAT_X_GO = "X_GO"                                   # abstract RigidTransform (sim only)
CHEAT_LABEL = "object_label"                          # abstract str (sim only)

STATION_PORTS = (ARM_POSITION_COMMANDED, HAND_POSITION_COMMANDED, ARM_STATE_MEASURED,
                 DEPTH_IMAGE, DEPTH_STAMP)
