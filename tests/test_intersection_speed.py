"""The fused float step (wrappers/fused_float_step.py) of the intersection filters: taken where it
applies, equal to the general path bit for bit, and declined where it does not apply.

tests/test_float_step.py compares the float step (now fused for every intersection row) with the
general path on random states, closed loops and study trials; this file covers the variants that
file does not (the e-cbf of the thesis profile, the cbf of the author profile, the constant
relaxation of the rovers, all controls free, timing on), the generated drift against the model's,
and the configurations the generator refuses.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.app.studies.base import trial_seed
from safe_envs.app.studies.intersection import simulate
from safe_envs.expressions import SourceBuilder
from safe_envs.native import NATIVE_ENV
from tests.test_float_step import _SLACK, AUTHOR_ENV, ENV_ID, _pair, _random_state, filters_agree_on_random_states
from wrappers import make_filter
from wrappers.cbf.base import StepContext
from wrappers.filter import find_filter
from wrappers.fused_float_step import BicycleRowSource, numpy_trig_is_libm

VARIANTS = [
    ("e-cbf", {}, {}),
    ("cbf", {}, AUTHOR_ENV),
    ("ff-cbf", _SLACK, AUTHOR_ENV),  # slacked rows with the thesis α
    ("rff-cbf", {"relaxation": {"mode": "constant", "gain": 0.5}}, {}),
    ("rff-cbf", {"free_controls": None}, {}),  # ω decided too: no fixed controls in the drift
    ("ff-cbf", {"solver": "daqp"}, {}),
]


@pytest.fixture(autouse=True)
def _cpython_fused_step(monkeypatch):
    """This file checks the CPython fused step (the reference) with the native kernel off: that kernel is
    tests/test_intersection_native.py's, on small vehicle counts (a four-vehicle kernel takes ≈ 15 s
    to compile when not cached)."""
    monkeypatch.setenv(NATIVE_ENV, "0")


def test_numpy_trigonometry_is_the_c_librarys_here():
    # the fused step's f uses math's cos/sin/tan; it is taken only where they equal numpy's
    assert numpy_trig_is_libm()


@pytest.mark.parametrize("name,options,env_options", VARIANTS)
def test_fused_step_equals_the_general_path(name, options, env_options):
    fast_env, general_env = _pair(name, options, **env_options)
    fast = find_filter(fast_env)
    assert fast.float_step is not None and fast.float_step.fused is not None
    statuses = filters_agree_on_random_states(fast_env, general_env, seed=11, steps=150)
    assert 0 < statuses.count("optimal") < len(statuses)  # both the fused answer and the hand-over ran


@pytest.mark.parametrize("options", [{}, {"free_controls": None}])
def test_generated_drift_is_the_step_contexts(options):
    """f + g_fixed·u_fixed as generated equals StepContext's numpy drift bit for bit (signs of zeros too)."""
    env = make_filter(gym.make(ENV_ID, disable_env_checker=True), "rff-cbf", record_timing=False, **options)
    filt = find_filter(env)
    layout = filt.layout
    src = SourceBuilder()
    gen = BicycleRowSource(src, layout)
    gen.begin()
    src.add(f"return [{', '.join(gen.drift())}]")
    drift = src.compile(src.function("drift(t, x, u_nominal)"), "drift", "<drift>")
    rng = np.random.default_rng(3)
    for _ in range(300):
        x, u = _random_state(rng, 4), rng.uniform(-3.0, 3.0, 8)
        u[rng.random(8) < 0.2] = -0.0
        expected = StepContext.from_plan(layout.spec, 0.0, x, u, 0.01, layout.split).f
        assert np.array(drift(0.0, x, u)).tobytes() == expected.tobytes()


def test_timing_on_keeps_everything_but_the_time():
    fast_env, general_env = _pair("rff-cbf", {}, record_timing=True)
    fast, general = find_filter(fast_env), find_filter(general_env)
    assert fast.float_step.fused is not None
    fast_env.reset(seed=1)
    general_env.reset(seed=1)
    rng = np.random.default_rng(5)
    for _ in range(60):
        x, u_nom = _random_state(rng, 4), rng.uniform(-12.0, 12.0, 8)
        (u_f, d_f), (u_g, d_g) = fast.filter(0.0, x, u_nom), general.filter(0.0, x, u_nom)
        assert u_f.tobytes() == u_g.tobytes()
        assert isinstance(d_f["solve_time_s"], float) and d_f["solve_time_s"] > 0.0
        assert repr(dict(d_f, solve_time_s=None)) == repr(dict(d_g, solve_time_s=None))


@pytest.mark.parametrize(
    "name,options",
    [("rff-cbf", {"prediction": "turning"}), ("ff-cbf", {"alpha": "cubic:10"}), ("e-cbf", {"speed_alpha": "cubic:10"})],
)
def test_fused_step_is_declined_where_it_has_no_source(name, options):
    env = make_filter(gym.make(ENV_ID, disable_env_checker=True), name, record_timing=False, **options)
    step = find_filter(env).float_step
    assert step is not None and step.fused is None


def test_author_profile_trials_with_both_vehicle4_roles_equal_the_general_path():
    """Both QP roles at once (zero target and non-communicating): three filter calls per step."""
    cfg = {**AUTHOR_ENV, "reject_predicted_collisions": False}
    agent = {"name": "ailon-fxts", "first_T": 0.1}
    key = {"scenario": "left_turn", "cbf": "e-cbf", "trial": 2, "seed": trial_seed(0, 2)}
    common = dict(env_overrides=cfg, stop_on_infeasible=True, agent=agent, roles={"zero_target": [3], "non_communicating": [3]}, redraw_on_first_qp_failure=True)
    fast = simulate(key, filter_options={"e-cbf": _SLACK}, record=True, **common)
    general = simulate(key, filter_options={"e-cbf": {**_SLACK, "compile_step": False}}, record=True, **common)
    assert fast["series"]["states"].tobytes() == general["series"]["states"].tobytes()
    fast.pop("series"), general.pop("series")
    assert fast == general
