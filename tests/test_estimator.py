"""InHandPoseEstimator in the loop and on its own: accessors, bad samples, torque sign, replay."""

import copy

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator

from drake_inhand.estimation import contact_detection as cd
from drake_inhand.estimation import ekf
from drake_inhand.estimation import grasp_models as gm
from drake_inhand.estimation.contact_management import REANCHOR_DISTANCE
from drake_inhand.estimation.filter_state import Contact, initial_state
from drake_inhand.estimation.filter_step import InHandFilter
from drake_inhand.estimation.geometry import LinkObjectDistance
from drake_inhand.model.estimator_model import EstimatorModel
from drake_inhand.sim.scenario import Waypoint, estimation_setup, load_scenario
from drake_inhand.sim.simulate import run_simulation
from drake_inhand.sim.simulation import initial_pose_covariance
from drake_inhand.systems.estimator import InHandPoseEstimator


@pytest.fixture(scope="module")
def power_grasp():
    return load_scenario("power_grasp")


@pytest.fixture(scope="module")
def power_grasp_run(power_grasp):
    """The demo scenario, 1.6 s: the grasp has closed and the support has let go."""
    name, scenario = power_grasp
    return run_simulation(name, scenario, seed=0, duration=1.6, progress=False)


def make_estimator(scenario, period=0.05):
    setup = estimation_setup(scenario)
    setup.estimator.period = period
    return InHandPoseEstimator(setup, X_PO_init=scenario.object.X_PO.GetDeterministicValue())


def test_accessors_follow_gaussian_state_observer(power_grasp):
    _, scenario = power_grasp
    estimator = make_estimator(scenario)
    context = estimator.CreateDefaultContext()
    X = RigidTransform(RotationMatrix.MakeZRotation(0.3), [0.01, 0.02, 0.03])
    P = np.diag([1e-4, 2e-4, 3e-4, 1e-3, 2e-3, 3e-3])
    estimator.SetStateEstimateAndCovariance(context, X, P)
    assert estimator.GetStateEstimate(context).IsExactlyEqualTo(X)
    np.testing.assert_array_equal(estimator.GetStateCovariance(context), P)
    port = estimator.get_estimated_pose_output_port()
    assert port.get_name() == "X_PO"
    assert port.Eval(context).IsExactlyEqualTo(X)
    np.testing.assert_array_equal(
        estimator.GetOutputPort("pose_covariance").Eval(context).reshape(6, 6), P)


def test_a_nan_sample_is_rejected_counted_and_the_estimate_kept(power_grasp, power_grasp_run):
    _, scenario = power_grasp
    log = power_grasp_run.log
    estimator = make_estimator(scenario)
    context = estimator.CreateDefaultContext()
    k = 1500
    q = log.q[k].copy()
    q[3] = np.nan
    estimator.GetInputPort("q").FixValue(context, q)
    estimator.GetInputPort("v").FixValue(context, log.v[k])
    estimator.GetInputPort("tau").FixValue(context, log.tau[k])
    before = estimator.GetStateEstimate(context)
    simulator = Simulator(estimator, context)
    simulator.AdvanceTo(0.21)  # five periodic steps (0 … 0.2 s), all with the NaN sample
    diagnostics = estimator.GetOutputPort("diagnostics").Eval(context)
    assert diagnostics.rejected_samples == 5
    assert diagnostics.steps == 0
    assert estimator.GetStateEstimate(context).IsExactlyEqualTo(before)
    assert np.all(np.isfinite(estimator.GetStateCovariance(context)))


def test_a_sample_of_the_wrong_size_is_rejected(power_grasp, power_grasp_run):
    _, scenario = power_grasp
    log = power_grasp_run.log
    model = EstimatorModel(estimation_setup(scenario))
    filter_ = InHandFilter(model, scenario.estimator, 0.002, 0.02, 0.02, "actuator")
    state = initial_state(RigidTransform(log.X_PO_init), initial_pose_covariance(scenario),
                          scenario.estimator)
    filter_.step(state, 0.0, log.q[0][:15], log.v[0], log.tau[0])
    filter_.step(state, 0.001, log.q[0], log.v[0], np.full(16, np.inf))
    assert state.rejected_samples == 2 and state.steps == 0
    filter_.step(state, 0.002, log.q[0], log.v[0], log.tau[0])
    assert state.rejected_samples == 2 and state.steps == 1


def test_a_repeated_stamp_is_skipped_and_an_earlier_one_rejected(power_grasp, power_grasp_run):
    _, scenario = power_grasp
    log = power_grasp_run.log
    filter_ = InHandFilter(EstimatorModel(estimation_setup(scenario)), scenario.estimator,
                           0.002, 0.02, 0.02, "actuator")
    state = initial_state(RigidTransform(log.X_PO_init), initial_pose_covariance(scenario),
                          scenario.estimator)
    filter_.step(state, 0.010, log.q[0], log.v[0], np.full(16, np.nan))
    # The same (bad) sample offered again, as a driver ticking faster than its source does:
    # no new information, and not a second rejection.
    filter_.step(state, 0.010, log.q[0], log.v[0], np.full(16, np.nan))
    assert state.rejected_samples == 1
    filter_.step(state, 0.011, log.q[1], log.v[1], log.tau[1])
    filter_.step(state, 0.011, log.q[1], log.v[1], log.tau[1])
    assert state.steps == 1 and state.rejected_samples == 1
    for stamp in (0.005, float("nan")):
        filter_.step(state, stamp, log.q[2], log.v[2], log.tau[2])
    assert state.steps == 1 and state.rejected_samples == 3
    assert state.t_prev == 0.011


def test_pushing_fingers_give_positive_normal_forces(power_grasp, power_grasp_run):
    """The torque sign end to end: the simulated actuator torques, converted to τ_ext, put a
    positive normal force on every finger that presses on the object."""
    _, scenario = power_grasp
    log = power_grasp_run.log
    model = EstimatorModel(estimation_setup(scenario))
    filter_ = InHandFilter(model, scenario.estimator, 0.002, 0.02, 0.02, "actuator")
    k = len(log.t) - 1
    model.set_configuration(log.q[k], RigidTransform(log.X_PO_true[k]))
    tau_ext = filter_.external_torque(log.v[k], log.tau[k])
    touching = model.link_object_distances(0.0005)
    tips = [d for d in touching if d.link in model.link_spheres]
    assert len(tips) >= 3
    for tip in tips:
        _, J = model.finger_points([tip.link], tip.p_LCf[None, :])
        force = cd.normal_force_from_torque(J, tip.n_P, tau_ext)
        assert force > 0.3, model.link_names[tip.link]
        # With the torque sign flipped every one of them would pull.
        assert cd.normal_force_from_torque(J, tip.n_P, -tau_ext) < 0.0


def test_estimates_in_the_loop_have_positive_forces_and_beat_no_tracking(power_grasp_run):
    summary = power_grasp_run.summary()["estimator"]
    assert summary["contacts_added"] >= 5
    assert summary["rejected_samples"] == 0
    assert summary["final_position_error_mm"] < 0.5 * summary["no_tracking_position_error_mm"]
    assert summary["contact_recall"] > 0.7


def test_replaying_the_log_reproduces_the_estimates_in_the_loop(power_grasp, power_grasp_run):
    """The estimator never reads the simulator's truth: its step on the logged samples gives
    the in-loop estimates again (the basis of log replay)."""
    _, scenario = power_grasp
    run = power_grasp_run
    log = run.log
    model = EstimatorModel(estimation_setup(scenario))
    filter_ = InHandFilter(model, scenario.estimator, scenario.sensor.sigma_q,
                           scenario.sensor.sigma_v, scenario.sensor.sigma_tau, log.torque_kind)
    state = initial_state(RigidTransform(log.X_PO_init), initial_pose_covariance(scenario),
                          scenario.estimator)
    replayed = []
    for t in run.estimate.t:
        k = int(np.flatnonzero(log.t == t)[0])  # the estimator stamps its steps with the log's t
        filter_.step(state, log.t[k], log.q[k], log.v[k], log.tau[k])
        replayed.append(state.X_PO.GetAsMatrix4())
    np.testing.assert_allclose(np.array(replayed), run.estimate.X_PO, atol=1e-9, rtol=0)


BACKENDS = ["numpy", "compiled"]


@pytest.fixture(scope="module")
def backend_traces(power_grasp, power_grasp_run):
    """Per backend: the filter's pose, contact links and forces every 50 ms along the grasp's
    log, and its final state."""
    _, scenario = power_grasp
    log = power_grasp_run.log
    traces = {}
    for backend in BACKENDS:
        config = copy.deepcopy(scenario.estimator)
        config.compiled_update = backend == "compiled"
        filter_ = InHandFilter(EstimatorModel(estimation_setup(scenario)), config,
                               scenario.sensor.sigma_q, scenario.sensor.sigma_v,
                               scenario.sensor.sigma_tau, log.torque_kind)
        assert filter_.backend.name == backend
        state = initial_state(RigidTransform(log.X_PO_init),
                              initial_pose_covariance(scenario), config)
        trace = []
        for k in range(0, len(log.t), 50):
            filter_.step(state, log.t[k], log.q[k], log.v[k], log.tau[k])
            trace.append((state.X_PO.GetAsMatrix4(), [c.link for c in state.contacts],
                          [c.force for c in state.contacts]))
        traces[backend] = trace, state
    return traces


@pytest.mark.parametrize("backend", BACKENDS)
def test_each_backend_tracks_the_logged_grasp(power_grasp_run, backend_traces, backend):
    """Contacts found, non-negative forces, and the final pose much nearer the truth than
    the initial guess."""
    log = power_grasp_run.log
    trace, state = backend_traces[backend]
    assert state.contacts_added >= 5 and state.num_contacts >= 5
    assert all(force >= 0.0 for _, _, forces in trace for force in forces)
    k = 50 * (len(trace) - 1)  # the last step's sample
    error = np.linalg.norm(state.p_PO - log.X_PO_true[k][:3, 3])
    assert error < 0.5 * np.linalg.norm(log.X_PO_init[:3, 3] - log.X_PO_true[k][:3, 3])


def test_the_compiled_update_gives_the_numpy_estimates(backend_traces):
    """The default step runs its update compiled; the numpy reference gives the same
    estimates, contacts and forces along the whole grasp. Not to rounding: where a flat link
    lies on a face, the signed-distance query's witness point on it is not unique, and a
    rounding difference in the pose can move it by millimetres (it sets only the lever arm
    of that contact's gap; test_measurement_kernel holds the two models equal to 1e-12)."""
    compiled, final = backend_traces["compiled"]
    reference, final_reference = backend_traces["numpy"]
    for (X, links, forces), (X_ref, links_ref, forces_ref) in zip(compiled, reference,
                                                                  strict=True):
        assert links == links_ref
        np.testing.assert_allclose(X, X_ref, atol=1e-4, rtol=0)
        np.testing.assert_allclose(forces, forces_ref, atol=1e-3, rtol=1e-4)
    np.testing.assert_allclose(np.sqrt(np.diag(final.P)), np.sqrt(np.diag(final_reference.P)),
                               rtol=0.01)


@pytest.mark.parametrize("variant", [{"contact_force_model": "normal"},
                                     {"position_model": "at_measurement"}])
def test_the_papers_model_variants_track_the_logged_grasp(power_grasp, power_grasp_run, variant):
    """The frictionless force model (13) and the joint-space position model (8) run through
    the same step as the defaults: finite, non-negative forces, and better than no tracking."""
    _, scenario = power_grasp
    log = power_grasp_run.log
    config = copy.deepcopy(scenario.estimator)
    for field, value in variant.items():
        setattr(config, field, value)
    filter_ = InHandFilter(EstimatorModel(estimation_setup(scenario)), config,
                           scenario.sensor.sigma_q, scenario.sensor.sigma_v,
                           scenario.sensor.sigma_tau, log.torque_kind)
    state = initial_state(RigidTransform(log.X_PO_init), initial_pose_covariance(scenario),
                          config)
    for k in range(0, len(log.t), 50):
        filter_.step(state, log.t[k], log.q[k], log.v[k], log.tau[k])
    assert state.contacts_added >= 5 and state.num_contacts >= 5
    assert all(c.force >= 0.0 and np.all(np.isfinite(c.friction)) for c in state.contacts)
    if config.contact_force_model == "normal":
        assert all(not np.any(c.friction) for c in state.contacts)
    p_PO_true = log.X_PO_true[k][:3, 3]  # at the last step
    error = np.linalg.norm(state.p_PO - p_PO_true)
    no_tracking = np.linalg.norm(log.X_PO_init[:3, 3] - p_PO_true)
    assert error < 0.5 * no_tracking


def test_same_seed_same_estimates(power_grasp):
    name, scenario = power_grasp
    first = run_simulation(name, scenario, seed=3, duration=1.0, progress=False).estimate
    second = run_simulation(name, scenario, seed=3, duration=1.0, progress=False).estimate
    np.testing.assert_array_equal(first.X_PO, second.X_PO)
    np.testing.assert_array_equal(first.P_pose, second.P_pose)


def test_releasing_the_object_removes_every_contact_without_chatter(power_grasp):
    name, scenario = power_grasp
    scenario = copy.deepcopy(scenario)
    open_hand, closed = scenario.grasp.waypoints[0].q, scenario.grasp.waypoints[-1].q
    scenario.grasp.waypoints = scenario.grasp.waypoints[:3] + [
        Waypoint("hold", 1.6, list(closed)), Waypoint("release", 2.0, list(open_hand))]
    run = run_simulation(name, scenario, seed=0, duration=2.6, progress=False)
    estimate = run.estimate
    held = estimate.t <= 1.6
    assert estimate.in_contact[held][-1].sum() >= 5
    released = estimate.t >= 2.2
    assert not estimate.in_contact[released].any()
    assert not run.log.in_contact[-1].any()
    # No chatter: no link is added more than twice over the whole grasp and release.
    switches = np.diff(estimate.in_contact.astype(int), axis=0)
    assert (switches == 1).sum(axis=0).max() <= 2


def filter_over_log(scenario, log, config=None, q=None, period=0.05, until=None,
                    sigma_v=0.02, check=None):
    """Steps a bare InHandFilter over the log's samples at ``period``; ``check(state,
    before)`` runs after each step with the number of contacts before it."""
    config = copy.deepcopy(scenario.estimator if config is None else config)
    config.period = period
    filter_ = InHandFilter(EstimatorModel(estimation_setup(scenario)), config, 0.002, sigma_v,
                           0.02, "actuator")
    state = initial_state(RigidTransform(log.X_PO_init), initial_pose_covariance(scenario),
                          config)
    q = log.q if q is None else q
    stride = int(round(period / np.median(np.diff(log.t))))
    for k in range(0, len(log.t) if until is None else until, stride):
        before = state.num_contacts
        filter_.step(state, log.t[k], q[k], log.v[k], log.tau[k])
        if check is not None:
            check(filter_, state, before)
    return state


def test_new_contacts_enter_the_covariance_correlated_with_the_pose(power_grasp,
                                                                    power_grasp_run):
    """A new anchor is the finger seen through the estimated pose: ξ = G δpose, so its rows
    of P are G P_pose (grasp_models.anchor_sensitivity), for every contact as it is added."""
    _, scenario = power_grasp
    checked = []

    def check(filter_, state, before):
        for i in range(before, state.num_contacts):
            contact, start = state.contacts[i], 6 + filter_.block * i
            G = gm.anchor_sensitivity(state.R_PO, contact.p_OCo, contact.T_O)
            np.testing.assert_allclose(state.P[start:start + 2, :6], G @ state.P[:6, :6],
                                       rtol=1e-9, atol=1e-15)
            checked.append(i)

    filter_over_log(scenario, power_grasp_run.log, check=check)
    assert len(checked) >= 8


def test_without_contacts_the_pose_covariance_grows_only_by_the_free_noise(power_grasp,
                                                                          power_grasp_run):
    _, scenario = power_grasp
    log = power_grasp_run.log
    state = filter_over_log(scenario, log, until=51)  # 0, 0.05 s: the hand is still open
    assert state.num_contacts == 0 and state.steps == 2
    config = scenario.estimator
    free = np.diag([config.q_translation_without_contact] * 3
                   + [config.q_rotation_without_contact] * 3) * 0.05
    np.testing.assert_allclose(state.P - initial_pose_covariance(scenario), free, rtol=1e-9)
    # The noise with contacts is several times larger, so the check above tells them apart.
    assert config.q_translation > 2 * config.q_translation_without_contact


def test_a_stuck_position_reading_is_replaced_only_with_the_screen_on(power_grasp,
                                                                     power_grasp_run):
    _, scenario = power_grasp
    log = power_grasp_run.log
    q = log.q.copy()
    stuck = log.t >= 0.3  # joint 1 (index proximal) closes from 0.2 s to 0.8 s
    q[stuck, 1] = q[np.argmax(stuck), 1]
    assert filter_over_log(scenario, log, q=q).replaced_readings > 0
    assert filter_over_log(scenario, log).replaced_readings == 0
    off = copy.deepcopy(scenario.estimator)
    off.stuck_reading_threshold = 0.0
    assert filter_over_log(scenario, log, config=off, q=q).replaced_readings == 0
    # Without velocities (a log that has none) there is nothing to screen against.
    assert filter_over_log(scenario, log, q=q, sigma_v=np.inf).replaced_readings == 0


def test_a_fingertip_on_an_edge_keeps_its_normal_when_re_anchored():
    """A sphere resting on the brush handle's edge touches it along the direction from the
    edge to its centre. Re-anchoring queries from off the surface, so the normal stays that
    direction; a query on the edge itself gets either face's normal, which flipped each step."""
    _, scenario = load_scenario("inhand_rotation")
    model = EstimatorModel(estimation_setup(scenario))
    filter_ = InHandFilter(model, scenario.estimator, 0.002, 0.02, 0.02, "actuator")
    state = initial_state(RigidTransform(), np.eye(6) * 1e-4, scenario.estimator)
    model.set_configuration(np.zeros(model.num_joints), state.X_PO)
    tip = min(model.link_spheres)
    # The handle: a 0.16 × 0.03 × 0.022 m box centred at x_O = −0.0459 m.
    edge = np.array([-0.05, -0.015, -0.011])
    n_O = np.array([0.0, -1.0, -1.0]) / np.sqrt(2.0)
    contact = Contact(link=tip, p_OCo=edge.copy(), n_O=n_O.copy(), T_O=gm.tangent_basis(n_O),
                      p_LCf=np.zeros(3), force=1.0)
    state.contacts.append(contact)
    state.P, state.Q_c = ekf.augment(state.P, state.Q_c, 1e-6 * np.eye(filter_.block),
                                     np.eye(filter_.block))
    for k in range(10):
        # The updates move the anchor a little, here just inside, nearer one face or the other.
        inward = [0.0002, 0.0001] if k % 2 else [0.0001, 0.0002]
        moved = contact.p_OCo + [0.001 * (-1) ** k, *inward]
        assert filter_.contact_manager.reanchor(state, 0, moved)
        assert np.degrees(np.arccos(contact.n_O @ n_O)) < 1.0
        np.testing.assert_allclose(contact.p_OCo[1:], edge[1:], atol=1e-9)
    # On a face, the anchor is the projection and the normal the face's.
    contact.p_OCo, contact.n_O = np.array([-0.05, 0.0, 0.0115]), np.array([0.0, 0.0, 1.0])
    assert filter_.contact_manager.reanchor(state, 0, contact.p_OCo)
    np.testing.assert_allclose(contact.n_O, [0.0, 0.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(contact.p_OCo, [-0.05, 0.0, 0.011], atol=1e-9)


@pytest.mark.parametrize("backend", BACKENDS)
def test_every_correction_of_a_contact_position_moves_its_anchor(backend):
    """The update's correction of ξ is absorbed into the anchor, ξ ← 0. Corrections shorter
    than REANCHOR_DISTANCE once were dropped, to save the surface query: at a 1 ms period
    that was nearly all of them, while P took them as made. They move the anchor within its
    chart, and the surface is queried once the moves add up."""
    _, scenario = load_scenario("inhand_rotation")
    model = EstimatorModel(estimation_setup(scenario))
    config = copy.deepcopy(scenario.estimator)
    config.compiled_update = backend == "compiled"
    filter_ = InHandFilter(model, config, 0.002, 0.02, 0.02, "actuator")
    assert filter_.backend.name == backend
    state = initial_state(RigidTransform(), np.eye(6) * 1e-4, scenario.estimator)
    model.set_configuration(np.zeros(model.num_joints), state.X_PO)
    tip = min(model.link_spheres)
    # On the handle's top face (z_O = 0.011 m), away from its edges.
    start, n_O = np.array([-0.05, 0.0, 0.011]), np.array([0.0, 0.0, 1.0])
    contact = Contact(link=tip, p_OCo=start.copy(), n_O=n_O, T_O=gm.tangent_basis(n_O),
                      p_LCf=np.zeros(3), force=1.0)
    state.contacts.append(contact)
    state.P, state.Q_c = ekf.augment(state.P, state.Q_c, 1e-6 * np.eye(filter_.block),
                                     np.eye(filter_.block))
    step = 0.3 * REANCHOR_DISTANCE
    delta = np.zeros(state.P.shape[0])
    delta[6] = step
    direction = contact.T_O[:, 0].copy()
    for k in range(1, 11):
        filter_.apply_correction(state, delta, filter_.kinematics(state))
        np.testing.assert_allclose(contact.p_OCo, start + k * step * direction, atol=1e-12)
        np.testing.assert_allclose(contact.n_O, n_O, atol=1e-12)
    assert contact.chart_travel < REANCHOR_DISTANCE


def test_a_flat_link_across_an_edge_keeps_the_faces_normal_when_re_anchored():
    """The thumb's flat distal link lies on the handle's bottom face, across its edge. The
    point query from off the surface gives an edge the normal towards the query, which each
    re-anchoring outward turned a little further (in 0.7 s from the face's to the side's, and
    the link's gap row then pushed the estimate across the handle). A flat link's normal is
    its signed-distance pair's, as its gap row's: here the face's, at every re-anchoring."""
    _, scenario = load_scenario("inhand_rotation")
    model = EstimatorModel(estimation_setup(scenario))
    filter_ = InHandFilter(model, scenario.estimator, 0.002, 0.02, 0.02, "actuator")
    link = model.link_names.index("link_15.0")
    assert link not in model.link_spheres
    model.set_configuration(np.zeros(model.num_joints), RigidTransform())
    R_PL = model.R_PL(link)
    # Its collision box (19.6 × 27.5 × 42.3 mm, centred 21.15 mm along z_L): the −x_L face
    # on the handle's bottom face (outward −z_O), the edge y_O = +15 mm across its middle,
    # 1 mm deep.
    x_L, y_L, z_L = R_PL.T
    R_PO = np.column_stack([y_L, -z_L, -x_L])
    p_PL = model.finger_points([link], np.zeros((1, 3)))[0][0]
    edge = np.array([-0.05, 0.015, -0.011])
    p_PO = p_PL + R_PL @ [-0.0098, 0.0, 0.02115] + 0.001 * x_L - R_PO @ edge
    state = initial_state(RigidTransform(RotationMatrix(R_PO), p_PO), np.eye(6) * 1e-4,
                          scenario.estimator)
    model.set_object_pose(state.X_PO)
    gap = model.link_gaps([link])[0]
    assert gap.distance == pytest.approx(-0.001, abs=1e-6)
    face = np.array([0.0, 0.0, -1.0])
    contact = Contact(link=link, p_OCo=edge.copy(), n_O=face.copy(),
                      T_O=gm.tangent_basis(face), p_LCf=np.zeros(3), force=1.0)
    state.contacts.append(contact)
    state.P, state.Q_c = ekf.augment(state.P, state.Q_c, 1e-6 * np.eye(filter_.block),
                                     np.eye(filter_.block))
    for k in range(10):
        if k:
            # The normal the update's gap row found; before any update, a query of its own.
            filter_.measurement_model.flat_gaps(state, filter_.kinematics(state),
                                                np.array([False]))
            assert contact.n_O_pair is not None
        # Each correction carries the anchor 1 mm outward, over the edge.
        assert filter_.contact_manager.reanchor(state, 0, contact.p_OCo + [0.0, 0.001, 0.0])
        assert np.degrees(np.arccos(contact.n_O @ face)) < 1.0
        np.testing.assert_allclose(contact.p_OCo[1:], edge[1:], atol=1e-9)


def test_a_held_links_lagging_force_does_not_add_the_other_links_of_its_finger():
    """The torque rows are loose (sigma_tau_model), so a held contact's force lags the torque,
    and the residual keeps the rest of it. The thumb's tip lies on the distal link's body: its
    torque column is nearly one of the distal link's, and judged on that residual it was added
    as a second, false contact (in-hand seeds 1 and 19: held to the end with about 3 N, the
    estimate pulled 15-23 mm across the handle). Detection judges a candidate on what the
    held contacts cannot explain, so the tip is not added while the index fingertip, pressing
    on joints of its own, is, with its own force."""
    _, scenario = load_scenario("inhand_rotation")
    model = EstimatorModel(estimation_setup(scenario))
    filter_ = InHandFilter(model, scenario.estimator, 0.002, 0.02, 0.02, "actuator")
    q_close = np.array(scenario.grasp.waypoints[2].q)
    model.set_configuration(q_close, RigidTransform())
    state = initial_state(RigidTransform(), np.eye(6) * 1e-4, scenario.estimator)
    distal, tip, index_tip = (model.link_names.index(name) for name in
                              ("link_15.0", "link_15.0_tip", "link_3.0_tip"))
    # The distal link's -x_L face on the object, whose outward normal is then x_L.
    n_thumb = model.R_PL(distal)[:, 0]
    p_LCf = np.array([-0.0098, 0.0, 0.02115])
    state.contacts.append(Contact(link=distal, p_OCo=np.zeros(3), n_O=n_thumb,
                                  T_O=gm.tangent_basis(n_thumb), p_LCf=p_LCf, force=1.0))
    state.P = np.eye(6 + filter_.block) * 1e-4
    state.Q_c = np.eye(6 + filter_.block)
    held = filter_.kinematics(state)

    def touching(link, n_P):
        centre, radius = model.link_spheres[link]
        p_LCf = centre - radius * model.R_PL(link).T @ n_P
        p_PCf = model.finger_points([link], p_LCf[None])[0][0]
        return LinkObjectDistance(link=link, distance=0.0, p_PCf=p_PCf, p_LCf=p_LCf,
                                  p_PCo=p_PCf, n_P=n_P)

    J_index = model.finger_points([index_tip], np.zeros((1, 3)))[1]
    n_index = np.linalg.svd(J_index)[0][:, 0]  # the direction the finger's joints move most
    candidates = [touching(tip, n_thumb), touching(index_tip, n_index)]
    model.link_object_distances = lambda max_distance, skip=frozenset(): [
        c for c in candidates if c.link not in skip]

    def torque_of_unit_force(link, p_LCf, n_P):  # Jᵀn
        return model.finger_points([link], p_LCf[None])[1].T @ n_P

    # The distal link presses with 4 N, the state holds 1 N; the index tip presses with 2 N.
    a_distal = torque_of_unit_force(distal, p_LCf, n_thumb)
    tau = 4.0 * a_distal + 2.0 * torque_of_unit_force(index_tip, candidates[1].p_LCf, n_index)
    a_tip = torque_of_unit_force(tip, candidates[0].p_LCf, n_thumb)
    judged_on_lag = a_tip @ (tau - 1.0 * a_distal) / (a_tip @ a_tip)  # eq. (23) on τ − ĥ_τ
    assert judged_on_lag > 1.5  # the tip would pass f_min and rho_plus

    filter_.add_contacts(state, 0.0, tau, held)
    assert [c.link for c in state.contacts] == [distal, index_tip]
    assert state.contacts[1].force == pytest.approx(2.0, rel=1e-6)


def test_re_anchoring_carries_the_surface_and_friction_covariance_into_the_new_chart():
    """ξ and the friction are coordinates in the contact's tangent chart. When re-anchoring
    turns the chart (here from the handle's edge onto its face: the normal turns by 45°),
    their values and their rows of P go into the new chart: in O the same vectors and
    covariances, projected onto the new tangent plane."""
    _, scenario = load_scenario("inhand_rotation")
    model = EstimatorModel(estimation_setup(scenario))
    filter_ = InHandFilter(model, scenario.estimator, 0.002, 0.02, 0.02, "actuator")
    assert filter_.force_dim == 3  # [ξ (2), f_n, f_t (2)] per contact
    state = initial_state(RigidTransform(), np.eye(6) * 1e-4, scenario.estimator)
    model.set_configuration(np.zeros(model.num_joints), state.X_PO)
    n_O = np.array([0.0, -1.0, -1.0]) / np.sqrt(2.0)
    contact = Contact(link=min(model.link_spheres), p_OCo=np.array([-0.05, -0.015, -0.011]),
                      n_O=n_O, T_O=gm.tangent_basis(n_O), p_LCf=np.zeros(3), force=1.0,
                      friction=np.array([0.3, -0.2]))
    state.contacts.append(contact)
    state.P, state.Q_c = ekf.augment(state.P, state.Q_c, np.eye(5), np.eye(5))
    A = np.random.default_rng(0).normal(size=(11, 11))
    state.P = 1e-4 * A @ A.T  # correlated, anisotropic: a chart left unturned shows
    T_old, P_old, friction_O = contact.T_O, state.P.copy(), contact.T_O @ contact.friction
    assert filter_.contact_manager.reanchor(state, 0, np.array([-0.05, -0.005, -0.011]))
    np.testing.assert_allclose(contact.n_O, [0.0, 0.0, -1.0], atol=1e-9)
    T_new = contact.T_O
    plane = T_new @ T_new.T
    for rows in ([6, 7], [9, 10]):  # ξ, friction
        np.testing.assert_allclose(T_new @ state.P[np.ix_(rows, rows)] @ T_new.T,
                                   plane @ T_old @ P_old[np.ix_(rows, rows)] @ T_old.T @ plane,
                                   atol=1e-12)
        np.testing.assert_allclose(state.P[:6, rows] @ T_new.T,
                                   P_old[:6, rows] @ T_old.T @ plane, atol=1e-12)
    np.testing.assert_allclose(T_new @ contact.friction, plane @ friction_O, atol=1e-12)
    assert ekf.is_symmetric_positive_definite(state.P)


def test_a_loaded_contact_whose_finger_left_the_object_is_removed():
    """Eq. (25) keeps a contact whose force outweighs its gap: 3 N at 8 mm is w = 34 > ρ₋.
    A link that far from the estimated object could not be detected as a new contact, so it
    is dropped (a distal link added at a wrong pose kept pulling the brush for seconds)."""
    _, scenario = load_scenario("inhand_rotation")
    model = EstimatorModel(estimation_setup(scenario))
    config = scenario.estimator
    filter_ = InHandFilter(model, config, 0.002, 0.02, 0.02, "actuator")

    def remaining(gap):
        state = initial_state(RigidTransform(), np.eye(6) * 1e-4, config)
        n_O = np.array([0.0, 0.0, 1.0])
        state.contacts = [Contact(link=3, p_OCo=np.array([-0.05, 0.0, 0.011]), n_O=n_O,
                                  T_O=gm.tangent_basis(n_O), p_LCf=np.zeros(3), force=3.0)]
        state.P, state.Q_c = np.eye(6 + filter_.block) * 1e-4, np.eye(6 + filter_.block)
        J = np.zeros((3, model.num_joints))
        J[2, :4] = 0.05  # the index finger's joints carry the load
        contacts = gm.ContactArrays.stack([gm.ContactKinematics(
            p_PCf=np.array([-0.05, 0.0, 0.011 + gap]), J_PCf=J,
            p_OCo=state.contacts[0].p_OCo, T_O=state.contacts[0].T_O, n_O=n_O)])
        tau_ext = np.zeros(model.num_joints)
        tau_ext[:4] = 0.15
        return (filter_.drop_contacts(state, 1.0, contacts, tau_ext).num_contacts,
                state.recent_events)

    assert config.detection_distance < 0.008
    assert cd.contact_weight(3.0, 0.008, config.d_floor) > config.rho_minus
    assert remaining(0.001) == (1, [])
    left, events = remaining(0.008)
    assert left == 0
    (event,) = events  # the removal says why: not its weight, nor a release
    assert (event.kind, event.link, event.reason) == ("removed", model.link_names[3],
                                                      "detached")


def test_samples_lost_while_nothing_touches_get_the_contact_process_noise(power_grasp,
                                                                          power_grasp_run):
    """While nothing touches the object only the free-object noise applies, but a step
    over lost samples is unseen time: a finger may have moved the object in it."""
    _, scenario = power_grasp
    log = power_grasp_run.log
    config = scenario.estimator
    filter_ = InHandFilter(EstimatorModel(estimation_setup(scenario)), config, 0.002, 0.02,
                           0.02, "actuator")
    state = initial_state(RigidTransform(log.X_PO_init), initial_pose_covariance(scenario),
                          config)
    for t in (0.0, 0.05, 0.2):  # 150 ms lost while the hand is still open
        k = int(np.argmin(np.abs(log.t - t)))
        filter_.step(state, log.t[k], log.q[k], log.v[k], log.tau[k])
    assert state.num_contacts == 0 and state.steps == 3
    free = np.diag([config.q_translation_without_contact] * 3
                   + [config.q_rotation_without_contact] * 3)
    contact = np.diag([config.q_translation] * 3 + [config.q_rotation] * 3)
    np.testing.assert_allclose(state.P - initial_pose_covariance(scenario),
                               free * 0.05 + contact * 0.15, rtol=1e-9)
