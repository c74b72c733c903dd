"""Objects the robot can hold: primitive specs (and, later, the catalogue)."""
from kiip_drake.objects.spec import ObjectModel, ObjectSpecError, Part, parse_object_spec

__all__ = ["ObjectModel", "ObjectSpecError", "Part", "parse_object_spec"]
