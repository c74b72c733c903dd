"""kiip_drake: Kinematically-Informed Interactive Perception (KIIP) on a Toyota HSR, in Drake.

The robot turns a grasped object through a sequence of wrist poses in front of its head depth
camera and uses its own forward kinematics to put every depth point into the gripper frame; the
views sum to a 30x30x30 occupancy grid that a small 3D CNN classifies.
"""

__version__ = "0.1.0"
