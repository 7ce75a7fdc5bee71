"""Joint states from Drake LCM logs: ``lcmt_allegro_status`` on one channel.

Read with the PyPI ``lcm`` package's ``EventLog`` and Drake's own ``lcmt_allegro_status``
type. The message has no joint names: columns are indices "0", "1", …, in the order of
Drake's Allegro driver (index, middle, ring finger, thumb; 4 joints each). Torque is
``joint_torque_commanded``; the message does not state its kind, so the JointLog's
``torque_kind`` is None and the replay takes the setup's (a driver's commanded torque is
actuator torque, what the shipped setups say). Velocity is ``joint_velocity_estimated``.
Time is ``utime`` unless it is zero everywhere, then the log's receive time, with a warning.
"""

from __future__ import annotations

import struct
from pathlib import Path

import lcm
import numpy as np
from drake import lcmt_allegro_status

from drake_inhand.logs.joint_log import JointLog, monotonic_samples

DEFAULT_CHANNEL = "ALLEGRO_STATUS"
# An LCM log event starts with this sync word, then event number, time, channel and data.
SYNC_WORD = bytes.fromhex("eda1da01")
EVENT_HEADER_BYTES = 4 + 8 + 8 + 4 + 4


def is_lcm_log(path: Path) -> bool:
    try:
        with open(path, "rb") as file:
            return file.read(4) == SYNC_WORD
    except OSError:
        return False


def load_allegro_lcm_log(path, channel: str = DEFAULT_CHANNEL) -> JointLog:
    """The ``lcmt_allegro_status`` messages on ``channel`` as a JointLog (torque kind not
    stated: None).

    Raises ValueError naming the file for a file that is not an LCM log, a missing channel
    (the error lists the channels present) or messages that do not decode. A log cut off in
    its last event replays the complete events, with a warning.
    """
    path = Path(path)
    source = f"{path}, channel {channel}"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: LCM log does not exist")
    if not is_lcm_log(path):
        raise ValueError(f"{path}: not an LCM log (it does not start with the LCM sync word "
                         f"{SYNC_WORD.hex()})")
    events, channels, consumed = [], {}, 0
    log = lcm.EventLog(str(path), "r")
    try:
        for event in log:
            consumed += EVENT_HEADER_BYTES + len(event.channel.encode()) + len(event.data)
            channels[event.channel] = channels.get(event.channel, 0) + 1
            if event.channel == channel:
                events.append(event)
        size = log.size()
    finally:
        log.close()
    warnings = []
    if consumed < size:
        with open(path, "rb") as file:
            file.seek(consumed)
            rest = file.read()
        # More event starts in what could not be read: damage inside, not a cut-off end.
        starts = rest.count(SYNC_WORD, 1)
        what = (f"is damaged after event {sum(channels.values())}: the {len(rest)} bytes "
                f"after it, which hold {starts} more event starts, cannot be read and are "
                f"lost" if starts else
                f"was cut off: its last {len(rest)} bytes do not form a complete event")
        warnings.append(f"{path}: the log {what}; replaying the {len(events)} events on "
                        f"{channel} before them")
    if not events:
        present = ", ".join(f"{name} ({count} events)" for name, count in sorted(channels.items()))
        raise ValueError(f"{path}: no channel {channel!r}; the log has: "
                         f"{present or 'no events'}")
    messages = []
    for k, event in enumerate(events):
        try:
            messages.append((event.timestamp, lcmt_allegro_status.decode(event.data)))
        except (ValueError, struct.error) as error:  # wrong type, or cut short
            raise ValueError(f"{source}: message {k} is not an lcmt_allegro_status "
                             f"({error})") from error
    return _joint_log(source, messages, warnings)


def _joint_log(source: str, messages: list, warnings: list[str]) -> JointLog:
    counts = [message.num_joints for _, message in messages]
    m = max(counts)
    n = len(messages)
    fields = {"q": "joint_position_measured", "v": "joint_velocity_estimated",
              "tau": "joint_torque_commanded"}
    arrays = {key: np.full((n, m), np.nan) for key in fields}
    empty = {key: 0 for key in fields}
    for k, (_, message) in enumerate(messages):
        for key, field in fields.items():
            values = np.asarray(getattr(message, field), dtype=float)
            if len(values) == 0:
                empty[key] += 1
            else:
                arrays[key][k, :len(values)] = values
    changes = [k for k in range(1, n) if counts[k] != counts[k - 1]]
    if changes:
        k = changes[0]
        warnings.append(f"{source}: num_joints changes {len(changes)} time(s) (first at "
                        f"message {k}: {counts[k - 1]} -> {counts[k]}); a sample without every "
                        f"model joint is dropped from the replay")
    if empty["q"] == n:
        raise ValueError(f"{source}: no message has joint_position_measured values")
    if empty["q"]:
        warnings.append(f"{source}: {empty['q']} of {n} messages have an empty "
                        f"joint_position_measured; the replay drops their samples")
    for key, label in (("v", "velocities"), ("tau", "torques")):
        if empty[key] == n:
            arrays[key] = None
            warnings.append(f"{source}: no message has {fields[key]} values: the log has no "
                            f"{label}")
        elif empty[key]:
            warnings.append(f"{source}: {empty[key]} of {n} messages have an empty "
                            f"{fields[key]}; the replay drops their samples")
    utime = np.array([message.utime for _, message in messages], dtype=np.int64)  # µs
    if np.all(utime == 0):
        utime = np.array([timestamp for timestamp, _ in messages], dtype=np.int64)
        warnings.append(f"{source}: every utime is zero; using the log's receive times")
    keep, time_warnings = monotonic_samples(utime, source, "message")
    # Relative to the first kept stamp in integer µs, then seconds: exact to the µs.
    offset = int(utime[keep][0])
    log = JointLog(source=source, t=(utime - offset) / 1e6,
                   joint_names=[str(j) for j in range(m)], q=arrays["q"], v=arrays["v"],
                   tau=arrays["tau"], torque_kind=None, warnings=warnings, indexed=True,
                   time_offset=offset / 1e6)
    log = log.rows(keep)
    log.warnings += time_warnings
    return log
