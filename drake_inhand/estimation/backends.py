"""The filter's arithmetic in numpy or compiled: one backend object, chosen once.

Both backends have the same methods, and the step calls them without asking which it has:
the pose prediction (eqs. 6 and 14), the rotation's retraction by a correction, the update's
measurement ν, H, R, the update itself (gain and Joseph-form covariance) and the contacts'
correction. ``NumpyBackend`` is the reference (``grasp_models``, ``measurement``, ``ekf``);
``CompiledBackend`` runs the same formulas in ``motion_kernel`` and ``measurement_kernel``,
where numpy's per-call overhead, not the arithmetic, would dominate the step's small
arrays. The compiled measurement covers the default models only (``position_model:
cartesian`` with hard-finger forces); ``choose_backend`` picks the numpy one for the others.
Tests hold the two equal.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from drake_inhand.estimation import ekf, measurement_kernel, motion_kernel
from drake_inhand.estimation import grasp_models as gm
from drake_inhand.estimation import torque_models as tm
from drake_inhand.estimation.estimator_config import EstimatorConfig
from drake_inhand.estimation.filter_state import FilterState, contact_forces
from drake_inhand.estimation.measurement import MeasurementModel, Rows
from drake_inhand.estimation.se3 import exp_so3, renormalize


class FilterBackend(Protocol):
    """What the filter step asks of its arithmetic."""

    @property
    def name(self) -> str:
        """"numpy" or "compiled"."""

    def predict_pose(self, R_PO: np.ndarray, p_PO: np.ndarray, p_PCf: np.ndarray,
                     J: np.ndarray, displacement: np.ndarray, rotation_damping_length: float
                     ) -> tuple[np.ndarray, np.ndarray]:
        """The pose (R_PO (3, 3), p_PO (3,)) moved by the twist that best explains the finger
        points' (n, 3) motion J (3n, m) · displacement (m,) over the step (eqs. 6, 14)."""

    def rotate(self, R_PO: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``renormalize(exp_so3(w) @ R_PO)``: R_PO (3, 3) turned by w (3,) rad, in P."""

    def measurement(self, measurements: MeasurementModel, state: FilterState,
                    tau_ext: np.ndarray, contacts: gm.ContactArrays, joints: np.ndarray,
                    sphere: np.ndarray) -> Rows:
        """ν, H, R of the update (``MeasurementModel.rows``) on the torques of ``joints``;
        ``sphere`` (n,) bool marks the contacts on fingertip spheres."""

    def update(self, P: np.ndarray, innovation: np.ndarray, H: np.ndarray, R: np.ndarray,
               gate: float | None) -> ekf.UpdateResult:
        """``ekf.update`` (its checks, gate and rejections) with this backend's Joseph form."""

    def correct_contacts(self, forces: np.ndarray, blocks: np.ndarray, T_O: np.ndarray,
                         p_OCo: np.ndarray, chart_travel: np.ndarray, mu: float,
                         reanchor_distance: float):
        """The contacts' correction: forces [f_n, f_t] (n, 3) plus their corrections, in the
        friction cone of ``mu`` (f_n ≥ 0 without friction); each anchor p_OCo (n, 3) moved by
        T_O ξ (T_O (n, 3, 2), ξ the first two of ``blocks`` (n, 2 + force_dim)); and its
        travel in its chart, which stays the chart while ``chart_travel`` (n,) + the move ≤
        ``reanchor_distance`` (m). Returns the forces (n, 3), the moved anchors (n, 3), the
        travels (n,) and whether each stays in its chart (n,) bool."""


class NumpyBackend:
    """The reference arithmetic, in numpy: every model the configuration can choose."""

    @property
    def name(self) -> str:
        return "numpy"

    def predict_pose(self, R_PO, p_PO, p_PCf, J, displacement, rotation_damping_length):
        v_dt, w_dt = gm.object_twist(p_PO, p_PCf, J, displacement, rotation_damping_length)
        return gm.predict_pose(R_PO, p_PO, v_dt, w_dt, 1.0)

    def rotate(self, R_PO, w):
        return renormalize(exp_so3(w) @ R_PO)

    def measurement(self, measurements, state, tau_ext, contacts, joints, sphere):
        return measurements.rows(state, tau_ext, contacts, joints, sphere)

    def update(self, P, innovation, H, R, gate):
        return ekf.update(P, innovation, H, R, gate)

    def correct_contacts(self, forces, blocks, T_O, p_OCo, chart_travel, mu,
                         reanchor_distance):
        if blocks.shape[1] == gm.SURFACE_DIM + 3:
            corrected = tm.project_to_cone(forces + blocks[:, 2:], mu)
        else:  # normal forces only: the friction columns stay as they are
            corrected = forces.copy()
            corrected[:, 0] = [max(f + change, 0.0) for f, change in
                               zip(forces[:, 0].tolist(), blocks[:, 2].tolist(), strict=True)]
        steps = (T_O @ blocks[:, :2, None])[:, :, 0]
        travel = chart_travel + np.sqrt(np.einsum("ki,ki->k", steps, steps))
        return corrected, p_OCo + steps, travel, travel <= reanchor_distance


class CompiledBackend:
    """The default models' arithmetic compiled (``motion_kernel``, ``measurement_kernel``).
    Built, it loads (or compiles, the first time on a machine) the kernels, so that no step
    waits seconds for them: a robot's first contact must not."""

    def __init__(self):
        measurement_kernel.warm_up()
        motion_kernel.warm_up()

    @property
    def name(self) -> str:
        return "compiled"

    def predict_pose(self, R_PO, p_PO, p_PCf, J, displacement, rotation_damping_length):
        return motion_kernel.predict_pose(R_PO, p_PO, np.ascontiguousarray(p_PCf),
                                          np.ascontiguousarray(J), displacement,
                                          rotation_damping_length)

    def rotate(self, R_PO, w):
        return motion_kernel.rotate(R_PO, np.ascontiguousarray(w))

    def measurement(self, measurements, state, tau_ext, contacts, joints, sphere):
        config = measurements.config
        gaps, p_PCw = measurements.flat_gaps(state, contacts, sphere)
        edge_index, U_PG, J_omega = measurements.edge_inputs(state)
        return measurement_kernel.cartesian_hard_finger(
            state.R_PO, state.p_PO, contacts.p_OCo, contacts.n_O, contacts.T_O,
            contact_forces(state), contacts.p_PCf, np.ascontiguousarray(contacts.J_PCf), sphere,
            gaps, p_PCw, tau_ext, joints, measurements.r_q, measurements.r_tau,
            config.sigma_contact_position**2, config.sigma_flat_contact_normal**2,
            measurements.model_error_scale, config.torques_inform_pose, edge_index, U_PG,
            J_omega, measurements.faces, measurements.cos_face, measurements.sin_level,
            config.sigma_edge_alignment**2)

    def update(self, P, innovation, H, R, gate):
        return ekf.update(P, innovation, H, R, gate, measurement_kernel.joseph)

    def correct_contacts(self, forces, blocks, T_O, p_OCo, chart_travel, mu,
                         reanchor_distance):
        return measurement_kernel.correct_contacts(
            forces, np.ascontiguousarray(blocks), T_O, p_OCo, chart_travel, mu,
            reanchor_distance)


def compiled_models(config: EstimatorConfig) -> bool:
    """Whether the compiled backend covers ``config``'s models and is asked for: the
    Cartesian contact positions with hard-finger forces, and ``compiled_update``."""
    return (config.compiled_update and config.position_model == "cartesian"
            and config.contact_force_model == "hard_finger")


def choose_backend(config: EstimatorConfig) -> NumpyBackend | CompiledBackend:
    """The backend of a filter with ``config`` (``compiled_models``), built once."""
    return CompiledBackend() if compiled_models(config) else NumpyBackend()
