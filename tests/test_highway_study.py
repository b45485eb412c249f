"""The highway-merge study and the η command on a few trials."""

import json

import numpy as np
import pytest

pytest.importorskip("highway_env")

from safe_envs.app.studies.highway_eta import measure  # noqa: E402
from safe_envs.app.studies.highway_merge import design_risk, summarize, trial_seeds  # noqa: E402


def test_design_risk_matches_section_5_3_2():
    cfg = {"risk": {"road": {"rho_d": [0.001, 0.1, 0.25, 0.5, 0.6]}, "collision": {"rho_d": [0.05, 0.15, 0.4, 0.5, 0.6]}}}
    # road safe w.p. 0.99999, all 10 vehicles w.p. 0.991, total ρ ≤ 0.01
    assert 1 - np.prod(cfg["risk"]["road"]["rho_d"]) > 0.99999 - 1e-6
    assert abs((1 - np.prod(cfg["risk"]["collision"]["rho_d"])) ** 10 - 0.991) < 1e-3
    assert design_risk(cfg, 10) <= 0.01
    cfg["risk"]["collision"]["rho_d"][0] = 0.667
    assert abs(design_risk(cfg, 10) - 0.12) < 0.01


def test_trial_seeds_do_not_depend_on_the_trial_count():
    assert trial_seeds(0, 3) == trial_seeds(0, 10)[:3]


def test_eta_levels_are_monotone_and_stored(tmp_path):
    out = measure(1, 7, 1, "batched", tmp_path / "eta.jsonl", {"horizon": 1.0})
    for kind in ("road", "collision"):
        eta = out["eta"][kind]
        assert all(a <= b for a, b in zip(eta, eta[1:])) and eta[0] > 0  # S_μ1 ⊂ … ⊂ S_μ5
    assert 0.0 < out["gamma"]["road"] < 0.2  # B_r(z₀) lies in S_μ1
    rec = json.loads((tmp_path / "eta.jsonl").read_text().splitlines()[0])
    assert rec["road"] == out["eta"]["road"] and rec["key"]["seed"] == trial_seeds(7, 1)[0]


def test_summary_counts():
    recs = [
        {"merged": True, "collided": False, "off_road": False, "unsafe": False, "unsafe_road": False, "unsafe_collision": False, "behind": 2, "ahead_of": 4, "infeasible_steps": 0, "xy": [[0.0, -5.0], [10.0, -0.1]]},
        {"merged": False, "collided": True, "off_road": False, "unsafe": True, "unsafe_road": False, "unsafe_collision": True, "behind": None, "ahead_of": 2, "infeasible_steps": 3, "xy": [[0.0, -5.0], [9.0, -2.0]]},
    ]
    row = summarize("x", recs, 0.01, 2)
    assert row["safe_merges"] == 0.5 and row["collisions"] == 0.5 and row["measured_rho"] == 0.5
    assert row["behind_conflict_vehicle"] == 0.5 and row["ahead_of_conflict_vehicle"] == 0.5
    assert row["on_highway_at_T"] == 0.5 and abs(row["mean_final_offset"] - 1.05) < 1e-12
    json.dumps(row)


@pytest.mark.slow
def test_quick_study_writes_tables_and_figures(tmp_path):
    from safe_envs.app.studies.base import reproduce

    result = reproduce("highway-merge", out_dir=tmp_path, quick=True, trials=2)
    payload = json.loads((tmp_path / "results.json").read_text())
    assert payload["study"] == "highway-merge" and len(payload["rows"]) == 2
    assert {"specified_rho", "measured_rho", "safe_merges", "collisions", "road_violations"} <= set(payload["rows"][0])
    assert "Table 5.4" in result.table and all(p.exists() for p in result.figures)


def test_env_eta_defaults_come_from_the_eta_file():
    """One home for the measured η_i: HighwayMergeEnv's defaults read configs/highway-merge-eta.yaml."""
    from safe_envs.config import configs_dir, load_yaml
    from safe_envs.scenarios.highway_merge import ETA_FILE, HighwayMergeEnv

    written = load_yaml(configs_dir() / ETA_FILE)["env"]["risk"]
    risk = HighwayMergeEnv.default_config()["risk"]
    assert all(risk[kind]["eta"] == written[kind]["eta"] for kind in ("road", "collision"))
