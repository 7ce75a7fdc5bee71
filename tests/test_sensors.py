"""Tests of drake_inhand.systems.sensors: noise statistics, bias, quantisation, rate, determinism.

Sample convention (see ``JointSensorModel._take_next_sample``): the initialization event
takes sample 0 (``sample_time`` 0, noise draw 0); the periodic update at ``t_j`` takes sample
k = j + 1, labelled ``k / rate_hz`` with noise ``standard_normal_draws(seed, k, m)`` (with
Drake's sampled output ports the plant's state there is already x_(j+1)), stamped t_(j+1);
the outputs are causal and show it from t_(j+1) on: between ``t_j`` and ``t_(j+1)`` they
hold sample j.
"""

import dataclasses as dc

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed
from pydrake.systems.analysis import InitializeParams, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_inhand.systems.sensors import (
    JointSensorConfig,
    JointSensorModel,
    corrupt,
    per_joint_vector,
    standard_normal_draws,
)

Q_TRUE = np.array([0.3, -1.2, 0.05])
V_TRUE = np.array([-0.5, 0.0, 2.0])
TAU_TRUE = np.array([0.1, -0.25, 0.4])


def build_sensor(config, seed, num_joints=3):
    builder = DiagramBuilder()
    sensor = builder.AddSystem(JointSensorModel(config, num_joints, seed))
    for truth, port in (
        (Q_TRUE, sensor.get_q_true_input_port()),
        (V_TRUE, sensor.get_v_true_input_port()),
        (TAU_TRUE, sensor.get_tau_true_input_port()),
    ):
        source = builder.AddSystem(ConstantVectorSource(truth[:num_joints]))
        builder.Connect(source.get_output_port(), port)
    return builder.Build(), sensor


SAMPLE_TIME_GROUP = 3
"""Index of the discrete state group that holds the sample time (q, v, tau, sample_time)."""


def run_sensor(config, seed, query_times, start_time=0.0, sensor_state=None):
    """Outputs read at each of ``query_times`` (s): dict of arrays (K, m), and (K,).

    With ``sensor_state`` (the sensor's discrete state vectors, one per group) the simulator is
    restarted from that state at ``start_time``: initialization events are suppressed, so the
    held sample is the given one, not a new sample 0.
    """
    diagram, sensor = build_sensor(config, seed)
    simulator = Simulator(diagram)
    simulator.get_mutable_context().SetTime(start_time)
    sensor_context = sensor.GetMyContextFromRoot(simulator.get_context())
    if sensor_state is None:
        simulator.Initialize()
    else:
        for group, vector in enumerate(sensor_state):
            sensor_context.SetDiscreteState(group, vector)
        simulator.Initialize(InitializeParams(suppress_initialization_events=True))
    rows = {"q": [], "v": [], "tau": [], "sample_time": []}
    for time in query_times:
        simulator.AdvanceTo(time)
        for name in rows:
            rows[name].append(sensor.GetOutputPort(name).Eval(sensor_context).copy())
    out = {name: np.array(values) for name, values in rows.items()}
    out["sample_time"] = out["sample_time"][:, 0]
    return out


def mid_sample_times(rate_hz, num_samples, first=0):
    """Times halfway between update times first .. first + num_samples - 1 and their successors.

    Halfway between ``t_j`` and ``t_(j+1)`` the outputs hold sample j (module docstring).
    """
    return (np.arange(first, first + num_samples) + 0.5) / rate_hz


def test_mean_and_std_match_bias_and_sigma_per_channel():
    """Counted samples 0 .. n - 1 (read between the updates at t_0 .. t_n) have the configured
    bias and sigma, and independent noise per joint."""
    config = JointSensorConfig(
        rate_hz=1000.0,
        sigma_q=0.002,
        sigma_v=0.05,
        sigma_tau=0.03,
        bias_q=[0.01, -0.02, 0.0],
        bias_tau=[0.07],
    )
    n = 2000
    out = run_sensor(config, seed=11, query_times=mid_sample_times(config.rate_hz, n))
    # Every query saw a fresh sample (0 .. n - 1: query j, between t_j and t_(j+1), sees
    # sample j), so these are n independent measurements.
    np.testing.assert_allclose(
        out["sample_time"], np.arange(0, n) / config.rate_hz, rtol=0, atol=1e-12
    )
    for name, truth, bias, sigma in (
        ("q", Q_TRUE, np.array(config.bias_q), config.sigma_q),
        ("v", V_TRUE, np.zeros(3), config.sigma_v),
        ("tau", TAU_TRUE, np.full(3, 0.07), config.sigma_tau),
    ):
        error = out[name] - truth
        mean_bound = 5.0 * sigma / np.sqrt(n)
        std_bound = 5.0 * sigma / np.sqrt(2.0 * (n - 1))
        np.testing.assert_array_less(np.abs(error.mean(axis=0) - bias), mean_bound, err_msg=name)
        np.testing.assert_array_less(
            np.abs(error.std(axis=0, ddof=1) - sigma), std_bound, err_msg=name
        )
        # Joints get independent noise.
        correlation = np.corrcoef(error.T)[np.triu_indices(3, 1)]
        np.testing.assert_array_less(np.abs(correlation), 5.0 / np.sqrt(n), err_msg=name)


def test_consecutive_samples_are_uncorrelated():
    n = 2000
    draws = np.array([standard_normal_draws(5, k, 4)[0] for k in range(n)])
    lag_one = np.mean(draws[1:] * draws[:-1], axis=0)
    np.testing.assert_array_less(np.abs(lag_one), 5.0 / np.sqrt(n))


def test_quantised_outputs_are_multiples_of_the_quantum():
    config = JointSensorConfig(
        rate_hz=1000.0, sigma_q=0.01, sigma_tau=0.05, quantum_q=0.004, quantum_tau=0.015
    )
    out = run_sensor(config, seed=2, query_times=mid_sample_times(config.rate_hz, 200))
    for name, quantum in (("q", config.quantum_q), ("tau", config.quantum_tau)):
        steps = out[name] / quantum
        np.testing.assert_allclose(steps, np.round(steps), rtol=0, atol=1e-9, err_msg=name)
        # Noise larger than the quantum spreads the readings over several levels.
        assert len(np.unique(np.round(steps[:, 0]))) > 3, name
    # Quantisation moves each reading by at most half a quantum.
    unquantised = run_sensor(
        dc.replace(config, quantum_q=0.0, quantum_tau=0.0),
        seed=2,
        query_times=mid_sample_times(config.rate_hz, 200),
    )
    assert np.all(np.abs(out["q"] - unquantised["q"]) <= config.quantum_q / 2 + 1e-12)
    assert np.all(np.abs(out["tau"] - unquantised["tau"]) <= config.quantum_tau / 2 + 1e-12)
    # Velocities are never quantised.
    assert np.array_equal(out["v"], unquantised["v"])


def test_same_seed_is_bit_identical_and_different_seed_differs():
    config = JointSensorConfig(rate_hz=500.0, bias_q=[0.001], quantum_tau=0.001)
    times = mid_sample_times(config.rate_hz, 50)
    first = run_sensor(config, seed=42, query_times=times)
    second = run_sensor(config, seed=42, query_times=times)
    other = run_sensor(config, seed=43, query_times=times)
    for name in ("q", "v", "tau"):
        assert np.array_equal(first[name], second[name]), name
        assert not np.array_equal(first[name], other[name]), name
    for name in ("q", "v"):
        assert not np.any(first[name] == other[name]), name


def test_noise_depends_on_sample_index_not_history():
    """Counted samples: a new Simulator restarted from a context whose held sample index is k
    reproduces samples k, k + 1, ... bit for bit (noise of sample k is draw k only)."""
    rate_hz, k = 1000.0, 25
    config = JointSensorConfig(rate_hz=rate_hz)
    # Query j (between t_j and t_(j+1)) holds sample j: samples 0 .. 39.
    from_zero = run_sensor(config, seed=7, query_times=mid_sample_times(rate_hz, 40))
    # The state a first run holds at t_k, before the update at t_k: sample k.
    diagram, sensor = build_sensor(config, seed=7)
    simulator = Simulator(diagram)
    simulator.Initialize()
    simulator.AdvanceTo(k / rate_hz)
    sensor_context = sensor.GetMyContextFromRoot(simulator.get_context())
    held = [
        sensor_context.get_discrete_state(group).CopyToVector()
        for group in range(sensor_context.num_discrete_state_groups())
    ]
    assert held[SAMPLE_TIME_GROUP][0] == k / rate_hz
    # A new simulator restarted from that state at t_k takes samples k + 1 .. 40 and shows
    # samples k .. 39.
    from_later = run_sensor(
        config,
        seed=7,
        query_times=mid_sample_times(rate_hz, 40 - k, first=k),
        start_time=k / rate_hz,
        sensor_state=held,
    )
    np.testing.assert_allclose(
        from_later["sample_time"], np.arange(k, 40) / rate_hz, rtol=0, atol=1e-12
    )
    for name in ("q", "v", "tau", "sample_time"):
        assert np.array_equal(from_zero[name][k:], from_later[name]), name


def test_repeated_evaluation_of_the_update_gives_the_same_sample():
    """Counted samples: from a context holding sample 122 (at t_122), every evaluation of the
    periodic update gives the same sample 123, labelled 0.123 s, with noise draw 123."""
    diagram, sensor = build_sensor(JointSensorConfig(), seed=3)
    context = diagram.CreateDefaultContext()
    context.SetTime(0.122)
    sensor_context = sensor.GetMyContextFromRoot(context)
    sensor_context.SetDiscreteState(SAMPLE_TIME_GROUP, [0.122])
    updates = []
    for _ in range(3):
        update = sensor.EvalUniquePeriodicDiscreteUpdate(sensor_context)
        updates.append(
            [update.get_vector(group).CopyToVector() for group in range(update.num_groups())]
        )
    for group in range(len(updates[0])):
        assert np.array_equal(updates[0][group], updates[1][group], equal_nan=True), group
        assert np.array_equal(updates[0][group], updates[2][group], equal_nan=True), group
    # Evaluating the update does not change the held sample.
    assert sensor_context.get_discrete_state(SAMPLE_TIME_GROUP).GetAtIndex(0) == 0.122
    expected = corrupt(Q_TRUE, 0.0, 0.002, 0.0, standard_normal_draws(3, 123, 3)[0])
    assert np.array_equal(updates[0][0], expected)
    np.testing.assert_allclose(updates[0][SAMPLE_TIME_GROUP], [0.123], rtol=0, atol=1e-15)


def test_outputs_hold_between_samples_and_change_at_each_period():
    """Counted samples: inside each interval [t_j, t_(j+1)) the outputs hold sample j
    (labelled j / rate_hz); they change exactly once per period."""
    rate_hz = 100.0
    config = JointSensorConfig(rate_hz=rate_hz)
    # Query several times inside each interval [j/100, (j+1)/100).
    offsets = np.array([0.0005, 0.003, 0.0099])
    times = np.concatenate([j / rate_hz + offsets for j in range(10)])
    out = run_sensor(config, seed=1, query_times=times)
    # One sample per interval, the index going up by exactly one from interval to interval.
    np.testing.assert_allclose(
        out["sample_time"], np.repeat(np.arange(0, 10) / rate_hz, 3), rtol=0, atol=1e-12
    )
    for name in ("q", "v", "tau"):
        held = out[name].reshape(10, 3, -1)
        # Constant within a sample interval ...
        assert np.array_equal(held[:, 0], held[:, 1]), name
        assert np.array_equal(held[:, 0], held[:, 2]), name
        # ... and a new value in every interval.
        assert np.all(np.any(held[1:, 0] != held[:-1, 0], axis=1)), name


def test_outputs_do_not_feed_through_from_inputs():
    sensor = JointSensorModel(JointSensorConfig(), 3, seed=0)
    for input_index in range(sensor.num_input_ports()):
        for output_index in range(sensor.num_output_ports()):
            assert not sensor.HasDirectFeedthrough(input_index, output_index)


def read_after_initialize(config, seed):
    """Sensor outputs right after ``Simulator.Initialize()`` at t = 0 (no AdvanceTo)."""
    diagram, sensor = build_sensor(config, seed)
    simulator = Simulator(diagram)
    simulator.Initialize()
    sensor_context = sensor.GetMyContextFromRoot(simulator.get_context())
    out = {
        name: sensor.GetOutputPort(name).Eval(sensor_context).copy()
        for name in ("q", "v", "tau", "sample_time")
    }
    return simulator, sensor, sensor_context, out


def test_first_output_is_a_sample_at_the_initial_time():
    """Counted samples: the first output after Initialize is sample 0, labelled 0 s, with
    noise draw 0 (not the NaN default state)."""
    config = JointSensorConfig(sigma_q=0.0, bias_q=[0.5])
    _, _, _, out = read_after_initialize(config, seed=0)
    assert out["sample_time"][0] == 0.0
    np.testing.assert_allclose(out["q"], Q_TRUE + 0.5, rtol=0, atol=1e-15)
    draws = standard_normal_draws(0, 0, 3)
    assert np.array_equal(out["v"], corrupt(V_TRUE, 0.0, config.sigma_v, 0.0, draws[1]))


def test_update_at_time_zero_labels_a_constant_input_as_sample_one():
    """Counted samples assume the upstream is a discrete plant whose sampled output already
    holds x_(k+1) at the update at t_k. With a constant (non-plant) source that is not so: the
    periodic update at t = 0 reads the same input as the initialization event but stores it as
    sample 1, stamped 1 / rate_hz, with noise draw 1. The outputs still show sample 0 at t = 0:
    sample 1 is not visible before its stamp."""
    config = JointSensorConfig(rate_hz=500.0)
    simulator, sensor, sensor_context, first = read_after_initialize(config, seed=4)
    simulator.AdvanceTo(0.0)  # handles only the periodic update due at t = 0
    assert simulator.get_context().get_time() == 0.0
    newest_time = sensor_context.get_discrete_state(SAMPLE_TIME_GROUP).GetAtIndex(0)
    np.testing.assert_allclose(newest_time, 1.0 / config.rate_hz, rtol=0, atol=1e-15)
    draws = standard_normal_draws(4, 1, 3)
    for group, (truth, sigma) in enumerate(((Q_TRUE, config.sigma_q), (V_TRUE, config.sigma_v),
                                            (TAU_TRUE, config.sigma_tau))):
        newest = sensor_context.get_discrete_state(group).CopyToVector()
        assert np.array_equal(newest, corrupt(truth, 0.0, sigma, 0.0, draws[group])), group
    for name in ("q", "v", "tau", "sample_time"):
        shown = sensor.GetOutputPort(name).Eval(sensor_context)
        assert np.array_equal(shown, first[name]), name
    # At its stamp it shows.
    simulator.AdvanceTo(1.0 / config.rate_hz)
    assert sensor.get_sample_time_output_port().Eval(sensor_context)[0] == 1.0 / config.rate_hz


def test_a_sample_shows_at_its_stamp_whichever_event_runs_first():
    """Round-off puts an event meant for t_j an ulp before or after the sensor's update at
    t_j; at both, the outputs hold sample j, as a log replay at t_j would."""
    config = JointSensorConfig(rate_hz=1000.0)
    diagram, sensor = build_sensor(config, seed=0)
    simulator = Simulator(diagram)
    simulator.Initialize()
    t_j = 0.85
    simulator.AdvanceTo(t_j)  # ends at t_j, before the update due at t_j
    context = sensor.GetMyContextFromRoot(simulator.get_context())
    before = sensor.get_sample_time_output_port().Eval(context)[0]
    simulator.AdvanceTo(np.nextafter(t_j, 1.0))  # the update at t_j has run
    updated = simulator.get_context().Clone()
    updated.SetTime(t_j)
    after = sensor.get_sample_time_output_port().Eval(sensor.GetMyContextFromRoot(updated))[0]
    assert context.get_discrete_state(SAMPLE_TIME_GROUP).GetAtIndex(0) > t_j  # sample j + 1
    assert before == after == pytest.approx(t_j, abs=1e-12)


def test_torque_kind_property():
    assert JointSensorModel(JointSensorConfig(), 2, seed=0).torque_kind == "actuator"
    external = JointSensorModel(JointSensorConfig(torque_kind="external"), 2, seed=0)
    assert external.torque_kind == "external"


def test_corrupt_adds_bias_noise_and_rounds():
    truth = np.array([1.0, 2.0])
    measured = corrupt(truth, np.array([0.1, -0.1]), 0.5, 0.0, np.array([1.0, -2.0]))
    np.testing.assert_allclose(measured, [1.6, 0.9])
    np.testing.assert_allclose(corrupt(truth, 0.0, 0.5, 0.25, np.array([0.3, -0.3])), [1.25, 1.75])


def test_per_joint_vector_expands_bias():
    assert np.array_equal(per_joint_vector([], 3), np.zeros(3))
    assert np.array_equal(per_joint_vector([0.2], 3), np.full(3, 0.2))
    assert np.array_equal(per_joint_vector([1.0, 2.0, 3.0], 3), [1.0, 2.0, 3.0])


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"rate_hz": -10.0}, "rate_hz"),
        ({"rate_hz": float("inf")}, "rate_hz"),
        ({"sigma_q": -0.1}, "sigma_q"),
        ({"sigma_v": -0.1}, "sigma_v"),
        ({"sigma_tau": float("nan")}, "sigma_tau"),
        ({"quantum_q": -1e-3}, "quantum_q"),
        ({"quantum_tau": -1e-3}, "quantum_tau"),
        ({"bias_q": [0.1, 0.2]}, "bias_q"),
        ({"bias_tau": [0.0] * 4}, "bias_tau"),
        ({"torque_kind": "measured"}, "torque_kind"),
    ],
)
def test_invalid_config_names_file_and_field(changes, field):
    config = dc.replace(JointSensorConfig(), **changes)
    with pytest.raises(ValueError, match=f"scenario.yaml: sensor field '{field}'"):
        config.validate(3, "scenario.yaml")
    with pytest.raises(ValueError, match=field):
        JointSensorModel(config, 3, seed=0)


def test_config_loads_from_yaml(tmp_path):
    path = tmp_path / "sensor.yaml"
    path.write_text(
        "rate_hz: 200.0\nsigma_q: 0.001\nbias_tau: [0.5]\nquantum_q: 0.0001\n"
        "torque_kind: external\n"
    )
    config = yaml_load_typed(schema=JointSensorConfig, filename=str(path))
    assert config == JointSensorConfig(
        rate_hz=200.0, sigma_q=0.001, bias_tau=[0.5], quantum_q=0.0001, torque_kind="external"
    )
    config.validate(16, str(path))


def test_default_config_is_valid():
    JointSensorConfig().validate(16, "defaults")


@pytest.mark.parametrize("num_joints, seed", [(0, 0), (3, -1), (2.0, 0), (3, 1.5)])
def test_invalid_constructor_arguments(num_joints, seed):
    with pytest.raises(ValueError, match="JointSensorModel"):
        JointSensorModel(JointSensorConfig(), num_joints, seed)
