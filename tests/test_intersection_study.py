"""``safe-envs reproduce intersection --quick``: rows, resumable per-trial records, figures."""

import json

from safe_envs.app.studies.base import reproduce
from safe_envs.app.studies.intersection import summarize, trial_seed

KEYS = {"scenario", "cbf", "success", "feasible", "deadlock", "unsafe", "avg_time", "rejected_ics"}


def test_quick_study_writes_rows_records_and_figures(tmp_path):
    result = reproduce("intersection", out_dir=tmp_path, quick=True)
    payload = json.loads((tmp_path / "results.json").read_text())
    assert payload["study"] == "intersection" and payload["trials"] == 18
    assert [(r["scenario"], r["cbf"]) for r in payload["rows"]] == [
        (s, c) for s in ("straight", "left_turn") for c in ("cbf", "ff-cbf", "rff-cbf")
    ]
    for row in payload["rows"]:
        assert set(row) == KEYS
        assert 0.0 <= row["success"] <= 1.0 and row["unsafe"] == 0.0
    assert "Table 2.1" in result.table and "Table 2.2" in result.table
    assert all(p.exists() for p in result.figures) and len(result.figures) == 2
    lines = (tmp_path / "trials.jsonl").read_text().splitlines()
    assert len(lines) == 18
    # resumable: a second run finds every record and repeats none
    reproduce("intersection", out_dir=tmp_path, quick=True)
    assert len((tmp_path / "trials.jsonl").read_text().splitlines()) == 18


def test_trials_are_paired_across_controllers():
    assert trial_seed(0, 5) == trial_seed(0, 5) and trial_seed(0, 5) != trial_seed(0, 6)


def test_summary_metrics():
    recs = [
        {"success": True, "feasible": True, "stopped_deadlock": False, "timeout": False, "unsafe": False, "final_exit_time": 4.0, "rejected_ics": 2},
        {"success": False, "feasible": False, "stopped_deadlock": False, "timeout": False, "unsafe": False, "final_exit_time": None, "rejected_ics": 1},
        {"success": False, "feasible": True, "stopped_deadlock": True, "timeout": True, "unsafe": False, "final_exit_time": None, "rejected_ics": 0},
        {"success": True, "feasible": True, "stopped_deadlock": False, "timeout": False, "unsafe": True, "final_exit_time": 6.0, "rejected_ics": 0},
    ]
    row = summarize(recs, "stopped")
    assert row == {"success": 0.5, "feasible": 0.75, "deadlock": 0.25, "unsafe": 0.25, "avg_time": 5.0, "rejected_ics": 3}
