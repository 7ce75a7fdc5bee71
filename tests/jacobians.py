"""Central differences, against which the tests hold the analytic Jacobians."""

import numpy as np


def numerical_jacobian(function, dim, step):
    """Central differences of function(δy) at δy = 0, column by column."""
    columns = []
    for k in range(dim):
        e = np.zeros(dim)
        e[k] = step
        columns.append((function(e) - function(-e)) / (2.0 * step))
    return np.column_stack(columns)
