"""drake_inhand: in-hand object pose estimation from joint positions and torques.

The public API: the estimator as a Drake system, its setup, and what feeds and shows it::

    import drake_inhand as di
    from pydrake.systems.framework import DiagramBuilder

    setup = di.load_setup("my_hand.yaml")
    builder = DiagramBuilder()
    estimator = di.add_inhand_pose_estimator(builder, setup, q=..., v=..., tau=...)

Everything else (the filter's internals, the simulator, the benchmarks) may move between
releases.
"""

from drake_inhand.estimation.estimator_config import TORQUE_KINDS, EstimatorConfig
from drake_inhand.logs.joint_log import JointLog
from drake_inhand.logs.joint_map import map_to_model
from drake_inhand.logs.open_log import open_log
from drake_inhand.model.setup import (
    EstimationSetup,
    InitialEstimate,
    JointSensing,
    SetupError,
    load_setup,
)
from drake_inhand.systems.estimate_visualizer import add_estimate_visualizer
from drake_inhand.systems.estimator import (
    DIAGNOSTICS,
    ContactEstimate,
    EstimatorDiagnostics,
    InHandPoseEstimator,
    add_inhand_pose_estimator,
)
from drake_inhand.systems.replay_source import LogReplaySource
from drake_inhand.systems.visualize import start_meshcat

__version__ = "0.1.0"

__all__ = [
    # The estimator, a Drake LeafSystem, and the function that adds it to a diagram.
    "InHandPoseEstimator",
    "add_inhand_pose_estimator",
    "ContactEstimate",
    "EstimatorDiagnostics",
    "DIAGNOSTICS",
    # Its setup: hand, object, sensing, initial estimate and the filter's settings.
    "EstimationSetup",
    "JointSensing",
    "InitialEstimate",
    "EstimatorConfig",
    "TORQUE_KINDS",
    "load_setup",
    "SetupError",
    # Logs as sources: native .npz, ROS bags and LCM logs, mapped onto the model's joints.
    "open_log",
    "JointLog",
    "map_to_model",
    "LogReplaySource",
    # The view: a Meshcat on 127.0.0.1 and the estimate drawn in it.
    "start_meshcat",
    "add_estimate_visualizer",
]
