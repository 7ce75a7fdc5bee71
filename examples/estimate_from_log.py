"""Estimates an object's pose from a log of joint readings, in a Drake diagram of your own.

    python examples/estimate_from_log.py [LOG] [SETUP]

LOG: a native .npz log, a ROS bag or an LCM log (default: the shipped sample log, 0.6 s of
the power grasp); SETUP: an estimation setup YAML (default: the shipped power-grasp setup).
The diagram is LogReplaySource -> InHandPoseEstimator -> the estimate drawn in Meshcat (on
127.0.0.1); a Simulator runs it to the end of the log, and the final estimate is printed.
"""

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

import drake_inhand as di
from drake_inhand.model import resources


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", nargs="?", type=Path, default=resources.SAMPLE_LOG)
    parser.add_argument("setup", nargs="?", type=Path,
                        default=resources.DIAGRAMS_DIR / "setups" / "power_grasp.yaml")
    args = parser.parse_args(argv)
    setup = di.load_setup(args.setup)
    log = di.open_log(args.log)
    if log.torque_kind is not None:  # a native log records its kind; bags and LCM do not
        setup.sensing.torque_kind = log.torque_kind
    if log.v is None:  # no velocities: the motion model uses the change of q alone
        log = dataclasses.replace(log, v=np.zeros_like(log.q))
        setup.sensing.sigma_v = np.inf
    # A log's own initial ("vision") estimate replaces the setup's.
    X_PO_init = None if log.X_PO_init is None else RigidTransform(log.X_PO_init)

    builder = DiagramBuilder()
    estimator = di.add_inhand_pose_estimator(builder, setup, X_PO_init=X_PO_init)
    log = di.map_to_model(log, estimator.joint_names)  # the log's columns in input order
    source = builder.AddSystem(di.LogReplaySource(log.t, log.q, log.v, log.tau))
    for name in ("q", "v", "tau", "sample_time"):
        builder.Connect(source.GetOutputPort(name), estimator.GetInputPort(name))
    meshcat = di.start_meshcat()
    print(f"Meshcat: {meshcat.web_url()}")
    di.add_estimate_visualizer(builder, estimator, meshcat)
    diagram = builder.Build()

    simulator = Simulator(diagram)
    simulator.AdvanceTo(source.duration + setup.estimator.period)
    context = estimator.GetMyContextFromRoot(simulator.get_context())
    X_PO = estimator.get_estimated_pose_output_port().Eval(context)
    contacts = estimator.get_contacts_output_port().Eval(context)
    diagnostics = estimator.get_diagnostics_output_port().Eval(context)
    p = 1e3 * X_PO.translation()
    rpy = np.degrees(RollPitchYaw(X_PO.rotation()).vector())
    print(f"{diagnostics.steps} steps over {source.duration:.3f} s of {args.log.name}")
    print(f"final estimate at t = {diagnostics.time:.3f} s: "
          f"p_PO = [{p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}] mm, "
          f"rpy = [{rpy[0]:.3f}, {rpy[1]:.3f}, {rpy[2]:.3f}] deg")
    print(f"{len(contacts)} contacts: " + ", ".join(
        f"{c.link} {c.force:.2f} N (1σ {c.force_sigma:.2f})" for c in contacts))
    return 0


if __name__ == "__main__":
    sys.exit(main())
