"""``safe-envs reproduce quadrotor``: the quick run's rows, records, figures (and the full run, slow)."""

import json

import pytest

from safe_envs.app.studies.base import reproduce

KEYS = {"label", "controller", "wind", "min_h1", "min_h2", "rms_tracking_error", "feasible", "infeasible_steps", "safe"}


def _rows(tmp_path):
    payload = json.loads((tmp_path / "results.json").read_text())
    assert payload["study"] == "quadrotor"
    return {r["label"]: r for r in payload["rows"]}


def test_quick_study_rows_records_and_figures(tmp_path):
    result = reproduce("quadrotor", out_dir=tmp_path, quick=True)
    rows = _rows(tmp_path)
    assert list(rows) == ["SP-CW", "0-CW", "SP-WG", "RB-WG"]
    for row in rows.values():
        assert KEYS <= set(row)
    sp, zero, gust = rows["SP-CW"], rows["0-CW"], rows["SP-WG"]
    # constant wind: the SP estimate settles before (3.33) + T_w; 0-CW has nothing to settle
    assert sp["settled_before_bound"] is True and sp["final_cd_error"] < 0.01
    assert zero.get("settled_before_bound") is None
    assert sp["safe"] and zero["safe"] and gust["safe"]
    # the adaptive feed-forward tracks better than no adaptation
    assert sp["rms_tracking_error"] < zero["rms_tracking_error"]
    # gusts: Theorem 4.1's quantities are measured and reported
    assert gust["upsilon"] > 0 and gust["Y"] > 0 and gust["bound_kind"].startswith("Thm 4.1")
    assert "Theorem 4.1" in result.table and len(result.figures) == 4 and all(p.exists() for p in result.figures)
    assert len((tmp_path / "trials.jsonl").read_text().splitlines()) == 4
    reproduce("quadrotor", out_dir=tmp_path, quick=True)  # resumable: nothing reruns
    assert len((tmp_path / "trials.jsonl").read_text().splitlines()) == 4


@pytest.mark.slow
def test_full_study(tmp_path):
    reproduce("quadrotor", out_dir=tmp_path, workers=2)
    rows = _rows(tmp_path)
    assert rows["SP-CW"]["settled_before_bound"] is True
    for row in rows.values():
        assert KEYS <= set(row)
