"""Log joints onto model joints: by name where they match, by a YAML joint map otherwise.

A joint map file::

    # log joint (name, or column index 0, 1, … for logs without names) -> model joint
    joints:
      0: joint_0.0
      1: joint_1.0

An index may be written as an integer (``0:``) or a string (``"0":``), which are the same
log joint. Log joints whose names match model joints map by name, and a map's entries add to
(or override) those; every model joint must be covered. A log without names (LCM) and without
a map, with exactly as many joints as the model, takes them in model order, which is Drake's
Allegro driver order for the Allegro model.
"""

import dataclasses as dc
from pathlib import Path

import numpy as np
import yaml

from drake_inhand.inputs.yaml_checks import STRING_OR_INDEX_KEYS, read_yaml
from drake_inhand.logs.joint_log import JointLog


@dc.dataclass
class JointMap:
    # Log joint name (or column index as a string, "0") -> model joint name.
    joints: dict[str, str] = dc.field(default_factory=dict)


# libyaml's loader when PyYAML has it; the text is checked by read_yaml first.
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_SHAPE = ("a 'joints' mapping of log joint (name, or column index 0, 1, …) to model joint, "
          "e.g. 'joints: {0: joint_0.0}'")


def load_joint_map(path) -> JointMap:
    """The joint map in the YAML file ``path``: one field, ``joints``, a mapping of log joint
    (a name, or a column index as an integer >= 0 or a string) to model joint name, each
    model joint at most once; an integer index becomes its string (``0`` is ``"0"``).

    Raises FileNotFoundError for a missing file and ValueError (one line naming the file and
    the line or field) for any other: the checks of ``inputs.yaml_checks.read_yaml``, any
    other field, a ``joints`` that is not a mapping of names, a log joint given twice.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: joint map file does not exist")
    text = read_yaml(path, ValueError, key_tags=STRING_OR_INDEX_KEYS,
                     describe="not a joint map")
    try:
        data = yaml.load(text, Loader=_LOADER)
    except yaml.YAMLError as error:  # a tag the safe loader cannot build, e.g. '!Foo'
        raise ValueError(f"{path}: not a joint map: {' '.join(str(error).split())}") from error

    def fail(detail: str):
        raise ValueError(f"{path}: not a joint map: {detail}; expected {_SHAPE}")

    unknown = [str(key) for key in data if key != "joints"]
    if unknown:
        fail(f"unknown field {', '.join(map(repr, unknown))}")
    entries = data.get("joints", {})
    if not isinstance(entries, dict):
        kind = "a list" if isinstance(entries, list) else repr(entries)
        fail(f"field 'joints' is {kind}")
    joints: dict[str, str] = {}
    for key, target in entries.items():
        if isinstance(key, int) and key < 0:
            fail(f"field 'joints' has the index {key}; a column index is >= 0")
        name = str(key)
        if name in joints:
            fail(f"field 'joints' gives log joint {name!r} twice (as {name} and \"{name}\")")
        if not isinstance(target, str) or not target:
            fail(f"field 'joints.{name}' is {target!r}, not a model joint name")
        joints[name] = target
    targets = list(joints.values())
    duplicates = sorted({name for name in targets if targets.count(name) > 1})
    if duplicates:
        raise ValueError(f"{path}: field 'joints' maps several log joints onto "
                         f"{', '.join(duplicates)}")
    return JointMap(joints)


def _names(names) -> str:
    return ", ".join(names) if names else "(none)"


def map_to_model(log: JointLog, model_joints: list[str], joint_map: JointMap | None = None,
                 where: str = "joint map") -> JointLog:
    """The log with its columns in model joint order and named as the model's joints.

    Raises ValueError when a model joint has no column, listing the model's and the log's
    joint names, or when the map names a joint the log or the model does not have.
    """
    columns = {name: j for j, name in enumerate(log.joint_names)}
    mapped = joint_map is not None and bool(joint_map.joints)
    if mapped:
        unknown_log = [name for name in joint_map.joints if name not in columns]
        unknown_model = [name for name in joint_map.joints.values() if name not in model_joints]
        if unknown_log:
            raise ValueError(f"{where}: maps log joints the log does not have: "
                             f"{_names(unknown_log)}; {log.source} has {_names(log.joint_names)}")
        if unknown_model:
            raise ValueError(f"{where}: maps onto joints the model does not have: "
                             f"{_names(unknown_model)}; the model has {_names(model_joints)}")
    if log.indexed and not mapped and len(log.joint_names) == len(model_joints):
        to_model = {model: j for j, model in enumerate(model_joints)}
    else:
        # Names that match, then the map's entries, which take precedence.
        to_model = {name: columns[name] for name in model_joints if name in columns}
        if mapped:
            to_model |= {model: columns[name] for name, model in joint_map.joints.items()}
    missing = [name for name in model_joints if name not in to_model]
    if missing:
        if mapped:
            hint = f"add them to {where}"
        elif log.indexed:
            hint = "pass a joint map (--joint-map FILE) from the log's indices to model joints"
        else:
            hint = "pass a joint map (--joint-map FILE) to say which is which"
        raise ValueError(
            f"{log.source}: the log's joints do not cover the model's: missing "
            f"{_names(missing)}. Model joints: {_names(model_joints)}. Log joints: "
            f"{_names(log.joint_names)}. {hint[0].upper()}{hint[1:]}")
    order = np.array([to_model[name] for name in model_joints])

    def pick(array):
        return None if array is None else array[:, order]
    return dc.replace(log, joint_names=list(model_joints), q=pick(log.q), v=pick(log.v),
                      tau=pick(log.tau), warnings=list(log.warnings), indexed=False)
