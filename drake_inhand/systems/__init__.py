"""Drake LeafSystems: the estimator, the joint sensor model, truth, support, log replay and
Meshcat views. Builds on ``model``, ``logs`` and ``estimation``."""
