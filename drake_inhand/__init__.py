"""drake_inhand: in-hand object pose estimation from joint positions and torques.

The public API: the estimator as a Drake system, its setup, and what feeds and shows it::

    import drake_inhand as di
    from pydrake.systems.framework import DiagramBuilder

    setup = di.load_setup("my_hand.yaml")  # or di.load_setup(di.shipped_setup("power_grasp"))
    builder = DiagramBuilder()
    estimator = di.add_inhand_pose_estimator(builder, setup, q=..., v=..., tau=...)

Everything else (the filter's internals, the simulator, the benchmarks) may move between
releases. The names below load on first use, so that ``import drake_inhand.estimation.se3``
(the maths alone) does not load Drake's systems framework.
"""

import importlib

__version__ = "0.1.0"

# Public name -> the module that defines it.
_EXPORTS = {
    # The estimator, a Drake LeafSystem, and the function that adds it to a diagram.
    "InHandPoseEstimator": "drake_inhand.systems.estimator",
    "add_inhand_pose_estimator": "drake_inhand.systems.estimator",
    "ContactEstimate": "drake_inhand.systems.estimator",
    "EstimatorDiagnostics": "drake_inhand.systems.estimator",
    "DIAGNOSTICS": "drake_inhand.systems.estimator",
    # Its setup: hand, object, sensing, initial estimate and the filter's settings.
    "EstimationSetup": "drake_inhand.model.setup",
    "JointSensing": "drake_inhand.model.setup",
    "InitialEstimate": "drake_inhand.model.setup",
    "load_setup": "drake_inhand.model.setup",
    "SetupError": "drake_inhand.model.setup",
    "EstimatorConfig": "drake_inhand.estimation.estimator_config",
    "TORQUE_KINDS": "drake_inhand.estimation.estimator_config",
    # What ships with the package: a setup per built-in scenario, a short sample log.
    "shipped_setup": "drake_inhand.model.resources",
    "SAMPLE_LOG": "drake_inhand.model.resources",
    # Logs as sources: native .npz, ROS bags and LCM logs, mapped onto the model's joints.
    "open_log": "drake_inhand.logs.open_log",
    "JointLog": "drake_inhand.logs.joint_log",
    "map_to_model": "drake_inhand.logs.joint_map",
    "LogReplaySource": "drake_inhand.systems.replay_source",
    # The view: a Meshcat on 127.0.0.1 and the estimate drawn in it.
    "start_meshcat": "drake_inhand.systems.visualize",
    "add_estimate_visualizer": "drake_inhand.systems.estimate_visualizer",
}

__all__ = [*_EXPORTS, "__version__"]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'drake_inhand' has no attribute '{name}'")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # found directly next time
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
