"""drake-inhand bench: its aggregates and tables, docs/results.md and the README block, the
tables rendered again from a bench.json, the determinism of its numbers, and the long run at
a reduced size."""

import json
import shlex
from pathlib import Path

import numpy as np
import pytest

from drake_inhand.evaluation import bench, bench_cases
from drake_inhand.evaluation import bench_report as report
from drake_inhand.evaluation.long_run import (
    MAX_MEMORY_GROWTH,
    long_run_verdict,
    palindrome,
    run_long,
)
from drake_inhand.sim.scenario import scenario_names


def fake_run(scenario, seed, case, mm, deg=2.0, finite=True, sigma_mm=1.0, sigma_deg=1.0):
    estimator = {
        "final_position_error_mm": mm, "final_orientation_error_deg": deg,
        "final_position_sigma_mm": sigma_mm, "final_orientation_sigma_deg": sigma_deg,
        "rms_position_error_mm": mm, "rms_orientation_error_deg": deg,
        "no_tracking_position_error_mm": 10.0, "no_tracking_orientation_error_deg": 5.0,
        "no_tracking_rms_position_error_mm": 8.0, "no_tracking_rms_orientation_error_deg": 4.0,
        "nees_mean": 5.0, "nees_dof": 6, "nees_in_95_fraction": 0.9,
        "inside_3sigma_fraction": 0.5 if case == "clean" else 1.0,
        "contact_precision": 0.9, "contact_recall": 0.8, "contact_f1": 0.85,
        "rejected_samples": 2, "rejected_updates": 1, "replaced_readings": 3,
        "estimate_finite": finite,
        "step_time_ms_median": 0.5, "step_time_ms_p95": 0.9, "contacts_median": 4.0,
    }
    return {"scenario": scenario, "seed": seed, "case": case, "realtime_factor": 1.5,
            "estimator_period_s": 0.05, "estimator": estimator}


def test_aggregate_counts_runs_beyond_no_tracking_and_non_finite_ones():
    runs = [fake_run("power_grasp", 0, "spikes", 1.0),
            fake_run("power_grasp", 1, "spikes", 12.0, deg=6.0),
            fake_run("power_grasp", 2, "spikes", 3.0, finite=False)]
    row = bench.aggregate(runs)
    assert row["final_position_error_mm"] == 3.0
    assert row["position_beyond_no_tracking_runs"] == 1
    assert row["orientation_beyond_no_tracking_runs"] == 1
    assert row["non_finite_runs"] == 1
    assert row["rejected_samples"] == 6
    assert row["inside_3sigma_fraction"] == 1.0


def test_fault_cost_pairs_each_fault_run_with_the_clean_run_of_its_seed():
    clean = [fake_run("power_grasp", s, "clean", mm) for s, mm in [(0, 1.0), (1, 5.0), (2, 2.0)]]
    faulty = [fake_run("power_grasp", s, "gap_200ms", mm) for s, mm in [(0, 2.0), (1, 5.5)]]
    cost = bench.paired_cost(faulty, clean)
    assert cost["cost_position_mm"] == pytest.approx(0.75)  # median of +1.0 and +0.5
    assert cost["cost_orientation_deg"] == 0.0
    assert cost["position_diverged_runs"] == cost["orientation_diverged_runs"] == 0


def test_a_fault_run_diverges_beyond_no_tracking_and_its_clean_run_by_its_own_3_sigma():
    clean = [fake_run("power_grasp", s, "clean", mm) for s, mm in [(0, 12.0), (1, 1.0), (2, 1.0)]]
    faulty = [fake_run("power_grasp", 0, "gap_200ms", 14.0),  # clean run already worse
              fake_run("power_grasp", 1, "gap_200ms", 13.5),  # 10 mm + 3·1 mm < 13.5 mm
              fake_run("power_grasp", 2, "gap_200ms", 13.5, deg=9.0, sigma_mm=2.0)]
    cost = bench.paired_cost(faulty, clean)
    assert cost["position_diverged_runs"] == 1
    assert cost["orientation_diverged_runs"] == 1  # 9° > 5° + 3·1°


def tiny_bench():
    runs = [fake_run("power_grasp", s, "clean", 1.0 + s) for s in range(3)]
    runs += [fake_run("power_grasp", s, "spikes", 2.0 + s) for s in range(2)]
    speed = [fake_run("power_grasp", 0, "speed 0.001", 1.0)]
    speed[0]["estimator_period_s"] = 0.001
    return {"config": {"scenarios": ["power_grasp"], "clean_seeds": "0–2", "fault_seeds": "0–1",
                       "fault_cases": ["spikes"], "speed_seeds": "0", "speed_periods_s": [0.001],
                       "duration_s": None, "machine": "test"},
            **bench.summarise(runs, speed)}


def test_markdown_has_every_table_with_the_aggregated_numbers():
    text = report.format_markdown(tiny_bench())
    assert "| power_grasp | 2.0 mm, 2.0° | 2.0 mm, 2.0° | 10.0 mm, 5.0° | 8.0 mm, 4.0° | " \
           "22.0 mm, 7.0° → 3.0 mm, 4.0° |" in text
    assert "| power_grasp | 50.0 % | 5.0 (6) | 90.0 % | 0.90 | 0.80 | 0.85 |" in text
    assert "| power_grasp | clean | 1.5 mm, 2.0° | — | 50.0 % | 0/2 / 0/2 | — | 0/2 | 4 / 2 " \
           "| 6 |" in text  # the clean runs of the fault seeds 0 and 1
    assert "| power_grasp | spikes | 2.5 mm, 2.0° | +1.0 mm, +0.0° | 100.0 % | 0/2 / 0/2 " \
           "| 0/2 / 0/2 | 0/2 | 4 / 2 | 6 |" in text
    assert "| power_grasp | 1 ms | 0.50 ms | 0.90 ms | 4 | 1.50 |" in text
    assert bench_cases.FAULT_CASES["spikes"][0] in text


def test_readme_block_is_replaced_between_the_markers(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\nbefore\n{report.README_BEGIN}\nold table\n{report.README_END}\n"
                      "after\n")
    report.update_readme(readme, "new table\n")
    assert readme.read_text() == (f"# x\n\nbefore\n{report.README_BEGIN}\nnew table\n"
                                  f"{report.README_END}\nafter\n")
    readme.write_text("no markers\n")
    with pytest.raises(ValueError, match="no bench markers"):
        report.update_readme(readme, "t")


def test_the_repository_readme_has_the_bench_block_and_the_results_their_end_marker():
    root = Path(__file__).resolve().parents[1]
    text = (root / "README.md").read_text()
    assert text.count(report.README_BEGIN) == 1 and text.count(report.README_END) == 1
    assert text.index(report.README_BEGIN) < text.index(report.README_END)
    assert report.check_results(root / "docs" / "results.md").strip()  # notes kept below it


def test_results_file_takes_every_table_and_keeps_its_notes(tmp_path):
    results = tmp_path / "results.md"
    report.write_results(results, tiny_bench())
    text = results.read_text()
    assert text.startswith("# Results\n") and text.endswith(report.RESULTS_END + "\n")
    for heading in ("## Accuracy", "## Consistency and contacts", "## Sensor faults", "## Speed"):
        assert heading in text
    assert "| power_grasp | 1 ms | 0.50 ms | 0.90 ms | 4 | 1.50 |" in text
    results.write_text(text + "\n## Notes\n\nhand-written\n")
    faster = tiny_bench()
    faster["speed"]["power_grasp@0.001"]["step_time_ms_median"] = 0.25
    report.write_results(results, faster)
    text = results.read_text()
    assert text.endswith(f"{report.RESULTS_END}\n\n## Notes\n\nhand-written\n")
    assert "| 0.25 ms |" in text and "| 0.50 ms |" not in text
    results.write_text("# someone's own results\n")
    with pytest.raises(ValueError, match="not written by drake-inhand bench"):
        report.write_results(results, faster)
    assert results.read_text() == "# someone's own results\n"


def test_each_results_command_runs_what_its_table_needs():
    text = report.format_results(tiny_bench())
    commands = [c for c in text.split("`") if c.startswith("drake-inhand bench")]
    parsed = [bench.build_parser().parse_args(shlex.split(c)[2:]) for c in commands]
    whole, from_json, accuracy, faults, speed = parsed
    assert (whole.seeds, whole.fault_seeds, whole.faults, whole.periods) == (
        "0-2", "0-1", ["spikes"], [0.001])
    assert whole.scenarios == ["power_grasp"]
    assert (whole.results, whole.readme) == (Path("docs/results.md"), Path("README.md"))
    assert from_json.from_json == Path("out/bench/bench.json")
    assert (accuracy.seeds, accuracy.faults, accuracy.periods) == ("0-2", [], [])
    assert (faults.seeds, faults.fault_seeds, faults.faults, faults.periods) == (
        "0-1", "0-1", ["spikes"], [])
    assert (speed.seeds, speed.faults, speed.speed_seeds, speed.periods) == (
        "0", [], "0", [0.001])
    assert all(c.scenarios == ["power_grasp"] for c in (accuracy, faults, speed))
    # A bench of the default size needs no run options.
    config = tiny_bench()["config"] | {
        "scenarios": scenario_names(), "clean_seeds": "0–29", "fault_seeds": "0–9",
        "fault_cases": list(bench_cases.FAULT_CASES)[1:], "speed_periods_s": [0.05, 0.001]}
    assert report.bench_command(config) == ("drake-inhand bench --out out/bench --results "
                                            "docs/results.md --readme README.md")


def test_from_json_renders_the_docs_without_running_and_the_readme_only_between_markers(
        tmp_path, capsys):
    data = tiny_bench()
    source = tmp_path / "bench.json"
    source.write_text(json.dumps(data))
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\nintro\n{report.README_BEGIN}\nold\n{report.README_END}\nrest\n")
    results = tmp_path / "results.md"
    assert bench.main(["--from-json", str(source), "--results", str(results),
                       "--readme", str(readme)]) == 0
    assert capsys.readouterr().out.startswith(report.format_markdown(data))
    assert results.read_text() == report.format_results(data)
    assert readme.read_text() == (f"# x\nintro\n{report.README_BEGIN}\n"
                                  f"{report.format_headline(data)}{report.README_END}\nrest\n")
    assert "Sensor faults" not in readme.read_text()
    with pytest.raises(ValueError, match="leave out --seeds, --out"):
        bench.main(["--from-json", str(source), "--seeds", "0-3", "--out", str(tmp_path)])
    other = tmp_path / "other.json"
    other.write_text(json.dumps(data | {"config": data["config"] | {
        "contact_model": "hydroelastic_with_fallback"}}))
    with pytest.raises(ValueError, match="scenarios' own contact models"):
        bench.main(["--from-json", str(other), "--readme", str(readme)])
    other.write_text(json.dumps({"config": {}}))
    with pytest.raises(ValueError, match=r"other.json: not a bench.json .* keys \['results'"):
        bench.main(["--from-json", str(other)])
    with pytest.raises(ValueError, match="no such file"):
        bench.main(["--from-json", str(tmp_path / "missing.json")])


def test_strip_timings_removes_only_machine_measurements():
    value = {"a": 1, "step_time_ms_median": 2, "nested": [{"realtime_factor": 3, "b": 4}],
             "wall_time_s": 5}
    assert bench.strip_timings(value) == {"a": 1, "nested": [{"b": 4}]}


def test_two_bench_runs_give_identical_numbers(tmp_path):
    """Determinism: the same scenario, seeds and faults, twice, on two and on one worker."""
    args = ["--scenarios", "fingertip_grasp", "--seeds", "0", "--fault-seeds", "0",
            "--faults", "spikes", "drop_10pct", "--speed-seeds", "0", "--periods", "0.05",
            "--duration", "1.0", "--quiet"]
    numbers = []
    for k, jobs in enumerate(("2", "1")):
        assert bench.main(args + ["--jobs", jobs, "--out", str(tmp_path / str(k))]) == 0
        data = json.loads((tmp_path / str(k) / "bench.json").read_text())
        numbers.append(bench.strip_timings(data))
    assert numbers[0] == numbers[1]
    runs = numbers[0]["runs"]
    assert [r["case"] for r in runs] == ["clean", "spikes", "drop_10pct"]
    # The faults did something: dropped samples leave fewer steps' worth of samples.
    assert runs[0]["estimator"] != runs[2]["estimator"]
    assert (tmp_path / "0" / "bench.md").read_text().startswith("Accuracy")


def test_palindrome_plays_the_log_forwards_then_backwards_with_negated_velocities():
    t = np.arange(4) * 0.001
    q = np.arange(4.0)[:, None]
    t_out, q_out, v_out, tau_out, cycle = palindrome(t, q, q + 10, q + 20, 9)
    assert cycle == 6
    np.testing.assert_array_equal(q_out[:, 0], [0, 1, 2, 3, 2, 1, 0, 1, 2])
    np.testing.assert_array_equal(v_out[:, 0], [10, 11, 12, 13, -12, -11, 10, 11, 12])
    np.testing.assert_allclose(t_out, np.arange(9) * 0.001)


def test_long_run_at_reduced_size_keeps_p_positive_definite_and_memory_flat():
    """The bench's --long-run 100000, at 5000 steps (two grasp/release cycles)."""
    result = run_long(5000, grasp_duration=1.2, progress=False)
    assert result["steps_not_spd"] == 0
    assert result["estimate_finite"]
    assert result["times_all_contacts_lost"] >= 2 and result["contacts_removed"] >= 6
    assert result["max_state_dim"] <= 6 + 5 * 20
    assert result["recent_events_kept"] <= 32
    growth = result["memory_growth_after_first_cycle_bytes"]
    assert growth is None or growth < MAX_MEMORY_GROWTH
    # Timing is the bench's business; everything else in the verdict must pass here.
    assert [f for f in long_run_verdict(result) if "cycle's step" not in f] == []


def test_bench_rejects_fault_seeds_without_clean_runs_and_a_readme_without_markers(tmp_path):
    with pytest.raises(ValueError, match="--fault-seeds 5: .* must be among --seeds 0-2"):
        bench.main(["--seeds", "0-2", "--fault-seeds", "5", "--quiet"])
    readme = tmp_path / "README.md"
    readme.write_text(f"{report.README_END}\n{report.README_BEGIN}\n")
    with pytest.raises(ValueError, match="no bench markers"):
        bench.main(["--readme", str(readme), "--quiet"])
    with pytest.raises(ValueError, match="--speed-seeds: expected"):
        bench.main(["--speed-seeds", "x", "--quiet"])


def test_markdown_without_faults_or_speed_runs_has_neither_table():
    runs = [fake_run("power_grasp", s, "clean", 1.0 + s) for s in range(3)]
    data = tiny_bench() | bench.summarise(runs, [])
    data["config"] = data["config"] | {"fault_cases": []}
    text = report.format_markdown(data)
    assert "Sensor faults" not in text and "Speed" not in text
    assert "| power_grasp | 2.0 mm, 2.0° |" in text


def test_long_run_takes_one_scenario_and_at_least_two_steps():
    with pytest.raises(ValueError, match="one scenario; --scenarios gave 2"):
        bench.main(["--long-run", "100", "--scenarios", "power_grasp", "fingertip_grasp"])
    with pytest.raises(ValueError, match="--long-run and --calibrate"):
        bench.main(["--long-run", "100", "--calibrate"])
    with pytest.raises(ValueError, match="at least 2 steps"):
        run_long(1, progress=False)


def test_step_time_benchmark_reports_the_median_over_runs_of_each_runs_median():
    from drake_inhand.evaluation.benchmarks.step_time import over_runs

    runs = [np.array([1.0, 2.0, 9.0]), np.array([3.0, 4.0, 5.0, 6.0, 7.0]),
            np.array([0.5, 0.6, 0.7])]
    row = over_runs("step_time", runs)
    assert row["step_time_ms_run_medians"] == [2.0, 5.0, 0.6]
    assert row["step_time_ms_median"] == 2.0  # the median run; the pooled steps' is 3.0
    assert row["step_time_ms_p95"] == pytest.approx(np.median([np.percentile(r, 95)
                                                              for r in runs]))
    # A run without a busy step makes the number unknown, not the median of the others.
    empty = over_runs("replay_step_time", [runs[0], np.array([])])
    assert empty == {"replay_step_time_ms_median": None, "replay_step_time_ms_p95": None,
                     "replay_step_time_ms_run_medians": None}


def test_a_bench_with_another_contact_model_says_so_and_never_writes_the_readme(tmp_path):
    args = ["--scenarios", "fingertip_grasp", "--seeds", "0", "--fault-seeds", "0", "--faults",
            "spikes", "--speed-seeds", "0", "--periods", "0.05", "--duration", "0.8", "--quiet",
            "--contact-model", "hydroelastic_with_fallback"]
    assert bench.main(args + ["--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "bench.json").read_text())
    assert data["config"]["contact_model"] == "hydroelastic_with_fallback"
    # Every run (clean, fault and speed) was simulated with it.
    assert [r["contact_model"] for r in data["runs"] + data["speed_runs"]] == [
        "hydroelastic_with_fallback"] * 3
    assert (tmp_path / "bench.md").read_text().count(
        "simulated with hydroelastic_with_fallback contact") == 3  # accuracy, faults, speed
    readme = tmp_path / "README.md"
    readme.write_text(f"{report.README_BEGIN}\n{report.README_END}\n")
    with pytest.raises(ValueError, match="--readme: the docs' tables are of the scenarios' own"):
        bench.main(args + ["--readme", str(readme)])
    with pytest.raises(ValueError, match="--results: the docs' tables are of the scenarios'"):
        bench.main(args + ["--results", str(tmp_path / "results.md")])
    with pytest.raises(ValueError, match="--long-run simulates with its scenario's"):
        bench.main(["--long-run", "10", "--contact-model", "hydroelastic_with_fallback"])


def test_a_calibration_with_another_contact_model_runs_every_k_with_it(tmp_path):
    assert bench.main(["--calibrate", "--scenarios", "fingertip_grasp", "--seeds", "100",
                       "--ks", "4", "8", "--duration", "0.3", "--quiet", "--out",
                       str(tmp_path), "--contact-model", "hydroelastic_with_fallback",
                       "--estimator", "detection_torque=raw"]) == 0
    data = json.loads((tmp_path / "calibration.json").read_text())
    assert [r["contact_model"] for r in data["runs"]] == ["hydroelastic_with_fallback"] * 2
    assert [r["estimator_overrides"] for r in data["runs"]] == [
        {"detection_torque": "raw"}] * 2
    assert ("simulated with hydroelastic_with_fallback contact, estimator detection_torque = "
            "raw") in (tmp_path / "calibration.md").read_text()


def test_a_bench_of_other_estimator_settings_runs_them_everywhere_and_says_so(tmp_path):
    args = ["--scenarios", "fingertip_grasp", "--seeds", "0", "--fault-seeds", "0", "--faults",
            "spikes", "--speed-seeds", "0", "--periods", "0.05", "--duration", "0.3", "--quiet",
            "--estimator", "detection_torque=raw", "--k", "5"]
    assert bench.main(args + ["--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "bench.json").read_text())
    assert data["config"]["estimator_overrides"] == {"detection_torque": "raw"}
    assert data["config"]["k"] == 5.0
    runs = data["runs"] + data["speed_runs"]
    assert [r["estimator_overrides"] for r in runs] == [{"detection_torque": "raw"}] * 3
    assert (tmp_path / "bench.md").read_text().count(
        "estimator detection_torque = raw, model σ and Q at k = 5") == 3
    readme = tmp_path / "README.md"
    readme.write_text(f"{report.README_BEGIN}\n{report.README_END}\n")
    with pytest.raises(ValueError, match="--readme: the docs' tables are of the estimator's"):
        bench.main(args + ["--readme", str(readme)])
    with pytest.raises(ValueError, match="--results and --readme take the bench's tables"):
        bench.main(["--calibrate", "--results", "r.md", "--readme", str(readme)])
    with pytest.raises(ValueError, match="--calibrate runs every k"):
        bench.main(["--calibrate", "--k", "5"])
    with pytest.raises(ValueError, match="detection_torque"):
        bench.main(["--estimator", "detection_torque=sideways"])
    for knob in ("0", "inf", "nan"):
        with pytest.raises(ValueError, match="knob k must be positive and finite"):
            bench.main(["--k", knob])


def test_the_calibration_knob_scales_every_calibrated_field_from_the_default():
    from drake_inhand.estimation.estimator_config import CALIBRATED_K
    from drake_inhand.evaluation.evaluate import RunJob, job_scenario

    default = job_scenario(RunJob("fingertip_grasp", 0)).estimator
    scaled = job_scenario(RunJob("fingertip_grasp", 0, estimator_scales=bench_cases
                                 .calibration_scales(2 * CALIBRATED_K))).estimator
    for field in bench_cases.CALIBRATED_SIGMAS:
        assert getattr(scaled, field) == pytest.approx(2 * getattr(default, field))
    for field in bench_cases.CALIBRATED_DENSITIES:
        assert getattr(scaled, field) == pytest.approx(4 * getattr(default, field))
