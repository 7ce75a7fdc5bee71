"""Bad command-line input (issue 37): arguments and output paths fail in one line before
anything runs, no input or earlier output is touched, files are written whole, and a closed
stdout or a SIGTERM costs no file and prints no traceback."""

import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from drake_inhand import cli
from drake_inhand.logs.atomic_files import atomic_output, check_output_paths
from drake_inhand.logs.native import load_native_log, save_native_log
from drake_inhand.model.resources import SAMPLE_LOG
from drake_inhand.sim.scenario import DIAGRAMS_DIR

ROOT = Path(__file__).resolve().parents[1]
# A failure on an argument or an output path comes before anything is built: well under this.
BEFORE_THE_RUN_S = 3.0
# The smallest real run (no estimator): what the cases that must run use.
SHORT_RUN = ["--duration", "0.05", "--no-estimator", "--quiet"]


def snapshot(folder: Path) -> dict:
    """Every file and folder under ``folder``: bytes and mtime of files, so that a changed
    input, a destroyed earlier output or a temporary left behind all show as a difference."""
    return {path.relative_to(folder): (path.read_bytes(), path.stat().st_mtime_ns)
            if path.is_file() else "folder" for path in sorted(folder.rglob("*"))}


@pytest.fixture
def no_run(monkeypatch):
    """Any simulation or replay started is a test failure: errors must come before."""
    def refuse(*args, **kwargs):
        raise AssertionError("the run started")
    monkeypatch.setattr(cli, "run_simulation", refuse)
    monkeypatch.setattr(cli, "run_replay", refuse)


def fails_before_the_run(argv, capsys, folder: Path, *expected: str) -> str:
    """Runs ``argv``; asserts exit 2, one line on stderr naming ``expected``, no traceback,
    nothing under ``folder`` changed, and that it took no time. Returns the line."""
    before = snapshot(folder)
    start = time.perf_counter()
    code = cli.main(argv)
    elapsed = time.perf_counter() - start
    captured = capsys.readouterr()
    assert code == 2, captured
    line = captured.err
    assert line.endswith("\n") and line.count("\n") == 1, line
    assert "Traceback" not in line and line.startswith("drake-inhand "), line
    for text in expected:
        assert text in line, (text, line)
    assert snapshot(folder) == before
    assert elapsed < BEFORE_THE_RUN_S
    return line


@pytest.fixture
def victim_scenario(tmp_path) -> Path:
    path = tmp_path / "victim.yaml"
    shutil.copy(DIAGRAMS_DIR / "fingertip_grasp.yaml", path)
    return path


@pytest.fixture
def victim_log(tmp_path) -> Path:
    path = tmp_path / "victim.npz"
    shutil.copy(SAMPLE_LOG, path)
    return path


# --- Arguments --------------------------------------------------------------------------------


@pytest.mark.parametrize("argv, expected", [
    (["--duration", "inf"], ["argument --duration", "finite number of seconds > 0", "'inf'"]),
    (["--duration", "nan"], ["argument --duration", "finite number of seconds > 0", "'nan'"]),
    (["--duration", "-1"], ["argument --duration", "> 0", "'-1'"]),
    (["--duration", "1e6"], ["argument --duration", "at most 600 s", "'1e6'"]),
    (["--seed", str(2**63), "--log", "x.npz"],
     ["argument --seed", "0 to 2**63 - 1", "int64", str(2**63)]),
    (["--seed", "-1"], ["argument --seed", "0 to 2**63 - 1", "'-1'"]),
    (["--estimator-period", "nan"], ["argument --estimator-period", "finite number"]),
    (["--estimator-period", "0.5"], ["--estimator-period", "must be 1–100 ms", "0.5 s"]),
    (["--log", "name"], ["argument --log", "ending in .npz", "'name'"]),
    (["--plot", "name"], ["argument --plot", "ending in .png", "'name'"]),
])
def test_a_bad_simulate_argument_fails_in_one_line_before_anything_runs(
        tmp_path, monkeypatch, capsys, no_run, argv, expected):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "x.npz").write_bytes(b"an earlier log")
    fails_before_the_run(["simulate", "fingertip_grasp", *argv], capsys, tmp_path, *expected)
    assert not (tmp_path / "name").exists() and not (tmp_path / "name.png").exists()


def test_a_bad_replay_period_fails_before_the_log_is_read(tmp_path, capsys, no_run, victim_log):
    fails_before_the_run(["replay", str(victim_log), "--period", "inf"], capsys, tmp_path,
                         "argument --period", "finite number of seconds")
    fails_before_the_run(["replay", str(victim_log), "--period", "0.0001"], capsys, tmp_path,
                         "--period", "must be 1–100 ms")


def test_an_unknown_option_is_one_line_too(capsys):
    assert cli.main(["simulate", "fingertip_grasp", "--frobnicate"]) == 2
    err = capsys.readouterr().err
    assert err == "drake-inhand simulate: error: unrecognized arguments: --frobnicate\n"


# --- Output paths -----------------------------------------------------------------------------


def test_summary_into_a_folder_fails_before_the_run(tmp_path, capsys, no_run):
    folder = tmp_path / "DIR"
    folder.mkdir()
    fails_before_the_run(["simulate", "fingertip_grasp", "--summary", str(folder)], capsys,
                         tmp_path, "--summary", str(folder), "is a folder")


def test_log_into_a_folder_fails_before_the_run(tmp_path, capsys, no_run):
    folder = tmp_path / "DIR.npz"
    folder.mkdir()
    fails_before_the_run(["simulate", "fingertip_grasp", "--log", str(folder)], capsys,
                         tmp_path, "--log", str(folder), "is a folder")


def test_replay_csv_into_a_folder_fails_before_the_log_is_read(tmp_path, capsys, no_run,
                                                               victim_log):
    folder = tmp_path / "DIR"
    folder.mkdir()
    fails_before_the_run(["replay", str(victim_log), "--csv", str(folder)], capsys, tmp_path,
                         "--csv", str(folder), "is a folder")


def test_html_where_nothing_can_be_written_fails_before_the_run(tmp_path, capsys, no_run):
    fails_before_the_run(["simulate", "fingertip_grasp", "--html", "/proc/x.html"], capsys,
                         tmp_path, "--html /proc/x.html", "cannot write in /proc")
    assert not Path("/proc/x.html").exists()


def test_an_output_under_a_file_fails_before_the_run(tmp_path, capsys, no_run):
    (tmp_path / "file").write_text("not a folder")
    fails_before_the_run(["simulate", "fingertip_grasp", "--summary",
                          str(tmp_path / "file" / "x.json")], capsys, tmp_path,
                         "--summary", "cannot create its folder")


def test_a_failing_output_leaves_no_folder_made_for_an_earlier_one(tmp_path, capsys, no_run):
    fails_before_the_run(["simulate", "fingertip_grasp", "--summary",
                          str(tmp_path / "new" / "dir" / "s.json"), "--html", "/proc/x.html"],
                         capsys, tmp_path, "--html /proc/x.html", "cannot write in /proc")


def test_an_output_inside_the_bag_folder_fails_and_the_bag_stays(tmp_path, capsys, no_run):
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    fails_before_the_run(["replay", str(bag), "--csv", str(bag / "metadata.yaml")], capsys,
                         tmp_path, f"--csv {bag / 'metadata.yaml'}", f"inside the log {bag}")


def test_a_summary_through_a_link_is_written_to_its_target_with_its_mode(tmp_path, capsys):
    target = tmp_path / "real" / "s.json"
    target.parent.mkdir()
    target.write_text("an earlier summary")
    target.chmod(0o600)
    link = tmp_path / "link.json"
    link.symlink_to(target)
    assert cli.main(["simulate", "fingertip_grasp", *SHORT_RUN, "--summary", str(link)]) == 0
    assert f"summary: {link}" in capsys.readouterr().out
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert json.loads(target.read_text())["scenario"] == "fingertip_grasp"
    assert stat.S_IMODE(target.stat().st_mode) == 0o600
    assert sorted(path.name for path in target.parent.iterdir()) == ["s.json"]


def test_two_outputs_on_one_path_fail_and_the_earlier_file_stays(tmp_path, capsys, no_run):
    same = tmp_path / "same.npz"
    same.write_bytes(b"an earlier log")
    fails_before_the_run(["simulate", "fingertip_grasp", "--log", str(same), "--summary",
                          str(tmp_path / "." / "same.npz")], capsys, tmp_path,
                         "--log and --summary are the same file")


def test_a_summary_over_the_scenario_fails_and_the_scenario_stays(tmp_path, capsys, no_run,
                                                                  victim_scenario):
    fails_before_the_run(["simulate", str(victim_scenario), "--summary", str(victim_scenario)],
                         capsys, tmp_path, f"--summary {victim_scenario}", "is the scenario")


def test_a_hard_link_to_the_scenario_is_the_scenario(tmp_path, capsys, no_run, victim_scenario):
    link = tmp_path / "link.json"
    os.link(victim_scenario, link)
    fails_before_the_run(["simulate", str(victim_scenario), "--plot", str(tmp_path / "p.png"),
                          "--summary", str(link)], capsys, tmp_path, "is the scenario")


def test_a_tum_over_the_input_log_fails_and_the_log_stays(tmp_path, capsys, no_run,
                                                          victim_log):
    fails_before_the_run(["replay", str(victim_log), "--tum", str(victim_log)], capsys,
                         tmp_path, f"--tum {victim_log}", "is the log this run reads")


def test_an_output_over_the_setup_or_joint_map_fails(tmp_path, capsys, no_run, victim_log):
    setup, joint_map = tmp_path / "setup.yaml", tmp_path / "map.yaml"
    setup.write_text("anything: 1\n")
    joint_map.write_text("a: b\n")
    fails_before_the_run(["replay", str(victim_log), "--setup", str(setup), "--csv",
                          str(setup)], capsys, tmp_path, "is the setup")
    fails_before_the_run(["replay", str(victim_log), "--scenario", "power_grasp", "--joint-map",
                          str(joint_map), "--summary", str(joint_map)], capsys, tmp_path,
                         "is the joint map")


def test_a_summary_in_a_missing_folder_is_written_there(tmp_path, capsys):
    summary = tmp_path / "missing" / "dir" / "x.json"
    assert cli.main(["simulate", "fingertip_grasp", *SHORT_RUN, "--summary", str(summary)]) == 0
    assert f"summary: {summary}" in capsys.readouterr().out
    assert json.loads(summary.read_text())["scenario"] == "fingertip_grasp"
    assert sorted(path.name for path in summary.parent.iterdir()) == ["x.json"]


def test_an_existing_output_is_replaced_whole_and_the_printed_paths_are_written(tmp_path,
                                                                               capsys):
    log, summary = tmp_path / "run.npz", tmp_path / "s.json"
    log.write_bytes(b"an earlier log")
    assert cli.main(["simulate", "fingertip_grasp", *SHORT_RUN, "--log", str(log),
                     "--summary", str(summary)]) == 0
    out = capsys.readouterr().out
    assert f"log: {log}" in out and f"summary: {summary}" in out
    assert load_native_log(log).scenario == "fingertip_grasp"
    assert sorted(path.name for path in tmp_path.iterdir()) == ["run.npz", "s.json"]


# --- Atomic writes ----------------------------------------------------------------------------


@pytest.mark.parametrize("interruption", [OSError("disk full"), SystemExit(143),
                                          KeyboardInterrupt()])
def test_an_interrupted_write_leaves_the_earlier_file_and_no_temporary(tmp_path, interruption):
    target = tmp_path / "out.json"
    target.write_text("earlier")
    with pytest.raises(type(interruption)), atomic_output(target) as temporary:
        temporary.write_text("half of the new")
        raise interruption
    assert sorted(tmp_path.iterdir()) == [target] and target.read_text() == "earlier"


def test_an_interrupted_log_save_leaves_the_earlier_log_and_no_temporary(tmp_path,
                                                                       monkeypatch):
    path = tmp_path / "run.npz"
    save_native_log(path, load_native_log(SAMPLE_LOG))
    before = snapshot(tmp_path)

    def interrupted(file, **arrays):
        file.write(b"PK half a zip")
        raise SystemExit(143)
    monkeypatch.setattr(np, "savez_compressed", interrupted)
    with pytest.raises(SystemExit):
        save_native_log(path, load_native_log(SAMPLE_LOG))
    assert snapshot(tmp_path) == before


def test_the_output_check_creates_nothing_when_it_fails(tmp_path):
    """A clash is found before any folder is created for the other outputs."""
    with pytest.raises(ValueError, match="--a and --b are the same file"):
        check_output_paths({"--c": tmp_path / "new" / "c.json", "--a": tmp_path / "x",
                            "--b": tmp_path / "x"}, {})
    assert list(tmp_path.iterdir()) == []


# --- A closed stdout and SIGTERM: real processes -----------------------------------------------


def command(*argv: str) -> list[str]:
    return [sys.executable, "-m", "drake_inhand.cli", *argv]


def environment(buffered: bool) -> dict:
    env = dict(os.environ)
    env.pop("PYTHONUNBUFFERED", None)
    if not buffered:
        env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.mark.parametrize("buffered", [True, False])
def test_a_closed_stdout_costs_no_file_and_prints_no_traceback(tmp_path, buffered):
    log, summary = tmp_path / "x.npz", tmp_path / "s.json"
    process = subprocess.Popen(
        command("simulate", "fingertip_grasp", *SHORT_RUN, "--log", str(log),
                "--summary", str(summary)),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT, env=environment(buffered))
    process.stdout.close()  # as `| true` does: every write to stdout fails
    err = process.stderr.read().decode()
    assert process.wait(timeout=120) == cli.EXIT_BROKEN_PIPE, err
    assert "Traceback" not in err and "BrokenPipeError" not in err, err
    assert load_native_log(log).scenario == "fingertip_grasp"
    assert json.loads(summary.read_text())["scenario"] == "fingertip_grasp"
    assert sorted(path.name for path in tmp_path.iterdir()) == ["s.json", "x.npz"]


def test_stdout_piped_into_head_costs_no_file(tmp_path):
    log, summary = tmp_path / "x.npz", tmp_path / "s.json"
    pipeline = " ".join(command("simulate", "fingertip_grasp", *SHORT_RUN, "--log", str(log),
                                "--summary", str(summary))) + " | head -c 1"
    result = subprocess.run(["bash", "-o", "pipefail", "-c", pipeline], capture_output=True,
                            text=True, cwd=ROOT, env=environment(False), timeout=120)
    # head may close before or after the last line: done (0) or a closed stdout (141).
    assert result.returncode in (0, cli.EXIT_BROKEN_PIPE), result.stderr
    assert result.stdout == "f" and "Traceback" not in result.stderr, result.stderr
    assert load_native_log(log).scenario == "fingertip_grasp" and summary.is_file()


def test_replay_csv_to_stdout_writes_the_csv_on_stdout(tmp_path):
    result = subprocess.run(command("replay", str(SAMPLE_LOG), "--quiet", "--csv",
                                    "/dev/stdout"), capture_output=True, text=True, cwd=ROOT,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("t_s,p_PO_x_m,"), result.stdout[:200]
    assert result.stdout.endswith("  CSV: /dev/stdout\n"), result.stdout[-200:]


def test_csv_to_stdout_redirected_into_a_file_fails_and_the_file_stays(tmp_path):
    """`> out.csv` (here `>>`): /dev/stdout is the file; reopening it would truncate it."""
    earlier = tmp_path / "out.csv"
    earlier.write_text("earlier rows\n")
    with open(earlier, "a") as stdout:
        result = subprocess.run(command("replay", str(SAMPLE_LOG), "--quiet", "--csv",
                                        "/dev/stdout"), stdout=stdout, stderr=subprocess.PIPE,
                                text=True, cwd=ROOT, timeout=120)
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
    assert "--csv /dev/stdout: names an open descriptor" in result.stderr, result.stderr
    assert earlier.read_text() == "earlier rows\n"
    assert sorted(tmp_path.iterdir()) == [earlier] and Path("/dev/stdout").is_symlink()


SIGTERM_DURING_SAVE = textwrap.dedent("""
    import os, signal, sys
    import numpy as np
    from drake_inhand import cli

    def savez_then_sigterm(file, **arrays):
        file.write(b"PK half a zip")
        file.flush()
        os.kill(os.getpid(), signal.SIGTERM)  # the handler runs before the next line
        raise AssertionError("SIGTERM did not stop the save")

    np.savez_compressed = savez_then_sigterm
    sys.exit(cli.main(sys.argv[1:]))
""")


def test_sigterm_during_the_log_save_leaves_the_earlier_log_and_no_temporary(tmp_path):
    log = tmp_path / "x.npz"
    log.write_bytes(b"an earlier log")
    before = snapshot(tmp_path)
    result = subprocess.run(
        [sys.executable, "-c", SIGTERM_DURING_SAVE, "simulate", "fingertip_grasp", *SHORT_RUN,
         "--log", str(log)], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert result.returncode == cli.EXIT_TERMINATED, result.stderr
    assert "Traceback" not in result.stderr, result.stderr
    assert result.stderr == ""
    assert snapshot(tmp_path) == before


def test_sigterm_during_the_run_leaves_no_file_and_no_traceback(tmp_path):
    log = tmp_path / "x.npz"
    process = subprocess.Popen(
        command("simulate", "fingertip_grasp", "--duration", "5", "--log", str(log)),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT, env=environment(False))
    first = process.stderr.read(1)  # the progress bar: the run has begun
    process.send_signal(signal.SIGTERM)
    _, rest = process.communicate(timeout=120)
    err = (first + rest).decode()
    assert process.returncode == cli.EXIT_TERMINATED, err
    assert "Traceback" not in err, err
    assert list(tmp_path.iterdir()) == []
