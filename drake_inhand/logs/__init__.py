"""Joint-state logs: the native format, importers of ROS bags and Drake LCM logs, writers.
Builds on ``estimation`` only (its torque kinds)."""
