"""Sleeping objects (station.sleep) on a hand-made scene: two hydroelastic boxes resting on a
rigid-hydroelastic ground (world geometry, as the pile's table is), and a 'finger' box on a
prismatic joint that the test slides towards them. Asleep, a box keeps its pose exactly,
carries no contact, and the weight-cancelling force is -m g at its centre of mass; it wakes
before the finger reaches it, when an awake box is thrown at it, and when the simulation moves
it."""

import numpy as np
import pytest
from pydrake.geometry import (AddCompliantHydroelasticProperties, AddContactMaterial,
                              AddRigidHydroelasticProperties, Box, Cylinder,
                              ProximityProperties)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.plant import (AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig)
from pydrake.multibody.tree import PrismaticJoint, SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from kiip_drake.station.sleep import (ObjectSleep, RobotSolids, SleepConfig,
                                      SleepingObjectForces, _distance_to, _robot_shape)

MASS, SIDE = 0.1, 0.04


def _props(compliant):
    p = ProximityProperties()
    AddContactMaterial(dissipation=5.0, friction=CoulombFriction(0.8, 0.8), properties=p)
    if compliant:
        AddCompliantHydroelasticProperties(resolution_hint=0.01, hydroelastic_modulus=2e6,
                                           properties=p)
    else:
        AddRigidHydroelasticProperties(resolution_hint=0.05, properties=p)
    return p


class Scene:
    def __init__(self):
        b = DiagramBuilder()
        self.plant, self.sg = AddMultibodyPlant(MultibodyPlantConfig(
            time_step=0.002, contact_model="hydroelastic_with_fallback",
            discrete_contact_approximation="lagged"), b)
        plant = self.plant
        plant.RegisterCollisionGeometry(plant.world_body(), RigidTransform([0, 0, -0.05]),
                                        Box(1, 1, 0.1), "ground", _props(False))
        self.boxes = []
        for i in range(2):
            body = plant.AddRigidBody(f"box{i}", SpatialInertia.SolidBoxWithMass(
                MASS, SIDE, SIDE, SIDE))
            plant.RegisterCollisionGeometry(body, RigidTransform(), Box(SIDE, SIDE, SIDE),
                                            f"box{i}", _props(True))
            self.boxes.append(body)
        self.finger = plant.AddRigidBody("finger", SpatialInertia.SolidBoxWithMass(
            0.5, 0.02, 0.02, 0.1))
        plant.RegisterCollisionGeometry(self.finger, RigidTransform([0, 0, 0.06]),
                                        Box(0.02, 0.02, 0.1), "finger", _props(False))
        self.slide = plant.AddJoint(PrismaticJoint(
            "slide", plant.world_frame(), self.finger.body_frame(), [1.0, 0.0, 0.0]))
        plant.Finalize()
        self.forces = b.AddSystem(SleepingObjectForces(plant, self.boxes))
        b.Connect(self.forces.forces_output, plant.get_applied_spatial_force_input_port())
        self.diagram = b.Build()
        self.sim = Simulator(self.diagram)
        self.root = self.sim.get_mutable_context()
        self.ctx = plant.GetMyMutableContextFromRoot(self.root)
        # The boxes 0.2 m apart on the ground; the finger 0.3 m to the left of box 0, 0.06 m
        # up (its bottom 1 cm above the ground).
        for i, body in enumerate(self.boxes):
            plant.SetFreeBodyPose(self.ctx, body, RigidTransform([0.2 * i, 0, SIDE / 2]))
        self.set_finger(-0.3)
        self.sleep = ObjectSleep(plant, self.sg, self.boxes, self.forces, SleepConfig())

    def set_finger(self, x):
        self.slide.set_translation(self.ctx, x)
        self.slide.set_translation_rate(self.ctx, 0.0)   # moved kinematically by the test

    def advance(self, dt, *, drive=True):
        t_end = self.root.get_time() + dt
        while self.root.get_time() < t_end - 1e-9:
            x = self.slide.get_translation(self.ctx)
            self.sim.AdvanceTo(min(t_end, self.root.get_time() + 1.0 / 60))
            self.set_finger(x)
            if drive and self.sleep.due(self.root):
                self.sleep.apply(self.root)

    def pose(self, i):
        return self.plant.EvalBodyPoseInWorld(self.ctx, self.boxes[i])

    def num_contacts(self):
        r = self.plant.get_contact_results_output_port().Eval(self.ctx)
        return r.num_point_pair_contacts() + r.num_hydroelastic_contacts()


@pytest.fixture
def scene():
    s = Scene()
    s.advance(1.0)
    return s


def test_distances_to_a_box_and_a_cylinder_are_exact():
    box = _robot_shape(Box(0.2, 0.4, 0.6))
    X = RigidTransform([1.0, 0.0, 0.0])
    d = _distance_to(box, X, np.array([[1.4, 0.0, 0.0], [1.0, 0.1, 0.1], [1.4, 0.6, 0.0]]))
    np.testing.assert_allclose(d, [0.3, 0.0, np.hypot(0.3, 0.4)])
    cyl = _robot_shape(Cylinder(0.1, 0.4))
    d = _distance_to(cyl, RigidTransform(), np.array([[0.5, 0.0, 0.5], [0.0, 0.05, 0.1]]))
    np.testing.assert_allclose(d, [0.5, 0.0])


def test_robot_solids_give_the_nearest_solids_distance_for_every_point():
    # Two bodies: body 3 with a box and a cylinder, body 7 with a box; posed by hand.
    solids = [(3, RigidTransform([0.1, 0.0, 0.0]), _robot_shape(Box(0.2, 0.4, 0.6))),
              (3, RigidTransform(RollPitchYaw(0.5, 0.0, 0.0), [0.0, 0.3, 0.0]),
               _robot_shape(Cylinder(0.05, 0.2))),
              (7, RigidTransform(), _robot_shape(Box(0.1, 0.1, 0.1)))]
    poses = {3: RigidTransform(RollPitchYaw(0.0, 0.0, 0.7), [1.0, 0.0, 0.0]),
             7: RigidTransform([-1.0, 0.0, 0.5])}
    rng = np.random.default_rng(2)
    p = rng.uniform(-1.5, 1.5, (50, 3))
    per_solid = np.min([_distance_to(shape, poses[b].multiply(X), p)
                        for b, X, shape in solids], axis=0)
    np.testing.assert_allclose(RobotSolids(solids).distances(poses, p), per_solid,
                               rtol=0, atol=1e-12)
    # By hand: 0.05 m above body 7's box top (z 0.55), and inside it.
    np.testing.assert_allclose(RobotSolids(solids[2:]).distances(
        poses, [[-1.0, 0.0, 0.6], [-1.0, 0.01, 0.5]]), [0.05, 0.0], atol=1e-12)
    assert np.all(np.isinf(RobotSolids([]).distances(poses, p)))


def test_the_force_cancels_the_weight_at_the_centre_of_mass():
    s = Scene()
    s.forces.set_sleeping(s.forces.GetMyMutableContextFromRoot(s.root), {1})
    (f,) = s.forces.forces_output.Eval(s.forces.GetMyContextFromRoot(s.root))
    assert f.body_index == s.boxes[1].index()
    np.testing.assert_allclose(f.p_BoBq_B, [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(f.F_Bq_W.translational(), [0, 0, MASS * 9.81])
    np.testing.assert_allclose(f.F_Bq_W.rotational(), [0, 0, 0])


def test_resting_boxes_sleep_keep_their_pose_and_carry_no_contact(scene):
    assert scene.sleep.asleep == {0, 1}
    X0 = [scene.pose(i) for i in range(2)]
    assert scene.num_contacts() == 0
    scene.advance(2.0)
    for i in range(2):
        np.testing.assert_allclose(scene.pose(i).GetAsMatrix4(), X0[i].GetAsMatrix4(),
                                   atol=1e-12)
    assert scene.sleep.profile(scene.root.get_time())["sleep.object_s"] > 3.5


def test_the_finger_wakes_a_box_before_it_touches_it_and_the_box_rests_on_the_ground(scene):
    margin = scene.sleep.config.wake_margin_m
    x = -0.3
    while 0 in scene.sleep.asleep:
        x += 0.002
        scene.set_finger(x)
        scene.advance(1.0 / 60)
        assert x < 0.1, "never woke"
    # The finger's face is at x + 0.01; box 0's bounding sphere reaches -0.02 * sqrt(3).
    gap = (-SIDE / 2 * np.sqrt(3)) - (x + 0.01)
    assert 0.0 < gap <= margin + 0.002, gap
    assert scene.sleep.asleep == {1}
    z = scene.pose(0).translation()[2]
    scene.advance(0.5, drive=False)
    assert scene.num_contacts() >= 1          # box 0 back on the ground
    assert abs(scene.pose(0).translation()[2] - z) < 1e-4   # still resting, not falling


def test_a_box_thrown_at_a_sleeping_one_wakes_it(scene):
    rested = scene.pose(1).translation().copy()
    scene.sleep.wake(scene.root, 0)
    scene.plant.SetFreeBodySpatialVelocity(scene.ctx, scene.boxes[0], SpatialVelocity(
        np.zeros(3), [2.0, 0.0, 0.0]))
    woke = None
    for k in range(20):
        scene.advance(1.0 / 60)
        if woke is None and 1 not in scene.sleep.asleep:
            woke = scene.pose(1).translation().copy()
    # Woken before the impact: box 1 had not moved yet; then it was pushed.
    np.testing.assert_allclose(woke, rested, atol=1e-12)
    assert scene.pose(1).translation()[0] > 0.21


def test_wake_puts_the_weight_and_the_contacts_back(scene):
    scene.sleep.wake_all(scene.root)
    assert scene.sleep.asleep == set()
    assert scene.forces.forces_output.Eval(scene.forces.GetMyContextFromRoot(scene.root)) == []
    scene.advance(0.02, drive=False)
    assert scene.num_contacts() >= 2


@pytest.mark.parametrize("field, value", [("rest_time_s", 0.0), ("wake_margin_m", float("nan")),
                                          ("sleep_hysteresis_m", -0.01)])
def test_bad_settings_are_refused_by_name(field, value):
    import dataclasses as dc
    with pytest.raises(ValueError, match=f"SleepConfig.{field} = "):
        dc.replace(SleepConfig(), **{field: value}).validate()
