"""The files a user writes (a scenario, a setup, a joint map) are checked when they are loaded,
before anything is built or simulated (issue 37): bad YAML, values that are not finite or
beyond their limits, models and joint maps of the wrong shape. Each is refused through the
command line with exit status 2 and one line naming the file and the field or line, no
traceback, the file unchanged, and within a few seconds."""

import hashlib
import re
import shutil
import time
from pathlib import Path

import pytest

from drake_inhand.cli import main
from drake_inhand.inputs.yaml_checks import MAX_YAML_BYTES, MAX_YAML_NODES
from drake_inhand.logs.joint_map import load_joint_map
from drake_inhand.logs.open_log import open_log
from drake_inhand.logs.writers import write_allegro_lcm_log
from drake_inhand.model import model_files, resources
from drake_inhand.model.model_files import ALLEGRO_JOINT_NAMES
from drake_inhand.model.setup import load_setup
from drake_inhand.sim.scenario import (
    DIAGRAMS_DIR,
    MAX_DURATION,
    MAX_WAYPOINTS,
    load_scenario,
)
from drake_inhand.sim.setup_files import shipped_setup_path
from drake_inhand.systems.sensors import MAX_RATE_HZ

SCENARIO = DIAGRAMS_DIR / "power_grasp.yaml"
SETUP = shipped_setup_path("power_grasp")
# A refusal comes from the checks at load time, before any diagram is built: far under the
# 10 s the issue allows (a load takes well under a second; the slowest case, a file at the
# size limit, a few seconds on a loaded 2-core machine).
FAST_S = 6.0
# A map of the sample log's joint names onto the model's, as a user would write it.
NAME_MAP = "joints:\n" + "".join(f"  {name}: {name}\n" for name in ALLEGRO_JOINT_NAMES)


def _digest(path: Path) -> str:
    if path.is_dir():
        return "directory: " + ",".join(sorted(p.name for p in path.iterdir()))
    return hashlib.sha256(path.read_bytes()).hexdigest()


def refuse(capsys, argv: list[str], bad: Path, *fragments: str) -> str:
    """Runs the command, which must refuse ``bad``: exit 2, nothing on stdout, one line on
    stderr that names the command, the file and every fragment, no traceback, the file
    unchanged, in under FAST_S. Returns the line."""
    before = _digest(bad)
    start = time.perf_counter()
    code = main(argv)
    elapsed = time.perf_counter() - start
    out, err = capsys.readouterr()
    assert code == 2, (code, out, err)
    assert "Traceback" not in out + err
    assert out == "", out
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"drake-inhand {argv[0]}: error: {bad}: "), lines[0]
    for fragment in fragments:
        assert fragment in lines[0], f"{fragment!r} not in: {lines[0]}"
    assert _digest(bad) == before, f"{bad} changed"
    assert elapsed < FAST_S, f"took {elapsed:.1f} s: it must fail before building anything"
    return lines[0]


def write(path: Path, content: str | bytes) -> Path:
    if isinstance(content, str):
        content = content.encode()
    path.write_bytes(content)
    return path


def simulate(tmp_path, capsys, content, *fragments, name="scenario.yaml"):
    bad = write(tmp_path / name, content)
    return refuse(capsys, ["simulate", str(bad), "--quiet"], bad, *fragments)


def replay_setup(tmp_path, capsys, content, *fragments):
    bad = write(tmp_path / "setup.yaml", content)
    return refuse(capsys, ["replay", str(resources.SAMPLE_LOG), "--setup", str(bad), "--quiet"],
                  bad, *fragments)


def replay_joint_map(tmp_path, capsys, content, *fragments):
    bad = write(tmp_path / "map.yaml", content)
    return refuse(capsys, ["replay", str(resources.SAMPLE_LOG), "--setup", str(SETUP),
                           "--joint-map", str(bad), "--quiet"], bad, *fragments)


def test_the_unedited_files_load(tmp_path):
    """The bases every case below edits are valid, so that each refusal is the edit's."""
    assert load_scenario(str(SCENARIO))[0] == "power_grasp"
    load_setup(SETUP)
    assert load_joint_map(write(tmp_path / "map.yaml", NAME_MAP)).joints["joint_3.0"] == \
        "joint_3.0"


# --- YAML itself: the same checks for a scenario, a setup and a joint map ---------------------

KINDS = {
    "scenario": (SCENARIO.read_text, simulate),
    "setup": (SETUP.read_text, replay_setup),
    "joint map": (lambda: NAME_MAP, replay_joint_map),
}

YAML_CASES = {
    # edit of the base text (str or bytes), what the line must name
    "syntax error": (lambda text: text + "broken: [1, 2\n", ["line", "not valid YAML"]),
    "tab in the indentation": (lambda text: text + "extra:\n\tkey: 1\n",
                               ["line", "a tab in the indentation"]),
    "NUL byte": (lambda text: text.encode() + b"extra: a\0b\n", ["line", "NUL byte"]),
    "control character": (lambda text: text + "extra: a\x01b\n",
                          ["line", "characters are not allowed", "#x0001"]),
    "python tag": (lambda text: text + "extra: !!python/object/apply:os.system [touch PWNED]\n",
                   ["line", "!!python/object/apply:os.system", "not allowed"]),
    "invalid UTF-8": (lambda text: text.encode() + b"# caf\xe9\n", ["line", "not UTF-8"]),
    "duplicate key": (lambda text: re.sub(r"^(\S+:.*\n)", r"\1\1", text, count=1, flags=re.M),
                      ["duplicate key", "first at line"]),
    "key read as a boolean": (lambda text: text + "on: 1\n", ["'on'", "boolean"]),
    "alias bomb": (lambda text: text + "_bomb: &b0 [0, 0, 0, 0, 0, 0, 0, 0, 0, 0]\n" + "".join(
        f"_b{i}: &b{i} [*b{i - 1}, *b{i - 1}, *b{i - 1}, *b{i - 1}, *b{i - 1}, *b{i - 1}, "
        f"*b{i - 1}, *b{i - 1}, *b{i - 1}, *b{i - 1}]\n" for i in range(1, 9)),
        ["line", f"over {MAX_YAML_NODES} values"]),
    "deep nesting": (lambda text: text + "_deep: " + "[" * 500 + "]" * 500 + "\n",
                     ["nest"]),
    "an empty file": (lambda text: "", ["is empty"]),
    "a list at the top": (lambda text: "- joints\n- hand\n", ["line 1", "the top level is a list"]),
}


@pytest.mark.parametrize("case", YAML_CASES)
@pytest.mark.parametrize("kind", KINDS)
def test_bad_yaml_is_one_line_naming_the_file_and_line(tmp_path, capsys, monkeypatch, kind,
                                                       case):
    base, run = KINDS[kind]
    edit, fragments = YAML_CASES[case]
    text = base()
    edited = edit(text)
    assert edited != text
    monkeypatch.chdir(tmp_path)  # where the python tag would have left PWNED
    run(tmp_path, capsys, edited, *fragments)
    assert not (tmp_path / "PWNED").exists()


def test_a_duplicate_key_deep_in_a_scenario_names_the_key_and_both_lines(tmp_path, capsys):
    text = SCENARIO.read_text()
    lines = text.splitlines(keepends=True)
    first = next(i for i, line in enumerate(lines) if line.startswith("  kp:"))
    edited = "".join(lines[:first + 1] + ["  kp: 30.0\n"] + lines[first + 1:])
    simulate(tmp_path, capsys, edited, f"line {first + 2}", "duplicate key 'kp'",
             f"first at line {first + 1}")


@pytest.mark.parametrize("kind", KINDS)
def test_a_directory_is_named_as_such(tmp_path, capsys, kind):
    run = {"scenario": ["simulate", "{}"], "setup": [
        "replay", str(resources.SAMPLE_LOG), "--setup", "{}"], "joint map": [
        "replay", str(resources.SAMPLE_LOG), "--setup", str(SETUP), "--joint-map", "{}"]}[kind]
    folder = tmp_path / "folder.yaml"
    folder.mkdir()
    refuse(capsys, [arg.format(folder) for arg in run] + ["--quiet"], folder, "is a directory")


@pytest.mark.parametrize("kind", KINDS)
def test_a_huge_file_fails_at_once(tmp_path, capsys, kind):
    """A single 100 MB string: refused by its size, not after minutes of parsing."""
    base, run = KINDS[kind]
    text = base() + "_huge: '" + "x" * 100_000_000 + "'\n"
    try:
        line = run(tmp_path, capsys, text, f"at most {MAX_YAML_BYTES} bytes")
    finally:
        for path in tmp_path.glob("*.yaml"):
            path.unlink()  # pytest keeps the last runs' folders: no 100 MB left behind
    assert re.search(r": is 1\d{8} bytes;", line), line


def test_a_file_just_over_the_limit_is_refused_and_one_under_loads(tmp_path):
    text = SCENARIO.read_text()
    pad = MAX_YAML_BYTES - len(text.encode()) - len("# \n")
    load_scenario(str(write(tmp_path / "under.yaml", text + "# " + "x" * pad + "\n")))
    with pytest.raises(ValueError, match=f"at most {MAX_YAML_BYTES} bytes"):
        load_scenario(str(write(tmp_path / "over.yaml", text + "# " + "x" * (pad + 1) + "\n")))


def test_a_bad_value_at_the_end_of_a_file_at_the_size_limit_fails_within_10_s(tmp_path,
                                                                              capsys):
    """The slowest refusal a file can cause: Drake's pure-Python loader reads a file at the
    size limit (~2,000 waypoints), fails on its last value, and the field is located."""
    text = SCENARIO.read_text()
    end = text.index("support:\n")
    waypoint = ("  - {phase: hold, time: %d.0, q: [0.0, 0.8, 1.3, 1.2,  0.0, 0.8, 1.3, 1.2,  "
                "0.0, 0.8, 1.3, 1.2,  1.3, 0.6, 1.2, 1.2]}\n")
    bad = "  - {phase: hold, time: soon, q: []}\n"
    count = (MAX_YAML_BYTES - len(text) - len(bad)) // len(waypoint % 9999)
    edited = text[:end] + "".join(waypoint % (3 + i) for i in range(count)) + bad + text[end:]
    assert 0.99 * MAX_YAML_BYTES < len(edited.encode()) <= MAX_YAML_BYTES
    path = write(tmp_path / "scenario.yaml", edited)
    start = time.perf_counter()
    assert main(["simulate", str(path), "--quiet"]) == 2
    assert time.perf_counter() - start < 10.0
    assert "field 'grasp.waypoints': could not convert string to float: 'soon'" in \
        capsys.readouterr().err


# --- Scenario values ---------------------------------------------------------------------------

def _replace(old: str, new: str):
    def edit(text: str) -> str:
        assert old in text, old
        return text.replace(old, new, 1)
    return edit


SCENARIO_CASES = {
    # edit of diagrams/power_grasp.yaml, what the line must name
    "NaN in object.X_PO": (
        _replace("translation: [0.06, -0.01, 0.025]", "translation: [.nan, -0.01, 0.025]"),
        ["object.X_PO", "finite", "nan"]),
    "NaN in an !Rpy": (
        _replace("rotation: !Rpy { deg: [-90.0, 0.0, 8.0] }",
                 "rotation: !Rpy { deg: [.nan, 0, 8] }"),
        ["object.X_PO", "finite", "Rpy"]),
    "inf in hand.X_WP": (
        _replace("translation: [0.0, 0.0, 0.2]", "translation: [0.0, 0.0, .inf]"),
        ["hand.X_WP", "finite", "inf"]),
    "inf in the hand's !Rpy": (
        _replace("rotation: !Rpy { deg: [90.0, 0.0, 0.0] }",
                 "rotation: !Rpy { deg: [.inf, 0, 0] }"),
        ["hand.X_WP", "finite"]),
    "an !AngleAxis that is no rotation": (
        _replace("rotation: !Rpy { deg: [-90.0, 0.0, 8.0] }",
                 "rotation: !AngleAxis { angle_deg: 10, axis: [0, 0, 0] }"),
        ["object.X_PO", "not a rotation", "non-zero"]),
    "a distribution for object.X_PO": (
        _replace("translation: [0.06, -0.01, 0.025]",
                 "translation: !UniformVector { min: [0, 0, 0], max: [0.1, 0.1, 0.1] }"),
        ["object.X_PO", "fixed pose"]),
    "NaN in vision.translation_error": (
        _replace("translation_error: [0.004, -0.003, 0.003]",
                 "translation_error: [0.004, .nan, 0.003]"),
        ["vision.translation_error", "finite"]),
    "inf in vision.rotation_error_deg": (
        _replace("rotation_error_deg: [2.0, -1.5, 1.0]", "rotation_error_deg: [2.0, -.inf, 1.0]"),
        ["vision.rotation_error_deg", "finite"]),
    "NaN in gravity_W": (lambda text: text + "gravity_W: [0.0, 0.0, .nan]\n",
                         ["gravity_W", "finite"]),
    "sensor rate of 1 GHz": (_replace("rate_hz: 1000.0", "rate_hz: 1.0e9"),
                             ["rate_hz", "1000000000.0", f"{MAX_RATE_HZ:g} Hz"]),
    "duration of 1e6 s": (_replace("duration: 2.5", "duration: 1.0e6"),
                          ["duration", f"{MAX_DURATION:g}", "1000000.0"]),
    "infinite duration": (_replace("duration: 2.5", "duration: .inf"), ["duration", "inf"]),
    "NaN duration": (_replace("duration: 2.5", "duration: .nan"), ["duration", "nan"]),
    "a target of 1e6 rad": (
        _replace("q: [0.0, 0.8, 1.3, 1.2,  0.0, 0.8, 1.3, 1.2,  0.0, 0.8, 1.3, 1.2,  1.3, 0.6,",
                 "q: [0.0, 1.0e6, 1.3, 1.2,  0.0, 0.8, 1.3, 1.2,  0.0, 0.8, 1.3, 1.2,  1.3, 0.6,"),
        ["grasp.waypoints[2].q", "joint_1.0", "1e+06 rad", "limits [-0.196, 1.61]"]),
    "a target well below a limit": (
        _replace("1.3, 0.0, 0.0, 0.0]", "-0.3, 0.0, 0.0, 0.0]"),
        ["grasp.waypoints[0].q", "joint_12.0", "-0.3 rad", "0.5 rad outside",
         "limits [0.263, 1.396]"]),
    "a rate and a duration that log too many samples": (
        lambda text: _replace("duration: 2.5", "duration: 40.0")(
            _replace("rate_hz: 1000.0", "rate_hz: 20000.0")(text)),
        ["field 'duration'", "40 s at the sensor's 20000 Hz", "800000 samples"]),
    "an infinite waypoint time": (_replace("time: 2.5", "time: .inf"),
                                  ["grasp.waypoints[3].time", "finite"]),
    "a joint the hand does not have": (_replace("joint_15.0]", "thumb_tip]"),
                                       ["grasp.joint_names", "thumb_tip", "joint_15.0"]),
    "a missing object model": (_replace("objects/bottle.sdf", "objects/no_such_bottle.sdf"),
                               ["object.model", "no_such_bottle.sdf", "does not exist"]),
    "a palm body the hand does not have": (
        _replace("palm_body: palm_link", "palm_body: palm"),
        ["hand.palm_body", "'palm'", "its bodies are palm_link"]),
    "an object body the model does not have": (
        _replace("body: bottle", "body: cup"), ["object.body", "'cup'", "its bodies are bottle"]),
}


@pytest.mark.parametrize("case", SCENARIO_CASES)
def test_a_bad_scenario_value_is_one_line_naming_the_field(tmp_path, capsys, case):
    edit, fragments = SCENARIO_CASES[case]
    simulate(tmp_path, capsys, edit(SCENARIO.read_text()), *fragments)


def test_a_duration_override_that_logs_too_many_samples_is_refused(tmp_path, capsys):
    """--duration is checked against the scenario's sensor rate before the diagram is built:
    600 s is allowed alone, but not at 20 kHz."""
    path = write(tmp_path / "fast.yaml", _replace("rate_hz: 1000.0", "rate_hz: 20000.0")(
        SCENARIO.read_text()))
    refuse(capsys, ["simulate", str(path), "--duration", "600", "--quiet"], path,
           "field 'duration'", "600 s at the sensor's 20000 Hz", "12000000 samples")


def test_more_waypoints_than_the_limit_are_refused(tmp_path, capsys):
    """MAX_WAYPOINTS + 1 waypoints (the same one by alias, to stay within the file size
    limit): refused by their number before anything else is looked at."""
    text = SCENARIO.read_text()
    start, end = text.index("  waypoints:\n"), text.index("support:\n")
    waypoints = ("  waypoints:\n  - &w {phase: hold, time: 0.0, q: [0.0]}\n"
                 + "  - *w\n" * MAX_WAYPOINTS)
    edited = text[:start] + waypoints + text[end:]
    simulate(tmp_path, capsys, edited, "grasp.waypoints", f"{MAX_WAYPOINTS + 1} entries",
             f"at most {MAX_WAYPOINTS}")


def test_a_scenario_model_path_is_taken_from_the_scenario_folder(tmp_path, monkeypatch):
    """As in a setup: a plain relative path is relative to the file, not the current folder."""
    folder = tmp_path / "mine"
    (folder / "models").mkdir(parents=True)
    shutil.copy(model_files.make_package_map().ResolveUrl(
        "package://drake_inhand_models/objects/bottle.sdf"), folder / "models" / "copy.sdf")
    path = write(folder / "grasp.yaml", SCENARIO.read_text().replace(
        "package://drake_inhand_models/objects/bottle.sdf", "models/copy.sdf"))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    _, scenario = load_scenario(str(path))
    assert scenario.object.model == (folder / "models" / "copy.sdf").as_uri()


# --- Setup values ------------------------------------------------------------------------------

SETUP_CASES = {
    "NaN in the initial estimate's !Rpy": (
        _replace("deg: [-90.0, 0.0, 7.999999999999992]", "deg: [-90.0, .nan, 8.0]"),
        ["initial_estimate.X_PO", "finite", "Rpy"]),
    "inf in the initial estimate's translation": (
        _replace("translation: [0.06, -0.01, 0.025]", "translation: [0.06, -.inf, 0.025]"),
        ["initial_estimate.X_PO", "finite", "inf"]),
    "a distribution for the initial estimate": (
        _replace("translation: [0.06, -0.01, 0.025]",
                 "translation: !UniformVector { min: [0, 0, 0], max: [0.1, 0.1, 0.1] }"),
        ["initial_estimate.X_PO", "fixed pose"]),
    "NaN in gravity_P": (_replace("gravity_P: [0.0, -9.81,", "gravity_P: [.nan, -9.81,"),
                         ["gravity_P", "finite"]),
    "a list where the sensing fields go": (
        lambda text: re.sub(r"^sensing:\n(  .*\n)+", "sensing: [0.002, 0.02]\n", text,
                            flags=re.M),
        ["sensing", "expected a mapping of JointSensing fields, got a list"]),
}


@pytest.mark.parametrize("case", SETUP_CASES)
def test_a_bad_setup_value_is_one_line_naming_the_field(tmp_path, capsys, case):
    edit, fragments = SETUP_CASES[case]
    edited = edit(SETUP.read_text())
    assert edited != SETUP.read_text()
    replay_setup(tmp_path, capsys, edited, *fragments)


# --- Joint maps --------------------------------------------------------------------------------

JOINT_MAP_CASES = {
    "a list of joints": ("joints: [a, b]\n", ["field 'joints' is a list", "expected"]),
    "null joints": ("joints:\n", ["field 'joints' is None"]),
    "another field": (NAME_MAP + "columns: 16\n", ["unknown field 'columns'"]),
    "a negative index": ("joints:\n  -1: joint_0.0\n", ["index -1", ">= 0"]),
    "an index given twice": ("joints:\n  0: joint_0.0\n  \"0\": joint_1.0\n",
                             ["log joint '0' twice"]),
    "a number for a model joint": ("joints:\n  0: 5\n", ["field 'joints.0' is 5"]),
    "a float key": ("joints:\n  0.0: joint_0.0\n", ["'0.0'", "read as a number"]),
    "two log joints on one model joint": ("joints:\n  0: joint_0.0\n  1: joint_0.0\n",
                                          ["several log joints onto joint_0.0"]),
}


@pytest.mark.parametrize("case", JOINT_MAP_CASES)
def test_a_joint_map_of_the_wrong_shape_is_one_line_naming_the_field(tmp_path, capsys, case):
    content, fragments = JOINT_MAP_CASES[case]
    replay_joint_map(tmp_path, capsys, content, *fragments)


def test_integer_keys_are_log_column_indices(tmp_path, capsys):
    """``0: joint_0.0``, the natural map for an LCM log, is the same map as ``"0": joint_0.0``
    and replays an LCM log as the map of quoted indices does."""
    reversed_names = list(reversed(ALLEGRO_JOINT_NAMES))
    integers = write(tmp_path / "integers.yaml", "joints:\n" + "".join(
        f"  {i}: {name}\n" for i, name in enumerate(reversed_names)))
    strings = write(tmp_path / "strings.yaml", "joints:\n" + "".join(
        f"  \"{i}\": {name}\n" for i, name in enumerate(reversed_names)))
    assert load_joint_map(integers) == load_joint_map(strings)
    assert load_joint_map(integers).joints["0"] == "joint_15.0"

    log = open_log(resources.SAMPLE_LOG)
    in_order = write_allegro_lcm_log(tmp_path / "in_order.lcm", log.t, log.q, log.v, log.tau)
    # The same log with its columns in reverse model order, which the maps undo.
    reversed_log = write_allegro_lcm_log(tmp_path / "reversed.lcm", log.t, log.q[:, ::-1],
                                         log.v[:, ::-1], log.tau[:, ::-1])
    tums = []
    for lcm, options in ((in_order, []), (reversed_log, ["--joint-map", str(integers)]),
                         (reversed_log, ["--joint-map", str(strings)])):
        tum = tmp_path / f"estimate_{len(tums)}.tum"
        code = main(["replay", str(lcm), "--setup", str(SETUP), *options, "--quiet",
                     "--tum", str(tum)])
        out, err = capsys.readouterr()
        assert code == 0, err
        tums.append(tum.read_text())
    assert tums[1] == tums[0] and tums[2] == tums[0]
