"""The error every object reader raises (spec strings, YAML object files, mesh files).

Its own module so that the readers (``spec``, ``mesh``, ``lego``, ``yaml_object``) can all raise
it without importing one another.
"""


class ObjectSpecError(ValueError):
    """An object spec that cannot be parsed or describes an impossible object."""
