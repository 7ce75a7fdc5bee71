"""drake_inhand: in-hand object pose estimation from joint positions and torques."""

__version__ = "0.1.0"
