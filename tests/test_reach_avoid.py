"""``safe_envs/BicycleReachAvoid-v0`` (thesis §6.4.1.2) and the ``reach-avoid`` study."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.app.studies.base import reproduce
from safe_envs.app.studies.consolidated_runs import make_filtered, record_run


def _env(**kw):
    return gym.make("safe_envs/BicycleReachAvoid-v0", disable_env_checker=True, **kw).unwrapped


def test_constraints_are_the_thesis_functions():
    env = _env()
    env.reset(seed=0)
    z = env.state
    assert z.tolist() == pytest.approx([0.0, 0.0, math.pi / 4, 0.0, 0.5])
    spec = env.safety_spec
    assert spec.names == tuple(f"h{i}" for i in range(1, 9))
    assert [c.relative_degree for c in spec.constraints] == [2, 2, 2, 2, 2, 1, 1, 2]
    rng = np.random.default_rng(0)
    for _ in range(5):
        t, x = rng.uniform(0, 6), np.array([*rng.uniform(-1, 3, 2), rng.uniform(-3, 3), rng.uniform(-1, 1), rng.uniform(-2, 2)])
        h = spec.values(t, x)
        assert h["h1"] == pytest.approx((x[0] - 1.05) ** 2 + (x[1] - 1.35) ** 2 - 0.45**2)
        assert h["h6"] == pytest.approx(4.0 - x[4] ** 2)
        assert h["h7"] == pytest.approx((math.pi / 3) ** 2 - x[3] ** 2)
        rho = max(1 - t / 5, 0.0) ** 2
        assert h["h8"] == pytest.approx(0.01 + 16 * rho - (x[0] - 2) ** 2 - (x[1] - 2) ** 2)
    code = _env(obstacle_scales=[3, 9, 9, 3, 3], limit_scale=5.0, reach_shrink="linear").safety_spec
    x = np.array([0.5, 0.5, 0.0, 0.2, 1.0])
    assert code.values(1.0, x)["h2"] == pytest.approx(9 * ((0.5 - 1.5) ** 2 + (0.5 - 2.5) ** 2 - 0.45**2))
    assert code.values(1.0, x)["h6"] == pytest.approx(5 * (4.0 - 1.0))
    assert code.values(1.0, x)["h8"] == pytest.approx(0.01 + 16 * 0.8 - 2 * 1.5**2)


def test_ccbf_reports_weights_and_viability():
    env = make_filtered("safe_envs/BicycleReachAvoid-v0", {"horizon": 0.1}, "c-cbf", {})
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(2))
    c = info["safety"]["consolidated"]
    assert len(c["w"]) == len(c["w_dot"]) == 8
    assert set(c) >= {"w", "w_dot", "H", "b_viability"}
    assert all(0.01 < w < 50.0 for w in c["w"])


@pytest.mark.parametrize("name,options", [("c-cbf", {}), ("ho-cbf", {"level": 4}), ("e-cbf", {"level": 3})])
@pytest.mark.parametrize("seed", range(2))
def test_property_constraints_hold_after_feasible_steps_from_random_starts(name, options, seed):
    rng = np.random.default_rng(seed)
    x0 = [rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.3, 1.2), 0.0, rng.uniform(0.2, 0.6)]
    env = make_filtered("safe_envs/BicycleReachAvoid-v0", {"horizon": 1.0}, name, options)
    run = record_run(env, seed, options={"initial_state": x0})
    ok = np.array([s == "optimal" for s in run["status"]])
    assert ok.any()
    assert np.all(run["h"][1:][ok] >= -1e-6)


def test_quick_study_rows_and_figures(tmp_path):
    result = reproduce("reach-avoid", out_dir=tmp_path, quick=True)
    payload = json.loads((tmp_path / "results.json").read_text())
    assert payload["study"] == "reach-avoid" and payload["trials"] == len(payload["rows"]) == 15
    labels = [r["label"] for r in payload["rows"]]
    assert labels[0] == "C-CBF" and "C-CBF (all code options)" in labels and "HO-CBF-1" in labels and "E-CBF-4" in labels
    for r in payload["rows"]:
        assert {"reached_goal", "min_h8", "feasible_steps", "first_infeasible_t"} <= set(r)
    assert (tmp_path / "fig6_5_paths.png").exists() and (tmp_path / "fig6_8_C-CBF.png").exists()
    assert "Reached by T" in result.table


def test_perturbed_config_moves_only_the_initial_heading(tmp_path):
    from pathlib import Path

    config = Path(__file__).resolve().parents[1] / "configs" / "reach-avoid-perturbed.yaml"
    reproduce("reach-avoid", out_dir=tmp_path, quick=True, config_path=config)
    rows = json.loads((tmp_path / "results.json").read_text())["rows"]
    assert len(rows) == 10 and all(r["filter"] == "c-cbf" for r in rows)
    # the pair of a controller differs only by ±1e-6 rad of heading: over the quick horizon they agree closely
    for a, b in zip(rows[0::2], rows[1::2]):
        assert a["label"].replace("-1e-6", "+1e-6") == b["label"]
        assert abs(a["final_distance"] - b["final_distance"]) < 1e-4
