"""The examples run as a user runs them (a subprocess, from another folder) and estimate what
the command line's replay estimates from the same log and setup."""

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RollPitchYaw, RotationMatrix

from drake_inhand.cli import main
from drake_inhand.logs.open_log import open_log
from drake_inhand.logs.writers import joint_state_messages, write_ros2_bag
from drake_inhand.model import resources

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "estimate_from_log.py"
SETUP = resources.DIAGRAMS_DIR / "setups" / "power_grasp.yaml"
FINAL = re.compile(r"final estimate at t = ([\d.]+) s: p_PO = \[([-\d., ]+)\] mm, "
                   r"rpy = \[([-\d., ]+)\] deg")


def run_example(cwd: Path, *args) -> str:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    result = subprocess.run([sys.executable, str(EXAMPLE), *map(str, args)], cwd=cwd, env=env,
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


def final_estimate(stdout: str) -> tuple[float, np.ndarray, np.ndarray]:
    """(t s, p_PO mm, roll-pitch-yaw deg) of the example's last line of estimate."""
    match = FINAL.search(stdout)
    assert match, stdout
    t, p, rpy = match.groups()
    return float(t), np.array(p.split(","), dtype=float), np.array(rpy.split(","), dtype=float)


def replayed_estimate(log: Path, tmp_path: Path, capsys) -> tuple[float, np.ndarray, np.ndarray]:
    """The last pose of ``drake-inhand replay LOG --setup SETUP``, as the example prints it."""
    tum = tmp_path / f"{log.stem}.tum"
    assert main(["replay", str(log), "--setup", str(SETUP), "--quiet", "--tum", str(tum)]) == 0
    capsys.readouterr()
    t, x, y, z, qx, qy, qz, qw = np.loadtxt(tum)[-1]
    R = RotationMatrix(Quaternion(w=qw, x=qx, y=qy, z=qz))
    return t, 1e3 * np.array([x, y, z]), np.degrees(RollPitchYaw(R).vector())


def assert_same_estimate(example, replayed, steps: int, stdout: str) -> None:
    assert example[0] == round(replayed[0], 3)
    np.testing.assert_allclose(example[1], replayed[1], rtol=0, atol=1e-4)  # printed to 1e-4
    np.testing.assert_allclose(example[2], replayed[2], rtol=0, atol=1e-3)
    assert f"{steps} steps over" in stdout


def test_the_example_estimates_from_the_shipped_log_and_setup_by_default(tmp_path, capsys):
    stdout = run_example(tmp_path)
    assert re.search(r"^Meshcat: http://127\.0\.0\.1:\d+$", stdout, re.MULTILINE)
    assert "of power_grasp_sample.npz" in stdout
    # The grasp closes at the log's end: the fingers that hold the object are found.
    contacts = re.search(r"^(\d+) contacts: (.*)$", stdout, re.MULTILINE)
    assert int(contacts.group(1)) >= 4 and "link_15.0_tip" in contacts.group(2)
    log = resources.SAMPLE_LOG
    assert_same_estimate(final_estimate(stdout), replayed_estimate(log, tmp_path, capsys),
                         13, stdout)


def test_the_example_takes_a_ros2_bag_and_a_setup_as_arguments(tmp_path, capsys):
    log = open_log(resources.SAMPLE_LOG)
    bag = write_ros2_bag(tmp_path / "grasp", joint_state_messages(
        log.t, log.joint_names, log.q, log.v, log.tau))
    stdout = run_example(tmp_path, bag, SETUP)
    assert "of grasp" in stdout
    assert_same_estimate(final_estimate(stdout), replayed_estimate(bag, tmp_path, capsys),
                         13, stdout)


def test_the_readmes_quick_start_runs_as_written_from_another_folder(tmp_path):
    """The README's Python block, run from a folder that is not the checkout, steps through
    the whole sample log: the tick after its last sample included."""
    readme = (ROOT / "README.md").read_text()
    block = re.search(r"```python\n(.*?)```", readme, re.S)
    assert block, "README.md has no Python quick start"
    script = tmp_path / "quick_start.py"
    script.write_text(block.group(1) + "print('steps', estimator.filter_state(context).steps, "
                      "'X_PO', X_PO.translation().tolist(), 'P', P_pose.shape)\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    result = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env,
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    steps = int(re.search(r"steps (\d+)", result.stdout).group(1))
    log = open_log(resources.SAMPLE_LOG)
    period = 0.05  # the shipped power-grasp setup's
    assert steps == int(np.floor((log.t[-1] - log.t[0]) / period + 1e-9)) + 1
    assert "P (6, 6)" in result.stdout
