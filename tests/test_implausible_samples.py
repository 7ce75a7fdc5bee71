"""Implausible joint readings: a |v| or |τ| far beyond what the hand's model allows (a torque
of 1e6 N·m, a damaged LCM event's v = −3e307) is rejected and counted like a NaN sample,
the estimate kept, in the filter and in a replay; the check follows its config and the
model's limits (issue 37)."""

import copy
import dataclasses as dc
import json

import numpy as np
import pytest
from golden_traces import SCENARIOS, golden_path

from drake_inhand.cli import main
from drake_inhand.estimation.estimator_config import (
    PLAUSIBLE_LIMIT_MULTIPLE,
    EstimatorConfig,
    parse_override,
)
from drake_inhand.estimation.filter_state import initial_state
from drake_inhand.estimation.filter_step import InHandFilter
from drake_inhand.logs.native import NativeLog, save_native_log
from drake_inhand.logs.open_log import open_log
from drake_inhand.model.estimator_model import EstimatorModel
from drake_inhand.sim.replay import prepare_log, run_replay
from drake_inhand.sim.scenario import estimation_setup, load_scenario
from drake_inhand.sim.simulation import initial_pose_covariance

SCENARIO = "power_grasp"
# The bad readings of the issue: a torque no Allegro joint can carry, a damaged event's v.
HUGE_TORQUE = 1e6  # N·m, on joint TORQUE_JOINT
DAMAGED_VELOCITY = -3e307  # rad/s, on joint VELOCITY_JOINT
TORQUE_JOINT, VELOCITY_JOINT = 5, 3


@pytest.fixture(scope="module")
def power_grasp():
    """The scenario, its estimator model and the golden run's samples at the filter's stamps
    (seed 0, 50 ms; tests/golden_traces.py)."""
    _, scenario = load_scenario(SCENARIO)
    model = EstimatorModel(estimation_setup(scenario))
    with np.load(golden_path(SCENARIO), allow_pickle=False) as golden:
        samples = {key: golden[key] for key in ("loop_t", "log_q", "log_v", "log_tau")}
    samples["joint_names"] = np.array(model.joint_names)  # the golden log's columns
    return scenario, model, samples


def make_filter(scenario, model, config=None):
    config = copy.deepcopy(scenario.estimator if config is None else config)
    sensor = scenario.sensor
    filter_ = InHandFilter(model.with_own_scratch(), config, sensor.sigma_q, sensor.sigma_v,
                           sensor.sigma_tau, "actuator")
    state = initial_state(scenario.object.X_PO.GetDeterministicValue(),
                          initial_pose_covariance(scenario), config)
    return filter_, state


def bad_readings(samples, k):
    """Sample k with τ = 1e6 N·m on one joint, and sample k with v = −3e307 on another."""
    tau = samples["log_tau"][k].copy()
    tau[TORQUE_JOINT] = HUGE_TORQUE
    v = samples["log_v"][k].copy()
    v[VELOCITY_JOINT] = DAMAGED_VELOCITY
    return (samples["log_q"][k], samples["log_v"][k], tau), (samples["log_q"][k], v,
                                                             samples["log_tau"][k])


def test_the_allegro_model_states_7_rad_per_s_and_15_newton_metres(power_grasp):
    _, model, _ = power_grasp
    np.testing.assert_array_equal(model.joint_velocity_limits, np.full(16, 7.0))
    np.testing.assert_array_equal(model.joint_effort_limits, np.full(16, 15.0))
    # A clone for another context answers the same.
    np.testing.assert_array_equal(model.with_own_scratch().joint_effort_limits, 15.0)


def test_bounds_are_the_configured_multiples_of_the_limits(power_grasp):
    scenario, model, _ = power_grasp
    velocity, torque = make_filter(scenario, model)[0].reading_bounds
    np.testing.assert_array_equal(velocity, np.full(16, PLAUSIBLE_LIMIT_MULTIPLE * 7.0))
    np.testing.assert_array_equal(torque, np.full(16, PLAUSIBLE_LIMIT_MULTIPLE * 15.0))


def test_reasons_name_the_joint_and_its_value(power_grasp):
    scenario, model, samples = power_grasp
    filter_, _ = make_filter(scenario, model)
    torque_sample, velocity_sample = bad_readings(samples, 20)
    assert filter_.sample_problem(*torque_sample) == (
        "tau[5] (joint_5.0) is 1e+06 N·m, beyond 10 × the model's effort limit of 15 N·m")
    assert filter_.sample_problem(*velocity_sample) == (
        "v[3] (joint_3.0) is -3e+307 rad/s, beyond 10 × the model's velocity limit of 7 rad/s")
    # At the bound a reading passes, just beyond it the sample is rejected.
    q, v, tau = (samples[key][20].copy() for key in ("log_q", "log_v", "log_tau"))
    v[0] = -70.0
    tau[15] = 150.0
    assert filter_.sample_problem(q, v, tau) == ""
    tau[15] = np.nextafter(150.0, np.inf)
    assert filter_.sample_problem(q, v, tau).startswith("tau[15] (joint_15.0) is 150 N·m")
    # Non-finite values keep their own reason.
    v[0] = -np.inf
    assert filter_.sample_problem(q, v, tau) == "v is not finite"


def test_implausible_samples_are_rejected_counted_and_the_estimate_kept(power_grasp):
    """Two bad samples between the filter's stamps: each is counted, the estimate and
    covariance stay as they were to the bit, and the filter goes on with the next good
    sample exactly as if the bad ones had never come."""
    scenario, model, samples = power_grasp
    reference, reference_state = make_filter(scenario, model)
    filter_, state = make_filter(scenario, model)
    t = samples["loop_t"]
    first_bad = 25  # in contact by then: the update and contact management run
    for k in range(40):
        if k == first_bad:
            X_before, P_before = state.X_PO.GetAsMatrix4(), state.P.copy()
            contacts_before = [c.link for c in state.contacts]
            assert contacts_before, "the bad samples should come while the object is held"
            for offset, sample in zip((0.02, 0.01), bad_readings(samples, k), strict=True):
                filter_.step(state, t[k] - offset, *sample)
                np.testing.assert_array_equal(state.X_PO.GetAsMatrix4(), X_before)
                np.testing.assert_array_equal(state.P, P_before)
                assert [c.link for c in state.contacts] == contacts_before
            assert state.rejected_samples == 2 and state.steps == first_bad
        sample = (samples["log_q"][k], samples["log_v"][k], samples["log_tau"][k])
        filter_.step(state, t[k], *sample)
        reference.step(reference_state, t[k], *sample)
        np.testing.assert_array_equal(state.X_PO.GetAsMatrix4(),
                                      reference_state.X_PO.GetAsMatrix4(), err_msg=f"step {k}")
        np.testing.assert_array_equal(state.P, reference_state.P, err_msg=f"step {k}")
    assert state.steps == 40 and state.rejected_samples == 2
    assert reference_state.rejected_samples == 0


@pytest.mark.parametrize("off", [0.0, np.inf])
def test_the_checks_can_be_turned_off_by_config(power_grasp, off):
    scenario, model, samples = power_grasp
    torque_sample, velocity_sample = bad_readings(samples, 0)
    config = dc.replace(scenario.estimator, max_torque_multiple=off)
    config.validate("test")
    filter_, state = make_filter(scenario, model, config)
    assert filter_.sample_problem(*torque_sample) == ""
    assert filter_.sample_problem(*velocity_sample).startswith("v[3]")
    filter_.step(state, 0.0, *torque_sample)
    assert state.steps == 1 and state.rejected_samples == 0
    config = dc.replace(scenario.estimator, max_velocity_multiple=off)
    filter_, _ = make_filter(scenario, model, config)
    assert filter_.sample_problem(*velocity_sample) == ""
    assert filter_.sample_problem(*torque_sample).startswith("tau[5]")


def test_a_model_without_limits_checks_nothing(power_grasp):
    scenario, model, samples = power_grasp
    unlimited = model.with_own_scratch()
    unlimited.joint_velocity_limits = np.full(16, np.inf)
    unlimited.joint_effort_limits = np.full(16, np.inf)
    filter_ = InHandFilter(unlimited, scenario.estimator, 0.002, 0.02, 0.02, "actuator")
    velocity, torque = filter_.reading_bounds
    assert np.isinf(velocity).all() and np.isinf(torque).all()
    for sample in bad_readings(samples, 0):
        assert filter_.sample_problem(*sample) == ""
    # Only joint 2 has a limit: only joint 2 is checked.
    unlimited.joint_effort_limits = np.where(np.arange(16) == 2, 15.0, np.inf)
    filter_ = InHandFilter(unlimited, scenario.estimator, 0.002, 0.02, 0.02, "actuator")
    q, v, tau = (samples[key][0].copy() for key in ("log_q", "log_v", "log_tau"))
    tau[[1, 3]] = HUGE_TORQUE
    assert filter_.sample_problem(q, v, tau) == ""
    tau[2] = -HUGE_TORQUE
    assert filter_.sample_problem(q, v, tau).startswith("tau[2] (joint_2.0) is -1e+06 N·m")


@pytest.mark.parametrize("name", SCENARIOS)
def test_no_sample_of_the_golden_runs_is_implausible(name):
    """The shipped scenarios' readings are far inside the bounds: the golden traces (held
    bit for bit by test_golden_traces.py) see no sample rejected by the checks."""
    _, scenario = load_scenario(name)
    filter_ = InHandFilter(EstimatorModel(estimation_setup(scenario)), scenario.estimator,
                           0.002, 0.02, 0.02, "actuator")
    with np.load(golden_path(name), allow_pickle=False) as golden:
        q, v, tau = golden["log_q"], golden["log_v"], golden["log_tau"]
    rejected = [k for k in range(len(q)) if filter_.sample_problem(q[k], v[k], tau[k])]
    assert rejected == [] and len(q) > 50
    velocity, torque = filter_.reading_bounds
    # Far inside: the bounds could be 10 times tighter and still pass every reading.
    assert np.abs(v).max() < 0.1 * velocity.min() and np.abs(tau).max() < 0.1 * torque.min()


@pytest.mark.parametrize("value", [0.5, -1.0, np.nan, 1e-9])
@pytest.mark.parametrize("field", ["max_velocity_multiple", "max_torque_multiple"])
def test_a_multiple_that_would_reject_allowed_readings_is_refused(field, value):
    config = dc.replace(EstimatorConfig(), **{field: value})
    with pytest.raises(ValueError) as error:
        config.validate("scenario.yaml")
    message = str(error.value)
    assert message.startswith(f"scenario.yaml: field 'estimator.{field}' must be 0 (off), "
                              "at least 1 or .inf (off), got ")
    assert "\n" not in message
    for good in (0.0, 1.0, 3.0, np.inf):
        dc.replace(EstimatorConfig(), **{field: good}).validate("scenario.yaml")


def test_the_multiples_are_bench_and_override_fields():
    assert parse_override("max_velocity_multiple=4") == ("max_velocity_multiple", 4.0)
    assert parse_override("max_torque_multiple=0") == ("max_torque_multiple", 0.0)


def write_log(path, samples, bad=()):
    """The golden run's samples at 50 ms as a native log without truth, as a real hand's
    would be, sample k's readings replaced by those of each (k, (q, v, tau)) of ``bad``."""
    t, q, v, tau = (samples[key].copy() for key in ("loop_t", "log_q", "log_v", "log_tau"))
    for k, (q_k, v_k, tau_k) in bad:
        q[k], v[k], tau[k] = q_k, v_k, tau_k
    save_native_log(path, NativeLog(
        t=t, joint_names=list(samples["joint_names"]), q=q, v=v, tau=tau,
        torque_kind="actuator", scenario=SCENARIO, seed=0))


def replay(path, tmp_path, capsys, tag):
    summary, tum = tmp_path / f"{tag}.json", tmp_path / f"{tag}.tum"
    code = main(["replay", str(path), "--quiet", "--summary", str(summary), "--tum", str(tum)])
    assert code == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    return json.loads(summary.read_text())["estimator"], tum.read_text().splitlines(), out


def test_a_replay_counts_implausible_samples_and_ends_where_the_clean_log_ends(
        power_grasp, tmp_path, capsys):
    """Bad samples on the estimator's ticks (the log is at its 50 ms): the summary counts
    them, and the estimates equal those of the log without them, to the bit (a rejected
    sample leaves the state as a tick without a new sample does)."""
    _, _, samples = power_grasp
    torque_at, velocity_at = 12, 30
    bad = [(torque_at, bad_readings(samples, torque_at)[0]),
           (velocity_at, bad_readings(samples, velocity_at)[1])]
    keep = np.ones(len(samples["loop_t"]), dtype=bool)
    keep[[torque_at, velocity_at]] = False
    bad_path, clean_path = tmp_path / "bad.npz", tmp_path / "clean.npz"
    write_log(bad_path, samples, bad)
    write_log(clean_path, {key: value if key == "joint_names" else value[keep]
                           for key, value in samples.items()})
    before = bad_path.read_bytes()
    bad_summary, bad_tum, bad_out = replay(bad_path, tmp_path, capsys, "bad")
    clean_summary, clean_tum, _ = replay(clean_path, tmp_path, capsys, "clean")
    assert bad_path.read_bytes() == before  # the input is left as it was
    assert bad_summary["rejected_samples"] == 2 and clean_summary["rejected_samples"] == 0
    assert "2 samples rejected (last: t = " in bad_out
    # The summary says why the last one was: the velocity beyond its bound, by joint.
    why = bad_summary["last_rejected_sample"]
    assert "v[" in why and "the model's velocity limit" in why, why
    assert clean_summary["last_rejected_sample"] == ""
    # The TUM trajectory has a row per filter tick: the same rows, to the last pose.
    assert len(bad_tum) > 40 and bad_tum == clean_tum
    # ... and to the bit, through the library.
    scenario, _, _ = power_grasp
    bad_run, clean_run = (
        run_replay(SCENARIO, copy.deepcopy(scenario),
                   prepare_log(open_log(path), list(samples["joint_names"])), progress=False)
        for path in (bad_path, clean_path))
    np.testing.assert_array_equal(bad_run.estimate.X_PO, clean_run.estimate.X_PO)
    np.testing.assert_array_equal(bad_run.estimate.P_pose, clean_run.estimate.P_pose)
    assert bad_run.summary()["estimator"]["rejected_samples"] == 2
