"""Clearing a cluttered pile (the paper's Section 4.2): the pile scenario's config, building and
settling the pile in the dynamic station, perceiving it from the head camera, and grasp
candidates on the topmost object."""
