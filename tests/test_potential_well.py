"""``safe_envs/PotentialWell-v0`` (thesis §6.4.1.1, (6.54)) and the c-cbf on it."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.app.studies.consolidated_runs import make_filtered, record_run
from safe_envs.testing import numerical_jacobian, relative_error
from wrappers import make_filter


def _env(**kw):
    return gym.make("safe_envs/PotentialWell-v0", disable_env_checker=True, **kw)


def test_model_is_the_thesis_system_with_exact_jacobians():
    base = _env().unwrapped
    model = base.safety_spec.model
    k = math.log(2.0) / 1.5616**2
    for x in (-1.9, -0.7, 0.0, 0.4, 1.3):
        z = np.array([x])
        assert model.f(z)[0] == pytest.approx(x * (math.exp(k * x * x) - 1.0))
        assert model.g(z)[0, 0] == pytest.approx(4.0 - x * x)
        assert relative_error(model.f_jacobian(z), numerical_jacobian(model.f, z)) < 1e-7
        assert relative_error(model.g_jacobian(z), numerical_jacobian(model.g, z)) < 1e-7
    # the wells: past p the drift beats the whole input authority |g|·ū
    for x in (1.6, 1.8):
        assert model.f(np.array([x]))[0] > model.g(np.array([x]))[0, 0]
    assert model.f(np.array([1.5]))[0] < model.g(np.array([1.5]))[0, 0]


def test_defaults_and_reference():
    base = _env(reference_phase=math.pi).unwrapped
    base.reset(seed=0)
    assert base.dt == 0.01 and base.max_steps == 1000
    assert base.state.tolist() == [0.0]
    assert base.reference(1.25) == pytest.approx(4 * math.sin(2 * math.pi * 1.25 / 5 + math.pi))
    assert base.constraint_values() == {"h1": 2.0, "h2": 2.0}
    facts = base.filter_facts["consolidated"]
    assert facts["w0"] == 2.38 and facts["w_min"] == 0.01 and facts["w_max"] == 50.0 and facts["adaptation"]["gain"] == 100.0


def test_nominal_tracks_and_leaves_the_safe_set_unfiltered():
    env = _env()
    run = record_run(make_filter(env, "none"), 0, abort_box=3.0)
    assert run["aborted_at"] is not None  # the unsafe reference drives x into a well


@pytest.mark.parametrize("theta", [0.0, math.pi])
def test_ccbf_with_the_codes_viability_keeps_both_constraints_and_avoids_the_wells(theta):
    env = make_filtered("safe_envs/PotentialWell-v0", {"reference_phase": theta, "horizon": 4.0}, "c-cbf",
                        {"alpha": "cubic:1.0", "adaptation": {"viability_form": "per-constraint"}})
    run = record_run(env, 0, abort_box=3.0)
    assert run["aborted_at"] is None and all(s == "optimal" for s in run["status"])
    assert run["h"].min() > 0.0 and np.abs(run["x"]).max() < 1.5616
    assert np.all(run["w"] >= 0.01) and np.all(run["w"] <= 50.0)
    assert np.min(run["H"]) >= 0.0


def test_ccbf_thesis_viability_stays_nonpositive_where_its_premises_hold():
    """Theorem 6.3: with w(0) ∈ Int 𝒲(0) and 𝒲(t) non-empty — a reference of amplitude 1 never nears
    the wells — b_{2c+1} ≤ 0 along the run and every QP is feasible (P = I: see docs/consolidated.md)."""
    env = make_filtered("safe_envs/PotentialWell-v0", {"horizon": 3.0, "reference_amplitude": 1.0}, "c-cbf",
                        {"adaptation": {"gain": 1.0}})
    run = record_run(env, 0, abort_box=3.0)
    assert all(s == "optimal" for s in run["status"])
    assert np.max(run["b"]) <= 0.0
    assert run["h"].min() > 0.0


@pytest.mark.parametrize("seed", range(4))
def test_property_constraints_hold_after_feasible_steps_from_random_starts(seed):
    rng = np.random.default_rng(seed)
    x0 = float(rng.uniform(-1.2, 1.2))
    gamma = float(rng.choice([0.01, 0.1, 1.0]))
    env = make_filtered("safe_envs/PotentialWell-v0", {"initial_state": x0, "horizon": 2.0, "reference_phase": float(rng.choice([0.0, math.pi]))},
                        "c-cbf", {"alpha": f"cubic:{gamma}", "adaptation": {"viability_form": "per-constraint"}})
    run = record_run(env, seed, abort_box=3.0)
    ok = np.array([s == "optimal" for s in run["status"]])
    assert np.all(run["h"][1:][ok] >= -1e-6)


def test_quick_study_rows_and_figures(tmp_path):
    import json

    from safe_envs.app.studies.base import reproduce

    result = reproduce("potential-well", out_dir=tmp_path, quick=True)
    payload = json.loads((tmp_path / "results.json").read_text())
    assert payload["study"] == "potential-well"
    variants = {r["variant"] for r in payload["rows"]}
    assert variants == {"thesis", "code-viability", "gain-1", "code-barrier", "code-row-scaling", "code-all"}
    for r in payload["rows"]:
        assert {"min_h1", "min_h2", "feasible", "tracking_rms", "max_b"} <= set(r)
    assert (tmp_path / "fig6_3_thesis.png").exists() and (tmp_path / "fig6_4_code-viability.png").exists()
    assert "tracking RMS" in result.table


# Gymnasium's passive checker warns of the RK4 case's −inf reward: that is what the test asserts
@pytest.mark.filterwarnings("ignore:.*The reward is an inf value")
@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_falling_into_a_well_ends_the_episode_without_numerical_warnings(integrator):
    """Started past the wells, the drift x(e^{kx²} − 1) overflows within the first step (under RK4 an
    intermediate stage gives inf − inf = NaN): the episode must end there as diverged — before the fix an
    RK4 step left x = NaN, which |x| > limit read as not diverged, and the episode ran on with NaN states —
    with no numerical warning (the overflow is the defined outcome). RK4's end state is +inf (outward,
    the sign of x), so its tracking reward is −inf; Euler's is a finite 9·10⁸."""
    env = gym.make("safe_envs/PotentialWell-v0", integrator=integrator, initial_state=9.0)
    env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(np.array([1.0]))
    assert terminated and not truncated and info["diverged"]
    assert obs[0] > 10.0 and not math.isnan(reward)
    if integrator == "rk4":
        assert obs[0] == math.inf and reward == -math.inf


def test_falling_into_a_well_ends_the_vector_sub_env_as_the_single_env():
    venv = gym.make_vec("safe_envs/PotentialWell-v0", num_envs=2, vectorization_mode="vector_entry_point", integrator="rk4", initial_state=9.0)
    venv.reset(seed=0)
    obs, _, terminated, _, info = venv.step(np.ones((2, 1)))
    assert terminated.all() and info["diverged"].all()
    assert np.all(obs[:, 0] == math.inf)
