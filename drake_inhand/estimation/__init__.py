"""The filter's maths as plain numpy functions: SE(3), the EKF, the paper's models, contact
detection and the compiled kernels. The bottom layer: no Drake systems, no model files."""
