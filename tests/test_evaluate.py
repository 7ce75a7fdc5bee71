"""The multi-seed evaluation: seed parsing, medians, tables, and where a run starts."""

import pytest

from drake_inhand.estimation.estimator_config import parse_override
from drake_inhand.evaluation.evaluate import (
    RunJob,
    evaluate,
    format_axes_table,
    format_false_contacts,
    format_table,
    main,
    median_table,
    parse_seeds,
    run_one,
)


def test_seed_ranges_and_lists():
    assert parse_seeds("0-3") == [0, 1, 2, 3]
    assert parse_seeds("1,4,7") == [1, 4, 7]
    assert parse_seeds("2-3,9") == [2, 3, 9]
    with pytest.raises(ValueError, match="--seeds"):
        parse_seeds("-1")


def fake_run(scenario, seed, ekf_mm, tilt=False):
    estimator = {
        "no_tracking_position_error_mm": 10.0 + seed, "no_tracking_orientation_error_deg": 5.0,
        "final_position_error_mm": ekf_mm, "final_orientation_error_deg": ekf_mm / 2,
        "rms_position_error_mm": ekf_mm, "contact_f1": 0.9, "nees_mean": 6.0,
        "step_time_ms_median": 0.5,
    }
    if tilt:
        estimator["final_tilt_error_deg"] = estimator["final_orientation_error_deg"]
    return {"scenario": scenario, "seed": seed, "estimator": estimator}


def test_medians_are_taken_per_scenario_over_its_seeds():
    runs = [fake_run("power_grasp", s, mm, tilt=True) for s, mm in [(0, 1.0), (1, 9.0), (2, 3.0)]]
    runs += [fake_run("fingertip_grasp", 0, 4.0)]
    table = median_table(runs)
    assert table["power_grasp"]["ekf_mm"] == 3.0
    assert table["power_grasp"]["no_tracking_mm"] == 11.0
    assert table["power_grasp"]["seeds"] == [0, 1, 2]
    assert table["power_grasp"]["orientation"] == "tilt"
    assert table["fingertip_grasp"]["orientation"] == "full"
    text = format_table(table)
    assert "| power_grasp | 11.0 mm, 5.0° | 3.0 mm, 1.5° | 22.0 mm, 7.0° → 3.0 mm, 4.0°" in text


def test_the_axes_table_shows_per_axis_medians_of_the_error_sizes():
    runs = []
    for seed, roll in enumerate([-9.0, 3.0, 12.0]):
        run = fake_run("fingertip_grasp", seed, 5.0)
        run["estimator"] |= {
            "final_rotation_error_O_deg": [roll, 1.0, -2.0],
            "final_rotation_sigma_O_deg": [20.0, 5.0, 4.0],
            "vision_rotation_error_O_deg": [0.5, -0.5, 0.5 * seed],
            "no_tracking_rotation_error_O_deg": [-3.0, 2.0, 1.0],
            "final_position_error_O_mm": [4.0, -1.0, 0.5],
            "final_position_sigma_O_mm": [20.0, 2.0, 3.0],
            "vision_position_error_O_mm": [-5.0, 1.0, seed],
            "no_tracking_position_error_O_mm": [-6.0, 9.0, 1.0],
        }
        runs.append(run)
    table = median_table(runs + [fake_run("power_grasp", 0, 2.0)])
    assert table["fingertip_grasp"]["axes"]["final_rotation_error_O_deg"] == [9.0, 1.0, 2.0]
    assert "axes" not in table["power_grasp"]  # a run without the per-axis keys
    text = format_axes_table(table)
    assert ("| fingertip_grasp | 9.0 (20.0), 1.0 (5.0), 2.0 (4.0) ° | 0.5, 0.5, 0.5 ° "
            "| 3.0, 2.0, 1.0 ° | 4.0 (20.0), 1.0 (2.0), 0.5 (3.0) mm | 5.0, 1.0, 1.0 mm "
            "| 6.0, 9.0, 1.0 mm |") in text
    assert "power_grasp" not in text


def test_false_contacts_are_listed_per_link_with_their_runs_and_shares():
    runs = [fake_run("inhand_rotation", seed, 5.0) for seed in range(3)]
    runs[0]["estimator"]["false_contacts"] = {"link_3.0": 0.55, "link_15.0": 0.01}
    runs[1]["estimator"]["false_contacts"] = {"link_3.0": 0.87, "link_14.0": 0.22}
    runs[2]["estimator"]["false_contacts"] = {}
    clean = [fake_run("power_grasp", 0, 2.0)]
    clean[0]["estimator"]["false_contacts"] = {"link_6.0": 0.02}
    text = format_false_contacts(runs + clean + [fake_run("fingertip_grasp", 0, 4.0)])
    # link_15.0's one step and link_6.0 at the threshold are timing; a run without the key
    # (an older summary) leaves its scenario out.
    assert "| inhand_rotation | link_3.0 2/3 (55–87 %), link_14.0 1/3 (22–22 %) |" in text
    assert "| power_grasp | none |" in text
    assert "fingertip_grasp" not in text


def test_an_exact_start_begins_at_the_true_pose_and_a_seeded_one_does_not():
    # No tracking holds the initial estimate; 50 ms in, the object has not moved, so its
    # error is the start's error.
    def start_error(exact_start):
        summary = run_one(RunJob("power_grasp", 3, duration=0.05, exact_start=exact_start))
        return (summary["estimator"]["no_tracking_position_error_mm"],
                summary["estimator"]["no_tracking_orientation_error_deg"])

    position, orientation = start_error(True)
    assert position < 0.05 and orientation < 0.05
    position, orientation = start_error(False)
    assert position > 1.0 and orientation > 0.5


def test_the_contact_model_option_replaces_the_scenarios_contact_model():
    # By 0.8 s the fingertips press the brush: the two contact models move it differently.
    runs = {model: run_one(RunJob("fingertip_grasp", 0, duration=0.8, contact_model=model))
            for model in ("", "hydroelastic_with_fallback")}
    assert runs[""]["contact_model"] == "point"  # the scenario's own
    assert runs["hydroelastic_with_fallback"]["contact_model"] == "hydroelastic_with_fallback"
    moved = {model: (run["truth"]["displacement_mm"], run["truth"]["rotation_deg"])
             for model, run in runs.items()}
    assert moved["hydroelastic_with_fallback"] != pytest.approx(moved[""], abs=0.05)


def test_evaluate_passes_its_options_to_every_run():
    runs = evaluate(["fingertip_grasp"], [0, 1], jobs=1, progress=False, exact_start=True,
                    contact_model="hydroelastic_with_fallback", period=0.05)
    assert [(r["seed"], r["exact_start"], r["contact_model"]) for r in runs] == [
        (0, True, "hydroelastic_with_fallback"), (1, True, "hydroelastic_with_fallback")]


def test_estimator_overrides_are_parsed_in_the_fields_type_and_bad_ones_named():
    assert parse_override("q_contact_position=0") == ("q_contact_position", 0.0)
    assert parse_override("max_consecutive_rejections=5") == ("max_consecutive_rejections", 5)
    assert parse_override("torques_inform_pose=False") == ("torques_inform_pose", False)
    assert parse_override("detection_torque=raw") == ("detection_torque", "raw")
    for text, message in (("q_contact=1", "FIELD one of"), ("rho_plus", "FIELD=VALUE"),
                          ("rho_plus=many", "rho_plus: expected float"),
                          ("rho_plus=nan", "finite"), ("enabled=yes", "true or false"),
                          ("torque_input=1", "FIELD one of")):
        with pytest.raises(ValueError, match=message):
            parse_override(text)


def test_an_estimator_override_reaches_every_run_and_its_summary():
    # By 0.8 s the power grasp has contacts; a detection threshold no force reaches adds none.
    runs = evaluate(["power_grasp"], [0, 1], jobs=1, progress=False,
                    estimator_overrides={"rho_plus": 1e9}) + [
        run_one(RunJob("power_grasp", 0, duration=0.8))]
    assert [r["estimator_overrides"] for r in runs] == [{"rho_plus": 1e9}] * 2 + [{}]
    assert [r["estimator"]["contacts_added"] > 0 for r in runs] == [False, False, True]


@pytest.mark.parametrize("setting, message", [
    ("q_contact_position=-1", "power_grasp with --estimator q_contact_position=-1: field "
                              "'estimator.q_contact_position' must be non-negative"),
    ("enabled=false", "evaluate always runs the estimator")])
def test_an_unusable_estimator_override_fails_before_any_run(capsys, setting, message):
    with pytest.raises(SystemExit) as exit_info:
        main(["--scenarios", "power_grasp", "--estimator", setting])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_a_calibration_knob_reaches_every_run_and_a_bad_one_fails_before_any(monkeypatch,
                                                                             capsys):
    import drake_inhand.evaluation.evaluate as evaluate_module
    from drake_inhand.estimation.estimator_config import CALIBRATED_K
    from drake_inhand.evaluation.bench_cases import calibration_scales

    jobs = []
    monkeypatch.setattr(evaluate_module, "run_all", lambda work, **_: jobs.extend(work) or [])
    evaluate_module.evaluate(["power_grasp"], [0, 1], k=8.0)
    assert [job.estimator_scales for job in jobs] == [calibration_scales(8.0)] * 2
    assert calibration_scales(8.0)["sigma_tau_model"] == pytest.approx(8.0 / CALIBRATED_K)
    with pytest.raises(SystemExit) as exit_info:
        main(["--scenarios", "power_grasp", "--k", "0"])
    assert exit_info.value.code == 2
    assert "knob k must be positive" in capsys.readouterr().err
