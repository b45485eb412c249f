"""``safe-envs reproduce warehouse --quick``: rows, figures, resumability, seeding."""

import json

from safe_envs.app.studies.base import reproduce
from safe_envs.app.studies.warehouse import trial_seeds

FIGURES = {"fig6_9_paths.png", "fig6_10_weights.png", "fig6_11_controls.png", "fig6_12_constituents.png", "fig6_13_ccbf.png"}


def test_quick_study_rows_and_figures(tmp_path):
    result = reproduce("warehouse", out_dir=tmp_path, quick=True)
    payload = json.loads((tmp_path / "results.json").read_text())
    variants = ("worst case", "zero", "worst case + slip")
    assert [(r["variant"], r["scene"]) for r in payload["rows"]] == [(v, s) for v in variants for s in ("nominal (thesis)", "Monte Carlo")]
    for row in payload["rows"]:
        assert row["feasible_fraction"] == 1.0 and row["collisions"] == 0 and row["violation_after_feasible"] <= 1e-6
        assert min(row[k] for k in ("min_speed", "min_corridor", "min_rff_robot", "min_rff_agent")) >= 0.0
        assert row["min_weight"] >= 0.1 and row["min_controllability"] > 0.0
    assert {p.name for p in result.figures} == FIGURES and all(p.exists() for p in result.figures)
    again = reproduce("warehouse", out_dir=tmp_path, quick=True)  # resumes from trials.jsonl
    assert again.rows == result.rows


def test_trial_seeds_come_from_spawned_sequences():
    a, b = trial_seeds(0, 5), trial_seeds(0, 5)
    assert a == b and len(set(a)) == 5 and trial_seeds(1, 5) != a
