"""Opens any log the replay reads, by its kind: native ``.npz``, ROS bag, or LCM log."""

from __future__ import annotations

import dataclasses as dc
from pathlib import Path

from drake_inhand.logs import lcm_log, rosbag
from drake_inhand.logs.joint_log import JointLog, from_native
from drake_inhand.logs.native import load_native_log


def log_kind(path: Path) -> str:
    """"native", "rosbag" or "lcm"; ValueError naming the file when it is none of them."""
    if path.suffix == ".npz":
        return "native"
    if rosbag.is_ros_bag(path):
        return "rosbag"
    if path.is_file() and lcm_log.is_lcm_log(path):
        return "lcm"
    if not path.exists():
        raise FileNotFoundError(f"{path}: log does not exist")
    raise ValueError(f"{path}: not a log this replay reads: expected a native .npz log, a ROS "
                     f"bag (.bag, .mcap, .db3 or a ROS 2 bag directory) or an LCM log")


def open_log(path, *, topic: str | None = None, channel: str | None = None,
             torque_kind: str | None = None) -> JointLog:
    """The log at ``path`` as a JointLog.

    ``topic`` is for ROS bags, ``channel`` for LCM logs; giving one to another kind of log is
    an error rather than silently ignored. ``torque_kind`` (None: not given) states what the
    log's torques are, before what the log says: a native log records its kind, a bag or an
    LCM log states none (``torque_kind`` None, and the replay takes the setup's).
    """
    path = Path(path)
    kind = log_kind(path)
    if topic is not None and kind != "rosbag":
        raise ValueError(f"{path}: --topic is for ROS bags; this is a {kind} log")
    if channel is not None and kind != "lcm":
        raise ValueError(f"{path}: --channel is for LCM logs; this is a {kind} log")
    if kind == "native":
        log = from_native(load_native_log(path), str(path))
    elif kind == "rosbag":
        log = rosbag.load_joint_state_bag(path, topic or rosbag.DEFAULT_TOPIC)
    else:
        log = lcm_log.load_allegro_lcm_log(path, channel or lcm_log.DEFAULT_CHANNEL)
    if torque_kind is not None:
        log = dc.replace(log, torque_kind=torque_kind)  # JointLog checks the kind
    return log
