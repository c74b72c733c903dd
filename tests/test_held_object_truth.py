"""HeldObjectTruth (the simulation's cheat port: which object is in the hand) on hand-set
body poses and contact results: with the contact results connected, an object is held only
when it touches a link of each finger; a neighbour whose origin is near the grasp centre is
not held because it is near (pile seed 45 at 2264bd7: a miss checked with the hand down in the
pile named the pyramid beside it as held). Two objects lifted together, each against one
finger, are both squeezed (``squeezed_objects``; pile seed 54 at b31e5fb). Without contact
results, the nearest origin within HELD_RADIUS_M is."""

import numpy as np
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
    # Each against one finger but not touching each other; or both against the same finger.
    assert squeezed_objects({0: {"l"}, 1: {"r"}}, set(), set()) == set()
    assert squeezed_objects({0: {"l"}, 1: {"l"}}, {pair((0, 1))}, set()) == set()
    assert squeezed_objects({}, set(), set()) == set()
