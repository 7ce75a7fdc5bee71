"""The contact trace: the replayed filter's contacts and pose error per step of a window."""

import json

import numpy as np
import pytest

from drake_inhand.evaluation.benchmarks import contact_trace


def test_the_trace_lists_each_steps_error_and_contacts(tmp_path, capsys):
    path = tmp_path / "trace.json"
    assert contact_trace.main(["--scenario", "fingertip_grasp", "--seed", "0", "--duration",
                               "1.0", "--start", "0.5", "--end", "1.0", "--json",
                               str(path)]) == 0
    trace = json.loads(path.read_text())
    rows = trace["rows"]
    # The estimator's 50 ms steps from 0.5 s to 1.0 s; the fingers are on the brush by 0.8 s.
    assert [round(row["t"], 3) for row in rows] == [round(0.5 + 0.05 * k, 3) for k in range(11)]
    for row in rows[6:]:
        assert len(row["position_error_O_mm"]) == 3 and len(row["rotation_error_O_deg"]) == 3
        assert all(sigma > 0.0 for sigma in row["rotation_sigma_O_deg"])
        assert all(sigma > 0.0 for sigma in row["position_sigma_O_mm"])
        assert len(row["contacts"]) >= 2
        for contact in row["contacts"]:
            assert np.linalg.norm(contact["n_O"]) == pytest.approx(1.0, abs=1e-9)
            assert contact["force_N"] >= 0.0
    # Contacts come while the fingers close: each added one is listed at its step.
    added = [e for row in rows for e in row["events"] if e["kind"] == "added"]
    assert len(added) >= 2 and all(e["reason"] == "" and e["weight"] > 0.0 for e in added)
    out = capsys.readouterr().out
    assert "link_15.0" in out and "p_OCo" in out


def test_a_window_without_steps_or_backwards_is_an_error(capsys):
    assert contact_trace.main(["--scenario", "fingertip_grasp", "--duration", "0.2",
                               "--start", "0.5", "--end", "0.6"]) == 2
    assert "no estimator step in [0.5, 0.6] s" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        contact_trace.main(["--scenario", "fingertip_grasp", "--start", "2", "--end", "1"])
    assert "--start (2.0) must not be after --end (1.0)" in capsys.readouterr().err
