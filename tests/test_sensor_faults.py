"""Injected sensor faults: each has its signature in the sensor's output, and the estimator
in the loop survives each one (no NaN, better than no tracking, contacts kept)."""

import copy

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_inhand.sim.scenario import load_scenario
from drake_inhand.sim.simulate import run_simulation
from drake_inhand.systems.sensor_faults import SensorFaults
from drake_inhand.systems.sensors import JointSensorConfig, JointSensorModel

TRUTH = {"q_true": np.array([0.3, -1.2, 0.05]), "v_true": np.array([-0.5, 0.0, 2.0]),
         "tau_true": np.array([0.1, -0.25, 0.4])}
RATE = 1000.0


def read(faults: SensorFaults, n=400, **noise):
    """Outputs at n instants 0.5 ms after each tick: stamps (n,), q (n, 3), tau (n, 3)."""
    config = JointSensorConfig(rate_hz=RATE, sigma_q=noise.get("sigma_q", 0.0),
                               sigma_v=0.0, sigma_tau=noise.get("sigma_tau", 0.0), faults=faults)
    builder = DiagramBuilder()
    sensor = builder.AddSystem(JointSensorModel(config, 3, seed=5))
    for name, value in TRUTH.items():
        builder.Connect(builder.AddSystem(ConstantVectorSource(value)).get_output_port(),
                        sensor.GetInputPort(name))
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    context = sensor.GetMyContextFromRoot(simulator.get_context())
    stamps, q, tau = [], [], []
    for k in range(n):
        simulator.AdvanceTo((k + 0.5) / RATE)
        stamps.append(sensor.GetOutputPort("sample_time").Eval(context)[0])
        q.append(sensor.GetOutputPort("q").Eval(context).copy())
        tau.append(sensor.GetOutputPort("tau").Eval(context).copy())
    return np.array(stamps), np.array(q), np.array(tau)


def test_no_faults_delivers_every_sample():
    stamps, q, _ = read(SensorFaults())
    np.testing.assert_allclose(stamps, np.arange(400) / RATE, atol=1e-12)
    np.testing.assert_array_equal(q, np.tile(TRUTH["q_true"], (400, 1)))


def test_torque_bias_on_one_joint():
    _, _, tau = read(SensorFaults(torque_bias_joint=1, torque_bias=0.3))
    np.testing.assert_allclose(tau - TRUTH["tau_true"], np.tile([0.0, 0.3, 0.0], (400, 1)),
                               atol=1e-15)


def test_dropped_samples_and_a_gap_are_never_delivered():
    stamps, _, _ = read(SensorFaults(drop_probability=0.1, gap_start=0.1, gap_duration=0.2))
    delivered = np.unique(stamps)
    assert np.all(np.diff(stamps) >= 0)  # a drop holds the last sample, never goes back
    in_gap = (delivered >= 0.1 - 1e-9) & (delivered < 0.3 - 1e-9)
    assert not in_gap.any()
    outside = 400 - 200
    assert 0.8 * outside < len(delivered) < 0.97 * outside  # about 10 % dropped


def test_spikes_hit_one_joint_by_the_stated_amount():
    _, q, tau = read(SensorFaults(spike_probability=1.0, spike_q=0.2, spike_tau=1.5))
    dq, dtau = q - TRUTH["q_true"], tau - TRUTH["tau_true"]
    assert np.all((np.abs(dq) > 0.1).sum(axis=1) == 1)
    np.testing.assert_allclose(np.abs(dq).max(axis=1), 0.2, atol=1e-12)
    np.testing.assert_allclose(np.abs(dtau).max(axis=1), 1.5, atol=1e-12)
    assert len(np.unique(np.argmax(np.abs(dq), axis=1))) == 3  # random joints


def test_a_stuck_joint_keeps_its_reading_and_5x_noise_is_5x():
    _, q, _ = read(SensorFaults(stuck_joint=2, stuck_time=0.1, noise_scale=5.0), sigma_q=0.002)
    stuck = q[101:, 2]
    assert np.all(stuck == stuck[0]) and np.std(q[:100, 2]) > 0
    assert np.std(q[:, 0]) == pytest.approx(5 * 0.002, rel=0.15)


@pytest.mark.parametrize("field, value, expected", [
    ("torque_bias_joint", 3, "a joint index 0..2"),
    ("drop_probability", 1.5, "a probability in"),
    ("noise_scale", -1.0, "a finite value >= 0"),
    ("stuck_time", float("nan"), "a finite value"),
])
def test_bad_fault_settings_name_the_field(field, value, expected):
    config = JointSensorConfig(faults=SensorFaults(**{field: value}))
    with pytest.raises(ValueError, match=rf"scenario.yaml: sensor field 'faults\.{field}' is "
                                         rf".*; expected {expected}"):
        config.validate(3, "scenario.yaml")


FAULTS = {
    "torque_bias": SensorFaults(torque_bias_joint=13, torque_bias=0.1),
    "dropped_10_percent": SensorFaults(drop_probability=0.1),
    "gap_200_ms": SensorFaults(gap_start=0.9, gap_duration=0.2),
    "spikes": SensorFaults(spike_probability=0.02, spike_q=0.05, spike_tau=0.5),
    "stuck_joint": SensorFaults(stuck_joint=5, stuck_time=1.0),
    "noise_5x": SensorFaults(noise_scale=5.0),
}


@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_the_estimator_survives_each_fault(fault):
    name, scenario = load_scenario("fingertip_grasp")
    scenario = copy.deepcopy(scenario)
    scenario.sensor.faults = FAULTS[fault]
    result = run_simulation(name, scenario, seed=1, duration=1.4, progress=False)
    estimate = result.estimate
    assert np.isfinite(estimate.X_PO).all() and np.isfinite(estimate.P_pose).all()
    summary = result.summary()["estimator"]
    assert summary["final_position_error_mm"] < summary["no_tracking_position_error_mm"]
    assert estimate.in_contact[-1].sum() >= 3
    if fault.startswith(("dropped", "gap")):
        assert result.log.num_samples < 1401 and np.all(np.diff(result.log.t) > 0)
