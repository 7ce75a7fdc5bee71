"""Joint states from ROS bags: ROS 1 ``.bag``, ROS 2 bag directories, ``.mcap`` and ``.db3``.

Reads ``sensor_msgs/msg/JointState`` on one topic through the ``rosbags`` package (no ROS
installation). ``effort`` is the joint torque; a JointState does not say of which kind, so
the JointLog's ``torque_kind`` is None unless the caller states it (the replay then takes the
setup's). Columns follow the joint names in order of first appearance; a message that
lacks a joint, or whose velocity or effort array is empty, leaves NaN in its row (the
replay drops such samples, so that each estimator tick takes the newest complete one before
it) and the JointLog's warnings say how many.

Time: the header stamp, unless every stamp is zero (publishers that never set it), in which
case the bag's record time is used, with a warning.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.typesys import Stores, get_typestore

from drake_inhand.logs.joint_log import JointLog, monotonic_samples

JOINT_STATE = "sensor_msgs/msg/JointState"
DEFAULT_TOPIC = "/joint_states"


def is_ros_bag(path: Path) -> bool:
    """A ROS 1 bag, a ROS 2 bag directory or a single ROS 2 storage file."""
    return (path.suffix in (".bag", ".mcap", ".db3")
            or (path.is_dir() and (path / "metadata.yaml").exists()))


def load_joint_state_bag(path, topic: str = DEFAULT_TOPIC, torque_kind: str | None = None
                         ) -> JointLog:
    """The JointState messages on ``topic`` as a JointLog (``effort`` taken as torque of kind
    ``torque_kind``; None: not stated).

    Raises ValueError naming the file for a file rosbags cannot read, a missing topic (the
    error lists the topics present) or a topic of another message type.
    """
    path = Path(path)
    source = f"{path}, topic {topic}"
    if not path.exists():
        raise FileNotFoundError(f"{path}: ROS bag does not exist")
    try:
        # ROS 1 bags carry their message definitions; ROS 2 bags may not.
        with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            connections = [c for c in reader.connections if c.topic == topic]
            if not connections:
                present = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
                raise ValueError(f"{path}: no topic {topic!r}; the bag has: "
                                 f"{', '.join(present) or 'no topics'}")
            types = {c.msgtype for c in connections}
            if types != {JOINT_STATE}:
                raise ValueError(f"{source}: message type {', '.join(sorted(types))}; "
                                 f"expected {JOINT_STATE}")
            messages = [(record_time, reader.deserialize(raw, connection.msgtype))
                        for connection, record_time, raw in reader.messages(connections)]
    except AnyReaderError as error:
        raise ValueError(f"{path}: cannot be read as a ROS bag: {error}") from error
    if not messages:
        raise ValueError(f"{source}: the topic has no messages")
    return _joint_log(source, messages, torque_kind)


def _joint_log(source: str, messages: list, torque_kind: str | None) -> JointLog:
    names: list[str] = []
    for _, message in messages:
        names += [name for name in message.name if name not in names]
    if not names:
        raise ValueError(f"{source}: no message names its joints (JointState.name is empty)")
    column = {name: j for j, name in enumerate(names)}
    n, m = len(messages), len(names)
    arrays = {field: np.full((n, m), np.nan) for field in ("position", "velocity", "effort")}
    empty = {field: 0 for field in arrays}
    malformed, joint_sets = [], []
    stamps, record = np.empty(n, np.int64), np.empty(n, np.int64)  # ns
    for k, (record_time, message) in enumerate(messages):
        if len(set(message.name)) != len(message.name):
            twice = sorted({name for name in message.name if list(message.name).count(name) > 1})
            raise ValueError(f"{source}: message {k} names {', '.join(twice)} more than once; "
                             f"each joint must appear once")
        stamps[k] = message.header.stamp.sec * 10**9 + message.header.stamp.nanosec
        record[k] = record_time
        columns = [column[name] for name in message.name]
        if not joint_sets or joint_sets[-1][1] != tuple(message.name):
            joint_sets.append((k, tuple(message.name)))
        for field, array in arrays.items():
            values = np.asarray(getattr(message, field), dtype=float)
            if len(values) == 0:
                empty[field] += 1
            elif len(values) != len(columns):
                malformed.append((k, field, len(values), len(columns)))
            else:
                array[k, columns] = values
    warnings = []
    if len(joint_sets) > 1:
        k, joints = joint_sets[1]
        before = joint_sets[0][1]
        missing = [name for name in before if name not in joints]
        warnings.append(
            f"{source}: the joint set changes {len(joint_sets) - 1} time(s) (first at message "
            f"{k}: {len(before)} -> {len(joints)} joints"
            + (f", without {', '.join(missing)}" if missing else "")
            + "); a sample without every model joint is dropped from the replay")
    if malformed:
        k, field, got, want = malformed[0]
        warnings.append(f"{source}: {len(malformed)} arrays have the wrong length (first: "
                        f"message {k}, {field} has {got} values for {want} names); those "
                        f"values are NaN and the replay drops their samples")
    if empty["position"] == n:
        raise ValueError(f"{source}: no message has position values (JointState.position is "
                         f"empty in all {n}); joint positions are what the estimator needs first")
    if empty["position"]:
        warnings.append(f"{source}: {empty['position']} of {n} messages have an empty position "
                        f"array; the replay drops their samples")
    fields = {}
    for field, label in (("velocity", "velocities"), ("effort", "torques")):
        if empty[field] == n:
            fields[field] = None
            warnings.append(f"{source}: no message has {field} values (JointState.{field} is "
                            f"empty in all {n}): the log has no {label}")
        else:
            fields[field] = arrays[field]
            if empty[field]:
                warnings.append(f"{source}: {empty[field]} of {n} messages have an empty "
                                f"{field} array; the replay drops their samples")
    if np.all(stamps == 0):
        stamps = record
        warnings.append(f"{source}: every header stamp is zero; using the bag's record times")
    keep, time_warnings = monotonic_samples(stamps, source, "message")
    # Relative to the first kept stamp in integer ns, then seconds: exact to the ns.
    offset = int(stamps[keep][0])
    log = JointLog(source=source, t=(stamps - offset) / 1e9, joint_names=names,
                   q=arrays["position"], v=fields["velocity"], tau=fields["effort"],
                   torque_kind=torque_kind, warnings=warnings, time_offset=offset / 1e9)
    log = log.rows(keep)
    log.warnings += time_warnings
    return log
