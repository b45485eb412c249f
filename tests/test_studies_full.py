"""Full-size study reproductions on their default configs (slow: run with ``pytest -m slow``).

They check the result files' contract and the per-row invariants, not numbers from the thesis.
"""

import json
import math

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


def test_full_koopman_study(tmp_path):
    """Thesis §4.4.2 on its default config (docs/koopman.md §Study): behaviour, not the thesis's numbers."""
    result = reproduce("koopman", out_dir=tmp_path, workers=2)
    payload = json.loads((tmp_path / "results.json").read_text())
    rows = {(r["controller"], r["variant"], r["noise"]): r for r in payload["rows"]}
    assert len(rows) == len(payload["rows"]) == 15
    for (controller, variant, _), row in rows.items():
        assert row["steps"] == 10_000
        assert row["safe"] == (min(row["min_h1"], row["min_h2"]) >= 0.0)
        assert row["feasible"] == (row["infeasible_steps"] == 0)
        fxt = controller.startswith("koopman-")
        assert (row["fixed_time_T"] is not None) == fxt and (row["xi_zero_time"] is not None) == fxt
        if fxt:
            # T (4.38) = wπ/(4 s λ_max(Γ) √(ab)) with s = ‖ψ‖'s floor: 4 for the sinusoids, 1 (the constant) for the monomials
            s = 1.0 if variant == "monomial" else 4.0
            assert row["fixed_time_T"] == pytest.approx(10 * math.pi / (4 * s * 100))
            assert (row["bound_first_exceeded_t"] is None) == (row["bound_exceeded_steps"] == 0)
    # the nominal tracker, which knows nothing of the wind, crosses the obstacles (Fig 4.1)
    assert not rows[("none", "thesis", False)]["safe"]
    # the thesis's robust and robust-adaptive controllers stay safe, with and without noise
    for controller in ("koopman-robust", "koopman-robust-adaptive"):
        for noise in (False, True):
            assert rows[(controller, "thesis", noise)]["safe"], (controller, noise)
    # with smooth inputs the FxT estimate settles within T (the naive filter uses it as exact)
    naive = rows[("koopman-naive", "thesis", False)]
    assert naive["settle_time"] is not None and naive["settle_time"] <= naive["fixed_time_T"]
    # the printed ξ(t) (k_V = 1) outlasts the 10 s run; keeping k_V (Corollary 3.2) it vanishes within T
    printed, kept = rows[("koopman-robust", "thesis", False)], rows[("koopman-robust", "corollary-3.2", False)]
    assert printed["xi_zero_time"] > 10.0 and kept["xi_zero_time"] < kept["fixed_time_T"]
    # the printed bound makes the robust QP infeasible far more often than the vanishing one
    assert printed["infeasible_steps"] > 10 * max(kept["infeasible_steps"], 1)
    assert len(result.figures) == 5 and all(p.exists() for p in result.figures)
