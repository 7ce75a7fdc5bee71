"""The filter's contacts from step to step: slip, re-anchoring, removal (25) and detection
(21)–(24), and the contacts' part of the update's correction.

Each method works on a ``FilterState`` in place, with the model at the step's measured q and
the object at the state's pose, and on the contacts' kinematics of that step
(``grasp_models.ContactArrays``). Frames: P palm, O object, L a hand link; all SI. The
models: docs/design.md, 'Contact points (11), re-anchoring and slip' and 'Detection
(21)–(23) and loss (25)'.
"""

from __future__ import annotations

import numpy as np

from drake_inhand.estimation import contact_detection as cd
from drake_inhand.estimation import ekf
from drake_inhand.estimation import grasp_models as gm
from drake_inhand.estimation import torque_models as tm
from drake_inhand.estimation.backends import FilterBackend
from drake_inhand.estimation.estimator_config import EstimatorConfig
from drake_inhand.estimation.filter_state import (
    RECENT_EVENTS,
    Contact,
    ContactEvent,
    FilterState,
    contact_forces,
)
from drake_inhand.estimation.geometry import GraspGeometry

# A contact's anchor moves within its chart (its tangent plane at the last surface query) until
# its moves since that query add up to this (m); then the surface is queried again. Off a
# surface of curvature radius r the anchor stays within REANCHOR_DISTANCE² / 2r.
REANCHOR_DISTANCE = 1e-4
# How far (m) off the surface a flat link's anchor is queried from (a sphere's from its centre):
# a point on an edge projects onto either face, and the normal flipped between them each step.
SURFACE_QUERY_LIFT = 0.005


class ContactManager:
    """Adds, moves and removes one filter's contacts (the error-state blocks with them)."""

    def __init__(self, model: GraspGeometry, config: EstimatorConfig, force_dim: int):
        self.model = model
        self.config = config
        self.force_dim = force_dim
        self.block = gm.SURFACE_DIM + force_dim
        self.thresholds = cd.ContactThresholds(
            rho_plus=config.rho_plus, rho_minus=config.rho_minus, d_floor=config.d_floor,
            f_min=config.f_min)
        # Detection's kernels, compiled now, not at the first contact.
        cd.unexplained_torque(np.zeros(1), np.ones((1, 3, 1)), np.ones((1, 3, 1)))
        cd.normal_force_from_torque(np.ones((1, 3, 1)), np.ones((1, 3)), np.zeros(1))
        # Links welded to the palm move no joint: eq. (23) gives them no force, ever.
        self._unfelt = frozenset(i for i, felt in enumerate(model.link_is_felt) if not felt)

    def handle_slip(self, state: FilterState, contacts: gm.ContactArrays) -> bool:
        """Re-anchors contacts whose finger point left its anchor along the surface; True if
        any did (their kinematics are then stale).

        A tangential mismatch beyond ``slip_distance`` is the finger sliding (or rolling) on
        the object, which the motion model takes as noise; left in the innovation it would
        pull the pose, then fail the gate at every step. The anchor moves to the surface
        point under the finger and ξ gets its initial uncertainty back.
        """
        if not contacts.num_contacts:
            return False
        slipped = False
        normals, c_o = gm.surface_at_pose(state.R_PO, state.p_PO, contacts)
        mismatch = contacts.p_PCf - c_o
        tangential = mismatch - np.einsum("ki,ki->k", mismatch, normals)[:, None] * normals
        far = np.einsum("ki,ki->k", tangential, tangential) > self.config.slip_distance**2
        for i in np.flatnonzero(far):
            contact = state.contacts[i]
            if not self.reanchor(state, i, state.R_PO.T @ (contacts.p_PCf[i] - state.p_PO)):
                continue
            start = 6 + self.block * i
            state.P = ekf.reinitialise(
                state.P, np.arange(start, start + 2),
                self.config.initial_sigma_contact_position**2 * np.eye(2),
                self.anchor_sensitivity(state, contact, state.P.shape[0]))
            slipped = True
        return slipped

    def correct(self, state: FilterState, blocks: np.ndarray, contacts: gm.ContactArrays,
                backend: FilterBackend) -> None:
        """The update's correction of the contacts, ``blocks`` (n, block) [ξ, f]: the forces
        corrected and kept in the friction cone (or ≥ 0), each anchor moved by T ξ. ξ ← 0
        then (dropped, the mean would disagree with P): a short move stays in the chart,
        which saves the surface query; past REANCHOR_DISTANCE the anchor is re-anchored."""
        forces, moved, travel, in_chart = backend.correct_contacts(
            contact_forces(state), blocks, contacts.T_O,
            np.array([c.p_OCo for c in state.contacts]),
            np.array([c.chart_travel for c in state.contacts]),
            self.config.friction_coefficient, REANCHOR_DISTANCE)
        normal, travel, in_chart = forces[:, 0].tolist(), travel.tolist(), in_chart.tolist()
        for i, contact in enumerate(state.contacts):
            contact.force, contact.friction = normal[i], forces[i, 1:]
            if in_chart[i]:
                contact.p_OCo, contact.chart_travel = moved[i], travel[i]
            elif not self.reanchor(state, i, moved[i]):
                contact.p_OCo = moved[i]  # no surface there: the chart's point

    def reanchor(self, state: FilterState, i: int, p_OQ: np.ndarray) -> bool:
        """Contact i: s ← surface(s + T ξ), new normal and tangents, ξ ← 0; finger point by
        eq. (11). False (and the contact unchanged) where the surface query finds no point."""
        contact = state.contacts[i]
        sphere = self.model.link_spheres.get(contact.link)
        # From off the surface, an edge or corner has one nearest point and its normal
        # points from there to the query: the normal of a sphere resting on the edge. A flat
        # link on an edge touches along the normal of a face, its signed-distance pair's;
        # the query's would turn a little further with each step carried over the edge.
        lift = SURFACE_QUERY_LIFT if sphere is None else sphere[1]
        p_PQ = state.R_PO @ (p_OQ + lift * contact.n_O) + state.p_PO
        surface = self.model.nearest_surface_point(p_PQ)
        if surface is None:
            return False
        T_old = contact.T_O
        contact.p_OCo = state.R_PO.T @ (surface.p_PN - state.p_PO)
        contact.chart_travel = 0.0
        if sphere is not None:
            contact.n_O = state.R_PO.T @ surface.n_P
        elif contact.n_O_pair is not None:
            contact.n_O = contact.n_O_pair
        else:  # no update has measured its gap yet
            contact.n_O = state.R_PO.T @ self.model.link_gaps([contact.link])[0].n_P
        contact.T_O = gm.tangent_basis(contact.n_O, T_old)
        # ξ and the friction are coordinates in the chart: both their values and their rows
        # of P go into the new one (left in the old, P would describe other directions).
        chart = contact.T_O.T @ T_old
        contact.friction = chart @ contact.friction
        xi = gm.contact_position_slice(i, self.force_dim)
        force = gm.contact_force_slice(i, self.force_dim)  # [f_n, f_t (2)] with friction
        for rows in (np.arange(xi.start, xi.stop), np.arange(force.start + 1, force.stop)):
            if len(rows):
                state.P = ekf.transform(state.P, rows, chart)
        # Eq. (11) on a fingertip sphere: the point whose normal opposes the object's. A flat
        # link face has no such unique point; moving it with the estimate would let object
        # and finger point slide together, so it keeps the point found at detection.
        if sphere is not None:
            centre, radius = sphere
            contact.p_LCf = gm.sphere_finger_point(
                centre, radius, self.model.R_PL(contact.link).T @ surface.n_P)
        return True

    def drop(self, state: FilterState, t: float, contacts: gm.ContactArrays,
             tau_ext: np.ndarray) -> gm.ContactArrays:
        """Removes contacts whose weight (25) fell below ρ₋, or whose finger is further from the
        estimated object than a new contact could be (``detection_distance``: a strong force
        keeps w above ρ₋ at any gap); returns the kinematics of the rest.

        A contact is also dropped when its finger's joints have carried no load for
        ``release_delay``: when the hand lets go, the motion model carries the estimated
        object along with the fingers (the gap stays shut), and only the torques say that
        nothing presses any more.
        """
        if not state.contacts:
            return contacts
        forces = np.array([c.force for c in state.contacts])
        normals, c_o = gm.surface_at_pose(state.R_PO, state.p_PO, contacts)
        J = contacts.J_PCf
        gaps = cd.contact_gap(contacts.p_PCf, c_o, normals)
        d_floor, rho_minus = self.thresholds.d_floor, self.thresholds.rho_minus
        weights = cd.contact_weight(forces, gaps, d_floor)
        # A finger that carries no load has let go, whatever the state's forces say (a squeeze
        # the torques cannot see, e.g. friction that cancels in Jᵀλ, would keep it alive).
        chains = np.abs(J).sum(axis=1) > 0.0  # (n, m): the joints that move each contact
        finger_load = np.sqrt(np.einsum("km,m->k", chains, tau_ext**2))
        # Python lists: the loop below reads one entry of each per contact.
        unsupported = (finger_load < self.config.release_torque).tolist()
        gaps, weights = gaps.tolist(), weights.tolist()
        keep = []
        for i, contact in enumerate(state.contacts):
            if not unsupported[i]:
                contact.unsupported_since = None
            elif contact.unsupported_since is None:
                contact.unsupported_since = t
            # The torque's verdict must hold for a while: one noisy sample is not a release.
            released = (contact.unsupported_since is not None
                        and t - contact.unsupported_since >= self.config.release_delay)
            detached = gaps[i] > self.config.detection_distance
            weak = cd.should_remove(weights[i], rho_minus)
            if weak or released or detached:
                reason = "+".join(name for name, holds in (
                    ("weight", weak), ("released", released), ("detached", detached)) if holds)
                self.log_event(state, t, "removed", contact.link, weights[i], reason)
            else:
                keep.append(i)
        if len(keep) == len(state.contacts):
            return contacts
        dropped = [i for i in range(len(state.contacts)) if i not in keep]
        indices = np.concatenate([np.arange(6 + self.block * i, 6 + self.block * (i + 1))
                                  for i in dropped])
        state.P, state.Q_c = ekf.remove(state.P, state.Q_c, indices)
        state.contacts = [state.contacts[i] for i in keep]
        state.contacts_removed += len(dropped)
        return contacts.take(keep)

    def add(self, state: FilterState, t: float, tau_ext: np.ndarray,
            contacts: gm.ContactArrays) -> None:
        """Adds the links near the estimated object whose force from the torques, eq. (23),
        and weight (22) pass detection's thresholds (24); ``contacts`` are the held
        contacts' kinematics."""
        skip = frozenset(c.link for c in state.contacts) | self._unfelt
        candidates = self.model.link_object_distances(self.config.detection_distance, skip)
        if not candidates:
            return
        signal = tau_ext
        if self.config.detection_torque == "residual" and state.contacts:
            # The torque rows are loose (sigma_tau_model), so a held contact's force lags its
            # torque; judged on τ − ĥ_τ, the thumb's tip, on the distal link's body, was added
            # for the distal link's own force. So a candidate is judged on what no change of
            # the held contacts' forces explains.
            signal = cd.unexplained_torque(
                tau_ext, contacts.J_PCf,
                tm.contact_frames_P(state.R_PO, contacts)[:, :, :self.force_dim])
            if not signal.any():
                return  # the held contacts' forces can explain every torque
        _, jacobian = self.model.finger_points([d.link for d in candidates],
                                               np.array([d.p_LCf for d in candidates]))
        forces = cd.normal_force_from_torque(jacobian.reshape(len(candidates), 3, -1),
                                             np.array([d.n_P for d in candidates]), signal)
        weights = cd.contact_weight(forces, np.array([d.distance for d in candidates]),
                                    self.thresholds.d_floor)
        config = self.config
        for candidate, force, weight in zip(candidates, forces.tolist(), weights.tolist(),
                                            strict=True):
            if not cd.should_add(force, weight, self.thresholds.f_min, self.thresholds.rho_plus):
                continue
            n_O = state.R_PO.T @ candidate.n_P
            state.contacts.append(Contact(
                link=candidate.link, p_OCo=state.R_PO.T @ (candidate.p_PCo - state.p_PO),
                n_O=n_O, T_O=gm.tangent_basis(n_O), p_LCf=candidate.p_LCf, force=force,
                p_PCf=candidate.p_PCf))
            G = np.zeros((self.block, state.P.shape[0]))
            G[:2] = self.anchor_sensitivity(state, state.contacts[-1], state.P.shape[0])
            state.P, state.Q_c = ekf.augment(
                state.P, state.Q_c,
                np.diag([config.initial_sigma_contact_position**2] * 2
                        + [config.initial_sigma_force**2] * self.force_dim),
                np.diag([config.q_contact_position] * 2 + [config.q_force] * self.force_dim),
                G)
            state.contacts_added += 1
            self.log_event(state, t, "added", candidate.link, weight)

    @staticmethod
    def anchor_sensitivity(state: FilterState, contact: Contact, n: int) -> np.ndarray:
        """(2, n): the anchor's ξ as a function of the state's error (pose columns only)."""
        G = np.zeros((2, n))
        G[:, :6] = gm.anchor_sensitivity(state.R_PO, contact.p_OCo, contact.T_O)
        return G

    def log_event(self, state: FilterState, t: float, kind: str, link: int, weight: float,
                  reason: str = ""):
        event = ContactEvent(t, kind, self.model.link_names[link], float(weight), reason)
        state.recent_events = (state.recent_events + [event])[-RECENT_EVENTS:]
