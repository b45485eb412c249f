"""``safe-envs reproduce koopman --quick``: the result files' contract and per-row invariants."""

import json

import numpy as np
import pytest

from safe_envs.app.studies.base import reproduce
from safe_envs.app.studies.koopman import filter_options_of, settling_time
from safe_envs.errors import UnknownNameError


def test_settling_time_is_the_last_entry_below_tolerance():
    t = np.arange(6) * 0.1
    assert settling_time(t, np.array([5, 3, 0.1, 2, 0.1, 0.1]), 0.5) == 0.4
    assert settling_time(t, np.zeros(6), 0.5) == 0.0
    assert settling_time(t, np.array([0, 0, 0, 0, 0, 1.0]), 0.5) is None


def test_quick_koopman_study_writes_rows_and_figures(tmp_path):
    result = reproduce("koopman", out_dir=tmp_path, quick=True)
    payload = json.loads((tmp_path / "results.json").read_text())
    assert payload["study"] == "koopman" and payload["thesis_T"] == 0.12
    rows = payload["rows"]
    assert [(r["controller"], r["variant"]) for r in rows] == [
        ("none", "thesis"), ("dd-kg", "thesis"), ("koopman-robust", "thesis"), ("koopman-robust-adaptive", "thesis"), ("koopman-robust", "monomial")
    ]
    for row in rows:
        assert {"min_h1", "min_h2", "safe", "infeasible_steps", "settle_time", "fixed_time_T"} <= set(row)
        assert row["safe"] == (min(row["min_h1"], row["min_h2"]) >= 0.0)
        assert row["steps"] == 50
    robust = rows[2]
    assert robust["fixed_time_T"] == np.float64(10 * np.pi / 1600)
    assert rows[0]["fixed_time_T"] is None and rows[0]["settle_time"] is None
    # the monomial basis' floor of ‖ψ‖ is its constant observable (s = 1), so T (4.38) is 4× longer
    assert rows[4]["fixed_time_T"] == pytest.approx(10 * np.pi / 400)
    assert all(p.exists() for p in result.figures) and len(result.figures) == 5
    assert "Koopman FxT identification" in result.table


def test_a_run_naming_an_unknown_variant_fails_before_any_run(tmp_path):
    runs = [{"controller": "koopman-robust", "variant": "no-such-variant", "noise": False}]
    with pytest.raises(UnknownNameError, match="no-such-variant"):
        reproduce("koopman", out_dir=tmp_path, quick=True, overrides={"quick": {"runs": runs}})
    assert not (tmp_path / "trials.jsonl").exists() or (tmp_path / "trials.jsonl").read_text() == ""


def test_variant_options_merge_over_the_controllers_options():
    filters = {"dd-km": {"estimator_options": {"refit_every": 10}}}
    variants = {"monomial": {"estimator_options": {"basis": "monomial"}}}
    key = {"controller": "dd-km", "variant": "monomial"}
    assert filter_options_of(key, filters, variants) == {"estimator_options": {"refit_every": 10, "basis": "monomial"}}
    assert filter_options_of({**key, "variant": "thesis"}, filters, variants) == filters["dd-km"]
