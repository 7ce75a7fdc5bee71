"""Replay through the diagram: LogReplaySource, native logs reproduce their run, bags and LCM
logs replay from the command line, and bad logs say what is wrong."""

import copy
import dataclasses as dc
import json

import numpy as np
import pytest
from public_data import public_file
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import VectorLogSink

from drake_inhand.cli import main
from drake_inhand.logs.joint_log import from_native
from drake_inhand.logs.native import save_native_log
from drake_inhand.logs.rosbag import load_joint_state_bag
from drake_inhand.logs.writers import (
    joint_state_messages,
    write_allegro_lcm_log,
    write_ros1_bag,
    write_ros2_bag,
)
from drake_inhand.sim.replay import prepare_log, run_replay
from drake_inhand.sim.scenario import load_scenario
from drake_inhand.sim.simulate import run_simulation
from drake_inhand.systems.replay_source import LogReplaySource

PUBLIC_BAG = "more-dmps_C-Shape-1_joints.bag"
SCENARIO = "fingertip_grasp"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A 1.1 s fingertip grasp (closed at 0.8 s) with the estimator at 10 ms, and its log."""
    name, scenario = load_scenario(SCENARIO)
    scenario.estimator.period = 0.01
    result = run_simulation(name, copy.deepcopy(scenario), seed=2, duration=1.1, progress=False)
    path = tmp_path_factory.mktemp("recorded") / "run.npz"
    save_native_log(path, result.log)
    return scenario, result, path


def replay(scenario, log):
    """Replays a log whose joints are already named and ordered as the model's."""
    prepared = prepare_log(log, list(log.joint_names))
    return run_replay(SCENARIO, copy.deepcopy(scenario), prepared, progress=False)


# --- LogReplaySource -------------------------------------------------------------------------


def test_source_holds_each_sample_from_its_stamp_at_irregular_times():
    t = np.array([5.0, 5.003, 5.0041, 5.02])
    q = np.arange(8.0).reshape(4, 2)
    source = LogReplaySource(t, q, -q, 2 * q, X_PO_true=np.tile(np.eye(4), (4, 1, 1)))
    assert source.time_span() == (5.0, 5.02) and source.duration == pytest.approx(0.02)
    builder = DiagramBuilder()
    builder.AddSystem(source)
    sinks = {}
    for name in ("q", "sample_time"):
        sinks[name] = builder.AddSystem(VectorLogSink(source.GetOutputPort(name).size()))
        builder.Connect(source.GetOutputPort(name), sinks[name].get_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    source_context = source.GetMyContextFromRoot(context)
    for time, k in ((0.0, 0), (0.0029, 0), (0.003, 1), (0.0040999, 1), (0.0041, 2), (0.5, 3)):
        context.SetTime(time)
        np.testing.assert_array_equal(source.GetOutputPort("q").Eval(source_context), q[k])
        assert source.GetOutputPort("sample_time").Eval(source_context)[0] == pytest.approx(
            t[k] - 5.0, abs=1e-12)
    assert source.HasOutputPort("X_PO_true")
    assert not LogReplaySource(t, q, q, q).HasOutputPort("X_PO_true")
    with pytest.raises(ValueError, match="strictly increasing"):
        LogReplaySource(t[::-1], q, q, q)


# --- Native logs -----------------------------------------------------------------------------


def test_native_replay_reproduces_the_recorded_run(recorded):
    scenario, result, path = recorded
    from drake_inhand.logs.open_log import open_log

    replayed = replay(scenario, open_log(path))
    ours, theirs = replayed.estimate, result.estimate
    np.testing.assert_array_equal(ours.t, theirs.t)
    np.testing.assert_allclose(ours.X_PO, theirs.X_PO, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ours.P_pose, theirs.P_pose, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(ours.in_contact, theirs.in_contact)
    np.testing.assert_allclose(ours.forces, theirs.forces, rtol=0, atol=1e-9)
    assert ours.in_contact[-1].sum() >= 3  # the test can fail: the grasp has contacts
    ours_summary = replayed.summary()["estimator"]
    theirs_summary = result.summary()["estimator"]
    for key in theirs_summary:
        if not key.startswith("step_time"):
            assert ours_summary[key] == pytest.approx(theirs_summary[key], abs=1e-9), key


def test_bag_of_the_same_samples_gives_the_same_estimates(recorded, tmp_path):
    """A ROS bag written with rosbags from the run's samples replays exactly like the native
    log does when both start from the same pose."""
    scenario, result, _ = recorded
    log = result.log
    bag = write_ros1_bag(tmp_path / "run.bag", joint_state_messages(
        log.t, log.joint_names, log.q, log.v, log.tau))
    from_bag = replay(scenario, load_joint_state_bag(bag))
    native = dc.replace(from_native(log, "native"), X_PO_true=None, X_PO_init=None,
                        in_contact=None)
    from_log = replay(scenario, native)
    np.testing.assert_allclose(from_bag.estimate.X_PO, from_log.estimate.X_PO, rtol=0, atol=1e-9)
    assert "final_position_error_mm" not in from_bag.summary()["estimator"]


def test_unix_time_stamps_replay_like_stamps_from_zero(recorded, tmp_path):
    """At 1.7e9 s a double resolves 2.4e-7 s: stamps become seconds only after the first one
    is taken off in integer ns, or 1 kHz samples would miss their 1 ms ticks."""
    scenario, result, _ = recorded
    scenario = copy.deepcopy(scenario)
    scenario.estimator.period = 0.001
    log = result.log
    estimates = []
    for start_ns in (0, 1_700_000_000 * 10**9):
        bag = write_ros1_bag(tmp_path / f"from_{start_ns}.bag", joint_state_messages(
            log.t, log.joint_names, log.q, log.v, log.tau, start_ns=start_ns))
        imported = load_joint_state_bag(bag)
        assert imported.time_span == pytest.approx((start_ns / 1e9, start_ns / 1e9 + 1.1))
        out = run_replay(SCENARIO, copy.deepcopy(scenario),
                         prepare_log(imported, log.joint_names), progress=False)
        estimates.append(out.estimate)
        assert out.log_times[-1] == pytest.approx(start_ns / 1e9 + 1.1, abs=1e-6)
    assert len(estimates[0].t) == len(estimates[1].t) == log.num_samples
    np.testing.assert_array_equal(estimates[0].X_PO, estimates[1].X_PO)


def test_velocity_free_log_replays_on_joint_positions_and_torques(recorded, tmp_path):
    scenario, result, _ = recorded
    log = result.log
    bag = write_ros1_bag(tmp_path / "novel.bag", joint_state_messages(
        log.t, log.joint_names, log.q, None, log.tau))
    prepared = prepare_log(load_joint_state_bag(bag), log.joint_names)
    assert not prepared.has_velocity
    assert any("without velocities the motion model uses the change of q alone" in w
               for w in prepared.warnings)
    out = run_replay(SCENARIO, copy.deepcopy(scenario), prepared, progress=False)
    assert np.isfinite(out.estimate.X_PO).all() and out.estimate.in_contact[-1].sum() >= 3


def test_nan_samples_are_dropped_and_each_tick_takes_the_newest_good_one(recorded):
    """NaN samples off and on the estimator's 10 ms ticks, some after its last good step:
    they are dropped and counted, a tick on one takes the good sample before it, and the
    last estimate is the last good sample's."""
    scenario, result, _ = recorded
    log = from_native(result.log, "native")
    q = log.q.copy()
    bad = np.r_[np.arange(103, 300, 7), np.arange(1050, log.num_samples)]
    q[bad, 3] = np.nan
    log = dc.replace(log, q=q)
    prepared = prepare_log(log, log.joint_names)
    assert any(f"{len(bad)} of {log.num_samples} samples have NaN or infinite model-joint values "
               "(first: sample 103, in q); they are dropped: each estimator tick takes the "
               "newest sample before it that has none" in w for w in prepared.warnings)
    assert prepared.log.num_samples == log.num_samples - len(bad)
    out = run_replay(SCENARIO, copy.deepcopy(scenario), prepared, progress=False)
    ticks = np.rint(np.arange(0.0, 1.1 + 1e-9, 0.01) * 1000).astype(int)
    stepped_on = np.intersect1d(ticks, bad)
    assert len(stepped_on) >= 8 and stepped_on[-1] == log.num_samples - 1
    summary = out.summary()
    assert summary["samples_dropped"] == len(bad)
    assert summary["estimator"]["rejected_samples"] == 0
    used = np.rint(out.log_times * 1000).astype(int)
    assert not np.isin(used, bad).any() and used[-1] == 1049
    assert np.isin(stepped_on[stepped_on < 1050] - 1, used).all()
    assert np.isfinite(out.estimate.X_PO).all()


# --- Command line ----------------------------------------------------------------------------


def read_tum(path):
    from evo.tools import file_interface

    return file_interface.read_tum_trajectory_file(str(path))


def test_replay_command_on_native_log_writes_tum_csv_and_summary(recorded, tmp_path, capsys):
    scenario, result, path = recorded
    tum, table, summary = tmp_path / "est.tum", tmp_path / "est.csv", tmp_path / "s.json"
    plot = tmp_path / "est.png"
    code = main(["replay", str(path), "--period", "0.01", "--quiet", "--tum", str(tum),
                 "--csv", str(table), "--summary", str(summary), "--plot", str(plot)])
    assert code == 0, capsys.readouterr().err
    assert f"plot: {plot}" in capsys.readouterr().out and plot.read_bytes()[:4] == b"\x89PNG"
    trajectory = read_tum(tum)
    np.testing.assert_allclose(trajectory.timestamps, result.estimate.t, atol=1e-9)
    np.testing.assert_allclose(trajectory.positions_xyz, result.estimate.X_PO[:, :3, 3],
                               atol=1e-8)
    np.testing.assert_allclose(trajectory.poses_se3[-1][:3, :3], result.estimate.X_PO[-1, :3, :3],
                               atol=1e-7)
    rows = table.read_text().splitlines()
    header = rows[0].split(",")
    assert header[:2] == ["t_s", "p_PO_x_m"] and "link_3.0_tip_force_N" in header
    assert len(rows) == len(result.estimate.t) + 1
    last = dict(zip(header, rows[-1].split(","), strict=True))
    assert float(last["link_3.0_tip_force_N"]) > 0 and last["link_3.0_tip_contact"] == "1"
    data = json.loads(summary.read_text())
    assert data["estimator"]["final_position_error_mm"] == pytest.approx(
        result.summary()["estimator"]["final_position_error_mm"], abs=1e-6)


def test_replay_command_on_ros_and_lcm_logs(recorded, tmp_path, capsys):
    _, result, _ = recorded
    log = result.log
    bag = write_ros1_bag(tmp_path / "run.bag", joint_state_messages(
        log.t, log.joint_names, log.q, log.v, log.tau), topic="/allegro/joint_states")
    ros2 = write_ros2_bag(tmp_path / "run_ros2", joint_state_messages(
        log.t, log.joint_names, log.q, log.v, log.tau))
    lcm = write_allegro_lcm_log(tmp_path / "run.lcm", log.t, log.q, log.v, log.tau,
                                channel="ALLEGRO_STATUS_RIGHT")
    for path, option in ((bag, ["--topic", "/allegro/joint_states"]), (ros2, []),
                         (lcm, ["--channel", "ALLEGRO_STATUS_RIGHT"])):
        tum = tmp_path / f"{path.stem}_{path.suffix[1:] or 'dir'}.tum"
        code = main(["replay", str(path), "--scenario", SCENARIO, *option, "--quiet",
                     "--tum", str(tum)])
        assert code == 0, capsys.readouterr().err
        assert len(read_tum(tum).timestamps) == int(round(1.1 / 0.05)) + 1
        assert "no truth in the log" in capsys.readouterr().out


def test_replay_command_writes_a_meshcat_recording(recorded, tmp_path, capsys):
    _, _, path = recorded
    html = tmp_path / "replay.html"
    assert main(["replay", str(path), "--quiet", "--html", str(html)]) == 0
    assert html.stat().st_size > 100_000 and "<html" in html.read_text()[:2000].lower()
    assert f"recording: {html}" in capsys.readouterr().out


def test_replay_view_draws_the_logged_hand_and_the_estimated_object(recorded, tmp_path):
    from drake_inhand.systems.visualize import start_meshcat

    scenario, result, _ = recorded
    meshcat = start_meshcat()
    assert meshcat.web_url().startswith("http://127.0.0.1:")
    log = from_native(result.log, "native")
    run_replay(SCENARIO, copy.deepcopy(scenario), prepare_log(log, log.joint_names),
               meshcat=meshcat, html=tmp_path / "r.html", progress=False)
    assert meshcat.HasPath("/drake/scene/hand") and meshcat.HasPath("/drake/scene/object/brush")
    assert meshcat.HasPath("/drake/estimate/object") and meshcat.HasPath("/drake/estimate/contacts")
    # Without truth in the log, only the estimate shows an object.
    bare = start_meshcat()
    no_truth = dc.replace(log, X_PO_true=None, in_contact=None)
    run_replay(SCENARIO, copy.deepcopy(scenario), prepare_log(no_truth, log.joint_names),
               meshcat=bare, progress=False)
    assert not bare.HasPath("/drake/scene/object") and bare.HasPath("/drake/estimate/object")


def test_replay_command_errors_are_clear(recorded, tmp_path, capsys):
    _, _, path = recorded
    assert main(["replay", str(path), "--topic", "/x"]) == 2
    assert "--topic is for ROS bags; this is a native log" in capsys.readouterr().err
    bag = write_ros1_bag(tmp_path / "a.bag", joint_state_messages(
        [0.0, 0.001], [f"joint_{i}.0" for i in range(16)], np.zeros((2, 16)),
        np.zeros((2, 16)), np.zeros((2, 16))))
    assert main(["replay", str(bag)]) == 2
    assert "does not name its hand and object; pass --setup FILE" in capsys.readouterr().err


def test_the_public_real_bag_says_everything_it_lacks(capsys):
    """Positions of a 7-joint arm only, zero header stamps: the replay refuses with one
    message that says all of it, instead of crashing or estimating from nothing."""
    bag = public_file(PUBLIC_BAG)
    assert main(["replay", str(bag), "--scenario", "power_grasp", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "the log's joints do not cover the model's: missing joint_0.0" in err
    assert "Model joints: joint_0.0, joint_1.0" in err
    assert "Log joints: joint_1, joint_2, joint_3, joint_4, joint_5, joint_6, joint_7" in err
    assert "the log has no velocities" in err and "the log has no torques" in err
    assert "every header stamp is zero; using the bag's record times" in err


def test_log_without_torques_cannot_replay(tmp_path):
    names = [f"joint_{i}.0" for i in range(16)]
    bag = write_ros1_bag(tmp_path / "a.bag", joint_state_messages(
        np.arange(3) * 1e-3, names, np.zeros((3, 16)), np.zeros((3, 16))))
    with pytest.raises(ValueError, match="the log has no joint torques; the estimator detects "
                                         "contacts"):
        prepare_log(load_joint_state_bag(bag), names)


def test_replay_of_the_whole_simulation_is_deterministic(recorded):
    scenario, result, _ = recorded
    log = from_native(result.log, "native")
    first, second = replay(scenario, log), replay(scenario, log)
    np.testing.assert_array_equal(first.estimate.X_PO, second.estimate.X_PO)


def test_replay_simulator_reaches_the_last_sample(recorded):
    scenario, result, _ = recorded
    out = replay(scenario, from_native(result.log, "native"))
    assert out.estimate.t[-1] == pytest.approx(result.log.t[-1])
