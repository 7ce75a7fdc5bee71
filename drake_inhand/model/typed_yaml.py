"""Loading the YAML files a user writes (scenarios, setups) into dataclasses with Drake's
``yaml_load_typed``, with errors that name the file and the line or field (Drake's and
PyYAML's own messages name neither, and several are tracebacks).

:func:`load_typed` first runs the checks of ``inputs.yaml_checks.read_yaml`` (size,
encoding, syntax, duplicate keys, ``!!python`` tags, depth, aliases), then loads the checked
text against a schema; :func:`fixed_pose` checks a schema ``Transform`` value before Drake
sees it.
"""

from __future__ import annotations

import dataclasses as dc
import typing
from pathlib import Path

import numpy as np
import yaml
from pydrake.common.schema import Transform
from pydrake.common.yaml import yaml_dump, yaml_load_typed
from pydrake.math import RigidTransform

from drake_inhand.inputs.yaml_checks import one_line, read_yaml

# What Drake's typed loader raises on data it refuses: RuntimeError, ValueError and TypeError
# (wrong types and unknown keys), AssertionError (a list or scalar where a mapping of fields
# is due; AttributeError under python -O), yaml.YAMLError (a document the checks let through
# but its pure-Python parser refuses), RecursionError (deep data).
_LOADER_ERRORS = (RuntimeError, ValueError, TypeError, AssertionError, AttributeError,
                  KeyError, IndexError, yaml.YAMLError, RecursionError)


def load_typed(schema, path: Path, error_type: type[Exception]):
    """``path`` loaded as ``schema`` (a dataclass), its defaults for absent keys, after the
    checks of :func:`read_yaml`; raises ``error_type`` (one line) naming the file and the
    line, or the first key the typed loader refuses."""
    text = read_yaml(path, error_type)
    try:
        return yaml_load_typed(schema=schema, data=text, defaults=schema())
    except _LOADER_ERRORS as error:
        data = _load_untyped(text)
        field = find_bad_field(schema, data)
        at = f"field '{field}': " if field else ""
        if isinstance(error, (AssertionError, AttributeError)) and field:
            detail = _wrong_shape(schema, data, field)
        else:
            detail = one_line(error)
        raise error_type(f"{path}: {at}{detail}") from error


def _wrong_shape(schema, data, field: str) -> str:
    """What the dotted ``field`` of ``schema`` expects and what ``data`` gives there, for the
    errors Drake's loader raises as a bare assertion (a list or scalar for a mapping)."""
    for key in field.split("."):
        schema = typing.get_type_hints(schema).get(key) if dc.is_dataclass(schema) else None
        data = data.get(key) if isinstance(data, dict) else None
    given = _kind(data)
    if typing.get_origin(schema) is list and typing.get_args(schema):
        item = typing.get_args(schema)[0]
        expected = f"a list of {getattr(item, '__name__', item)} mappings"
        bad = [i for i, value in enumerate(data) if not isinstance(value, dict)] \
            if isinstance(data, list) else []
        if bad:
            given += f" whose item {bad[0]} is {_kind(data[bad[0]])}"
    else:
        expected = f"a mapping of {getattr(schema, '__name__', 'its')} fields"
    return f"expected {expected}, got {given}"


def _kind(value) -> str:
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return "a list"
    return f"the value {one_line(repr(value), 60)}"


class _UntypedLoader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):
    """libyaml's safe loader (when PyYAML has it) reading a tagged mapping as Drake's loader
    does, a dict with its tag under ``_tag``: the untyped data in a fraction of the time."""


_UntypedLoader.add_multi_constructor(
    "", lambda loader, tag, node: {**loader.construct_mapping(node), "_tag": tag})


def _load_untyped(text: str):
    try:
        return yaml.load(text, Loader=_UntypedLoader)
    except Exception:  # noqa: BLE001 - only used to locate an error already being raised
        return None


def find_bad_field(schema, data, prefix: str = "") -> str | None:
    """The dotted path of the first key the typed loader refuses in ``data`` (untyped, as
    ``yaml_load`` gives it) loaded as ``schema``; None if it finds none. A key whose value is
    itself a dataclass's mapping is looked into instead of loaded whole (the typed loader
    merges key by key), so that a large value is loaded once, at the deepest level."""
    if not isinstance(data, dict) or not dc.is_dataclass(schema):
        return None
    hints = typing.get_type_hints(schema)
    for key, value in data.items():
        if isinstance(value, dict) and dc.is_dataclass(hints.get(key)):
            nested = find_bad_field(hints[key], value, f"{prefix}{key}.")
            if nested:
                return nested
            continue
        try:
            yaml_load_typed(schema=schema, data=yaml_dump({key: value}), defaults=schema())
        except Exception:  # noqa: BLE001 - any refusal marks this key
            return f"{prefix}{key}"
    return None


# How far RᵀR of a pose's rotation may be from the identity: Rpy and AngleAxis give ~1e-16
# (Drake normalises an AngleAxis axis); a zero axis gives no rotation at all.
ROTATION_TOLERANCE = 1e-9


def fixed_pose(transform: Transform, where: str, field: str,
               error_type: type[Exception]) -> RigidTransform:
    """The pose a schema ``Transform`` field gives, checked before Drake sees it: fixed (no
    distribution; Drake ends the process on one), without a ``base_frame`` (the field's
    frames are in its name), finite, and its rotation a rotation (an ``!AngleAxis`` axis must
    be non-zero). Raises ``error_type`` naming ``where`` and ``field``."""
    def fail(detail: str):
        raise error_type(f"{where}: field '{field}' {detail}")

    if not transform.IsDeterministic():
        fail("must be a fixed pose; distributions (!Uniform, !Gaussian, …) are not supported")
    if transform.base_frame:
        fail(f"has base_frame {transform.base_frame!r}; the frames are the field's name's, "
             f"leave base_frame out")
    translation = np.asarray(transform.translation, dtype=float)
    if not np.all(np.isfinite(translation)):
        fail(f"must be finite: translation is {translation.tolist()}")
    rotation = one_line(repr(transform.rotation.value), 120)
    try:
        X = transform.GetDeterministicValue()
    except RuntimeError as error:
        fail(f"must be finite: rotation {rotation} ({one_line(error, 80)})")
    R = X.rotation().matrix()
    if not np.all(np.isfinite(R)):
        fail(f"must be finite: rotation is {rotation}")
    error = np.abs(R.T @ R - np.eye(3)).max()
    if error > ROTATION_TOLERANCE or np.linalg.det(R) < 0:
        fail(f"has rotation {rotation}, which is not a rotation (RᵀR differs from I by "
             f"{error:.2g}); an !AngleAxis axis must be non-zero")
    return X
