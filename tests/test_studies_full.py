"""Full-size study reproductions on their default configs (slow: run with ``pytest -m slow``).

They check the result files' contract and the per-row invariants, not numbers from the thesis.
"""

import json

import pytest

from safe_envs.app.studies.base import reproduce

pytestmark = pytest.mark.slow


@pytest.mark.parametrize(
    "study, keys",
    [
        ("intersection", {"scenario", "cbf", "success", "feasible", "deadlock", "unsafe", "avg_time", "rejected_ics"}),
        ("shoot-the-gap", {"regressor", "controller", "reached_goal", "min_h", "safe", "feasible", "settled_before_bound"}),
        ("stochastic-robot", {"cbf", "theoretical_rho", "measured_rho", "measured_rho_ci95", "alpha", "beta", "gamma", "eta"}),
        ("potential-well", {"variant", "gamma", "theta", "min_h1", "min_h2", "feasible", "tracking_rms", "max_b"}),
        ("reach-avoid", {"label", "filter", "reached_goal", "min_h1", "min_h8", "feasible_steps", "first_infeasible_t"}),
        ("quadrotor", {"label", "controller", "wind", "min_h1", "min_h2", "rms_tracking_error", "feasible", "infeasible_steps", "safe"}),
    ],
)
def test_full_study(study, keys, tmp_path):
    reproduce(study, out_dir=tmp_path, workers=2)
    payload = json.loads((tmp_path / "results.json").read_text())
    assert payload["study"] == study and payload["elapsed_s"] > 0
    for row in payload["rows"]:
        assert keys <= set(row)
