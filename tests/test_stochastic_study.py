"""``safe-envs reproduce stochastic-robot --quick``: rows, bounds, figures, resumability."""

import json
import math

import pytest

from safe_envs.app.studies.base import reproduce

ROW_KEYS = {"cbf", "theoretical_rho", "measured_rho", "measured_rho_ci95", "alpha", "beta", "gamma", "eta"}


def _sampling_margin(row):
    return 3.0 * math.sqrt(max(row["theoretical_rho"] * (1 - row["theoretical_rho"]), 1e-4) / row["trials"])


def test_quick_study_rows_and_figures(tmp_path):
    result = reproduce("stochastic-robot", out_dir=tmp_path, quick=True)
    payload = json.loads((tmp_path / "results.json").read_text())
    assert payload["study"] == "stochastic-robot" and len(payload["rows"]) == 4
    assert [r["cbf"] for r in payload["rows"]] == ["s-cbf", "s-cbf", "ra-cbf", "ra-cbf"]
    for row in payload["rows"]:
        assert ROW_KEYS <= set(row)
        lo, hi = row["measured_rho_ci95"]
        assert lo - 1e-12 <= row["measured_rho"] <= hi and row["trials"] == 2000
    s1, s2, r1, r2 = payload["rows"]
    assert round(s1["theoretical_rho"], 3) == 0.505 and round(s2["theoretical_rho"], 2) == 0.99
    assert r1["eta"] == pytest.approx(0.006) and r1["theoretical_rho"] == 0.01
    assert r1["alpha"] == 10.0 and r2["alpha"] == 10.0
    # S-CBF (Theorem 5.1): measured risk within its bound
    for row in (s1, s2):
        assert row["measured_rho"] <= row["theoretical_rho"] + _sampling_margin(row)
    assert all(p.exists() for p in result.figures) and {p.name for p in result.figures} == {"fig5_1_setup.png", "fig5_2_max_barrier.png"}
    assert "Table 5.1" in result.table and "Table 5.2" in result.table
    # resuming reads every chunk from trials.jsonl and reproduces the rows
    again = json.loads((reproduce("stochastic-robot", out_dir=tmp_path, quick=True), tmp_path / "results.json")[1].read_text())
    assert [r["measured_rho"] for r in again["rows"]] == [r["measured_rho"] for r in payload["rows"]]


def test_quick_study_risk_aware_bound_holds_when_the_model_matches_the_plant(tmp_path):
    """Under the ``per_step`` reading told the diffusion the increments really have (``effective``), RA-CBF's ρ ≤ ρ_d."""
    overrides = {"env": {"noise_convention": "per_step", "model_diffusion": "effective"}, "scbf_rows": []}
    payload = reproduce("stochastic-robot", out_dir=tmp_path, quick=True, overrides=overrides)
    for row in payload.rows:
        assert row["cbf"] == "ra-cbf"
        assert row["measured_rho"] <= row["theoretical_rho"] + _sampling_margin(row)


def test_quick_study_risk_aware_bound_holds_with_the_second_order_integral(tmp_path):
    """Default SDE (Euler–Maruyama, the filter told the plant's σ) and I_L with ½ΔxᵀΔ∇²BΔx: every RA-CBF row ρ ≤ ρ_d.

    (With the first-order sum (5.11) the ρ_d = 0.505 row exceeds its bound: docs/stochastic.md §Measured.)
    """
    overrides = {"scbf_rows": [], "filters": {"ra-cbf": {"second_order_integral": True}}}
    payload = reproduce("stochastic-robot", out_dir=tmp_path, quick=True, overrides=overrides)
    assert [row["cbf"] for row in payload.rows] == ["ra-cbf", "ra-cbf"]
    for row in payload.rows:
        assert row["measured_rho"] <= row["theoretical_rho"] + _sampling_margin(row)
