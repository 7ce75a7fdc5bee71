"""The simulator's contacts beside the estimator's model of the same geometry."""

import json

import numpy as np
import pytest

from drake_inhand.evaluation.benchmarks import sim_contacts


def test_each_simulated_contact_is_listed_with_the_models_gap(tmp_path, capsys):
    path = tmp_path / "contacts.json"
    assert sim_contacts.main(["--scenario", "fingertip_grasp", "--times", "0.5", "1.0",
                              "--json", str(path)]) == 0
    rows = json.loads(path.read_text())["rows"]
    assert [row["t"] for row in rows] == [0.5, 1.0]
    assert rows[0]["contacts"] == []  # the fingers are still closing
    # By 1 s three fingertips press the handle from above and the thumb's distal link from
    # below (the scenario's comment).
    contacts = rows[1]["contacts"]
    assert {c["link"] for c in contacts} == {"link_3.0_tip", "link_7.0_tip", "link_11.0_tip",
                                             "link_15.0"}
    for c in contacts:
        # The estimator's geometry at the simulator's configuration agrees with the point
        # pair, which the discrete plant found at the start of its last 1 ms step (the
        # sphere's gap moves by µm in a step; the boxes' EPA adds its own tolerance).
        tolerance = 0.01 if c["link"].endswith("_tip") else 0.1
        assert c["model_gap_mm"] == pytest.approx(-c["depth_mm"], abs=tolerance)
        assert c["depth_mm"] > 0.0 and c["normal_force_N"] > 0.0
        assert np.linalg.norm(c["n_O"]) == pytest.approx(1.0, abs=1e-9)
    thumb = next(c for c in contacts if c["link"] == "link_15.0")
    assert thumb["n_O"] == pytest.approx([0.0, 0.0, -1.0], abs=0.01)  # the handle's bottom
    # The pair's point is midway between the surfaces: half the depth above that face, which
    # is 11 mm below O (the handle is 22 mm high).
    assert thumb["p_OC_mm"][2] == pytest.approx(-11.0 + thumb["depth_mm"] / 2, abs=0.05)
    assert "| 1.000 | link_15.0 |" in capsys.readouterr().out


def test_times_must_increase():
    with pytest.raises(SystemExit):
        sim_contacts.main(["--scenario", "fingertip_grasp", "--times", "1.0", "0.5"])
