"""The estimation setup of each built-in scenario, as a file: ``diagrams/setups/<name>.yaml``.

A setup file is what ``drake-inhand replay LOG --setup FILE`` and
``drake_inhand.load_setup`` read: the hand, the object, the sensors, the initial estimate and
the filter's settings, without the simulation. The shipped ones are written from the
scenarios, so that they cannot drift from them::

    python -m drake_inhand.sim.setup_files          # rewrites diagrams/setups/*.yaml

Each is ``estimation_setup(scenario)`` (the scenario's true initial X_PO as the nominal
initial estimate) dumped with Drake's ``yaml_dump_typed`` under a header of comments;
``tests/test_replay_setup.py`` holds the shipped files equal to what this module writes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pydrake.common.yaml import yaml_dump_typed

from drake_inhand.model import resources
from drake_inhand.sim.scenario import DIAGRAMS_DIR, estimation_setup, load_scenario, scenario_names

# The setups' folder inside the diagrams folder.
SETUPS = "setups"

_HEADER = """\
# Estimation setup of the built-in scenario '{name}' (diagrams/{name}.yaml): what the
# estimator needs to know about the hand, the object and the sensors, without the simulation.
#   drake-inhand replay LOG --setup diagrams/{setups}/{name}.yaml
#   python: drake_inhand.load_setup(path), then add_inhand_pose_estimator(builder, setup)
# Written by `python -m drake_inhand.sim.setup_files` from the scenario: edit the scenario and
# rerun it (a test fails while the two differ). A copy for another hand or object is edited
# freely; absent keys take their defaults, an unknown key is an error.
#
# Keys (SI units; angles in degrees only where a key says deg):
#   hand_model, palm_body: the hand's model file (package:// URL or path) and the body that
#     carries the palm frame P.
#   joint_names: the measured joints in the order of the q, v and tau inputs; []: the
#     model's revolute joints in the order of its positions.
#   object_model, object_body: the object's model file and its body, whose frame is O.
#   symmetry_axis_O: unit axis in O of the object's rotational symmetry; []: none.
#   gravity_P: the acceleration of gravity in P (m/s^2): the scenario's gravity in its palm
#     frame.
#   sensing: the joint readings' 1 sigma (sigma_q rad, sigma_v rad/s, .inf: no velocities;
#     sigma_tau N*m) and what the torques are (torque_kind: actuator or external).
#   initial_estimate: X_PO at the first step (here the scenario's true initial pose; a log's
#     own initial estimate replaces it) and its 1 sigma (m, deg) about each axis of P.
#   estimator: the filter's settings (drake_inhand.EstimatorConfig).
"""


def setup_file_text(name: str) -> str:
    """The text of the setup file of built-in scenario ``name``: header and YAML."""
    _, scenario = load_scenario(name)
    return (_HEADER.format(name=name, setups=SETUPS)
            + yaml_dump_typed(estimation_setup(scenario)))


def shipped_setup_path(name: str) -> Path:
    """Where the setup file of built-in scenario ``name`` ships (installed or checkout)."""
    return DIAGRAMS_DIR / SETUPS / f"{name}.yaml"


def write_setup_files(folder: Path | None = None) -> list[Path]:
    """Writes the setup file of every built-in scenario into ``folder`` (default: the
    checkout's ``diagrams/setups``; an installed package is never rewritten)."""
    folder = resources.source_folder("diagrams") / SETUPS if folder is None else Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name in scenario_names():
        path = folder / f"{name}.yaml"
        path.write_text(setup_file_text(name))
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m drake_inhand.sim.setup_files",
        description="Writes diagrams/setups/<scenario>.yaml for every built-in scenario.")
    parser.add_argument("--out", type=Path, default=None,
                        help="folder to write into (default: the checkout's diagrams/setups)")
    args = parser.parse_args(argv)
    for path in write_setup_files(args.out):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
