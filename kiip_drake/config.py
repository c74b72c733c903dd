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


def _expected_type(schema, key) -> str:
    hints = typing.get_type_hints(schema)
    hint = hints.get(key)
    return getattr(hint, "__name__", str(hint))


def load_typed(schema, *, path: str | Path | None = None, data: str | None = None,
               defaults=None):
    """Loads ``schema`` (a dataclass type) from a YAML ``path`` or ``data`` string.

    Unknown keys, malformed YAML and values of the wrong type raise ``ConfigError`` with the
    source, the key and what was expected. ``defaults`` (an instance) is the base that YAML keys
    are merged into; otherwise the dataclass defaults are used. If the loaded object has a
    ``validate()`` method it is called, and its ValueError becomes a ConfigError too.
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
        raw = yaml.safe_load(data)
    except yaml.YAMLError as e:
        raise ConfigError(f"{source}: malformed YAML: {e}") from e
    if raw is None:
        raw = {}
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
                yaml_load_typed(schema=schema, data=yaml.safe_dump({key: value}), defaults=base)
            except Exception as e_key:  # noqa: BLE001
                raise ConfigError(
                    f"{source}: key '{key}' has value {value!r}, expected "
                    f"{_expected_type(schema, key)}: {e_key}") from e
        raise ConfigError(f"{source}: {e}") from e
    if hasattr(result, "validate"):
        try:
            result.validate()
        except ValueError as e:
            raise ConfigError(f"{source}: {e}") from e
    return result
