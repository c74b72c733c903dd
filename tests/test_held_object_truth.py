"""HeldObjectTruth (the simulation's cheat port: which object is in the hand) on hand-set
body poses and contact results: with the contact results connected, an object is held only
when it touches a link of each finger; a neighbour whose origin is near the grasp centre is
not held because it is near (pile seed 45 at 2264bd7: a miss checked with the hand down in the
pile named the pyramid beside it as held). Two objects lifted together, each against one
finger, are both squeezed (``squeezed_objects``; pile seed 54 at b31e5fb). Without contact
results, the nearest origin within HELD_RADIUS_M is."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.multibody.plant import ContactResults, MultibodyPlant
from pydrake.multibody.tree import SpatialInertia

from kiip_drake.station.dynamic import GRASP_CENTER_G, HELD_RADIUS_M, HeldObjectTruth


def truth_and_context(*, contact_results: bool):
    plant = MultibodyPlant(0.0)
    inertia = SpatialInertia.SolidBoxWithMass(0.1, 0.05, 0.05, 0.05)
    names = ["hand_palm_link", "left_finger", "right_finger", "obj0", "obj1"]
    bodies = [plant.AddRigidBody(n, inertia) for n in names]
    plant.Finalize()
    palm, left, right, *objects = bodies
    truth = HeldObjectTruth(plant, palm, objects, ["lego/pyramid", "lego/ell"],
                            finger_bodies=([left], [right]))
    ctx = truth.CreateDefaultContext()
    # The palm at the world origin; obj0's origin 2 cm from the grasp centre, obj1's 30 cm.
    poses = [RigidTransform()] * plant.num_bodies()
    poses[int(objects[0].index())] = RigidTransform(GRASP_CENTER_G + [0.02, 0.0, 0.0])
    poses[int(objects[1].index())] = RigidTransform([0.3, 0.0, 0.0])
    truth.body_poses_input.FixValue(ctx, poses)
    if contact_results:
        truth.contact_results_input.FixValue(ctx, ContactResults())     # no contact at all
    return truth, ctx


def test_an_object_near_the_grasp_centre_touching_no_finger_is_not_held():
    truth, ctx = truth_and_context(contact_results=True)
    assert truth.squeezed(ctx) == set()
    i, X_GO, label = truth.held(ctx)
    assert (i, label) == (-1, "") and X_GO.IsExactlyIdentity()


def test_without_contact_results_the_nearest_origin_within_the_radius_is_held():
    truth, ctx = truth_and_context(contact_results=False)
    i, X_GO, label = truth.held(ctx)
    assert (i, label) == (0, "lego/pyramid")
    assert np.allclose(X_GO.translation(), GRASP_CENTER_G + [0.02, 0.0, 0.0])
    assert 0.02 < HELD_RADIUS_M < 0.3


def test_squeezed_objects_from_hand_made_contacts():
    from kiip_drake.station.dynamic import squeezed_objects

    pair = frozenset
    # One object against both fingers: squeezed, whatever else touches it.
    assert squeezed_objects({0: {"l", "r"}, 1: {"l"}}, {pair((0, 1))}, {1}) == {0}
    # Two lifted together (pile seed 54 at b31e5fb): an ell against the left finger, a tower
    # against the right one, pressed together, resting on nothing: both squeezed.
    assert squeezed_objects({0: {"l"}, 1: {"r"}}, {pair((0, 1))}, set()) == {0, 1}
    # Three in a chain, the middle one touching no finger: the two at the fingers.
    assert squeezed_objects({0: {"l"}, 2: {"r"}}, {pair((0, 1)), pair((1, 2))},
                            set()) == {0, 2}
    # The same with the hand still down in the pile: the neighbours at the fingers' outer
    # faces rest on the table (or the middle one does): none.
    assert squeezed_objects({0: {"l"}, 1: {"r"}}, {pair((0, 1))}, {0, 1}) == set()
    assert squeezed_objects({0: {"l"}, 2: {"r"}}, {pair((0, 1)), pair((1, 2))},
                            {1}) == set()
    # Two beside the fingers, touching each other and both resting on a third object that
    # rests on the table (the hand down in the pile): none.
    assert squeezed_objects({0: {"l"}, 1: {"r"}}, {pair((0, 1)), pair((0, 2)), pair((1, 2))},
                            {2}) == set()
    # Each against one finger but not touching each other; or both against the same finger.
    assert squeezed_objects({0: {"l"}, 1: {"r"}}, set(), set()) == set()
    assert squeezed_objects({0: {"l"}, 1: {"l"}}, {pair((0, 1))}, set()) == set()
    assert squeezed_objects({}, set(), set()) == set()


def _pair_between_fingers(on_table: bool, under_closed_fingers: bool = False,
                          one_wide: bool = False, one_cube_fingers_y=None):
    """Two 2 cm compliant cubes side by side along y, pressed together, the left one against
    a left finger box and the right one against a right finger box (both welded), on a rigid
    table top or in the air; the truth system on the plant's own contact results. With
    ``under_closed_fingers``, the fingers are closed (their boxes 1 mm apart) and pressed down
    on the cubes' tops; with ``one_wide`` as well, one 3 cm wide box instead of the two cubes,
    under both closed fingers. With ``one_cube_fingers_y``, one 2 cm cube between the two
    finger boxes (1 cm thick), their centres at -/+ that y."""
    from pydrake.geometry import (AddCompliantHydroelasticProperties,
                                  AddRigidHydroelasticProperties, Box, ProximityProperties)
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, CoulombFriction
    from pydrake.systems.framework import DiagramBuilder

    from kiip_drake.station.dynamic import collision_geometry_bodies

    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, 0.0)   # continuous: results of the state
    plant.set_contact_model(plant.get_contact_model().kHydroelasticWithFallback)
    friction = CoulombFriction(0.8, 0.8)

    def props(compliant):
        p = ProximityProperties()
        if compliant:
            AddCompliantHydroelasticProperties(0.01, 2e6, p)
        else:
            AddRigidHydroelasticProperties(0.01, p)
        return p

    inertia = SpatialInertia.SolidBoxWithMass(0.02, 0.02, 0.02, 0.02)
    palm = plant.AddRigidBody("hand_palm_link", inertia)
    plant.WeldFrames(plant.world_frame(), palm.body_frame(), RigidTransform([0, 0, 0.3]))
    fingers = []
    y_finger, z_finger = (0.0055, 0.0295) if under_closed_fingers else (0.024, 0.01)
    if one_cube_fingers_y is not None:
        y_finger, one_wide = one_cube_fingers_y, True
    for name, y in (("left", -y_finger), ("right", y_finger)):
        f = plant.AddRigidBody(name, inertia)
        plant.WeldFrames(plant.world_frame(), f.body_frame(),
                         RigidTransform([0, y, z_finger]))
        plant.RegisterCollisionGeometry(f, RigidTransform(), Box(0.02, 0.01, 0.02), name,
                                        props(False))
        fingers.append(f)
    objects = []
    cubes = ((("obj0", 0.0, 0.02 if one_cube_fingers_y else 0.03),) if one_wide
             else (("obj0", -0.0095, 0.02), ("obj1", 0.0095, 0.02)))
    for name, y, width in cubes:
        b = plant.AddRigidBody(name, inertia)
        plant.RegisterCollisionGeometry(b, RigidTransform(), Box(0.02, width, 0.02), name,
                                        props(True))
        objects.append((b, y))
    if on_table:
        plant.RegisterCollisionGeometry(plant.world_body(), RigidTransform([0, 0, -0.0395]),
                                        Box(0.3, 0.3, 0.08), "table", props(False))
    plant.Finalize()
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    pctx = plant.GetMyContextFromRoot(ctx)
    for b, y in objects:
        plant.SetFreeBodyPose(pctx, b, RigidTransform([0, y, 0.01]))
    truth = HeldObjectTruth(plant, palm, [b for b, _ in objects],
                            ["lego/ell", "lego/tower"][:len(objects)],
                            finger_bodies=([fingers[0]], [fingers[1]]),
                            geometry_bodies=collision_geometry_bodies(plant))
    tctx = truth.CreateDefaultContext()
    truth.body_poses_input.FixValue(tctx, plant.get_body_poses_output_port().Eval(pctx))
    results = plant.get_contact_results_output_port().Eval(pctx)
    assert results.num_hydroelastic_contacts() >= (2 if one_wide else 3 + 2 * on_table)
    truth.contact_results_input.FixValue(tctx, results)
    return truth, tctx


def test_two_objects_lifted_together_are_held_and_the_same_on_the_table_are_not():
    # In the air (lifted together, pile seed 54 at b31e5fb): both squeezed, one held.
    truth, ctx = _pair_between_fingers(on_table=False)
    assert truth.squeezed(ctx) == {0, 1}
    assert truth.held(ctx)[0] in (0, 1)
    # Resting on the table (the hand down beside a pile): the table's contacts are seen, so
    # neither is held.
    truth, ctx = _pair_between_fingers(on_table=True)
    assert truth.squeezed(ctx) == set()
    assert truth.held(ctx)[0] == -1


def test_objects_under_closed_fingers_touching_both_are_not_held():
    # The fingers closed over the objects and pressing down on them: each object touches
    # both fingers, but neither finger presses it towards the other, so nothing is squeezed.
    truth, ctx = _pair_between_fingers(on_table=False, under_closed_fingers=True)
    results = truth.contact_results_input.Eval(ctx)
    assert results.num_hydroelastic_contacts() >= 4           # each cube against each finger
    assert truth.squeezed(ctx) == set()
    assert truth.held(ctx)[0] == -1
    # One wide object under both closed fingers, pressed down by each.
    truth, ctx = _pair_between_fingers(on_table=False, under_closed_fingers=True, one_wide=True)
    forces = [np.linalg.norm(truth.contact_results_input.Eval(ctx).hydroelastic_contact_info(k)
                             .F_Ac_W().translational()) for k in range(2)]
    assert min(forces) > 1.0                          # both fingers press on it
    assert truth.squeezed(ctx) == set() and truth.held(ctx)[0] == -1


def test_an_object_the_pads_have_sunk_deep_into_is_not_held(monkeypatch):
    """Pads pressing a 2 cm cube 0.5 mm deep on each side hold it; pads 3 mm apart (sunk 8.5 mm
    into each side of its compliant surface, as pile seed 55's pads into a pyramid's edge at
    hand_motor -0.029 rad) press through it: a rigid brick would squeeze out."""
    from kiip_drake.station.dynamic import SQUEEZE_MIN_GAP_M, squeeze_gap_m

    truth, ctx = _pair_between_fingers(on_table=False, one_cube_fingers_y=0.0145)
    assert truth.squeezed(ctx) == {0} and truth.held(ctx)[0] == 0
    truth, ctx = _pair_between_fingers(on_table=False, one_cube_fingers_y=0.0065)
    assert truth.squeezed(ctx) == set() and truth.held(ctx)[0] == -1
    # It is the gap that rules it out: both fingers press it towards each other.
    import kiip_drake.station.dynamic as dynamic
    monkeypatch.setattr(dynamic, "SQUEEZE_MIN_GAP_M", 0.0)
    assert truth.squeezed(ctx) == {0}
    monkeypatch.undo()
    # The gap is the widest along the closing axis, whatever lies across it.
    y = np.array([0.0, 1.0, 0.0])
    assert squeeze_gap_m([[0.1, -0.002, 0.0]], [[-0.1, 0.001, 0.3]], y) == pytest.approx(0.003)
    gap = squeeze_gap_m([[0, -0.002, 0], [0, -0.006, 0]], [[0, 0.001, 0]], y)
    assert gap == pytest.approx(0.007) and gap > SQUEEZE_MIN_GAP_M


def test_the_closing_direction_comes_from_the_finger_roots_not_their_tips():
    """Each finger's inward direction is from its root (knuckle) link towards the other's:
    the HSR's distal links cross y_G = 0 when the hand closes past -0.78 rad, and a side told
    apart by all its links would flip then."""
    plant = MultibodyPlant(0.0)
    inertia = SpatialInertia.SolidBoxWithMass(0.1, 0.05, 0.05, 0.05)
    names = ["hand_palm_link", "l_root", "l_tip", "r_root", "r_tip", "obj0"]
    palm, l_root, l_tip, r_root, r_tip, obj = [plant.AddRigidBody(n, inertia) for n in names]
    plant.Finalize()
    truth = HeldObjectTruth(plant, palm, [obj], ["lego/ell"],
                            finger_bodies=([l_root, l_tip], [r_root, r_tip]))
    ctx = truth.CreateDefaultContext()
    poses = [RigidTransform()] * plant.num_bodies()
    # Roots at y -/+ 0.0245; the tips crossed well past y = 0.
    for body, y in ((l_root, -0.0245), (r_root, 0.0245), (l_tip, 0.05), (r_tip, -0.05)):
        poses[int(body.index())] = RigidTransform([0.0, y, 0.05])
    truth.body_poses_input.FixValue(ctx, poses)
    d = truth._closing_directions_W(ctx)
    np.testing.assert_allclose(d["l"], [0, 1, 0])
    np.testing.assert_allclose(d["r"], [0, -1, 0])
    with pytest.raises(ValueError, match="no links for the 'r' finger"):
        HeldObjectTruth(plant, palm, [obj], ["lego/ell"], finger_bodies=([l_root], []))
