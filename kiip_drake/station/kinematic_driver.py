"""KinematicJointDriver: the arm of the kinematic-fidelity simulation."""

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from kiip_drake.systems.joint_state import NUM_BODY, NUM_MEASURED, STATE_SIZE


class KinematicJointDriver(LeafSystem):
    """Moves the 8 measured joints towards their commanded positions at no more than their
    velocity limits, as a position-controlled arm with perfect tracking would.

    .. pydrake_system::

        name: KinematicJointDriver
        input_ports:
        - body_position_commanded
        - hand_position_commanded
        output_ports:
        - state_measured
        - plant_positions

    Every ``period_s`` each joint steps towards its command by at most ``velocity_limits * period_s``
    and its velocity is that step over the period; commands are clipped to the position limits.
    ``state_measured`` is [q, v, stamp] with the stamp of the last update. ``plant_positions``
    expands q into the simulation plant's full position vector with the HSR's joint couplings
    (``robot.HsrCoupling``), for MultibodyPositionToGeometryPose. A NaN command raises
    ValueError naming the joint.
    """

    def __init__(self, coupling, *, lower, upper, velocity_limits, initial_q, period_s=0.01,
                 joint_names=None):
        super().__init__()
        self._coupling = coupling
        self._lower, self._upper = np.asarray(lower, float), np.asarray(upper, float)
        self._vmax = np.asarray(velocity_limits, float)
        self._period = float(period_s)
        self._names = joint_names or [f"joint {i}" for i in range(NUM_MEASURED)]
        q0 = np.asarray(initial_q, float)
        if q0.shape != (NUM_MEASURED,):
            raise ValueError(f"initial_q has shape {q0.shape}, expected ({NUM_MEASURED},)")
        self.body_command_input = self.DeclareVectorInputPort("body_position_commanded", NUM_BODY)
        self.hand_command_input = self.DeclareVectorInputPort("hand_position_commanded", 1)
        self._max_step = self._vmax * self._period
        self._cmd = np.empty(NUM_MEASURED)                  # scratch of _update
        self._x_next = np.empty(2 * NUM_MEASURED + 1)      # scratch of _update
        x0 = np.concatenate([np.clip(q0, self._lower, self._upper), np.zeros(NUM_MEASURED), [0.0]])
        self._xd = self.DeclareDiscreteState(BasicVector(x0))
        self.state_output = self.DeclareStateOutputPort("state_measured", self._xd)
        self.plant_positions_output = self.DeclareVectorOutputPort(
            "plant_positions", coupling.plant.num_positions(), self._calc_positions,
            prerequisites_of_calc={self.discrete_state_ticket(self._xd)})
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)
        assert STATE_SIZE == len(x0)

    def _update(self, context, discrete_state):
        # Runs every period of the whole simulation (~1800 times a scan): np.minimum/maximum
        # instead of np.clip (same values, a third of the call overhead), one output buffer.
        x = context.get_discrete_state(self._xd).get_value()
        q = x[:NUM_MEASURED]
        cmd = self._cmd
        cmd[:NUM_BODY] = self.body_command_input.Eval(context)
        cmd[NUM_BODY:] = self.hand_command_input.Eval(context)
        if not np.isfinite(cmd).all():
            bad = ~np.isfinite(cmd)
            raise ValueError(f"commanded position of {self._names[int(np.argmax(bad))]} is "
                             f"{cmd[bad][0]}")
        np.minimum(np.maximum(cmd, self._lower, out=cmd), self._upper, out=cmd)
        out = self._x_next
        step = np.subtract(cmd, q, out=out[NUM_MEASURED:2 * NUM_MEASURED])
        np.minimum(np.maximum(step, -self._max_step, out=step), self._max_step, out=step)
        np.add(q, step, out=out[:NUM_MEASURED])
        step /= self._period
        out[-1] = context.get_time()
        discrete_state.get_mutable_vector(self._xd).SetFromVector(out)

    def _calc_positions(self, context, output):
        q = context.get_discrete_state(self._xd).get_value()[:NUM_MEASURED]
        output.SetFromVector(self._coupling.full_positions(q))
