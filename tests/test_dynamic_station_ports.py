"""The dynamic station's task ports: the omni base follows base.pose_commanded and
base.odometry reports it; the grasp action (hand.effort_commanded) closes the hand with the
commanded effort and hand.state_measured reports the angle, speed and motor effort; the arm and
head are commanded on separate ports."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from kiip_drake import station as ports
from kiip_drake.pile import scene as pscene
from kiip_drake.pile.config import PileConfig
from kiip_drake.station.dynamic import MakeDynamicStation

Q0 = np.array([0.0, 0.0, -1.57, -1.57, 0.0, 0.0, -0.8, 0.5])


def run(*, base=(0.0, 0.0, 0.0), effort=0.0, hand=0.5, head=(0.0, -0.8), until_s=1.5):
    station = MakeDynamicStation(scene=pscene.make_scene(PileConfig(), []), initial_q=Q0)
    b = DiagramBuilder()
    b.AddSystem(station.diagram)
    for name in (ports.ARM_POSITION_COMMANDED, ports.HEAD_POSITION_COMMANDED,
                 ports.HAND_POSITION_COMMANDED, ports.HAND_EFFORT_COMMANDED,
                 ports.BASE_POSE_COMMANDED):
        b.ExportInput(station.diagram.GetInputPort(name), name)
    d = b.Build()
    sim = Simulator(d)
    ctx = sim.get_mutable_context()
    station.initialize(ctx, q_measured=Q0)
    d.GetInputPort(ports.ARM_POSITION_COMMANDED).FixValue(ctx, Q0[:5])
    d.GetInputPort(ports.HEAD_POSITION_COMMANDED).FixValue(ctx, np.asarray(head, float))
    d.GetInputPort(ports.HAND_POSITION_COMMANDED).FixValue(ctx, [hand])
    d.GetInputPort(ports.HAND_EFFORT_COMMANDED).FixValue(ctx, [effort])
    d.GetInputPort(ports.BASE_POSE_COMMANDED).FixValue(ctx, np.asarray(base, float))
    sim.AdvanceTo(until_s)
    sctx = station.diagram.GetMyContextFromRoot(ctx)
    out = lambda n: np.array(station.diagram.GetOutputPort(n).Eval(sctx))  # noqa: E731
    return station, out


def test_the_base_follows_its_command_and_odometry_reports_it():
    # Backwards and to the right (forwards the robot would run into the table).
    _, out = run(base=(-0.05, -0.04, 0.1), until_s=2.0)
    odo = out(ports.BASE_ODOMETRY)
    assert odo.shape == (7,)
    assert np.allclose(odo[:3], [-0.05, -0.04, 0.1], atol=3e-3), odo
    assert np.all(np.abs(odo[3:6]) < 0.01)               # at rest
    assert 1.9 <= odo[6] <= 2.0                           # stamped within the last 20 ms


def test_the_head_is_commanded_apart_from_the_arm():
    _, out = run(head=(0.3, -0.5), until_s=1.5)
    q = out(ports.ARM_STATE_MEASURED)[:8]
    assert q[5] == pytest.approx(0.3, abs=5e-3) and q[6] == pytest.approx(-0.5, abs=5e-3)
    assert np.allclose(q[:5], Q0[:5], atol=5e-3)


def test_the_grasp_action_closes_the_empty_hand_with_the_commanded_effort():
    station, out = run(effort=0.8, hand=0.5, until_s=1.5)
    hq, hv, effort, stamp = out(ports.HAND_STATE_MEASURED)
    lower = station.coupling.q_lower[7]
    # Nothing between the fingers: they close to the joint limit (not the 0.5 rad position
    # command, which is ignored while the effort is on), stalled there.
    assert hq < 0.0 and hq == pytest.approx(lower, abs=0.05), (hq, lower)
    assert abs(hv) < 0.05
    # The position command alone holds the hand at 0.5 rad.
    _, out = run(effort=0.0, hand=0.5, until_s=1.5)
    assert out(ports.HAND_STATE_MEASURED)[0] == pytest.approx(0.5, abs=0.01)


def test_a_negative_grasp_effort_is_refused_by_name():
    with pytest.raises(Exception, match="hand_effort_commanded is -1.0"):
        run(effort=-1.0, until_s=0.05)
