"""The wheel carries the models, scenarios and sample log and runs outside the source tree.

The wheel is built once per session from a copy of the working tree, without build isolation
and without downloads (the dev venv's setuptools). It is installed into a fresh venv outside
the repository whose other packages are the dev venv's, reached through a plain ``.pth``
line placed after the fresh venv's own site-packages: a plain line does not run the dev
venv's ``.pth`` files, so its editable drake_inhand cannot be imported. The command line then
runs from a folder outside the repository. Most of the module's time is the first replay,
which compiles the numba kernels afresh (the new venv has no numba cache yet).
"""

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import numpy as np
import pytest

from drake_inhand.model import resources
from drake_inhand.sim import scenario as scenario_module

ROOT = Path(__file__).resolve().parents[1]
# What a fresh clone does not hold (and build outputs that would go stale in the wheel).
_NOT_SOURCE = shutil.ignore_patterns(
    ".git", ".venv", "build", "dist", "out", "*.egg-info", "__pycache__", ".*cache",
    ".import_linter_cache")


def _run(command, cwd, timeout=120, env=None):
    result = subprocess.run([str(part) for part in command], cwd=cwd, env=env,
                            capture_output=True, text=True, timeout=timeout)
    assert result.returncode == 0, (
        f"{' '.join(map(str, command))} exited with {result.returncode}\n"
        f"stdout:\n{result.stdout}\nstderr:\n{result.stderr}")
    return result


@pytest.fixture(scope="module")
def source_copy(tmp_path_factory):
    source = tmp_path_factory.mktemp("source") / "drake-inhand"
    shutil.copytree(ROOT, source, ignore=_NOT_SOURCE)
    return source


@pytest.fixture(scope="module")
def wheel(source_copy, tmp_path_factory):
    dist = tmp_path_factory.mktemp("dist")
    # --no-isolation: the build requirements come from the dev venv ('.[dev]' has them);
    # build names any that are missing.
    _run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", dist,
          source_copy], cwd=source_copy, timeout=300)
    (path,) = dist.glob("drake_inhand-*.whl")
    return path


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory):
    """A fresh venv holding the wheel; returns (venv folder, environment for its commands)."""
    root = tmp_path_factory.mktemp("venv") / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", root], cwd=root.parent)
    python = root / "bin" / "python"
    site_packages = Path(_run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        cwd=root).stdout.strip())
    dev_site_packages = dict.fromkeys(
        [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]])
    (site_packages / "dev_venv_packages.pth").write_text("\n".join(dev_site_packages) + "\n")
    _run([sys.executable, "-m", "pip", "--python", python, "install", "--no-deps",
          "--no-index", "--no-cache-dir", "--disable-pip-version-check", "-q", wheel],
         cwd=root)
    env = {key: value for key, value in os.environ.items()
           if key not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env["PYTHONNOUSERSITE"] = "1"
    env["PATH"] = f"{root / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    return root, env


@pytest.fixture(scope="module")
def installed(venv, tmp_path_factory):
    """The installed package's paths, as the fresh venv's drake_inhand reports them."""
    root, env = venv
    script = (
        "import json, drake_inhand; from drake_inhand.model import resources as r; "
        "print(json.dumps({'package': drake_inhand.__file__, 'models': str(r.MODELS_DIR), "
        "'diagrams': str(r.DIAGRAMS_DIR), 'sample_log': str(r.SAMPLE_LOG), "
        "'source_root': None if r.SOURCE_ROOT is None else str(r.SOURCE_ROOT)}))")
    result = _run([root / "bin" / "python", "-c", script],
                  cwd=tmp_path_factory.mktemp("elsewhere"), env=env)
    return {key: value and Path(value) for key, value in json.loads(result.stdout).items()}


def test_the_wheel_holds_every_module_model_scenario_and_the_sample_log(source_copy, wheel):
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
    expected = {path.relative_to(source_copy).as_posix()
                for path in (source_copy / "drake_inhand").rglob("*") if path.is_file()}
    for folder in ("models", "diagrams"):
        expected |= {f"drake_inhand/data/{path.relative_to(source_copy).as_posix()}"
                     for path in (source_copy / folder).rglob("*") if path.is_file()}
    missing = sorted(expected - names)
    assert not missing, (
        f"{wheel.name} misses {missing}; a new subpackage must be listed in pyproject.toml's "
        f"[tool.setuptools] packages, a new data file matched by its package-data")
    assert "drake_inhand/data/power_grasp_sample.npz" in names
    assert "drake_inhand/data/models/package.xml" in names
    assert not any(name.startswith(("models/", "diagrams/", "tests/")) for name in names)


def test_the_fresh_venv_runs_the_wheel_not_the_editable_install(venv, installed):
    root, _ = venv
    for key in ("package", "models", "diagrams", "sample_log"):
        assert installed[key].resolve().is_relative_to(root.resolve()), (key, installed[key])
    assert installed["source_root"] is None
    assert installed["models"].name == "models" and installed["models"].parent.name == "data"
    assert (installed["models"] / "package.xml").is_file()
    assert (installed["diagrams"] / "power_grasp.yaml").is_file()
    assert installed["sample_log"].stat().st_size <= 300_000


def test_simulate_power_grasp_from_another_folder(venv, tmp_path):
    root, env = venv
    result = _run([root / "bin" / "drake-inhand", "simulate", "power_grasp", "--duration",
                   "0.3", "--no-estimator", "--quiet", "--summary", "out.json"],
                  cwd=tmp_path, env=env)
    assert "power_grasp (seed 0): 0.30 s simulated" in result.stdout, result.stdout
    summary = json.loads((tmp_path / "out.json").read_text())
    assert summary["scenario"] == "power_grasp"
    assert summary["duration_s"] == pytest.approx(0.3)


def _replay_sample_log(venv, installed, cwd, *setup_args):
    root, env = venv
    result = _run([root / "bin" / "drake-inhand", "replay", installed["sample_log"],
                   *setup_args, "--quiet", "--summary", "out.json"], cwd=cwd, env=env)
    assert f"replayed 601 samples of {installed['sample_log']}" in result.stdout, result.stdout
    summary = json.loads((cwd / "out.json").read_text())
    assert summary["samples"] == 601
    assert summary["estimator"]["estimate_finite"]
    # The estimate starts from the scenario's vision error (about 6 mm) and stays near it.
    assert summary["estimator"]["final_position_error_mm"] < 20.0
    return summary


def test_replay_of_the_shipped_sample_log_with_its_scenario(venv, installed, tmp_path):
    _replay_sample_log(venv, installed, tmp_path, "--scenario", "power_grasp")


def test_replay_of_the_shipped_sample_log_with_the_shipped_setup(venv, installed, tmp_path):
    setup = installed["diagrams"] / "setups" / "power_grasp.yaml"
    assert setup.is_file(), f"the wheel ships no estimation setup {setup}"
    _replay_sample_log(venv, installed, tmp_path, "--setup", setup)


def test_a_missing_diagrams_folder_is_named_in_the_error(tmp_path, monkeypatch):
    missing = tmp_path / "site-packages" / "drake_inhand" / "data" / "diagrams"
    monkeypatch.setattr(scenario_module, "DIAGRAMS_DIR", missing)
    with pytest.raises(FileNotFoundError, match="diagrams folder .* does not exist") as error:
        scenario_module.load_scenario("power_grasp")
    assert str(missing) in str(error.value)
    assert "Reinstall" in str(error.value)


def test_the_checkout_resolves_its_top_level_folders():
    """Run from the source tree (an editable install), the top-level folders are used."""
    assert resources.SOURCE_ROOT == ROOT
    assert resources.MODELS_DIR == ROOT / "models"
    assert resources.DIAGRAMS_DIR == ROOT / "diagrams"
    assert resources.SAMPLE_LOG == ROOT / "drake_inhand" / "data" / "power_grasp_sample.npz"
    assert resources.SAMPLE_LOG.is_file()


def test_the_sample_log_is_what_its_documented_command_writes(tmp_path):
    log = tmp_path / "power_grasp_sample.npz"
    command = ["simulate", "power_grasp", "--duration", "0.6", "--no-estimator", "--quiet",
               "--log", log]
    _run([Path(sys.executable).parent / "drake-inhand", *command], cwd=tmp_path)
    hint = ("regenerate it from the checkout with: drake-inhand "
            + " ".join(map(str, command[:-1])) + " drake_inhand/data/power_grasp_sample.npz")
    with np.load(log, allow_pickle=False) as fresh, \
            np.load(resources.SAMPLE_LOG, allow_pickle=False) as shipped:
        assert sorted(fresh.files) == sorted(shipped.files), hint
        for key in fresh.files:
            assert np.array_equal(fresh[key], shipped[key]), f"{key} differs; {hint}"
