"""Tests of drake_inhand.sim.scenario: a scenario file round-trips, and every bad file is refused
with a ScenarioError that names the file and the offending key or field."""

import copy

import numpy as np
import pytest
from pydrake.common.schema import Transform
from pydrake.common.yaml import yaml_dump_typed
from pydrake.math import RigidTransform, RollPitchYaw

from drake_inhand.model.model_files import ALLEGRO_JOINT_NAMES
from drake_inhand.sim import scenario as scenario_module
from drake_inhand.sim.scenario import (
    GraspScript,
    ObjectConfig,
    Scenario,
    ScenarioError,
    Waypoint,
    load_scenario,
    resolve_scenario_path,
)

BOTTLE_URL = "package://drake_inhand_models/objects/bottle.sdf"
# Joint targets within the Allegro's position limits (the thumb's rotation joint_12.0 starts
# at 0.263 rad), in the order of ALLEGRO_JOINT_NAMES.
OPEN = [0.0] * 12 + [1.3, 0.0, 0.0, 0.0]
CLOSED = [0.0, 0.8, 1.3, 1.2] * 3 + [1.3, 0.6, 1.2, 1.2]
HELD = [0.0, 0.7, 1.2, 1.1] * 3 + [1.3, 0.5, 1.1, 0.75]


def valid_scenario():
    """A scenario with every section filled in, different from the defaults where it can be."""
    X_PO = RigidTransform(RollPitchYaw(np.deg2rad([10.0, -20.0, 30.0])), [0.01, 0.02, 0.08])
    return Scenario(
        description="Power grasp of the bottle, for the loader test.",
        duration=1.5,
        gravity_W=[0.0, 0.0, -9.8],
        object=ObjectConfig(
            model=BOTTLE_URL,
            body="bottle",
            symmetry_axis_O=[0.0, 0.0, 1.0],
            X_PO=Transform(X_PO),
        ),
        grasp=GraspScript(
            joint_names=list(ALLEGRO_JOINT_NAMES),
            waypoints=[
                Waypoint(phase="approach", time=0.0, q=OPEN),
                Waypoint(phase="close", time=0.4, q=CLOSED),
                Waypoint(phase="hold", time=1.0, q=HELD),
            ],
        ),
    )


def write(tmp_path, text, name="grasp_under_test.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def refused_message(path):
    with pytest.raises(ScenarioError) as raised:
        load_scenario(str(path))
    message = str(raised.value)
    assert message.startswith(f"{path}: "), f"message does not start with the file: {message}"
    # The rest of the message, so that a key found in the file's path does not count.
    return message[len(f"{path}: "):]


def test_valid_scenario_loads_back_unchanged(tmp_path):
    scenario = valid_scenario()
    text = yaml_dump_typed(scenario)
    name, loaded = load_scenario(str(write(tmp_path, text)))
    assert name == "grasp_under_test"
    # Drake's config types have no ==; their YAML is a field-by-field comparison.
    assert yaml_dump_typed(loaded) == text
    assert loaded.duration == 1.5
    assert loaded.grasp.joint_names == list(ALLEGRO_JOINT_NAMES)
    assert [w.time for w in loaded.grasp.waypoints] == [0.0, 0.4, 1.0]
    assert loaded.grasp.waypoints[2].q[15] == pytest.approx(0.75)
    X_PO = loaded.object.X_PO.GetDeterministicValue()
    expected = scenario.object.X_PO.GetDeterministicValue()
    np.testing.assert_allclose(X_PO.GetAsMatrix4(), expected.GetAsMatrix4(), atol=1e-15)


def test_default_sections_fill_what_the_file_leaves_out(tmp_path):
    scenario = valid_scenario()
    text = yaml_dump_typed(scenario)
    # Drop the whole support: section; the loader must fill in SupportConfig().
    start = text.index("support:\n")
    end = text.index("sensor:\n")
    _, loaded = load_scenario(str(write(tmp_path, text[:start] + text[end:])))
    assert loaded.support.release_time == scenario_module.SupportConfig().release_time
    assert loaded.plant_config.time_step == 0.001


@pytest.mark.parametrize(
    "edit, names",
    [
        pytest.param(lambda text: text + "colour: red\n", ["colour"], id="unknown top-level key"),
        pytest.param(
            lambda text: text.replace("hand:\n", "hand:\n  fingers: 4\n", 1),
            ["fingers", "hand"],
            id="unknown key under hand",
        ),
        pytest.param(
            lambda text: text.replace("duration: 1.5\n", "duration: fast\n", 1),
            ["duration", "fast"],
            id="wrong type",
        ),
    ],
)
def test_bad_yaml_names_file_and_key(tmp_path, edit, names):
    text = yaml_dump_typed(valid_scenario())
    edited = edit(text)
    assert edited != text
    message = refused_message(write(tmp_path, edited))
    for name in names:
        assert name in message, f"'{name}' not in: {message}"


def with_changes(change):
    scenario = copy.deepcopy(valid_scenario())
    change(scenario)
    return scenario


def set_attribute(getter, name, value):
    return lambda scenario: setattr(getter(scenario), name, value)


@pytest.mark.parametrize(
    "change, names",
    [
        pytest.param(
            set_attribute(lambda s: s.object, "model",
                          "package://drake_inhand_models/objects/no_such_object.sdf"),
            ["object.model", "no_such_object.sdf"],
            id="missing model file",
        ),
        pytest.param(
            set_attribute(lambda s: s.object, "model", "package://no_such_package/bottle.sdf"),
            ["object.model", "no_such_package"],
            id="unknown package",
        ),
        pytest.param(
            lambda s: s.grasp.waypoints[1].q.pop(),
            ["grasp.waypoints[1].q", "16", "15"],
            id="waypoint q of wrong length",
        ),
        pytest.param(
            set_attribute(lambda s: s.grasp.waypoints[2], "time", 0.4),
            ["grasp.waypoints[2].time", "0.4"],
            id="waypoint time not increasing",
        ),
        pytest.param(
            set_attribute(lambda s: s.grasp.waypoints[1], "time", -0.1),
            ["grasp.waypoints[1].time", "-0.1"],
            id="waypoint time going back",
        ),
        pytest.param(
            set_attribute(lambda s: s.sensor, "sigma_q", -0.002),
            ["sensor", "sigma_q", "-0.002"],
            id="negative sensor sigma",
        ),
        pytest.param(
            set_attribute(lambda s: s.plant_config, "time_step", 0.02),
            ["plant_config.time_step", "0.02"],
            id="time step too long for SAP",
        ),
        pytest.param(
            set_attribute(lambda s: s.plant_config, "contact_model", "hydroelastic"),
            ["plant_config.contact_model", "'hydroelastic'", "hydroelastic_with_fallback"],
            id="strict hydroelastic, which fails on the hand's rigid pairs",
        ),
        pytest.param(
            set_attribute(lambda s: s.hand, "kp", float("inf")),
            ["hand.kp", "inf"],
            id="infinite joint stiffness",
        ),
        pytest.param(
            set_attribute(lambda s: s.hand, "kd", -0.1),
            ["hand.kd", "-0.1"],
            id="negative joint damping gain",
        ),
    ],
)
def test_bad_values_name_file_and_field(tmp_path, change, names):
    text = yaml_dump_typed(with_changes(change))
    message = refused_message(write(tmp_path, text))
    for name in names:
        assert name in message, f"'{name}' not in: {message}"


def test_unknown_scenario_name_lists_the_available_ones(tmp_path, monkeypatch):
    for name in ("power_grasp", "pinch_grasp"):
        write(tmp_path, yaml_dump_typed(valid_scenario()), f"{name}.yaml")
    monkeypatch.setattr(scenario_module, "DIAGRAMS_DIR", tmp_path)
    assert resolve_scenario_path("pinch_grasp") == tmp_path / "pinch_grasp.yaml"
    with pytest.raises(ScenarioError) as raised:
        load_scenario("power_grip")
    message = str(raised.value)
    assert "'power_grip'" in message
    assert "pinch_grasp, power_grasp" in message


def test_missing_yaml_path_names_the_path(tmp_path):
    path = tmp_path / "absent.yaml"
    with pytest.raises(ScenarioError, match="not found") as raised:
        resolve_scenario_path(str(path))
    assert str(raised.value).startswith(f"{path}: ")



@pytest.mark.parametrize("name", scenario_module.scenario_names())
def test_every_named_scenario_loads(name):
    """The scenarios in diagrams/ stay valid as the schema changes."""
    loaded_name, scenario = load_scenario(name)
    assert loaded_name == name
    assert len(scenario.grasp.waypoints) >= 1
