"""The shipped setup files (diagrams/setups/) are what their generator writes from the
scenarios, and ``drake-inhand replay LOG --setup FILE`` runs on native, ROS 2 and LCM logs
without a grasp script; a bad setup file is a one-line error naming the file and the field."""

import dataclasses as dc
import re
import shutil

import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed

from drake_inhand.cli import main
from drake_inhand.logs.open_log import open_log
from drake_inhand.logs.writers import joint_state_messages, write_allegro_lcm_log, write_ros2_bag
from drake_inhand.model import model_files as models
from drake_inhand.model import resources
from drake_inhand.model.directives import measured_joint_names
from drake_inhand.model.estimator_model import EstimatorModel
from drake_inhand.model.setup import load_setup
from drake_inhand.sim.replay import prepare_log, replay_setup, run_replay
from drake_inhand.sim.scenario import estimation_setup, load_scenario, scenario_names
from drake_inhand.sim.setup_files import shipped_setup_path, write_setup_files
from drake_inhand.systems.estimator import InHandPoseEstimator

SETUP = shipped_setup_path("power_grasp")
# The sample log's 0.6 s at the power grasp's 50 ms period: steps at 0, 0.05, … 0.6 s.
STEPS = 13


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    folder = tmp_path_factory.mktemp("setups")
    return {path.stem: path for path in write_setup_files(folder)}


def test_every_built_in_scenario_ships_a_setup_file(written):
    assert sorted(written) == scenario_names()
    assert {"fingertip_grasp", "inhand_rotation", "power_grasp"} <= set(written)


@pytest.mark.parametrize("name", ["fingertip_grasp", "inhand_rotation", "power_grasp"])
def test_the_shipped_setup_file_is_what_the_generator_writes(name, written):
    shipped = shipped_setup_path(name)
    assert shipped.read_text() == written[name].read_text(), (
        f"{shipped} differs from its scenario: python -m drake_inhand.sim.setup_files")
    assert shipped.read_text().startswith(f"# Estimation setup of the built-in scenario '{name}'")
    # It loads, and it is the setup the scenario carries, its true X_PO the initial estimate.
    _, scenario = load_scenario(name)
    assert yaml_dump_typed(load_setup(shipped)) == yaml_dump_typed(estimation_setup(scenario))


def replay(log, tmp_path, capsys, *options, output: str = "tum") -> tuple[str, str]:
    """Runs the replay command; (stdout, the text of its ``output``: "tum", the trajectory,
    or "csv", pose, σ, contacts and forces per step)."""
    written = tmp_path / f"estimate.{output}"
    code = main(["replay", str(log), *options, "--quiet", f"--{output}", str(written)])
    out, err = capsys.readouterr()
    assert code == 0, err
    return out, written.read_text()


def replay_csv(log, tmp_path, capsys, *options) -> tuple[str, str]:
    return replay(log, tmp_path, capsys, *options, output="csv")


def test_replay_with_the_setup_of_a_scenario_estimates_as_the_scenario(tmp_path, capsys):
    log = resources.SAMPLE_LOG
    with_setup, tum_setup = replay(log, tmp_path, capsys, "--setup", str(SETUP))
    with_scenario, tum_scenario = replay(log, tmp_path, capsys, "--scenario", "power_grasp")
    assert "with setup power_grasp" in with_setup and "final error" in with_setup
    assert tum_setup == tum_scenario
    assert len(tum_setup.splitlines()) == 1 + STEPS  # a header, then one pose per step


def test_replay_with_a_setup_reads_ros2_bags_and_lcm_logs(tmp_path, capsys):
    log = open_log(resources.SAMPLE_LOG)
    bag = write_ros2_bag(tmp_path / "grasp", joint_state_messages(
        log.t, log.joint_names, log.q, log.v, log.tau))
    lcm = write_allegro_lcm_log(tmp_path / "grasp.lcm", log.t, log.q, log.v, log.tau)
    estimates = []
    for path in (bag, lcm):
        out, tum = replay(path, tmp_path, capsys, "--setup", str(SETUP))
        assert "with setup power_grasp" in out and "no truth in the log" in out
        estimates.append(np.loadtxt(tum.splitlines()))
    # The same samples, one in ns stamps and one in µs: the same estimates.
    assert estimates[0].shape == (STEPS, 8)
    np.testing.assert_allclose(estimates[0], estimates[1], rtol=0, atol=1e-9)
    # No initial estimate in either log: the setup's (the scenario's true pose) starts them.
    np.testing.assert_allclose(estimates[0][0, 1:4], load_setup(SETUP).X_PO_init.translation(),
                               rtol=0, atol=1e-9)


@pytest.mark.parametrize("name", ["fingertip_grasp", "inhand_rotation", "power_grasp"])
def test_measured_joint_names_are_the_estimator_models_joints(name):
    setup = estimation_setup(load_scenario(name)[1])
    assert (measured_joint_names(setup.hand_model, setup.palm_body)
            == EstimatorModel(setup).joint_names)


def test_logs_are_read_in_the_order_of_the_setups_joint_names(tmp_path, capsys):
    """A hand driver that reports the thumb first: its setup lists the joints in that order,
    and an LCM log (indexed columns) and a bag (named columns) in that order estimate as the
    same samples in model order do."""
    log = open_log(resources.SAMPLE_LOG)
    in_model_order = write_allegro_lcm_log(tmp_path / "model_order.lcm", log.t, log.q, log.v,
                                           log.tau)
    _, reference = replay_csv(in_model_order, tmp_path, capsys, "--setup", str(SETUP))
    order = np.roll(np.arange(log.num_joints), 4)  # thumb, index, middle, ring
    driver_joints = [log.joint_names[j] for j in order]
    assert driver_joints[0] == "joint_12.0"
    driver_setup = tmp_path / "thumb_first.yaml"
    text = SETUP.read_text()
    driver_setup.write_text(text.replace("joint_names: []",
                                         f"joint_names: [{', '.join(driver_joints)}]"))
    assert driver_setup.read_text() != text
    q, v, tau = log.q[:, order], log.v[:, order], log.tau[:, order]
    lcm = write_allegro_lcm_log(tmp_path / "thumb_first.lcm", log.t, q, v, tau)
    bag = write_ros2_bag(tmp_path / "thumb_first", joint_state_messages(
        log.t, driver_joints, q, v, tau))
    for path in (lcm, bag):
        out, csv = replay_csv(path, tmp_path, capsys, "--setup", str(driver_setup))
        assert "with setup thumb_first" in out
        assert csv == reference, path


def test_torque_kind_is_the_options_then_a_native_logs_then_the_setups(tmp_path, capsys):
    external_setup = tmp_path / "external.yaml"
    text = SETUP.read_text()
    external_setup.write_text(text.replace("torque_kind: actuator", "torque_kind: external"))
    assert external_setup.read_text() != text
    log = open_log(resources.SAMPLE_LOG)
    assert log.torque_kind == "actuator"
    bag = write_ros2_bag(tmp_path / "grasp", joint_state_messages(
        log.t, log.joint_names, log.q, log.v, log.tau))
    lcm = write_allegro_lcm_log(tmp_path / "grasp.lcm", log.t, log.q, log.v, log.tau)
    for path in (bag, lcm):
        _, actuator = replay_csv(path, tmp_path, capsys, "--setup", str(SETUP))
        _, external = replay_csv(path, tmp_path, capsys, "--setup", str(SETUP),
                                 "--torque-kind", "external")
        assert external != actuator
        # A bag or an LCM log does not say: the setup's kind.
        assert replay_csv(path, tmp_path, capsys, "--setup", str(external_setup))[1] == external
        # The option says, before the setup.
        assert replay_csv(path, tmp_path, capsys, "--setup", str(external_setup),
                          "--torque-kind", "actuator")[1] == actuator
    # A native log records its kind (actuator), before the setup's; the option before both.
    _, native = replay_csv(resources.SAMPLE_LOG, tmp_path, capsys, "--setup", str(SETUP))
    assert replay_csv(resources.SAMPLE_LOG, tmp_path, capsys, "--setup",
                      str(external_setup))[1] == native
    assert replay_csv(resources.SAMPLE_LOG, tmp_path, capsys, "--setup", str(SETUP),
                      "--torque-kind", "external")[1] != native


def test_a_scenario_starts_a_log_without_initial_estimate_at_its_pose_to_the_bit():
    """The setup's initial estimate goes through roll-pitch-yaw, which moves the power
    grasp's pose by round-off; a scenario's replay starts at the pose as the scenario gives
    it, as it did before it carried a setup."""
    _, scenario = load_scenario("power_grasp")
    X_PO = scenario.object.X_PO.GetDeterministicValue().GetAsMatrix4()
    assert not np.array_equal(estimation_setup(scenario).X_PO_init.GetAsMatrix4(), X_PO)
    log = dc.replace(open_log(resources.SAMPLE_LOG), X_PO_init=None)
    prepared = prepare_log(log, log.joint_names)
    _, X_PO_init, _ = replay_setup(scenario, prepared)
    np.testing.assert_array_equal(X_PO_init.GetAsMatrix4(), X_PO)
    # A setup's own initial estimate is the setup's.
    _, X_PO_init, _ = replay_setup(load_setup(SETUP), prepared)
    np.testing.assert_array_equal(X_PO_init.GetAsMatrix4(),
                                  load_setup(SETUP).X_PO_init.GetAsMatrix4())
    # A log's own replaces either.
    X_PO_log = open_log(resources.SAMPLE_LOG).X_PO_init
    for source in (scenario, load_setup(SETUP)):
        _, X_PO_init, _ = replay_setup(source, prepare_log(open_log(resources.SAMPLE_LOG),
                                                           log.joint_names))
        np.testing.assert_array_equal(X_PO_init.GetAsMatrix4(), X_PO_log)


def test_a_model_given_by_a_relative_path_loads_from_the_setups_folder(tmp_path, capsys,
                                                                      monkeypatch):
    """A setup file names a copy of the bottle by a path relative to its own folder and is
    replayed from another folder; a setup built in Python takes a relative path from the
    current folder. Both estimate as the bottle of the package does."""
    folder = tmp_path / "my_setup"
    (folder / "models").mkdir(parents=True)
    shutil.copy(models.make_package_map().ResolveUrl(
        "package://drake_inhand_models/objects/bottle.sdf"), folder / "models" / "copy.sdf")
    text = SETUP.read_text()
    own = folder / "setup.yaml"
    own.write_text(text.replace("package://drake_inhand_models/objects/bottle.sdf",
                                "models/copy.sdf"))
    assert "object_model: models/copy.sdf" in own.read_text()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert load_setup(own).object_model == (folder / "models" / "copy.sdf").as_uri()
    _, reference = replay_csv(resources.SAMPLE_LOG, tmp_path, capsys, "--setup", str(SETUP))
    _, copied = replay_csv(resources.SAMPLE_LOG, tmp_path, capsys, "--setup", str(own))
    assert copied == reference

    monkeypatch.chdir(folder)
    setup = load_setup(SETUP)
    setup.object_model = "models/copy.sdf"
    log = open_log(resources.SAMPLE_LOG)
    results = [run_replay("power_grasp", source, prepare_log(log, log.joint_names),
                          progress=False).estimate
               for source in (load_setup(SETUP), setup)]
    for name in ("X_PO", "P_pose", "forces"):
        np.testing.assert_array_equal(getattr(results[1], name), getattr(results[0], name))


@pytest.mark.parametrize("edit, field, message", [
    (lambda text: text + "palm_frame: palm_link\n", "palm_frame", "unknown to the schema"),
    (lambda text: text.replace("  sigma_tau:", "  sigma_torque: 0.02\n  sigma_tau:"),
     "sensing.sigma_torque", "unknown to the schema"),
    (lambda text: text.replace("joint_names: []", "joint_names: [joint_0.0, joint_1.0, thumb]"),
     "joint_names", "does not match the hand model: missing ['joint_2.0'"),
    (lambda text: text.replace("objects/bottle.sdf", "objects/no_such_bottle.sdf"),
     "object_model", "no_such_bottle.sdf"),
    (lambda text: text.replace("package://drake_inhand_allegro/allegro_right_hand.urdf",
                               "/nowhere/hand.urdf"), "hand_model", "/nowhere/hand.urdf"),
    (lambda text: text.replace("palm_body: palm_link", "palm_body: palm"), "palm_body",
     "is 'palm', which hand_model package://drake_inhand_allegro/allegro_right_hand.urdf does "
     "not have; its bodies are palm_link, link_0.0, link_1.0"),
    (lambda text: text.replace("object_body: bottle", "object_body: cup"), "object_body",
     "is 'cup', which object_model package://drake_inhand_models/objects/bottle.sdf does not "
     "have; its bodies are bottle"),
], ids=["unknown key", "unknown nested key", "bad joint names", "missing object model",
        "missing hand model", "no such palm body", "no such object body"])
def test_a_bad_setup_file_is_a_one_line_error_naming_file_and_field(tmp_path, capsys, edit,
                                                                     field, message):
    bad = tmp_path / "bad_setup.yaml"
    text = SETUP.read_text()
    assert edit(text) != text
    bad.write_text(edit(text))
    code = main(["replay", str(resources.SAMPLE_LOG), "--setup", str(bad), "--quiet"])
    out, err = capsys.readouterr()
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1, err
    assert re.match(rf"drake-inhand replay: error: {re.escape(str(bad))}: field '{field}'", err)
    assert message in err


def test_a_model_file_drake_cannot_parse_is_named_with_its_field(tmp_path, capsys):
    broken = tmp_path / "broken.sdf"
    broken.write_text("<sdf version='1.9'><model name='cup'><link name='cup'></model></sdf>\n")
    bad = tmp_path / "bad_setup.yaml"
    bad.write_text(SETUP.read_text().replace(
        "package://drake_inhand_models/objects/bottle.sdf", str(broken)))
    code = main(["replay", str(resources.SAMPLE_LOG), "--setup", str(bad), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"drake-inhand replay: error: {bad}: field 'object_model': "
                          f"{broken.as_uri()} cannot be parsed: ")


def test_the_estimators_setup_is_a_copy():
    setup = load_setup(SETUP)
    estimator = InHandPoseEstimator(setup)
    given = estimator.setup
    assert yaml_dump_typed(given) == yaml_dump_typed(setup)
    given.joint_names.append("joint_0.0")
    given.sensing.torque_kind = "external"
    given.initial_estimate.sigma_translation = 1.0
    given.estimator.period = 1.0
    assert yaml_dump_typed(estimator.setup) == yaml_dump_typed(setup)
    assert estimator.joint_names == measured_joint_names(setup.hand_model, setup.palm_body)


def test_a_missing_setup_file_is_named(tmp_path, capsys):
    missing = tmp_path / "no_setup.yaml"
    assert main(["replay", str(resources.SAMPLE_LOG), "--setup", str(missing)]) == 2
    assert f"{missing}: setup file not found" in capsys.readouterr().err
