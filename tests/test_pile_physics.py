"""Dynamic station and pile physics: coarse collision geometry, the robot holding still under
PD control, a seeded pile that settles on the table without tunnelling or exploding, the
mimic couplings enforced by SAP, and the pile parked out of the contact simulation in a scan."""

from types import SimpleNamespace

import numpy as np
import pytest
from pydrake.math import RigidTransform

from kiip_drake.objects.catalogue import get_object
from kiip_drake.pile import scene as pscene
from kiip_drake.pile.config import PileConfig
from kiip_drake.protocol import KiipProtocol
from kiip_drake.scenario import Scenario, ScenarioObject, Sim
from kiip_drake.station.dynamic import coarse_collision_parts

LEGO = ["lego/tower@rebuilt", "lego/pyramid@rebuilt", "lego/ell@rebuilt",
        "lego/cross@rebuilt", "lego/bridge@rebuilt"]
SHORT = KiipProtocol(roll_count=3, pitch_poses_deg=[[0.0, 40.0]])


def lego_scenario(n, **pile):
    return Scenario(objects=[ScenarioObject(name=x) for x in LEGO],
                    station=Sim(fidelity="dynamic"), pile=PileConfig(num_objects=n, **pile))


def tower(occupancy):
    return "lego/tower", 0.9, False


def test_coarse_collision_drops_studs_and_merges_bricks():
    tower = coarse_collision_parts(get_object("lego/tower@rebuilt"))
    assert len(tower) == 1 and tower[0].shape == "box"      # 8 bricks -> one box, no studs
    assert np.allclose(sorted(tower[0].dims), [0.016, 0.0162, 0.0384], atol=5e-4)
    for name in LEGO:
        obj = get_object(name)
        parts = coarse_collision_parts(obj)
        assert all(p.shape == "box" for p in parts)
        assert len(parts) <= 3 < len(obj.parts)
        # The coarse boxes fill the bricks (and the 0.2 mm play between them), no studs.
        bodies = sum(p.volume_m3() for p in obj.parts if p.shape == "box")
        assert sum(p.volume_m3() for p in parts) == pytest.approx(bodies, rel=0.08)


@pytest.fixture(scope="module")
def settled_world():
    from kiip_drake.task.episode import TaskWorld
    sc = lego_scenario(5)
    world = TaskWorld(sc, sc.pile, seed=0, protocol=SHORT, classify=tower)
    report = pscene.build_pile(world.simulator, world.station, sc.pile,
                               np.random.default_rng([0, 11]))
    return world, sc.pile, report


def test_pile_settles_on_the_table(settled_world):
    world, pile, report = settled_world
    assert report.settled, "the pile did not come to rest"
    for i in range(len(world.objects)):
        assert pscene.where_is(pile, world.station, world.context, i) == "table"
        # Resting on the table, not sunk into it (tunnelling) or floating.
        assert pscene.object_bottom_z(world.station, world.context, i) > pile.table_height_m - 0.002
    # A pile, not a row: at least one object rests on another.
    tops = [pscene.top_z(world.station, world.context, i) for i in range(5)]
    bottoms = [pscene.object_bottom_z(world.station, world.context, i) for i in range(5)]
    assert max(bottoms) > pile.table_height_m + 0.005


def test_physics_stays_stable_and_the_robot_holds_still(settled_world):
    world, pile, _ = settled_world
    poses0 = [X.translation() for X in world.station.object_poses(world.context)]
    q0 = world.q_measured()
    world.advance(2.0)
    lin, ang = pscene.object_speeds(world.station, world.context)
    assert lin.max() < 0.01 and ang.max() < 0.5, "objects still moving (explosion?)"
    poses1 = [X.translation() for X in world.station.object_poses(world.context)]
    assert max(np.linalg.norm(a - b) for a, b in zip(poses0, poses1)) < 0.003
    assert np.max(np.abs(world.q_measured() - q0)) < 2e-3
    # SAP enforces the URDF's mimic couplings: torso = 0.5 arm_lift, fingers follow the hand.
    plant = world.station.plant
    ctx = plant.GetMyContextFromRoot(world.context)
    j = lambda n: plant.GetJointByName(n).GetOnePosition(ctx)  # noqa: E731
    assert j("torso_lift_joint") == pytest.approx(0.5 * j("arm_lift_joint"), abs=1e-4)
    assert j("hand_l_proximal_joint") == pytest.approx(j("hand_motor_joint"), abs=2e-3)


class _Scripted:
    """The settled world with the planner's scanning flag and the truth's held object set by
    the test (PileParking reads only these of them besides the plant)."""

    def __init__(self, world):
        self._world, self.scanning, self.held = world, False, -1

    def __getattr__(self, name):
        return getattr(self._world, name)

    def status(self):
        return SimpleNamespace(scanning=self.scanning)

    def held_truth(self):
        return self.held


def test_the_pile_is_parked_for_a_scan_and_put_back_when_it_ends_or_the_object_falls(
        settled_world):
    """PileParking: the objects away from the hand leave the contact simulation when a scan
    starts, not the held one; they are back exactly where they rested as soon as the held
    object is 3 cm further from the gripper than it was (it falls: the drop lands on the
    pile), and stay back until that scan's end; the next scan parks them again, and its end
    puts them back."""
    from kiip_drake.task.episode import LEFT_HAND_M, PileParking

    world, _, _ = settled_world
    w = _Scripted(world)
    poses = world.station.object_poses(world.context)
    rested = [X.translation().copy() for X in poses]
    events = []
    parking = PileParking(world, True)
    assert not parking.due(w)
    w.scanning, w.held = True, 2
    assert parking.due(w)
    parking.apply(w, events.append)
    assert parking.active and 2 not in parking.saved and len(parking.saved) == 4
    assert world.systems.observer.parked == set(parking.saved)
    away = [X.translation() for X in world.station.object_poses(world.context)]
    assert all(away[i][2] == 500.0 for i in parking.saved) and away[2][2] < 1.0
    assert not parking.due(w)                         # held where it was: parked on
    # Object 2 moves away from the gripper, by less and then by more than LEFT_HAND_M.
    p_WG = parking._p_WG(world)
    out = (rested[2] - p_WG) / np.linalg.norm(rested[2] - p_WG)
    for step, due in ((0.5 * LEFT_HAND_M, False), (1.5 * LEFT_HAND_M, True)):
        world.put_object(2, RigidTransform(poses[2].rotation(), rested[2] + step * out))
        assert parking.due(w) == due
    parking.apply(w, events.append)
    world.put_object(2, poses[2])
    back = [X.translation() for X in world.station.object_poses(world.context)]
    assert np.allclose(back, rested) and world.systems.observer.parked == set()
    assert events[-1].endswith("(an object left the hand)"), events
    assert not parking.due(w)                         # not parked again in this scan
    w.scanning = False
    assert not parking.due(w)
    w.scanning = True                                 # the next scan
    assert parking.due(w)
    parking.apply(w, events.append)
    w.scanning = False                                # ... ends with the object held
    assert parking.due(w)
    parking.apply(w, events.append)
    assert np.allclose([X.translation() for X in world.station.object_poses(world.context)],
                       rested)
    assert events[-1].endswith("where they rested"), events
    # Disabled: never due.
    assert not PileParking(world, False).due(w)
