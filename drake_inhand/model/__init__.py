"""The estimator's model of hand and object: model files, kinematics, signed distances, and
the estimation setup. Builds on ``estimation``."""
