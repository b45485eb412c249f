"""The native kernel of the fused intersection step (wrappers/fused_float_step.py ``NativeRows``, issue 17).

The kernel must compute what the generated CPython step computes, bit for bit, and hand every case
it does not answer to that step. Compared here: the native step, the CPython fused step (built with
``SAFE_ENVS_NATIVE=0``) and the general path (``compile_step=False``) — action bytes and
``repr(info["safety"])`` on random feasible and infeasible states, for cbf, e-cbf, ff-cbf and rff-cbf
in the thesis and author profiles; the kernel's array writes against the CPython step's; inputs it
must not answer itself (non-finite, out of scale, odd shapes); closed loops. Two vehicles (one pair)
keep the compilation short (≈ 2 s a kernel, then loaded from the disk cache); the study trials of
the four-vehicle filters are marked slow (≈ 15 s a kernel when not cached).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.app.studies.base import trial_seed
from safe_envs.app.studies.intersection import _setup, simulate
from safe_envs.native import NATIVE_ENV
from tests.test_float_step import (
    _SLACK,
    AUTHOR_ENV,
    ENV_ID,
    _random_state,
    _trajectory_hash,
    filters_agree_on_random_states,
)
from wrappers import make_filter
from wrappers.filter import find_filter

pytest.importorskip("numba")

#: (id, filter, filter options, env options): the thesis-text rows and the author-code profile's rows
VARIANTS = [
    ("thesis-cbf", "cbf", {}, {}),
    ("thesis-e-cbf", "e-cbf", {}, {}),
    ("thesis-ff-cbf", "ff-cbf", {}, {}),
    ("thesis-rff-cbf", "rff-cbf", {}, {}),
    ("author-cbf", "cbf", {}, AUTHOR_ENV),
    ("author-e-cbf", "e-cbf", _SLACK, AUTHOR_ENV),
    ("author-ff-cbf", "ff-cbf", {"alpha_mode": "h0_scaled", **_SLACK}, AUTHOR_ENV),
    ("author-rff-cbf", "rff-cbf", {"relaxation": {"saturated_rate": "kept"}, **_SLACK}, AUTHOR_ENV),
]
IDS = [v[0] for v in VARIANTS]
N_VEHICLES = 2


def _env(name: str, options: dict, env_options: dict, native: bool, monkeypatch: pytest.MonkeyPatch, **extra):
    """A filtered two-vehicle env whose fused step is native from the first call (or, ``native=False``,
    built with the kernels off: its CPython step)."""
    with monkeypatch.context() as m:
        m.setenv(NATIVE_ENV, "1" if native else "0")
        env = gym.make(ENV_ID, disable_env_checker=True, n_vehicles=N_VEHICLES, **env_options, **extra.pop("env", {}))
        env = make_filter(env, name, record_timing=extra.pop("record_timing", False), **options, **extra)
        step = find_filter(env).float_step
        if native and step is not None:
            assert step.fused.go_native(), step.fused.native
        return env


@pytest.fixture(scope="module")
def triples():
    """Per variant (native env, CPython fused env, general-path env), built once for the module."""
    monkeypatch = pytest.MonkeyPatch()
    out = {}
    for key, name, options, env_options in VARIANTS:
        out[key] = (
            _env(name, options, env_options, True, monkeypatch),
            _env(name, options, env_options, False, monkeypatch),
            _env(name, options, env_options, True, monkeypatch, compile_step=False),
        )
    monkeypatch.undo()
    return out


@pytest.mark.parametrize("key", IDS)
def test_native_step_is_taken_and_the_cpython_step_without_it(triples, key):
    native, cpython, general = (find_filter(e) for e in triples[key])
    assert native.float_step.fused.native is None and native.float_step.step is native.float_step.fused.kernel.step
    fused = cpython.float_step.fused
    assert "turned off" in fused.native and fused.step is fused.python_step and cpython.float_step.step is fused.python_step
    assert not fused.go_native() and fused.kernel is None  # off when it was built: off for good
    assert general.float_step is None


def test_the_step_goes_native_after_its_first_calls(monkeypatch):
    """A new filter answers with the CPython step, then takes the native kernel at the set call count."""
    import wrappers.fused_float_step as fused_module

    monkeypatch.setattr(fused_module, "NATIVE_AFTER_CALLS", 5)
    monkeypatch.setenv(NATIVE_ENV, "1")
    env = make_filter(gym.make(ENV_ID, disable_env_checker=True, n_vehicles=N_VEHICLES), "rff-cbf", record_timing=False)
    general = find_filter(_env("rff-cbf", {}, {}, True, monkeypatch, compile_step=False))
    filt = find_filter(env)
    fused = filt.float_step.fused
    assert fused.native.startswith("not yet") and fused.kernel is None
    rng = np.random.default_rng(8)
    for call in range(12):
        x, u = _random_state(rng, N_VEHICLES), rng.uniform(-3.0, 3.0, 2 * N_VEHICLES)
        (u_a, d_a), (u_b, d_b) = filt.filter(0.0, x, u), general.filter(0.0, x, u)
        assert u_a.tobytes() == u_b.tobytes() and repr(d_a) == repr(d_b)
        assert (fused.native is None) == (call >= 4)
    assert filt.float_step.step is fused.kernel.step


def test_without_numba_the_step_is_the_cpython_step(monkeypatch):
    import safe_envs.native

    monkeypatch.setattr(safe_envs.native, "native_unavailable", lambda: "numba is not installed (test)")
    env = gym.make(ENV_ID, disable_env_checker=True, n_vehicles=N_VEHICLES)
    fused = find_filter(make_filter(env, "rff-cbf", record_timing=False)).float_step.fused
    assert fused.native == "numba is not installed (test)" and fused.step is fused.python_step
    assert not fused.go_native() and fused.kernel is None


@pytest.mark.parametrize("key", IDS)
def test_native_equals_the_cpython_step_and_the_general_path_on_random_states(triples, key):
    native, cpython, general = triples[key]
    for fast in (native, cpython):
        general_filter = find_filter(general)
        general_filter.solver.reset()  # the same warm-start history for both comparisons
        statuses = filters_agree_on_random_states(fast, general, seed=23, steps=250)
        # both branches ran: the step's own optimal answers and the failed solves handed over
        assert 0 < statuses.count("optimal") < len(statuses)


@pytest.mark.parametrize("key", IDS)
def test_kernel_writes_what_the_cpython_step_writes(triples, key):
    """A, b, q and the reported doubles of the kernel equal the CPython step's, bit for bit, on random
    states (signed zeros in the nominal too); where the kernel declines, the CPython step returns None."""
    fused = find_filter(triples[key][0]).float_step.fused
    g = fused.step.__globals__
    buffers = (g["A_flat"], g["b_buffer"], g["q_buffer"])
    workspace, out = g["workspace"], g["native_out"]
    rng = np.random.default_rng(5)
    declined = 0
    for _ in range(300):
        x, u = _random_state(rng, N_VEHICLES), rng.uniform(-12.0, 12.0, 2 * N_VEHICLES)
        u[rng.random(u.size) < 0.2] = -0.0
        if not fused.kernel.kernel(x, u, workspace):
            declined += 1
            assert fused.python_step(0.0, x, u) is None
            continue
        native = [a.tobytes() for a in buffers]
        values = out.tolist()
        result = fused.python_step(0.0, x, u)  # rewrites the same buffers, then solves
        assert [a.tobytes() for a in buffers] == native
        if isinstance(result, tuple):
            reported = [row["value"] for row in result[1]["conditions"].values()]
            assert np.array(values[: len(reported)]).tobytes() == np.array(reported).tobytes()
    assert declined == 0  # random states in the box are finite: the kernel answers them all


@pytest.mark.parametrize("key", ["thesis-rff-cbf", "author-e-cbf"])
def test_inputs_the_kernel_does_not_answer_get_the_cpython_steps_answer(triples, key):
    fused = find_filter(triples[key][0]).float_step.fused
    rng = np.random.default_rng(9)
    x, u = _random_state(rng, N_VEHICLES), rng.uniform(-3.0, 3.0, 2 * N_VEHICLES)
    # a NaN state: the CPython step's finiteness check answers None
    bad = x.copy()
    bad[3] = np.nan
    assert fused.step(0.0, bad, u) is None and fused.python_step(0.0, bad, u) is None
    # an infinite heading: CPython's math.cos refuses it, so must the native step (not answer NaN rows)
    bad[3], bad[2] = 0.1, np.inf
    for step in (fused.python_step, fused.step):
        with pytest.raises(ValueError, match="math domain error"):
            step(0.0, bad, u)
    # a nominal beyond the scale check: None (the general path's solver refuses it)
    huge = u.copy()
    huge[1] = 1e200
    assert fused.step(0.0, x, huge) is None and fused.python_step(0.0, x, huge) is None
    # a state of the wrong length: CPython's unpacking error, not a read past the array
    for step in (fused.python_step, fused.step):
        with pytest.raises(ValueError):
            step(0.0, x[:-1], u)
    # a strided (non-contiguous) state and a read-only one: the same answer as the CPython step
    wide = np.repeat(x, 2)[::2]
    frozen = x.copy()
    frozen.flags.writeable = False
    for state in (wide, frozen):
        a, b = fused.step(0.0, state, u), fused.python_step(0.0, state, u)
        assert type(a) is type(b)
        if isinstance(a, tuple):
            assert a[0].tobytes() == b[0].tobytes() and repr(a[1]) == repr(b[1])


def test_timing_on_keeps_everything_but_the_time(monkeypatch):
    native = find_filter(_env("rff-cbf", {}, {}, True, monkeypatch, record_timing=True))
    general = find_filter(_env("rff-cbf", {}, {}, True, monkeypatch, record_timing=True, compile_step=False))
    assert native.float_step.fused.native is None
    rng = np.random.default_rng(4)
    for _ in range(60):
        x, u = _random_state(rng, N_VEHICLES), rng.uniform(-12.0, 12.0, 2 * N_VEHICLES)
        (u_n, d_n), (u_g, d_g) = native.filter(0.0, x, u), general.filter(0.0, x, u)
        assert u_n.tobytes() == u_g.tobytes()
        assert isinstance(d_n["solve_time_s"], float) and d_n["solve_time_s"] > 0.0
        assert repr(dict(d_n, solve_time_s=None)) == repr(dict(d_g, solve_time_s=None))


@pytest.mark.parametrize("scenario", ["straight", "left_turn"])
@pytest.mark.parametrize("key", ["thesis-ff-cbf", "thesis-rff-cbf", "thesis-cbf"])
def test_closed_loops_are_unchanged_by_the_native_kernel(monkeypatch, scenario, key):
    _, name, options, env_options = next(v for v in VARIANTS if v[0] == key)
    seeds = [trial_seed(0, k) for k in range(2)]
    native = _env(name, options, env_options, True, monkeypatch, env={"scenario": scenario})
    general = _env(name, options, env_options, True, monkeypatch, env={"scenario": scenario}, compile_step=False)
    assert find_filter(native).float_step.fused.native is None
    assert _trajectory_hash(native, seeds) == _trajectory_hash(general, seeds)


@pytest.mark.parametrize("key", ["thesis-rff-cbf", "author-e-cbf"])
def test_native_step_on_the_c_solver_equals_the_general_path_on_daqp_model(monkeypatch, key):
    """The native step solving through DAQP's C API (wrappers/qp/daqp_native.py) against the general
    path whose solver is forced onto daqp.Model: random states (feasible and infeasible, so setups
    after failures) and a closed loop, bit for bit."""
    from wrappers.qp import daqp_native

    _, name, options, env_options = next(v for v in VARIANTS if v[0] == key)
    native = _env(name, options, env_options, True, monkeypatch)
    general = _env(name, options, env_options, True, monkeypatch, compile_step=False)
    seeds = [trial_seed(0, 0)]
    model_solver = find_filter(general).solver.daqp

    def model_setup(n: int, k: int):  # this solver's setups take daqp.Model; the native filter's do not
        model_solver.native = "forced daqp.Model (test)"
        return None

    monkeypatch.setattr(model_solver, "_c_state", model_setup)
    model_solver.reset()
    statuses = filters_agree_on_random_states(native, general, seed=41, steps=200)
    assert model_solver.native == "forced daqp.Model (test)" and not isinstance(model_solver._model, daqp_native.DaqpState)
    assert 0 < statuses.count("optimal") < len(statuses)
    assert find_filter(native).float_step.fused.native is None
    assert _trajectory_hash(native, seeds) == _trajectory_hash(general, seeds)
    assert find_filter(native).solver.daqp.native is None


def _native_row(key: dict, filter_options: dict, env_overrides: dict, agent: dict | None, roles: dict) -> None:
    """Make the study row's (cached) filter native from its first call, as a long run would be."""
    env = _setup(key["scenario"], key["cbf"], env_overrides, filter_options, agent, roles)[0]
    fused = find_filter(env).float_step.fused
    assert fused.go_native(), fused.native


@pytest.mark.slow
def test_four_vehicle_study_trials_are_unchanged_by_the_native_kernel():
    """Study trials of both profiles (the four-vehicle kernels: ≈ 15 s each to compile when not cached)."""
    thesis = {"scenario": "left_turn", "cbf": "rff-cbf", "trial": 1, "seed": trial_seed(0, 1)}
    common = dict(env_overrides={}, stop_on_infeasible=False, roles={})
    _native_row(thesis, {}, {}, None, {})
    native = simulate(thesis, filter_options={}, record=True, **common)
    general = simulate(thesis, filter_options={"rff-cbf": {"compile_step": False}}, record=True, **common)
    assert native["series"]["states"].tobytes() == general["series"]["states"].tobytes()
    native.pop("series"), general.pop("series")
    assert native == general
    author = {"scenario": "straight", "cbf": "e-cbf", "trial": 0, "seed": trial_seed(0, 0)}
    common = dict(
        env_overrides={**AUTHOR_ENV, "reject_predicted_collisions": False}, stop_on_infeasible=True,
        agent={"name": "ailon-fxts", "first_T": 0.1}, roles={"zero_target": [3]}, redraw_on_first_qp_failure=True,
    )
    _native_row(author, {"e-cbf": _SLACK}, common["env_overrides"], common["agent"], common["roles"])
    native = simulate(author, filter_options={"e-cbf": _SLACK}, record=True, **common)
    general = simulate(author, filter_options={"e-cbf": {**_SLACK, "compile_step": False}}, record=True, **common)
    assert native["series"]["states"].tobytes() == general["series"]["states"].tobytes()
    native.pop("series"), general.pop("series")
    assert native == general


def test_a_copy_has_its_own_native_step(triples):
    """A deep copy regenerates its step (the filter's __setstate__): its own buffers, the same kernel."""
    import copy

    env = triples["thesis-rff-cbf"][0]
    clone = copy.deepcopy(env)
    filt, twin = find_filter(env), find_filter(clone)
    assert twin.float_step.fused.go_native()
    assert twin.float_step.fused.step.__globals__["workspace"] is not filt.float_step.fused.step.__globals__["workspace"]
    filt.solver.reset()
    twin.solver.reset()
    rng = np.random.default_rng(2)
    for _ in range(20):
        x, u = _random_state(rng, N_VEHICLES), rng.uniform(-12.0, 12.0, 2 * N_VEHICLES)
        (u_a, d_a), (u_b, d_b) = filt.filter(0.0, x, u), twin.filter(0.0, x, u)
        assert u_a.tobytes() == u_b.tobytes() and repr(d_a) == repr(d_b)
