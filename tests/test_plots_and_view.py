"""The paper-style figure and the pieces of the estimate view that are plain maths."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from drake_inhand.evaluation.plots import displacements, plot_run
from drake_inhand.systems.estimate_visualizer import _frame_along, uncertainty_ellipsoid


def test_uncertainty_ellipsoid_has_the_principal_axes_and_3_sigma():
    rng = np.random.default_rng(1)
    R = RollPitchYaw(*rng.normal(size=3)).ToRotationMatrix().matrix()
    sigmas = np.array([0.001, 0.004, 0.002])
    P = R @ np.diag(sigmas**2) @ R.T
    axes, semi = uncertainty_ellipsoid(P)
    assert np.linalg.det(axes) == pytest.approx(1.0)
    # Each axis is an eigenvector with 3σ along it.
    for i in range(3):
        np.testing.assert_allclose(P @ axes[:, i], (semi[i] / 3.0) ** 2 * axes[:, i], atol=1e-12)
    np.testing.assert_allclose(np.sort(semi), np.sort(3.0 * sigmas), rtol=1e-9)


def test_arrow_frame_points_its_z_axis_along_the_direction():
    for direction in (np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0]),
                      np.array([0.3, -0.4, 0.5])):
        X = _frame_along(np.array([0.1, 0.2, 0.3]), direction)
        np.testing.assert_allclose(X.rotation().matrix()[:, 2],
                                   direction / np.linalg.norm(direction), atol=1e-12)
        np.testing.assert_allclose(X.translation(), [0.1, 0.2, 0.3])


def test_displacements_are_from_the_first_pose():
    X0 = RigidTransform(RollPitchYaw(0.1, 0.2, 0.3), [0.05, 0.0, 0.02]).GetAsMatrix4()
    turned = RigidTransform(RollPitchYaw(0.0, 0.0, 0.2), [0.001, 0.0, 0.0]).GetAsMatrix4() @ X0
    position, rotation = displacements(np.stack([X0, turned]), X0)
    np.testing.assert_allclose(position[1], turned[:3, 3] - X0[:3, 3], atol=1e-15)
    np.testing.assert_allclose(rotation[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(rotation[1], [0.0, 0.0, 0.2], atol=1e-12)


def test_plot_is_written_with_and_without_truth(tmp_path):
    t = np.linspace(0.0, 1.0, 21)
    X = np.tile(np.eye(4), (21, 1, 1))
    X[:, 0, 3] = 0.01 * t
    P = np.tile(np.eye(6) * 1e-6, (21, 1, 1))
    forces = np.zeros((21, 3))
    forces[10:, 1] = 2.0
    for truth in (None, X.copy()):
        path = plot_run(tmp_path / f"plot_{truth is None}.png", t, X, P, (forces > 0).sum(1),
                        forces, ["a", "b", "c"], truth_t=t, X_PO_true=truth, title="test")
        data = path.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 30_000


def test_the_view_is_only_in_the_diagram_when_asked_for():
    """Visualisation off costs nothing: without a Meshcat there is no visualizer system."""
    from drake_inhand.sim.scenario import load_scenario
    from drake_inhand.sim.simulation import build_simulation
    from drake_inhand.systems.visualize import start_meshcat

    _, scenario = load_scenario("fingertip_grasp")

    def names(sim):
        return {system.get_name() for system in sim.diagram.GetSystems()}

    assert "estimate_visualizer" not in names(build_simulation(scenario))
    assert "estimate_visualizer" in names(build_simulation(scenario, meshcat=start_meshcat()))
