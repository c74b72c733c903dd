"""Layout of the ``arm.state_measured`` vector shared by every station backend.

``[q (8), v (8), stamp_s]`` over ``robot.MEASURED_JOINTS`` (7 body joints then hand_motor_joint):
positions in m or rad, velocities in m/s or rad/s, and the time the state was measured (s, on
the same clock as the depth stamps).
"""

import numpy as np

NUM_MEASURED = 8
NUM_BODY = 7
STATE_SIZE = 2 * NUM_MEASURED + 1
WRIST_FLEX = 3  # index of wrist_flex_joint in MEASURED_JOINTS
WRIST_ROLL = 4  # index of wrist_roll_joint in MEASURED_JOINTS
HAND = 7  # index of hand_motor_joint in MEASURED_JOINTS


def split_state(state: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Returns (q, v, stamp_s) of an arm.state_measured vector; raises ValueError on a wrong
    size, naming it."""
    state = np.asarray(state, float)
    if state.shape != (STATE_SIZE,):
        raise ValueError(f"arm.state_measured has shape {state.shape}, expected "
                         f"({STATE_SIZE},) = [q (8), v (8), stamp]")
    return state[:NUM_MEASURED], state[NUM_MEASURED:2 * NUM_MEASURED], float(state[-1])


def make_state(q, v, stamp_s: float) -> np.ndarray:
    return np.concatenate([np.asarray(q, float), np.asarray(v, float), [float(stamp_s)]])
