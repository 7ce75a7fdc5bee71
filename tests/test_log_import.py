"""Importers: ROS 1/ROS 2 bags and LCM logs written by their own libraries, read back, and
every kind of bad input with its message."""

import numpy as np
import pytest
from public_data import public_file

from drake_inhand.logs.joint_log import monotonic_samples
from drake_inhand.logs.joint_map import JointMap, load_joint_map, map_to_model
from drake_inhand.logs.lcm_log import load_allegro_lcm_log
from drake_inhand.logs.open_log import log_kind, open_log
from drake_inhand.logs.rosbag import load_joint_state_bag
from drake_inhand.logs.writers import (
    joint_state_messages,
    write_allegro_lcm_log,
    write_ros1_bag,
    write_ros2_bag,
)

PUBLIC_BAG = "more-dmps_C-Shape-1_joints.bag"
NAMES = [f"joint_{i}.0" for i in range(16)]


@pytest.fixture(scope="module")
def arrays():
    rng = np.random.default_rng(3)
    n = 40
    t = 12.0 + np.arange(n) / 1000.0
    return t, rng.normal(size=(n, 16)), rng.normal(size=(n, 16)), rng.normal(size=(n, 16))


def assert_same(log, arrays, atol_t=1e-9):
    t, q, v, tau = arrays
    np.testing.assert_allclose(log.t + log.time_offset, t, rtol=0, atol=atol_t)
    assert log.t[0] == 0.0 and log.time_offset == pytest.approx(t[0])
    np.testing.assert_array_equal(log.q, q)
    np.testing.assert_array_equal(log.v, v)
    np.testing.assert_array_equal(log.tau, tau)
    assert log.warnings == []


def test_ros1_bag_reads_back(tmp_path, arrays):
    path = write_ros1_bag(tmp_path / "run.bag", joint_state_messages(arrays[0], NAMES, *arrays[1:]))
    log = load_joint_state_bag(path)
    assert log.joint_names == NAMES
    assert_same(log, arrays)


def test_bags_and_lcm_logs_state_no_torque_kind_unless_told(tmp_path, arrays):
    """A JointState's effort and an lcmt_allegro_status's commanded torque do not say what
    kind of torque they are: the log leaves it unstated (the setup's kind applies on replay)
    unless the caller states it."""
    t, q, v, tau = arrays
    bag = write_ros1_bag(tmp_path / "run.bag", joint_state_messages(t, NAMES, q, v, tau))
    lcm = write_allegro_lcm_log(tmp_path / "run.lcm", t, q, v, tau)
    assert load_joint_state_bag(bag).torque_kind is None
    assert load_allegro_lcm_log(lcm).torque_kind is None
    for path in (bag, lcm):
        assert open_log(path).torque_kind is None
        assert open_log(path, torque_kind="external").torque_kind == "external"
    assert load_joint_state_bag(bag, torque_kind="external").torque_kind == "external"
    with pytest.raises(ValueError, match="torque kind 'measured'; expected one of"):
        open_log(bag, torque_kind="measured")


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_ros2_bag_reads_back_as_directory_and_as_single_file(tmp_path, arrays, storage):
    bag = write_ros2_bag(tmp_path / "run", joint_state_messages(arrays[0], NAMES, *arrays[1:]),
                         storage=storage)
    single = next(bag.glob("*.mcap" if storage == "mcap" else "*.db3"))
    for path in (bag, single):
        assert log_kind(path) == "rosbag"
        assert_same(load_joint_state_bag(path), arrays)


def test_lcm_log_reads_back_with_indices(tmp_path, arrays):
    t, q, v, tau = arrays
    path = write_allegro_lcm_log(tmp_path / "run.lcm", t, q, v, tau, other_channels=["OTHER"])
    log = load_allegro_lcm_log(path)
    assert log.indexed and log.joint_names == [str(i) for i in range(16)]
    assert_same(log, arrays, atol_t=1e-6)  # utime is in µs
    mapped = map_to_model(log, NAMES)  # as many joints as the model: model order
    np.testing.assert_array_equal(mapped.q, q)


def test_joint_names_in_another_order_are_matched_by_name(tmp_path, arrays):
    t, q, v, tau = arrays
    order = np.random.default_rng(0).permutation(16)
    path = write_ros1_bag(tmp_path / "shuffled.bag", joint_state_messages(
        t, [NAMES[i] for i in order], q[:, order], v[:, order], tau[:, order]))
    mapped = map_to_model(load_joint_state_bag(path), NAMES)
    np.testing.assert_array_equal(mapped.q, q)
    np.testing.assert_array_equal(mapped.tau, tau)


def test_joint_map_file_maps_other_names(tmp_path, arrays):
    t, q, v, tau = arrays
    other = [f"hand_j{i}" for i in range(16)]
    path = write_ros1_bag(tmp_path / "renamed.bag", joint_state_messages(t, other, q, v, tau))
    (tmp_path / "map.yaml").write_text(
        "joints:\n" + "".join(f"  {a}: {b}\n" for a, b in zip(other, NAMES, strict=True)))
    mapped = map_to_model(load_joint_state_bag(path), NAMES, load_joint_map(tmp_path / "map.yaml"))
    np.testing.assert_array_equal(mapped.v, v)
    # Without the map, the error lists both sets of names.
    with pytest.raises(ValueError, match=r"missing joint_0\.0.*Model joints: joint_0\.0.*"
                                         r"Log joints: hand_j0"):
        map_to_model(load_joint_state_bag(path), NAMES)


def test_joint_map_errors_name_the_file_and_the_joints(tmp_path, arrays):
    t, q, v, tau = arrays
    log = load_joint_state_bag(write_ros1_bag(
        tmp_path / "a.bag", joint_state_messages(t, NAMES, q, v, tau)))
    with pytest.raises(ValueError, match="map.yaml: maps log joints the log does not have: nope"):
        map_to_model(log, NAMES, JointMap({"nope": "joint_0.0"}), "map.yaml")
    with pytest.raises(ValueError, match="maps onto joints the model does not have: thumb"):
        map_to_model(log, NAMES, JointMap({"joint_0.0": "thumb"}), "map.yaml")
    (tmp_path / "twice.yaml").write_text("joints:\n  a: joint_0.0\n  b: joint_0.0\n")
    with pytest.raises(ValueError, match=r"twice\.yaml: field 'joints' maps several log joints "
                                         r"onto joint_0\.0"):
        load_joint_map(tmp_path / "twice.yaml")
    (tmp_path / "bad.yaml").write_text("joint:\n  a: joint_0.0\n")
    with pytest.raises(ValueError, match=r"bad\.yaml: not a joint map"):
        load_joint_map(tmp_path / "bad.yaml")
    (tmp_path / "syntax.yaml").write_text("joints: [a, b\n")
    with pytest.raises(ValueError, match=r"syntax\.yaml: not a joint map"):
        load_joint_map(tmp_path / "syntax.yaml")


def test_a_joint_map_adds_to_the_names_that_match(tmp_path, arrays):
    t, q, v, tau = arrays
    names = NAMES[:15] + ["thumb_tip_joint"]
    log = load_joint_state_bag(write_ros1_bag(
        tmp_path / "a.bag", joint_state_messages(t, names, q, v, tau)))
    mapped = map_to_model(log, NAMES, JointMap({"thumb_tip_joint": "joint_15.0"}), "map.yaml")
    np.testing.assert_array_equal(mapped.q, q)
    with pytest.raises(ValueError, match=r"missing joint_15\.0.*Add them to map\.yaml"):
        map_to_model(log, NAMES, JointMap({"thumb_tip_joint": "joint_14.0"}), "map.yaml")


def test_a_joint_named_twice_in_a_message_is_an_error(tmp_path, arrays):
    t, q, v, tau = arrays
    messages = joint_state_messages(t, NAMES, q, v, tau)
    messages[3]["name"] = [NAMES[0]] + NAMES[:15]
    with pytest.raises(ValueError, match=r"message 3 names joint_0\.0 more than once"):
        load_joint_state_bag(write_ros1_bag(tmp_path / "a.bag", messages))


# --- Bad input --------------------------------------------------------------------------------


def test_corrupt_and_truncated_bags_name_the_file(tmp_path, arrays):
    good = write_ros1_bag(tmp_path / "good.bag",
                          joint_state_messages(arrays[0], NAMES, *arrays[1:]))
    data = good.read_bytes()
    (tmp_path / "cut.bag").write_bytes(data[: len(data) // 2])
    (tmp_path / "junk.bag").write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 4)
    for name in ("cut.bag", "junk.bag"):
        with pytest.raises(ValueError, match=rf"{name}: cannot be read as a ROS bag"):
            load_joint_state_bag(tmp_path / name)
    bag = write_ros2_bag(tmp_path / "r2", joint_state_messages(arrays[0], NAMES, *arrays[1:]))
    mcap = next(bag.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[:200])
    with pytest.raises(ValueError, match=r"r2: cannot be read as a ROS bag"):
        load_joint_state_bag(bag)


def test_not_a_log_at_all_is_named(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(ValueError, match=r"notes\.txt: not a log this replay reads"):
        open_log(tmp_path / "notes.txt")
    with pytest.raises(FileNotFoundError, match=r"gone\.lcm: log does not exist"):
        open_log(tmp_path / "gone.lcm")


def test_garbage_lcm_log_is_refused_and_a_cut_one_keeps_its_complete_events(tmp_path, arrays):
    (tmp_path / "junk.lcm").write_bytes(b"not an lcm log" * 10)
    with pytest.raises(ValueError, match=r"junk\.lcm: not an LCM log"):
        load_allegro_lcm_log(tmp_path / "junk.lcm")
    t, q, v, tau = arrays
    good = write_allegro_lcm_log(tmp_path / "good.lcm", t, q, v, tau)
    data = good.read_bytes()
    (tmp_path / "cut.lcm").write_bytes(data[:-30])
    log = load_allegro_lcm_log(tmp_path / "cut.lcm")
    assert log.num_samples == len(t) - 1
    np.testing.assert_array_equal(log.q, q[:-1])
    assert any("was cut off: its last" in w and "do not form a complete event" in w and
               f"replaying the {len(t) - 1} events on ALLEGRO_STATUS" in w
               for w in log.warnings)
    # Damage inside the file (event 20's sync word) is not a cut-off end: what is lost says so.
    damaged = bytearray(data)
    event_bytes = len(data) // len(t)
    damaged[20 * event_bytes] ^= 0xFF
    (tmp_path / "damaged.lcm").write_bytes(bytes(damaged))
    log = load_allegro_lcm_log(tmp_path / "damaged.lcm")
    # lcm's reader stops at the last event whose successor it cannot find.
    assert log.num_samples == 19
    np.testing.assert_array_equal(log.q, q[:19])
    assert any("is damaged after event 19" in w and "more event starts" in w and "lost" in w
               for w in log.warnings)
    # A message of the right type but cut short is named, not a traceback.
    import lcm

    short = lcm.EventLog(str(tmp_path / "short.lcm"), "w", overwrite=True)
    short.write_event(0, "ALLEGRO_STATUS", data[28 + len("ALLEGRO_STATUS"):][:40])
    short.close()
    with pytest.raises(ValueError, match=r"message 0 is not an lcmt_allegro_status"):
        load_allegro_lcm_log(tmp_path / "short.lcm")


def test_missing_topic_lists_the_topics_present(tmp_path, arrays):
    path = write_ros1_bag(tmp_path / "a.bag", joint_state_messages(arrays[0], NAMES, *arrays[1:]),
                          topic="/hand/joint_states", extra_topics=["/rosout"])
    with pytest.raises(ValueError, match=r"no topic '/joint_states'; the bag has: "
                                         r"/hand/joint_states \(sensor_msgs/msg/JointState\), "
                                         r"/rosout \(std_msgs/msg/String\)"):
        load_joint_state_bag(path)
    with pytest.raises(ValueError, match=r"topic /rosout: message type std_msgs/msg/String; "
                                         r"expected sensor_msgs/msg/JointState"):
        load_joint_state_bag(path, "/rosout")
    assert load_joint_state_bag(path, "/hand/joint_states").num_samples == len(arrays[0])


def test_missing_channel_lists_the_channels_present(tmp_path, arrays):
    path = write_allegro_lcm_log(tmp_path / "a.lcm", *arrays, channel="ALLEGRO_STATUS_RIGHT",
                                 other_channels=["ROBOT_STATE"])
    with pytest.raises(ValueError, match=r"no channel 'ALLEGRO_STATUS'; the log has: "
                                         r"ALLEGRO_STATUS_RIGHT \(40 events\), ROBOT_STATE "
                                         r"\(1 events\)"):
        load_allegro_lcm_log(path)
    with pytest.raises(ValueError, match=r"ROBOT_STATE: message 0 is not an lcmt_allegro_status"):
        load_allegro_lcm_log(path, "ROBOT_STATE")


def test_empty_velocity_and_effort_arrays_are_reported(tmp_path, arrays):
    t, q, v, tau = arrays
    messages = joint_state_messages(t, NAMES, q, None, tau)
    for k in (5, 6, 7):
        messages[k]["effort"] = np.zeros(0)
    log = load_joint_state_bag(write_ros1_bag(tmp_path / "a.bag", messages))
    assert log.v is None
    assert any("no message has velocity values (JointState.velocity is empty in all 40): "
               "the log has no velocities" in w for w in log.warnings)
    assert any("3 of 40 messages have an empty effort array" in w for w in log.warnings)
    assert np.isnan(log.tau[5:8]).all() and np.isfinite(log.tau[8:]).all()
    none = load_joint_state_bag(write_ros1_bag(
        tmp_path / "b.bag", joint_state_messages(t, NAMES, q)))
    assert none.tau is None and none.v is None


def test_joint_count_change_mid_log_is_reported(tmp_path, arrays):
    t, q, v, tau = arrays
    messages = joint_state_messages(t, NAMES, q, v, tau)
    for m in messages[30:]:
        for key in ("position", "velocity", "effort"):
            m[key] = m[key][:15]
        m["name"] = NAMES[:15]
    log = load_joint_state_bag(write_ros1_bag(tmp_path / "a.bag", messages))
    assert any("the joint set changes 1 time(s) (first at message 30: 16 -> 15 joints, "
               "without joint_15.0)" in w for w in log.warnings)
    assert np.isnan(log.q[30:, 15]).all() and np.isfinite(log.q[30:, :15]).all()
    counts = [16] * 30 + [15] * 10
    lcm_log = load_allegro_lcm_log(write_allegro_lcm_log(tmp_path / "a.lcm", t, q, v, tau,
                                                         num_joints=counts))
    assert any("num_joints changes 1 time(s) (first at message 30: 16 -> 15)" in w
               for w in lcm_log.warnings)
    assert np.isnan(lcm_log.tau[30:, 15]).all()


def test_array_of_the_wrong_length_is_reported(tmp_path, arrays):
    t, q, v, tau = arrays
    messages = joint_state_messages(t, NAMES, q, v, tau)
    messages[4]["velocity"] = messages[4]["velocity"][:3]
    log = load_joint_state_bag(write_ros1_bag(tmp_path / "a.bag", messages))
    assert any("1 arrays have the wrong length (first: message 4, velocity has 3 values for "
               "16 names)" in w for w in log.warnings)
    assert np.isnan(log.v[4]).all()


def test_timestamps_that_repeat_or_go_back_are_skipped_and_counted(tmp_path, arrays):
    t, q, v, tau = arrays
    stamps = t.copy()
    stamps[10] = stamps[9]  # repeats
    stamps[20] = stamps[15]  # goes back
    stamps[21] = stamps[15] - 0.5
    log = load_joint_state_bag(write_ros1_bag(
        tmp_path / "a.bag", joint_state_messages(stamps, NAMES, q, v, tau)))
    assert log.num_samples == len(t) - 3
    assert np.all(np.diff(log.t) > 0)
    assert any("1 messages repeat the time stamp of the message before (first: message 10"
               in w for w in log.warnings)
    assert any("2 messages have a time stamp before an earlier message's (first: message 20"
               in w for w in log.warnings)
    keep, warnings = monotonic_samples(np.array([0.0, np.nan, 1.0]), "x")
    assert keep.tolist() == [True, False, True] and "non-finite" in warnings[0]


def test_zero_header_stamps_fall_back_to_record_times(tmp_path, arrays):
    t, q, v, tau = arrays
    messages = joint_state_messages(np.zeros_like(t), NAMES, q, v, tau)
    record = [int(1e9 * (100.0 + k * 0.002)) for k in range(len(t))]
    log = load_joint_state_bag(write_ros1_bag(tmp_path / "a.bag", messages, record_times=record))
    np.testing.assert_allclose(log.t + log.time_offset, 100.0 + 0.002 * np.arange(len(t)),
                               atol=1e-6)
    assert any("every header stamp is zero; using the bag's record times" in w
               for w in log.warnings)


def test_the_public_real_bag_reads_and_says_what_it_lacks():
    """A real recording by others: 150 JointStates of a 7-joint arm, positions only."""
    log = load_joint_state_bag(public_file(PUBLIC_BAG))
    assert log.num_samples == 150
    assert log.joint_names == [f"joint_{i}" for i in range(1, 8)]
    assert log.v is None and log.tau is None
    text = "\n".join(log.warnings)
    assert "the log has no velocities" in text and "the log has no torques" in text
    assert "every header stamp is zero; using the bag's record times" in text
    assert np.all(np.diff(log.t) > 0) and log.time_offset > 1.4e9 and log.t[0] == 0.0
