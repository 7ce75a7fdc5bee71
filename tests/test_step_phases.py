"""The step-phase benchmark: its phases account for the step, coal answers its distance
queries as ours, and bad arguments stop it."""

import json

import numpy as np
import pytest

from drake_inhand.evaluation.benchmarks import coal_distances, step_phases
from drake_inhand.evaluation.benchmarks.coal_distances import QueryRecorder
from drake_inhand.model.estimator_model import EstimatorModel
from drake_inhand.sim.scenario import estimation_setup, load_scenario


def test_phases_account_for_the_step(tmp_path, capsys):
    path = tmp_path / "phases.json"
    assert step_phases.main(["--scenarios", "fingertip_grasp", "--duration", "1.0",
                             "--repeats", "1", "--json", str(path)]) == 0
    (result,) = json.loads(path.read_text())["results"]
    assert result["steps"] > 100 and result["contacts_median"] >= 4
    total = result["timed_step_us_mean"]
    phases = result["phases_us"]
    assert set(phases) == {label for _, label in step_phases.PHASES} | {"rest"}
    # The phases run inside the step and do not overlap: what is left is small and positive.
    assert all(value >= 0.0 for value in phases.values())
    assert phases["rest"] < 0.3 * total
    assert phases["detect contacts (21)-(23)"] > 0.0 and phases["update (7)-(13)"] > 0.0
    parts = result["update_parts_us"]
    assert all(value >= 0.0 for value in parts.values())
    assert sum(parts.values()) == pytest.approx(phases["update (7)-(13)"])
    model = result["model_calls_us"]
    assert set(model) == set(step_phases.MODEL_CALLS)
    assert 0.0 < sum(model.values()) < total
    assert model["link_object_distances"] > 0.0 and model["finger_points"] > 0.0
    assert model["link_gap_arrays"] > 0.0  # the thumb's distal link, a box, on the handle
    assert result["step_ms_median"] > 0.0
    assert "in EstimatorModel, all phases" in capsys.readouterr().out


def test_a_scenario_without_enough_contacts_is_an_error_that_names_it(capsys):
    # The fingers touch the brush only after 0.5 s.
    assert step_phases.main(["--scenarios", "fingertip_grasp", "--duration", "0.3",
                             "--repeats", "1"]) == 2
    assert "fingertip_grasp: no step ends with at least 4 contacts" in capsys.readouterr().err


@pytest.mark.parametrize("arguments", [["--repeats", "0"], ["--min-contacts", "-1"],
                                       ["--duration", "0"], ["--scenarios", "no_such"],
                                       ["--period", "0.5"]])
def test_bad_arguments_stop_before_any_run(arguments):
    with pytest.raises(SystemExit) as stop:
        step_phases.main(arguments)
    assert stop.value.code == 2


@pytest.mark.parametrize("name", ["power_grasp", "fingertip_grasp"])
def test_coal_answers_the_recorded_distance_queries_as_ours(name):
    """The estimator's link–object queries, recorded with the hand closing on the object
    (the bottle's hull, the brush's boxes; apart and penetrating), answered again by coal
    from the same Drake shapes: the same nearest distances per link."""
    pytest.importorskip("coal")
    _, scenario = load_scenario(name)
    model = EstimatorModel(estimation_setup(scenario))
    X_PO = scenario.object.X_PO.GetDeterministicValue()
    rng = np.random.default_rng(2)
    recorder = QueryRecorder()
    recorder.counting = True
    with recorder.installed():
        for closing in np.linspace(0.0, 1.2, 13):
            q = closing + rng.normal(scale=0.05, size=model.num_joints)
            model.set_configuration(q, X_PO)
            model.link_object_distances(0.01)
            model.link_gap_arrays(list(range(len(model.link_names))))
    assert len(recorder.queries) == 26
    distances = np.concatenate([query.distance for query in recorder.queries])
    assert distances.min() < -1e-4  # penetrating pairs: EPA's answers are compared too
    result = coal_distances.compare(recorder.queries, steps=13, repeats=1)
    assert result["groups_compared"] > 13 * len(model.link_names)
    assert result["num_disagreements"] == 0, result["disagreements"]
    assert result["max_abs_difference_m"] <= coal_distances.AGREEMENT
    assert result["ours_us_per_step"] > 0.0 and result["coal_us_per_step"] > 0.0


def test_coal_option_without_coal_stops_before_any_run(monkeypatch, capsys):
    monkeypatch.setattr(coal_distances, "coal", None)
    with pytest.raises(SystemExit) as stop:
        step_phases.main(["--scenarios", "fingertip_grasp", "--coal"])
    assert stop.value.code == 2
    assert "--coal needs the coal package" in capsys.readouterr().err


def test_the_object_distances_benchmark_compares_the_bottle_and_its_cylinder(tmp_path, capsys):
    """A small run: the cylinder's model answers compiled (no fallback) with the links near
    the bottle's, and the JSON holds what the table prints."""
    import json

    from drake_inhand.evaluation.benchmarks import object_distances

    path = tmp_path / "object_distances.json"
    assert object_distances.main(["--configurations", "3", "--passes", "1",
                                  "--json", str(path)]) == 0
    rows = json.loads(path.read_text())["rows"]
    assert set(rows) == {"bottle", "cylinder", "cylinder through SceneGraph"}
    assert rows["cylinder"]["fallbacks"] == 0 and rows["bottle"]["fallbacks"] == 0
    assert rows["cylinder"]["links_near"] >= rows["bottle"]["links_near"] - 2
    assert all(row["link_object_distances"] > 0 for row in rows.values())
    assert "| cylinder |" in capsys.readouterr().out
