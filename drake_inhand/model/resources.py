"""Where drake_inhand's data folders are: the models, the scenarios and the sample log.

The repository keeps two data folders at its top level: ``models/`` (the ROS package
``drake_inhand_models``: ``package.xml`` and ``objects/``) and ``diagrams/`` (the scenario
YAML files, and the estimation setups in ``diagrams/setups/``). A wheel carries them as
package data in ``drake_inhand/data/models`` and ``drake_inhand/data/diagrams``
(``[tool.setuptools.package-dir]`` in ``pyproject.toml`` maps them there). A source checkout
and an editable install have no such copies; there the top-level folders of the checkout are
used. The installed copies win when both exist. Everything here is read-only data: nothing
writes into an installed package at run time (the generated Allegro model goes to the user
cache, see :mod:`drake_inhand.model.model_files`).

The sample log :data:`SAMPLE_LOG` (``drake_inhand/data/power_grasp_sample.npz``, native
format, 0.6 s of the power grasp without the estimator, seed 0) is reproduced byte for byte
from a checkout by::

    drake-inhand simulate power_grasp --duration 0.6 --no-estimator \\
        --log drake_inhand/data/power_grasp_sample.npz

and replayed with ``drake-inhand replay <SAMPLE_LOG> --scenario power_grasp``.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

_PACKAGE_FILES = resources.files("drake_inhand")
if not isinstance(_PACKAGE_FILES, Path):
    raise ImportError(
        f"drake_inhand is installed at {_PACKAGE_FILES}, which is not a folder on disk; Drake "
        f"loads models from files, so install drake_inhand unzipped (pip install drake-inhand)"
    )

# The package folder (.../site-packages/drake_inhand, or <checkout>/drake_inhand).
PACKAGE_DIR: Path = _PACKAGE_FILES.resolve()
# The package's data folder: the sample log, and in a wheel the models and diagrams.
PACKAGE_DATA_DIR: Path = PACKAGE_DIR / "data"
# The checkout drake_inhand runs from (a folder with pyproject.toml above the package), or
# None when it runs from an installed wheel.
SOURCE_ROOT: Path | None = (
    PACKAGE_DIR.parent if (PACKAGE_DIR.parent / "pyproject.toml").is_file() else None
)


def _locate(name: str) -> Path:
    """The data folder ``name``: the installed copy, else the checkout's top-level folder.

    When neither exists, returns the installed location (where a wheel puts it), so that
    :func:`require_folder` names the place that should hold it.
    """
    installed = PACKAGE_DATA_DIR / name
    if installed.is_dir() or SOURCE_ROOT is None:
        return installed
    source = SOURCE_ROOT / name
    return source if source.is_dir() else installed


# models/: the ROS package drake_inhand_models (package.xml, objects/).
MODELS_DIR: Path = _locate("models")
# diagrams/: the scenario files <name>.yaml, and setups/<name>.yaml.
DIAGRAMS_DIR: Path = _locate("diagrams")
# A short native log of the power grasp (see the module docstring for the command).
SAMPLE_LOG: Path = PACKAGE_DATA_DIR / "power_grasp_sample.npz"


def require_folder(path: Path, what: str) -> Path:
    """Returns ``path`` if it is a folder; raises FileNotFoundError saying what is missing.

    ``what`` names the folder for the message, e.g. ``"models"``.
    """
    if path.is_dir():
        return path
    raise FileNotFoundError(
        f"drake_inhand's {what} folder {path} does not exist. A wheel carries it in "
        f"drake_inhand/data/{what}, a source checkout at its top level ({what}/); this "
        f"installation (drake_inhand at {PACKAGE_DIR}) is incomplete. Reinstall it: "
        f"pip install --force-reinstall drake-inhand, or pip install -e . in a checkout"
    )


def source_folder(name: str) -> Path:
    """The top-level folder ``name`` of the checkout, for tools that regenerate its files.

    Raises
    ------
    FileNotFoundError
        If drake_inhand runs from an installed wheel (its data must not be rewritten).
    """
    if SOURCE_ROOT is None:
        raise FileNotFoundError(
            f"drake_inhand runs from an installed package ({PACKAGE_DIR}), not from a source "
            f"checkout; {name}/ is regenerated only in a checkout (pip install -e .)"
        )
    return SOURCE_ROOT / name


def shipped_setup(name: str) -> Path:
    """The estimation setup file shipped for the built-in scenario ``name``
    (``diagrams/setups/<name>.yaml``), to load with ``load_setup`` or copy for another hand.

    Raises
    ------
    FileNotFoundError
        If there is none; the message lists the shipped ones.
    """
    folder = require_folder(DIAGRAMS_DIR, "diagrams") / "setups"
    path = folder / f"{name}.yaml"
    if not path.is_file():
        shipped = sorted(p.stem for p in folder.glob("*.yaml"))
        raise FileNotFoundError(f"no estimation setup '{name}' is shipped; the shipped ones "
                                f"in {folder} are: {', '.join(shipped) or '(none)'}")
    return path
