"""The paper's Exp. 3 protocol: a log replayed from the manipulation, the estimate started
from the grasped object's pose at that instant."""

import numpy as np
import pytest
from pydrake.math import RigidTransform

from drake_inhand.evaluation.benchmarks import manipulation as bench
from drake_inhand.evaluation.evaluate import RunJob, job_scenario
from drake_inhand.logs.joint_log import JointLog
from drake_inhand.sim.scenario import estimation_setup
from drake_inhand.sim.simulation import vision_initial_estimate


def _log(times):
    n = len(times)
    return JointLog(source="test log", t=np.asarray(times, float), joint_names=["a", "b"],
                    q=np.arange(2 * n, dtype=float).reshape(n, 2), v=np.zeros((n, 2)),
                    tau=np.zeros((n, 2)), X_PO_true=np.tile(np.eye(4), (n, 1, 1)))


def test_the_window_starts_at_the_first_sample_at_or_after_its_start():
    window = bench.log_from(_log([0.0, 0.1, 0.2, 0.3]), 0.1)
    np.testing.assert_allclose(window.t, [0.1, 0.2, 0.3])
    np.testing.assert_allclose(window.q[0], [2.0, 3.0])
    assert len(window.X_PO_true) == 3
    with pytest.raises(ValueError, match="test log: fewer than 2 samples from 0.3 s on"):
        bench.log_from(_log([0.0, 0.1, 0.2, 0.3]), 0.3)


def test_the_default_start_is_the_manipulations_and_a_start_outside_the_run_is_refused():
    assert bench.window_start(bench.WindowJob(RunJob("inhand_rotation", 0))) == 1.5
    assert bench.window_start(bench.WindowJob(RunJob("inhand_rotation", 0), 2.0)) == 2.0
    with pytest.raises(ValueError, match=r"inhand_rotation: --start must lie in \[0, 4.5\) s"):
        bench.window_start(bench.WindowJob(RunJob("inhand_rotation", 0), 4.5))
    with pytest.raises(ValueError, match=r"--start must lie in \[0, 1.0\) s"):
        bench.window_start(bench.WindowJob(RunJob("inhand_rotation", 0, duration=1.0)))
    with pytest.raises(SystemExit) as exit_info:
        bench.main(["--start", "-1"])
    assert exit_info.value.code == 2


def test_the_estimate_starts_from_the_truth_at_the_window_not_at_the_runs_start():
    # A window in the hold after the support has let go: the brush stands in the hand, so no
    # tracking's final error is the initial estimate's own error at the window's start.
    job = bench.WindowJob(RunJob("inhand_rotation", 0, duration=1.5), 1.3)
    runs = {run["exact_start"]: run for run in bench.replay_window(job)}
    for run in runs.values():
        assert run["start_s"] == pytest.approx(1.3)
        assert run["estimator"]["rejected_samples"] == 0
        assert run["estimator"]["contacts_added"] >= 3
    assert runs[True]["estimator"]["no_tracking_position_error_mm"] < 1.0
    scenario = job_scenario(job.run)
    drawn = vision_initial_estimate(scenario, RigidTransform(), 0).translation()
    assert runs[False]["estimator"]["no_tracking_position_error_mm"] == pytest.approx(
        1e3 * np.linalg.norm(drawn), abs=1.0)
    # From the true pose the first steps find the grasp's contacts and keep the pose.
    assert runs[True]["estimator"]["final_position_error_mm"] < 3.0


@pytest.mark.parametrize("args, expected", [
    (["--scenarios", "nosuch"], "unknown scenario 'nosuch'"),
    (["--estimator", "period=7"], "inhand_rotation (manipulation): field 'estimator.period'"),
    (["--estimator", "enabled=false"], "the replays always run the estimator"),
    (["--seeds", "a-b"], "--seeds: expected non-negative seeds"),
    (["--contact-model", "soft"], "--contact-model: invalid choice: 'soft'"),
])
def test_bad_arguments_are_refused_before_any_run(args, expected, capsys):
    with pytest.raises(SystemExit) as exit_info:
        bench.main(args)
    assert exit_info.value.code == 2
    assert expected in capsys.readouterr().err


@pytest.fixture(scope="module")
def held_brush():
    """The in-hand rotation's log up to 1.3 s, the brush held, and the estimator's model."""
    import dataclasses as dc

    from drake_inhand.logs.joint_log import from_native
    from drake_inhand.model.estimator_model import EstimatorModel
    from drake_inhand.sim.simulate import run_simulation

    scenario = job_scenario(RunJob("inhand_rotation", 0))
    simulated = dc.replace(scenario, estimator=dc.replace(scenario.estimator, enabled=False))
    log = from_native(run_simulation("inhand_rotation", simulated, duration=1.3,
                                     progress=False).log, "held brush")
    return log, EstimatorModel(estimation_setup(scenario))


def test_the_true_contact_motion_is_judged_against_the_objects_own_motion(held_brush):
    from drake_inhand.estimation import grasp_models as gm
    from drake_inhand.estimation.se3 import exp_so3

    log, model = held_brush
    a, b = len(log.t) - 51, len(log.t) - 1  # one 50 ms step
    step = log.rows(np.isin(np.arange(len(log.t)), [a, b]))
    step.t = np.array([0.0, 0.05])
    columns = [log.joint_names.index(name) for name in model.joint_names]
    # The object moved exactly as the motion model says it does with these contacts.
    model.set_configuration(step.q[0][columns], RigidTransform(step.X_PO_true[0]))
    touching = {model.link_names.index(name)
                for name, on in zip(log.contact_link_names, step.in_contact[0], strict=True)
                if on}
    found = [d for d in model.link_object_distances(bench.CONTACT_DISTANCE)
             if d.link in touching]
    assert len(found) >= 3
    step.q[1] = step.q[0] + 0.05 * np.sign(np.arange(len(step.q[0])) % 3 - 1)
    points, J = model.finger_points([d.link for d in found], np.array([d.p_LCf for d in found]))
    v, w = gm.object_twist(step.X_PO_true[0][:3, 3], points, J,
                           (step.q[1] - step.q[0])[columns], 0.0)
    moved = step.X_PO_true[0].copy()
    moved[:3, :3] = exp_so3(w) @ moved[:3, :3]
    moved[:3, 3] += v
    step.X_PO_true[1] = moved
    exact = bench.true_contact_motion(model, step, 0.05, 0.0)
    assert exact["moving_steps"] == 1
    assert exact["rotation_error_share"] < 1e-9 and exact["translation_error_share"] < 1e-9
    # Damping takes part of the rotation away: an error the share sees.
    damped = bench.true_contact_motion(model, step, 0.05, 0.04)
    assert damped["rotation_error_share"] > 0.05
    # The readings as the estimator fuses them: velocities that say the joints stood still
    # outweigh the positions, and the motion is missed; velocities that agree change nothing.
    noisy = bench.true_contact_motion(model, step, 0.05, 0.0, 0.002, 0.02)
    assert noisy["rotation_error_share"] > 0.5
    # Precise positions and poor velocities: the positions' motion wins.
    positions = bench.true_contact_motion(model, step, 0.05, 0.0, 1e-6, 1.0)
    assert positions["rotation_error_share"] < 1e-3
    step.v[:] = (step.q[1] - step.q[0]) / 0.05
    agreed = bench.true_contact_motion(model, step, 0.05, 0.0, 0.002, 0.02)
    assert agreed["rotation_error_share"] < 1e-9
    assert agreed["rotation_path"] == pytest.approx(np.linalg.norm(w))
    # An object that stands still has no moving step to judge.
    step.X_PO_true[1] = step.X_PO_true[0]
    assert bench.true_contact_motion(model, step, 0.05, 0.0)["moving_steps"] == 0
    # Nothing before a window that starts the run.
    assert bench.true_contact_motion(model, step.rows(np.array([True, False])), 0.05,
                                     0.0)["moving_steps"] == 0


def test_contact_switches_count_every_change_and_medians_count_an_absent_link_as_off():
    import dataclasses as dc

    on = np.array([[1, 0, 0], [1, 1, 0], [1, 0, 0], [1, 1, 0], [1, 1, 0]], dtype=bool)
    log = dc.replace(_log([0.0, 0.1, 0.2, 0.3, 0.4]), contact_link_names=["a", "b", "c"],
                     in_contact=on)
    seen = bench.true_contact_switches(log)
    assert seen == {"a": {"in_contact_share": 1.0, "switches": 0},
                    "b": {"in_contact_share": pytest.approx(0.6), "switches": 3}}
    # Seed 1 never has b in contact; seed 2 has it as above: its medians are halfway.
    runs = [{"scenario": "s", "exact_start": False, "true_contacts": {"a": seen["a"]}},
            {"scenario": "s", "exact_start": False, "true_contacts": seen},
            {"scenario": "s", "exact_start": True, "true_contacts": {}}]
    table = bench.contact_medians(runs)
    assert table["s"]["b"] == {"in_contact_share": pytest.approx(0.3), "switches": 1.5}
    assert "| s | b | 30.0 % | 2 |" in bench.format_contact_table(table)


def test_the_exact_motion_check_reads_an_ideal_sensor_and_is_the_same_for_every_seed():
    def job(seed):
        return bench.WindowJob(RunJob("inhand_rotation", seed, duration=1.0), 0.8)

    log = bench.ideal_sensor_log(job(0))
    # The plant steps q by v·dt (1 ms): readings without noise keep that to rounding, where
    # the scenario's 2 mrad of noise would not.
    np.testing.assert_allclose(np.diff(log.q, axis=0), log.v[1:] * np.diff(log.t)[:, None],
                               atol=1e-9)
    # The seed draws only the sensor noise and the vision error: with neither, no change.
    checks = [bench.exact_motion(job(seed)) for seed in (0, 3)]
    assert checks[0] == checks[1]
    assert checks[0]["motion"]["before"]["none"]["moving_steps"] > 0
