"""The filter's two backends: each one's update does what the EKF asks, the compiled one
(the default models' ν, H, R, the Joseph form, the contacts' correction) equals numpy's, and
the filter picks its backend once, from its configuration."""

import copy

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from drake_inhand.estimation import ekf
from drake_inhand.estimation import grasp_models as gm
from drake_inhand.estimation.backends import CompiledBackend, NumpyBackend
from drake_inhand.estimation.contact_management import REANCHOR_DISTANCE
from drake_inhand.estimation.filter_state import Contact, initial_state
from drake_inhand.estimation.filter_step import InHandFilter
from drake_inhand.estimation.se3 import exp_so3
from drake_inhand.model.estimator_model import EstimatorModel
from drake_inhand.sim.scenario import estimation_setup, load_scenario

BACKENDS = ["numpy", "compiled"]


@pytest.fixture(scope="module")
def fingertip():
    _, scenario = load_scenario("fingertip_grasp")
    return scenario, EstimatorModel(estimation_setup(scenario))


def backend_filter(model, config, backend: str) -> InHandFilter:
    """A filter with ``config`` on ``backend`` ("numpy" or "compiled")."""
    config = copy.deepcopy(config)
    config.compiled_update = backend == "compiled"
    filter_ = InHandFilter(model, config, 0.002, 0.02, 0.02, "actuator")
    assert filter_.backend.name == backend
    return filter_


def both_filters(model, config) -> dict[str, InHandFilter]:
    return {backend: backend_filter(model, config, backend) for backend in BACKENDS}


def random_contacts(model, rng, links):
    """Contacts on ``links`` with random anchors, normals, forces and Jacobians (with zero
    columns, as for joints that move no contact), and their kinematics."""
    m = model.num_joints
    contacts, kinematics = [], []
    for link in links:
        n_O = rng.normal(size=3)
        n_O /= np.linalg.norm(n_O)
        T_O = gm.tangent_basis(n_O)
        J = rng.normal(size=(3, m)) * 0.05
        J[:, rng.random(m) < 0.3] = 0.0
        contact = Contact(link=link, p_OCo=rng.normal(size=3) * 0.03, n_O=n_O, T_O=T_O,
                          p_LCf=np.zeros(3), force=float(rng.uniform(0.5, 5.0)),
                          friction=rng.normal(size=2))
        contacts.append(contact)
        kinematics.append(gm.ContactKinematics(
            p_PCf=rng.normal(size=3) * 0.05, J_PCf=J, p_OCo=contact.p_OCo, T_O=T_O, n_O=n_O))
    return contacts, gm.ContactArrays.stack(kinematics)


def moving_joints(kinematics):
    return np.flatnonzero(np.any(kinematics.J_stacked != 0.0, axis=0))


def assert_rows_equal(values, expected):
    for name, value, reference in zip(("innovation", "H", "R"), values, expected, strict=True):
        assert value.shape == reference.shape, name
        np.testing.assert_allclose(value, reference, rtol=1e-12, atol=1e-15, err_msg=name)


@pytest.mark.parametrize("changes, expected", [
    ({}, "compiled"),
    ({"compiled_update": False}, "numpy"),
    ({"position_model": "at_measurement"}, "numpy"),
    ({"contact_force_model": "normal"}, "numpy"),
])
def test_the_backend_is_chosen_once_from_the_config(fingertip, changes, expected):
    """The compiled measurement covers the Cartesian positions with hard-finger forces only;
    every other model, and ``compiled_update: false``, runs in numpy. The choice is made
    when the filter is built: the config changed later does not switch it, nor can the
    backend be replaced."""
    scenario, model = fingertip
    config = copy.deepcopy(scenario.estimator)
    for field, value in changes.items():
        setattr(config, field, value)
    filter_ = InHandFilter(model, config, 0.002, 0.02, 0.02, "actuator")
    backend = filter_.backend
    assert backend.name == expected
    assert isinstance(backend, CompiledBackend if expected == "compiled" else NumpyBackend)
    config.compiled_update = not config.compiled_update
    config.position_model = "cartesian"
    assert filter_.backend is backend and backend.name == expected
    with pytest.raises(AttributeError):
        filter_.backend = NumpyBackend()
    with pytest.raises(AttributeError):
        backend.name = "other"


@pytest.mark.parametrize("torques_inform_pose", [True, False])
@pytest.mark.parametrize("seed", range(5))
def test_compiled_measurement_equals_the_numpy_models(fingertip, seed, torques_inform_pose):
    scenario, model = fingertip
    config = copy.deepcopy(scenario.estimator)
    config.torques_inform_pose = torques_inform_pose
    filters = both_filters(model, config)
    rng = np.random.default_rng(seed)
    spheres = sorted(model.link_spheres)
    flats = [i for i in range(len(model.link_names)) if i not in model.link_spheres]
    links = list(rng.choice(spheres, 3, replace=False)) + list(rng.choice(flats, 2, False))
    state = initial_state(RigidTransform(RotationMatrix(RollPitchYaw(rng.normal(size=3))),
                                         rng.normal(size=3) * 0.05), np.eye(6), config)
    state.contacts, kinematics = random_contacts(model, rng, links)
    tau_ext = rng.normal(size=model.num_joints)
    joints = moving_joints(kinematics)
    compiled = filters["compiled"].measurement(state, tau_ext, kinematics, joints)
    # Three rows per fingertip sphere, one (its gap) per flat link, then the torques.
    assert compiled[0].shape == (3 * 3 + 2 + len(joints),)
    assert_rows_equal(compiled, filters["numpy"].measurement(state, tau_ext, kinematics, joints))


def random_problem(rng, n, k):
    M = rng.normal(size=(n, n))
    P = M @ M.T / n + 1e-3 * np.eye(n)
    H = rng.normal(size=(k, n))
    L = rng.normal(size=(k, k))
    return P, rng.normal(size=k), H, L @ L.T / k + 0.1 * np.eye(k)


@pytest.mark.parametrize("backend", [NumpyBackend(), CompiledBackend()], ids=BACKENDS)
@pytest.mark.parametrize("n, k", [(6, 3), (26, 24), (66, 52)])
def test_the_update_is_the_textbook_kalman_update(backend, n, k):
    """K = P Hᵀ S⁻¹, P⁺ = (I − KH) P (I − KH)ᵀ + K R Kᵀ, NIS = νᵀ S⁻¹ ν, written out."""
    rng = np.random.default_rng(n)
    for _ in range(5):
        P, innovation, H, R = random_problem(rng, n, k)
        S = H @ P @ H.T + R
        K = np.linalg.solve(S, H @ P).T
        I_KH = np.eye(n) - K @ H
        result = backend.update(P, innovation, H, R, None)
        assert result.accepted and result.dof == k
        np.testing.assert_allclose(result.P, I_KH @ P @ I_KH.T + K @ R @ K.T, rtol=1e-9,
                                   atol=1e-12)
        np.testing.assert_allclose(result.delta, K @ innovation, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(result.S, S, rtol=1e-12, atol=1e-12)
        assert result.nis == pytest.approx(innovation @ np.linalg.solve(S, innovation),
                                           rel=1e-9)


@pytest.mark.parametrize("backend", [NumpyBackend(), CompiledBackend()], ids=BACKENDS)
def test_the_update_rejects_bad_measurements_and_names_why(backend):
    rng = np.random.default_rng(1)
    P, innovation, H, R = random_problem(rng, 8, 4)
    gate = 0.5 * backend.update(P, innovation, H, R, None).nis
    bad_P = P.copy()
    bad_P[2, 3] = np.nan
    cases = [((P, innovation, H, R, gate), "gate"),
             ((bad_P, innovation, H, R, None), "non-finite"),
             ((P, innovation, H, -10.0 * np.eye(4), None), "not positive definite"),
             ((P, innovation * np.inf, H, R, None), "non-finite")]
    for case, reason in cases:
        result = backend.update(*case)
        assert (result.accepted, result.reason) == (False, reason)
        assert result.P is case[0] and not np.any(result.delta)
    with pytest.raises(ValueError, match="shapes"):
        backend.update(P, innovation, H[:3], R, None)
    empty = backend.update(P, np.zeros(0), np.zeros((0, 8)), np.zeros((0, 0)), None)
    assert empty.accepted and empty.dof == 0 and empty.P is P


@pytest.mark.parametrize("n, k", [(6, 3), (26, 24), (66, 52)])
def test_compiled_update_equals_the_numpy_one(n, k):
    rng = np.random.default_rng(n)
    for _ in range(5):
        P, innovation, H, R = random_problem(rng, n, k)
        expected = NumpyBackend().update(P, innovation, H, R, None)
        result = CompiledBackend().update(P, innovation, H, R, None)
        np.testing.assert_allclose(result.P, expected.P, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(result.delta, expected.delta, rtol=1e-9, atol=1e-12)
        assert result.nis == pytest.approx(expected.nis, rel=1e-9)


@pytest.fixture(scope="module")
def brush():
    _, scenario = load_scenario("inhand_rotation")
    return scenario, EstimatorModel(estimation_setup(scenario))


def rotation_between(a, b):
    """The rotation (3, 3) that turns unit vector a onto unit vector b (not antiparallel)."""
    axis = np.cross(a, b)
    angle = np.arctan2(np.linalg.norm(axis), a @ b)
    return exp_so3(angle * axis / max(np.linalg.norm(axis), 1e-300))


@pytest.mark.parametrize("seed", range(6))
def test_compiled_level_edges_equal_the_numpy_rows(brush, seed):
    """Box links on faces of the brush, one axis a few degrees off level (some contacts
    sharing a finger, which gives none): the compiled ν, H, R with the level-edge rows equal
    numpy's, and there are such rows."""
    scenario, model = brush
    filters = both_filters(model, scenario.estimator)
    rng = np.random.default_rng(seed)
    model.set_configuration(rng.uniform(0.0, 1.0, model.num_joints))
    thumb = model.link_names.index("link_15.0")

    def joints(link):
        return np.any(model.finger_points([link], np.zeros((1, 3)))[1] != 0.0, axis=0)

    # Three box links off the thumb (two may share a finger), then the thumb's distal link.
    others = [b for b in sorted(model.link_boxes) if not (joints(b) & joints(thumb)).any()]
    links = list(rng.choice(others, 3, replace=False)) + [thumb]
    if seed % 2:  # the thumb's tip too: the thumb's distal link then gets no rows
        links.append(model.link_names.index("link_15.0_tip"))
    faces = model.object_face_normals
    face = faces[rng.integers(len(faces))]
    # The thumb's distal link: one box axis u 3° off the face, the face normal n_P ⟂ u.
    u = (model.R_PL(links[3]) @ model.link_boxes[links[3]])[:, rng.integers(3)]
    n_P = np.cross(u, rng.normal(size=3))
    n_P = exp_so3(np.radians(3.0) * np.cross(n_P, u) / np.linalg.norm(np.cross(n_P, u))) @ (
        n_P / np.linalg.norm(n_P))
    R_PO = rotation_between(face, n_P) @ exp_so3(rng.uniform(-1, 1) * face)
    state = initial_state(RigidTransform(RotationMatrix(R_PO), rng.normal(size=3) * 0.05),
                          np.eye(6), scenario.estimator)
    state.contacts, _ = random_contacts(model, rng, links)
    for contact in state.contacts:  # each on a face, its normal a few degrees off it
        near = faces[rng.integers(len(faces))] if contact is not state.contacts[3] else face
        contact.n_O = exp_so3(rng.normal(size=3) * 0.05) @ near
        contact.T_O = gm.tangent_basis(contact.n_O)
    numpy_filter = filters["numpy"]
    kinematics = numpy_filter.kinematics(state)
    tau_ext = rng.normal(size=model.num_joints)
    rows = moving_joints(kinematics)
    compiled = filters["compiled"].measurement(state, tau_ext, kinematics, rows)
    measurement = numpy_filter.measurement_model
    edges = measurement.edge_rows(state, kinematics)
    reference = numpy_filter.measurement(state, tau_ext, kinematics, rows)
    base = measurement.contact_rows(state, tau_ext, kinematics, rows,
                                    np.zeros(len(links), dtype=bool))
    if seed % 2 == 0:
        assert edges is not None and len(reference[0]) == len(base[0]) + len(edges[0])
    assert_rows_equal(compiled, reference)


def corrected(scenario, model, seed, filter_):
    """A state of five contacts (random charts, travels and forces), and the same state after
    ``filter_``'s correction by a random δy: ξ moves of 0.03–0.06 mm, normal forces, some
    pushed below zero."""
    rng = np.random.default_rng(seed)
    X_PO = scenario.object.X_PO.GetDeterministicValue()
    model.set_configuration(np.array(scenario.grasp.waypoints[-1].q), X_PO)
    state = initial_state(X_PO, np.eye(6) * 1e-4, scenario.estimator)
    links = list(rng.choice(len(model.link_names), 5, replace=False))
    state.contacts, _ = random_contacts(model, rng, links)
    for contact in state.contacts:
        contact.chart_travel = float(rng.uniform(0.0, 1.5e-4))
    for _ in state.contacts:
        state.P, state.Q_c = ekf.augment(state.P, state.Q_c, 1e-4 * np.eye(filter_.block),
                                         np.eye(filter_.block))
    delta = rng.normal(size=state.P.shape[0]) * 1e-4
    for i in range(5):
        delta[6 + 5 * i: 8 + 5 * i] = rng.normal(size=2) * 3e-5
        delta[8 + 5 * i] = rng.normal() * 2.0
    delta[8] = -10.0  # the first contact's pushed below zero
    after = copy.deepcopy(state)
    filter_.apply_correction(after, delta, filter_.kinematics(after))
    return state, after, delta


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("seed", range(4))
def test_the_correction_moves_anchors_in_their_charts_and_forces_into_the_cone(
        fingertip, seed, backend):
    """Forces within the friction cone; an anchor whose chart's travel stays within
    REANCHOR_DISTANCE moves by T ξ in its chart, the others are re-anchored on the surface
    (their chart restarts); the pose is corrected by δp and Exp(δθ)."""
    scenario, model = fingertip
    filter_ = backend_filter(model, scenario.estimator, backend)
    before, after, delta = corrected(scenario, model, seed, filter_)
    mu = scenario.estimator.friction_coefficient
    for i, (old, new) in enumerate(zip(before.contacts, after.contacts, strict=True)):
        assert new.force >= 0.0
        assert np.linalg.norm(new.friction) <= mu * new.force + 1e-12
        xi = delta[6 + 5 * i: 8 + 5 * i]
        travel = old.chart_travel + np.linalg.norm(xi)
        if travel <= REANCHOR_DISTANCE:
            np.testing.assert_allclose(new.p_OCo, old.p_OCo + old.T_O @ xi, atol=1e-16)
            assert new.chart_travel == pytest.approx(travel, rel=1e-12)
        else:
            assert new.chart_travel == 0.0
    assert after.contacts[0].force == 0.0
    assert any(c.chart_travel == 0.0 for c in after.contacts)  # re-anchored
    assert any(c.chart_travel > 0.0 for c in after.contacts)  # moved in the chart
    np.testing.assert_allclose(after.p_PO, before.p_PO + delta[:3], atol=1e-16)
    np.testing.assert_allclose(after.R_PO, exp_so3(delta[3:6]) @ before.R_PO, atol=1e-14)


@pytest.mark.parametrize("seed", range(4))
def test_compiled_correction_equals_the_numpy_one(fingertip, seed):
    """Forces into the friction cone, anchors moved in their charts or re-anchored on the
    surface (travel past REANCHOR_DISTANCE), P's rows turned with them: the same both ways."""
    scenario, model = fingertip
    filters = both_filters(model, scenario.estimator)
    compiled = corrected(scenario, model, seed, filters["compiled"])[1]
    reference = corrected(scenario, model, seed, filters["numpy"])[1]
    for a, b in zip(compiled.contacts, reference.contacts, strict=True):
        for name in ("force", "friction", "p_OCo", "n_O", "T_O", "chart_travel", "p_LCf"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-13,
                                       atol=1e-16, err_msg=name)
    np.testing.assert_allclose(compiled.P, reference.P, rtol=1e-13, atol=1e-18)
    np.testing.assert_allclose(compiled.R_PO, reference.R_PO, rtol=0, atol=1e-15)
