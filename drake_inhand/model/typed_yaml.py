"""Loading YAML files into dataclasses with Drake's ``yaml_load_typed``, with errors that
name the file and the field (Drake's own message names neither)."""

from __future__ import annotations

import dataclasses as dc
import typing
from pathlib import Path

from pydrake.common.yaml import yaml_dump, yaml_load, yaml_load_typed


def load_typed(schema, path: Path, error_type: type[Exception]):
    """``path`` loaded as ``schema`` (a dataclass), its defaults for absent keys; raises
    ``error_type`` naming the file and the first key the loader refuses."""
    try:
        return yaml_load_typed(schema=schema, filename=str(path), defaults=schema())
    except (RuntimeError, ValueError, TypeError) as error:
        field = find_bad_field(schema, _load_untyped(path))
        at = f"field '{field}': " if field else ""
        raise error_type(f"{path}: {at}{error}") from error


def _load_untyped(path: Path):
    try:
        return yaml_load(filename=str(path), private=True)
    except Exception:  # noqa: BLE001 - only used to locate an error already being raised
        return None


def find_bad_field(schema, data, prefix: str = "") -> str | None:
    """The dotted path of the first key the typed loader refuses."""
    if not isinstance(data, dict) or not dc.is_dataclass(schema):
        return None
    hints = typing.get_type_hints(schema)
    for key, value in data.items():
        try:
            yaml_load_typed(schema=schema, data=yaml_dump({key: value}), defaults=schema())
        except Exception:  # noqa: BLE001 - any refusal marks this key
            return find_bad_field(hints.get(key), value, f"{prefix}{key}.") or f"{prefix}{key}"
    return None
