"""Typed configuration loading with errors that name the offending key.

Drake's ``yaml_load_typed`` does the loading (maps merge into defaults, lists replace, ``!Tag``
selects a variant). Its own errors for a bad *value* do not say which field held it, so on failure
we retry key by key to find the culprit and re-raise one ``ConfigError`` naming file, key, value
and the expected type.
"""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

import yaml
from pydrake.common.yaml import yaml_load_typed


class ConfigError(ValueError):
    """A configuration file or string that does not match its schema."""


class _Tagged:
    """A YAML node with a ``!Tag`` (a variant choice), kept so a key can be re-dumped as is."""

    def __init__(self, tag, value):
        self.tag, self.value = tag, value

    def __repr__(self):
        return f"{self.tag} {self.value!r}"


class _Loader(yaml.SafeLoader):
    pass


class _Dumper(yaml.SafeDumper):
    pass


def _construct_tagged(loader, suffix, node):
    if isinstance(node, yaml.MappingNode):
        value = loader.construct_mapping(node, deep=True)
    elif isinstance(node, yaml.SequenceNode):
        value = loader.construct_sequence(node, deep=True)
    else:
        value = loader.construct_scalar(node)
    return _Tagged("!" + suffix, value)


def _represent_tagged(dumper, data):
    if isinstance(data.value, dict):
        return dumper.represent_mapping(data.tag, data.value)
    if isinstance(data.value, list):
        return dumper.represent_sequence(data.tag, data.value)
    return dumper.represent_scalar(data.tag, str(data.value))


_Loader.add_multi_constructor("!", _construct_tagged)
_Dumper.add_representer(_Tagged, _represent_tagged)


def _expected_type(schema, key) -> str:
    hints = typing.get_type_hints(schema)
    hint = hints.get(key)
    if typing.get_origin(hint) is not None:  # list[X], Union[...]: show the whole type
        return str(hint).replace("typing.", "").replace("kiip_drake.", "")
    return getattr(hint, "__name__", str(hint))


def load_typed(schema, *, path: str | Path | None = None, data: str | None = None,
               defaults=None, validate: bool = True):
    """Loads ``schema`` (a dataclass type) from a YAML ``path`` or ``data`` string.

    Unknown keys, malformed YAML and values of the wrong type raise ``ConfigError`` with the
    source, the key and what was expected. ``defaults`` (an instance) is the base that YAML keys
    are merged into; otherwise the dataclass defaults are used. If the loaded object has a
    ``validate()`` method it is called (unless ``validate=False``: for a caller that completes
    the object first, e.g. resolves relative paths), and its ValueError becomes a ConfigError.
    """
    if (path is None) == (data is None):
        raise TypeError("load_typed needs exactly one of path= or data=")
    source = str(path) if path is not None else "<string>"
    if path is not None:
        try:
            data = Path(path).read_text()
        except OSError as e:
            raise ConfigError(f"{source}: cannot read the file: {e.strerror}") from e
    try:
        raw = yaml.load(data, Loader=_Loader)  # noqa: S506 -- a SafeLoader subclass
    except yaml.YAMLError as e:
        raise ConfigError(f"{source}: malformed YAML: {e}") from e
    if raw is None:          # an empty file (or only comments): every field at its default
        raw, data = {}, "{}"
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: expected a mapping of {schema.__name__} fields at the top "
                          f"level, got {type(raw).__name__}: {raw!r}")
    field_names = {f.name for f in dataclasses.fields(schema)}
    unknown = sorted(set(raw) - field_names)
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {unknown} for {schema.__name__}; "
                          f"known keys are {sorted(field_names)}")
    base = defaults if defaults is not None else schema()
    try:
        result = yaml_load_typed(schema=schema, data=data, defaults=base)
    except Exception as e:  # noqa: BLE001 -- locate the key, then re-raise with context.
        for key, value in raw.items():
            try:
                yaml_load_typed(schema=schema, data=yaml.dump({key: value}, Dumper=_Dumper),
                                defaults=base)
            except Exception as e_key:  # noqa: BLE001
                raise ConfigError(
                    f"{source}: key '{key}' has value {value!r}, expected "
                    f"{_expected_type(schema, key)}: {e_key}") from e
        raise ConfigError(f"{source}: {e}") from e
    if validate and hasattr(result, "validate"):
        try:
            result.validate()
        except ValueError as e:
            raise ConfigError(f"{source}: {e}") from e
    return result
