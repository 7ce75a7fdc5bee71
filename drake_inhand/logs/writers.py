"""Writes joint logs in third-party formats with those formats' own writers: rosbags' ROS 1
and ROS 2 writers and lcm's EventLog.

Messages are dicts (``joint_state_messages``), so that a caller (a test) can spoil single
ones. Used to convert native logs and by the tests and the replay benchmark.
"""

from __future__ import annotations

from pathlib import Path

import lcm
import numpy as np
from drake import lcmt_allegro_status
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_typestore


def joint_state_messages(t, names, q, v=None, tau=None, start_ns: int = 0):
    """One dict per message: stamp (integer ns: ``start_ns`` + t in ns, as a driver stamps
    them), names and the three arrays (empty when None)."""
    messages = []
    for k in range(len(t)):
        messages.append({
            "stamp": start_ns + int(round(float(t[k]) * 1e9)), "name": list(names),
            "position": np.ascontiguousarray(q[k], float),
            "velocity": np.zeros(0) if v is None else np.ascontiguousarray(v[k], float),
            "effort": np.zeros(0) if tau is None else np.ascontiguousarray(tau[k], float)})
    return messages


def _stamp(nanoseconds: int):
    return divmod(int(nanoseconds), 10**9)


def write_ros1_bag(path: Path, messages, topic="/joint_states", record_times=None,
                   extra_topics=()):
    store = get_typestore(Stores.ROS1_NOETIC)
    types = store.types
    JointState, Header, Time = (types["sensor_msgs/msg/JointState"],
                                types["std_msgs/msg/Header"], types["builtin_interfaces/msg/Time"])
    with Ros1Writer(path) as writer:
        connection = writer.add_connection(topic, JointState.__msgtype__, typestore=store)
        for k, m in enumerate(messages):
            sec, nanosec = _stamp(m["stamp"])
            message = JointState(
                header=Header(seq=k, stamp=Time(sec=sec, nanosec=nanosec), frame_id=""),
                name=m["name"], position=m["position"], velocity=m["velocity"],
                effort=m["effort"])
            # Record times are arrival order, whatever the stamps say.
            when = record_times[k] if record_times is not None else 10**9 + 10**6 * k
            writer.write(connection, when, store.serialize_ros1(message, JointState.__msgtype__))
        String = types["std_msgs/msg/String"]
        for name in extra_topics:
            other = writer.add_connection(name, String.__msgtype__, typestore=store)
            writer.write(other, 1, store.serialize_ros1(String(data="x"), String.__msgtype__))
    return path


def write_ros2_bag(path: Path, messages, topic="/joint_states", storage="mcap"):
    store = get_typestore(Stores.ROS2_HUMBLE)
    types = store.types
    JointState, Header, Time = (types["sensor_msgs/msg/JointState"],
                                types["std_msgs/msg/Header"], types["builtin_interfaces/msg/Time"])
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Ros2Writer(path, version=8, storage_plugin=plugin) as writer:
        connection = writer.add_connection(topic, JointState.__msgtype__, typestore=store)
        for k, m in enumerate(messages):
            sec, nanosec = _stamp(m["stamp"])
            message = JointState(header=Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=""),
                                 name=m["name"], position=m["position"],
                                 velocity=m["velocity"], effort=m["effort"])
            writer.write(connection, 10**9 + 10**6 * k,
                         store.serialize_cdr(message, JointState.__msgtype__))
    return path


def write_allegro_lcm_log(path: Path, t, q, v, tau, channel="ALLEGRO_STATUS",
                          num_joints=None, other_channels=()):
    """``num_joints`` (per message, optional) lets a message carry fewer joints."""
    log = lcm.EventLog(str(path), "w", overwrite=True)
    for k in range(len(t)):
        m = q.shape[1] if num_joints is None else num_joints[k]
        message = lcmt_allegro_status()
        message.utime = int(round(1e6 * t[k]))
        message.num_joints = m
        message.joint_position_measured = list(q[k, :m])
        message.joint_velocity_estimated = list(v[k, :m])
        message.joint_position_commanded = list(q[k, :m])
        message.joint_torque_commanded = list(tau[k, :m])
        log.write_event(int(round(1e6 * t[k])) + 5, channel, message.encode())
    for name in other_channels:
        log.write_event(0, name, b"\x00")
    log.close()
    return path
