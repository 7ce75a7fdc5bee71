"""Tests of the simulated diagram and the ``simulate`` command: every scenario runs, the log
pairs each measurement with the plant state of its instant, runs are reproducible, the log
survives the command line, bad inputs are refused, the torque kinds obey the quasi-static
relation of docs/design.md, "Actuator and external torque", and the in-hand rotation keeps
its four contacts as it turns."""

import copy
import json

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_inhand import cli
from drake_inhand.logs.native import load_native_log
from drake_inhand.model.directives import HAND, hand_joints
from drake_inhand.model.model_files import ALLEGRO_JOINT_NAMES, DEFAULT_DAMPING
from drake_inhand.sim.scenario import DIAGRAMS_DIR, load_scenario, scenario_names
from drake_inhand.sim.simulate import run_simulation
from drake_inhand.sim.simulation import build_simulation
from drake_inhand.systems.sensors import standard_normal_draws

SMOKE_DURATION = 0.3
# The power grasp closes until 0.8 s; by 0.85 s the fingers press the bottle nearly at rest.
PRESS_DURATION = 1.5
# The grasp has closed by 0.8 s and stands still once the support has let go (1.3 s).
PRESS_WINDOW_START = 1.45
SUMMARY_KEYS = {"scenario", "seed", "duration_s", "realtime_factor", "object_held", "truth"}
TRUTH_KEYS = {"displacement_mm", "rotation_deg", "rotation_range_deg"}


def noiseless(scenario, torque_kind=None):
    """A copy of ``scenario`` whose joint sensors add no noise (the original is untouched)."""
    scenario = copy.deepcopy(scenario)
    scenario.sensor.sigma_q = scenario.sensor.sigma_v = scenario.sensor.sigma_tau = 0.0
    if torque_kind is not None:
        scenario.sensor.torque_kind = torque_kind
    return scenario


def simulate(name, scenario, duration, seed=0):
    return run_simulation(name, scenario, seed=seed, duration=duration, progress=False)


@pytest.fixture(scope="module")
def smoke_runs():
    """Every scenario, run for SMOKE_DURATION with its own sensor noise."""
    runs = {}
    for name in scenario_names():
        _, scenario = load_scenario(name)
        runs[name] = (scenario, simulate(name, scenario, SMOKE_DURATION))
    return runs


@pytest.fixture(scope="module")
def pressing_power_grasp():
    """Noiseless power grasp up to PRESS_DURATION, once per torque kind."""
    name, scenario = load_scenario("power_grasp")
    actuator = noiseless(scenario, "actuator")
    external = noiseless(scenario, "external")
    return (actuator, simulate(name, actuator, PRESS_DURATION),
            simulate(name, external, PRESS_DURATION))


# --- Every scenario runs ----------------------------------------------------------------


def test_there_are_three_scenarios():
    assert scenario_names() == ["fingertip_grasp", "inhand_rotation", "power_grasp"]


@pytest.mark.parametrize("name", scenario_names())
def test_scenario_runs_and_logs_every_sample(smoke_runs, name):
    scenario, result = smoke_runs[name]
    log = result.log
    rate = scenario.sensor.rate_hz
    # One sample at t = 0 (the sensor's initialization event) and one per period up to and
    # including the end: 0.3 s at 1 kHz is 301 samples.
    assert rate == 1000.0
    assert log.num_samples == round(rate * SMOKE_DURATION) + 1 == 301
    np.testing.assert_allclose(log.t, np.arange(301) / rate, rtol=0, atol=1e-12)
    assert log.joint_names == list(ALLEGRO_JOINT_NAMES)
    for key in ("q", "v", "tau"):
        array = getattr(log, key)
        assert array.shape == (301, 16), key
        assert np.all(np.isfinite(array)), key
    assert log.X_PO_true.shape == (301, 4, 4)
    R = log.X_PO_true[:, :3, :3]
    np.testing.assert_allclose(np.swapaxes(R, 1, 2) @ R, np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_array_equal(log.X_PO_true[:, 3], np.broadcast_to([0, 0, 0, 1], (301, 4)))
    # The first truth sample is the scenario's initial pose of the object in the palm.
    np.testing.assert_allclose(log.X_PO_true[0],
                               scenario.object.X_PO.GetDeterministicValue().GetAsMatrix4(),
                               atol=1e-12)
    # The fingers reach the object after 0.5 s in every scenario; until then the support
    # holds it still.
    assert not log.in_contact.any()
    assert np.abs(log.X_PO_true - log.X_PO_true[0]).max() < 1e-9


@pytest.mark.parametrize("name", scenario_names())
def test_summary_has_the_documented_keys(smoke_runs, name):
    _, result = smoke_runs[name]
    summary = result.summary()
    assert SUMMARY_KEYS <= set(summary)
    assert TRUTH_KEYS <= set(summary["truth"])
    assert summary["scenario"] == name
    assert summary["seed"] == 0
    assert summary["duration_s"] == SMOKE_DURATION
    assert summary["realtime_factor"] > 0 and np.isfinite(summary["realtime_factor"])
    # Not grasped yet at 0.3 s: no contact, no motion.
    assert summary["object_held"] is False
    for key in TRUTH_KEYS:
        assert summary["truth"][key] == pytest.approx(0.0, abs=1e-6), key


# --- Measurements and truth belong to the same plant state --------------------------------


def plant_truth_at(scenario, times):
    """The plant's joint positions, velocities and X_PO at each of ``times`` (s).

    A fresh Simulator of the same diagram is advanced to each time and the plant's own
    context is read: no logger or sensor is involved. Returns (q, v, X_PO) in the log's
    joint order, shapes (T, m), (T, m), (T, 4, 4).
    """
    sim = build_simulation(scenario)
    plant = sim.plant
    hand = plant.GetModelInstanceByName(HAND)
    joints = hand_joints(plant, hand)
    palm = plant.GetBodyByName(scenario.hand.palm_body, hand)
    simulator = Simulator(sim.diagram)
    simulator.Initialize()
    plant_context = plant.GetMyContextFromRoot(simulator.get_context())
    q, v, X_PO = [], [], []
    for time in times:
        simulator.AdvanceTo(time)
        q.append([joint.get_angle(plant_context) for joint in joints])
        v.append([joint.get_angular_rate(plant_context) for joint in joints])
        X_WP = plant.EvalBodyPoseInWorld(plant_context, palm)
        X_WO = plant.EvalBodyPoseInWorld(plant_context, sim.object_body)
        X_PO.append((X_WP.inverse() @ X_WO).GetAsMatrix4())
    return np.array(q), np.array(v), np.array(X_PO)


def test_logged_q_v_and_truth_are_the_plant_state_at_the_sample_time(pressing_power_grasp):
    scenario, result, _ = pressing_power_grasp
    log = result.log
    # Every 10th sample, plus the one before each (to show a one-step shift would be seen).
    samples = np.arange(10, log.num_samples, 10)
    times = np.ravel(np.column_stack([log.t[samples - 1], log.t[samples]]))
    q, v, X_PO = plant_truth_at(scenario, times)
    q_before, q_at = q[0::2], q[1::2]
    X_before, X_at = X_PO[0::2], X_PO[1::2]
    np.testing.assert_array_equal(log.q[samples], q_at)
    np.testing.assert_array_equal(log.v[samples], v[1::2])
    np.testing.assert_allclose(log.X_PO_true[samples], X_at, rtol=0, atol=1e-12)
    # The check can fail: one sample earlier the fingers and the object were elsewhere.
    assert np.abs(log.q[samples] - q_before).max() > 1e-3
    assert np.abs(log.X_PO_true[samples] - X_before).max() > 1e-5


def test_logged_noise_of_sample_k_is_draw_k():
    """The sensor's noise of logged sample k is ``standard_normal_draws(seed, k)``.

    Fails today: with Drake's sampled output ports the plant's step x_(k-1) -> x_k runs
    (unrestricted update) before the sensor's discrete update at t_(k-1), so that update
    stores x_k with the draw and sample_time of t_(k-1); samples 0 and 1 share draw 0.
    """
    name, scenario = load_scenario("fingertip_grasp")
    seed, duration = 5, 0.01
    noisy = simulate(name, scenario, duration, seed).log
    exact = simulate(name, noiseless(scenario), duration, seed).log
    sensor = scenario.sensor
    noise_q = (noisy.q - exact.q) / sensor.sigma_q
    np.testing.assert_array_equal(noisy.X_PO_true, exact.X_PO_true)
    draws = [standard_normal_draws(seed, j, 16)[0] for j in range(noisy.num_samples)]
    matches = []
    for k in range(noisy.num_samples):
        matches.append([j for j, draw in enumerate(draws)
                        if np.allclose(noise_q[k], draw, rtol=0, atol=1e-9)])
    assert matches == [[k] for k in range(noisy.num_samples)], (
        f"logged sample k carries the noise draws {matches}")


# --- Reproducible runs --------------------------------------------------------------------


def test_same_seed_is_bit_identical_and_another_seed_changes_only_the_noise():
    name, scenario = load_scenario("fingertip_grasp")
    first, second, other = (simulate(name, scenario, 0.2, seed).log for seed in (7, 7, 8))
    for key in ("t", "q", "v", "tau", "X_PO_true", "in_contact"):
        np.testing.assert_array_equal(getattr(first, key), getattr(second, key), err_msg=key)
    # Noise of sigma_q = 2 mrad: a different seed moves some reading by more than 1 mrad ...
    assert np.abs(first.q - other.q).max() > 1e-3
    assert np.abs(first.q - other.q).min() < np.abs(first.q - other.q).max()
    # ... but the physics does not read the sensors, so the truth is the same.
    np.testing.assert_array_equal(first.X_PO_true, other.X_PO_true)


# --- The command line ---------------------------------------------------------------------


def test_simulate_command_writes_the_log_and_summary_of_the_run(tmp_path, capsys):
    log_path, summary_path = tmp_path / "a.npz", tmp_path / "out" / "s.json"
    code = cli.main(["simulate", "fingertip_grasp", "--duration", "0.2", "--quiet",
                     "--log", str(log_path), "--summary", str(summary_path)])
    assert code == 0
    assert str(log_path) in capsys.readouterr().out
    written = load_native_log(log_path)
    name, scenario = load_scenario("fingertip_grasp")
    direct = simulate(name, scenario, 0.2, seed=0)
    expected = direct.log
    for key in ("t", "q", "v", "tau", "X_PO_true", "X_PO_init", "in_contact"):
        np.testing.assert_array_equal(getattr(written, key), getattr(expected, key),
                                      err_msg=key)
    assert written.num_samples == 201
    assert written.joint_names == expected.joint_names
    assert written.contact_link_names == expected.contact_link_names
    assert (written.torque_kind, written.scenario, written.seed) == ("actuator", name, 0)
    summary = json.loads(summary_path.read_text())
    assert SUMMARY_KEYS <= set(summary)
    assert TRUTH_KEYS <= set(summary["truth"])
    assert (summary["scenario"], summary["seed"], summary["duration_s"]) == (name, 0, 0.2)
    assert summary["truth"] == direct.summary()["truth"]
    assert summary["object_held"] is False


def test_simulate_command_writes_recording_and_plot_and_prints_their_paths(tmp_path, capsys):
    html, plot = tmp_path / "run.html", tmp_path / "plots" / "run.png"
    code = cli.main(["simulate", "fingertip_grasp", "--duration", "0.3", "--quiet",
                     "--html", str(html), "--plot", str(plot)])
    assert code == 0
    out = capsys.readouterr().out
    assert f"recording: {html}" in out and f"plot: {plot}" in out
    assert html.stat().st_size > 100_000 and plot.read_bytes()[:4] == b"\x89PNG"
    assert cli.main(["simulate", "fingertip_grasp", "--no-estimator", "--plot", str(plot)]) == 2
    assert "--plot draws the estimate: it needs the estimator" in capsys.readouterr().err


def test_unknown_scenario_exits_2_and_lists_the_scenarios(capsys):
    code = cli.main(["simulate", "no_such_grasp", "--duration", "0.1", "--quiet"])
    assert code == 2
    error = capsys.readouterr().err
    assert "no_such_grasp" in error
    for name in scenario_names():
        assert name in error


@pytest.mark.parametrize("line_before, line_after, field", [
    ("duration: 2.5", "duration: 2.5\nfrobnicate: 3", "frobnicate"),
    ("  sigma_v: 0.02", "  sigma_vv: 0.02", "sensor.sigma_vv"),
])
def test_unknown_yaml_key_exits_2_and_names_the_key(tmp_path, capsys, line_before, line_after,
                                                   field):
    text = (DIAGRAMS_DIR / "fingertip_grasp.yaml").read_text()
    assert text.count(line_before + "\n") == 1
    path = tmp_path / "bad.yaml"
    path.write_text(text.replace(line_before + "\n", line_after + "\n"))
    code = cli.main(["simulate", str(path), "--duration", "0.1", "--quiet"])
    assert code == 2
    error = capsys.readouterr().err
    assert str(path) in error
    assert f"field '{field}'" in error


# --- Torque kinds: tau_ext = -(tau_act + tau_g - D v), docs/design.md --------


class HandDynamics:
    """M, C v and tau_g of the hand joints (log order) on the scenario's own plant."""

    def __init__(self, scenario):
        self._plant = build_simulation(scenario).plant
        hand = self._plant.GetModelInstanceByName(HAND)
        joints = hand_joints(self._plant, hand)
        self._q_index = [joint.position_start() for joint in joints]
        self._v_index = [joint.velocity_start() for joint in joints]
        self._context = self._plant.CreateDefaultContext()

    def _set(self, q, v):
        positions = self._plant.GetPositions(self._context)
        positions[self._q_index] = q
        velocities = np.zeros(self._plant.num_velocities())
        velocities[self._v_index] = v
        self._plant.SetPositions(self._context, positions)
        self._plant.SetVelocities(self._context, velocities)

    def gravity(self, q):
        """(m,) tau_g(q), Drake's sign (on the right-hand side of M v̇ + C v = ...)."""
        self._set(q, np.zeros(len(q)))
        return self._plant.CalcGravityGeneralizedForces(self._context)[self._v_index]

    def mass_and_bias(self, q, v):
        """(m, m) M(q) and (m,) C(q, v) v of the hand joints (the object is a separate body)."""
        self._set(q, v)
        M = self._plant.CalcMassMatrix(self._context)[np.ix_(self._v_index, self._v_index)]
        return M, self._plant.CalcBiasTerm(self._context)[self._v_index]


def test_external_torque_is_minus_actuation_gravity_and_damping_when_pressing(
        pressing_power_grasp):
    scenario, actuator_run, external_run = pressing_power_grasp
    act, ext = actuator_run.log, external_run.log
    assert (act.torque_kind, ext.torque_kind) == ("actuator", "external")
    # The sensor kind does not change the physics.
    np.testing.assert_array_equal(act.q, ext.q)
    np.testing.assert_array_equal(act.v, ext.v)
    dynamics = HandDynamics(scenario)
    tau_g = np.array([dynamics.gravity(q) for q in act.q])
    predicted = -(act.tau + tau_g - DEFAULT_DAMPING * act.v)
    window = act.t >= PRESS_WINDOW_START
    # The fingers press: several links touch and contact torques reach 1.7 N·m.
    assert act.in_contact[window].sum(axis=1).min() >= 6
    assert np.abs(ext.tau[window]).max() > 1.0
    # Below 1e-3 N·m with the grasp standing still: what is left is the neglected M v̇ + C v
    # (checked in the next test). A flipped sign would be off by ~3 N·m, a missing tau_g by
    # 0.09 N·m.
    assert np.abs(ext.tau[window] - predicted[window]).max() < 1e-3
    assert np.abs(ext.tau[window] + predicted[window]).max() > 1.0
    assert np.abs(tau_g[window]).max() > 0.05


def test_quasi_static_residual_is_the_inertia_of_the_step(pressing_power_grasp):
    """Justifies the tolerance above: the residual is the discrete dynamics' M v̇ + C v.

    Drake's sampled output ports report at state x_k the torques of the step x_(k-1) -> x_k,
    whose SAP dynamics are M(q_(k-1)) (v_k - v_(k-1)) / h + C(q_(k-1), v_(k-1)) v_(k-1)
    = tau_g(q_(k-1)) + tau_act,k + tau_ext,k - D v_k (damping implicit).
    """
    scenario, actuator_run, external_run = pressing_power_grasp
    act, ext = actuator_run.log, external_run.log
    h = scenario.plant_config.time_step
    dynamics = HandDynamics(scenario)
    residual = []
    for k in range(1, act.num_samples):
        M, bias = dynamics.mass_and_bias(act.q[k - 1], act.v[k - 1])
        inertia = M @ (act.v[k] - act.v[k - 1]) / h + bias
        residual.append(ext.tau[k] - (inertia - dynamics.gravity(act.q[k - 1]) - act.tau[k]
                                      + DEFAULT_DAMPING * act.v[k]))
    residual = np.array(residual)
    # Measured 4e-7 N·m over the whole run (SAP's solver tolerance), against torques and
    # inertial terms of 0.7 N·m while the fingers close.
    assert np.abs(residual).max() < 2e-6


def test_a_hydroelastic_simulator_makes_contact_surfaces_and_the_truth_counts_them():
    # The objects are compliant and the hand's collisions rigid hydroelastic; the truth
    # sampler must see those contacts (contact surfaces name geometries, not bodies).
    name, scenario = load_scenario("fingertip_grasp")
    scenario = copy.deepcopy(scenario)
    scenario.plant_config.contact_model = "hydroelastic_with_fallback"
    sim = build_simulation(scenario, seed=0, with_estimator=False)
    context = sim.diagram.CreateDefaultContext()
    simulator = Simulator(sim.diagram, context)
    simulator.AdvanceTo(1.0)
    plant_context = sim.plant.GetMyContextFromRoot(context)
    results = sim.plant.get_contact_results_output_port().Eval(plant_context)
    assert results.num_point_pair_contacts() == 0
    inspector = sim.scene_graph.model_inspector()
    surfaces = [results.hydroelastic_contact_info(k).contact_surface()
                for k in range(results.num_hydroelastic_contacts())]
    bodies = {sim.plant.GetBodyFromFrameId(inspector.GetFrameId(g)).name()
              for surface in surfaces for g in (surface.id_M(), surface.id_N())}
    pressing = sorted(bodies & set(sim.link_names))
    assert len(pressing) >= 3 and "link_3.0_tip" in pressing
    touching = sim.truth.GetOutputPort("in_contact").Eval(
        sim.truth.GetMyContextFromRoot(context))
    assert sorted(np.array(sim.link_names)[touching > 0.5]) == pressing


def test_the_in_hand_rotation_keeps_the_same_four_links_in_contact_while_it_turns():
    """The paper's Exp. 3 turns the brush with "the same finger links" in contact at all
    times; so does the scenario (docs/results.md, "The paper's protocol for the in-hand
    rotation"):
    from the manipulation's start, the index, middle and ring tips and the thumb's distal
    link touch the brush, and it turns back and forth by tens of degrees."""
    from drake_inhand.estimation.metrics import true_motion
    from drake_inhand.sim.simulate import manipulation_start

    name, scenario = load_scenario("inhand_rotation")
    scenario = copy.deepcopy(scenario)
    scenario.estimator.enabled = False
    log = simulate(name, scenario, scenario.duration).log
    start = manipulation_start(scenario)
    touching = dict(zip(log.contact_link_names, log.in_contact[log.t >= start].mean(axis=0),
                        strict=True))
    steady = ("link_3.0_tip", "link_7.0_tip", "link_15.0")
    for link in steady:
        assert touching[link] == 1.0, link
    assert touching["link_11.0_tip"] > 0.99
    assert touching["link_15.0_tip"] < 0.05  # the thumb's tip, bent back, barely grazes
    known = (*steady, "link_11.0_tip", "link_15.0_tip")
    assert [link for link, share in touching.items() if share > 0.0 and link not in known] == []
    assert true_motion(log.t, log.X_PO_true, start)["rotation_range_deg"] > 40.0


def test_the_hand_gains_of_a_scenario_take_effect():
    """hand.kp and hand.kd reach the plant's PD controllers: stiffer joints close faster."""
    name, scenario = load_scenario("power_grasp")
    scenario.estimator.enabled = False
    stiff = copy.deepcopy(scenario)
    stiff.hand.kp, stiff.hand.kd = 30.0, 0.3
    logs = [simulate(name, s, 0.2).log for s in (scenario, stiff)]
    gap = np.abs(logs[0].q - logs[1].q).max()
    assert gap > 1e-3
    sim = build_simulation(stiff, with_estimator=False)
    hand = sim.plant.GetModelInstanceByName(HAND)
    for index in sim.plant.GetJointActuatorIndices(hand):
        gains = sim.plant.get_joint_actuator(index).get_controller_gains()
        assert (gains.p, gains.d) == (30.0, 0.3)
