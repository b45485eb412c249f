"""The compiled step's native kernels (wrappers/compiled_step.py, NativeStep) against the CPython step.

The native step must return what the generated CPython step returns, bit for bit: the same action
bytes and the same ``info["safety"]`` (every float's repr, every array's bytes), and for a QP it
cannot certify the same hand-over (QP arrays, rows, DAQP status); on random feasible and infeasible
states and along closed loops (the persistent DAQP model's warm start, moving estimates). It must
also agree with the general path (``compile_step=False``) as the CPython step does, and be optional
(``SAFE_ENVS_NATIVE=0``, numba missing, ``native=False``: the CPython step). Both forms are checked:
the one-call kernel that solves through DAQP's C API (the default), and the two-call kernels around
a ``daqp.Model`` (where the C path is unavailable); and the CPython step's solve through the C API
against the same step on a ``daqp.Model``.
Kernels compile once per process (and load from the disk cache in later ones): the fixtures are
module-scoped, and each configuration is built once.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from safe_envs.native import NATIVE_ENV
from wrappers import compiled_step, make_filter
from wrappers.compiled_step import NATIVE_MIN_OPERATIONS, CompiledFilterStep, UncertifiedStep
from wrappers.qp import daqp_native

pytest.importorskip("numba")

HIGHWAY = "safe_envs/HighwayMerge-v0"
QUADROTOR = "safe_envs/QuadrotorLemniscate-v0"
STG = "safe_envs/ShootTheGap-v0"
WELL = "safe_envs/PotentialWell-v0"

# (env id, env options, filter, filter options, state spread around the initial state): the spread
# gives feasible and infeasible QPs on every case; the highway with 3 vehicles (4 rows, the same row
# source as the study's 10), so that its kernel compiles in seconds on a cold cache
CASES = {
    "highway-cbf": (HIGHWAY, {"n_vehicles": 3}, "cbf", {}, 1.5),
    "quadrotor-robust-cbf": (QUADROTOR, {}, "robust-cbf", {}, 1.5),
    "quadrotor-sp-cbf": (QUADROTOR, {}, "sp-cbf", {}, 1.5),
    "stg-bla": (STG, {}, "bla", {}, 2.5),
    "stg-zha": (STG, {}, "zha", {}, 2.5),  # γ(t, x) with sqrt and powers, a step-floats call without arguments
    "well-cbf": (WELL, {}, "cbf", {}, 2.5),
    # u_x fixed to its bounded nominal value (u_safe mixes the minimizer and the bounded nominal), θ̂ ≠ 0
    "stg-cbf-fixed-ux": (STG, {}, "cbf", {"free_controls": [1], "nominal_theta": [-1.0, 1.0]}, 2.5),
}


def _filter(env_id: str, env_options: dict, name: str, options: dict, native: bool | None):
    """A filter whose compiled step is built with ``native`` (True: the kernel whenever there is one);
    made with compile_step=False first, so that no default step (and kernel) is built before it."""
    env = make_filter(gym.make(env_id, disable_env_checker=True, **env_options), name, compile_step=False, **options)
    qp = env.plan.qp
    compiled = CompiledFilterStep.build_or_reason(env.layout, env.conditions, qp.solver, dict(qp.solver_options), env.record_timing, native)
    env.compiled_step = None if isinstance(compiled, str) else compiled
    return env


@pytest.fixture(scope="module")
def filters():
    """{case: (native filter, CPython-step filter, general filter)}, built once for the module; the
    compiled steps solve through DAQP's C API, the native one in its one-call kernel."""
    out = {}
    for case, (env_id, env_options, name, options, _) in CASES.items():
        native, python = _filter(env_id, env_options, name, options, True), _filter(env_id, env_options, name, options, False)
        assert native.compiled_step.native is not None, native.compiled_step.native_reason
        assert native.compiled_step.native.one_call and python.compiled_step.c_path is None
        assert python.compiled_step.native is None and python.compiled_step.step == python.compiled_step.python_step
        general = make_filter(gym.make(env_id, disable_env_checker=True, **env_options), name, compile_step=False, **options)
        out[case] = (native, python, general)
    return out


MODEL_CASES = ("highway-cbf", "quadrotor-robust-cbf", "stg-zha", "stg-cbf-fixed-ux")


@pytest.fixture(scope="module")
def model_filters():
    """{case: (two-call native filter, CPython-step filter)} whose compiled steps solve with a
    ``daqp.Model`` (the C path made unavailable while they are built)."""
    out = {}
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(daqp_native, "unavailable", lambda: "unavailable (test)")
        for case in MODEL_CASES:
            env_id, env_options, name, options, _ = CASES[case]
            native, python = _filter(env_id, env_options, name, options, True), _filter(env_id, env_options, name, options, False)
            assert native.compiled_step.c_path == "unavailable (test)" and not native.compiled_step.native.one_call
            out[case] = (native, python)
    return out


def _kernel_source(native) -> str:
    """The kernel holding the rows: the one-call ``step``, or ``rows``."""
    return native.sources.get("step") or native.sources["rows"]


def _canonical(value):
    """Every float by its repr (exact, signed zeros and NaN included), every array by dtype, shape and bytes."""
    if isinstance(value, np.ndarray):
        return ("array", value.dtype.str, value.shape, value.tobytes())
    if isinstance(value, dict):
        return {key: _canonical(v) for key, v in value.items() if key != "solve_time_s"}
    if isinstance(value, (list, tuple)):
        return type(value)(_canonical(v) for v in value)
    return repr(value)


def _assert_identical(out, ref) -> str:
    """The native step's outcome equals the CPython step's bit for bit; returns its kind."""
    assert type(out) is type(ref)
    if out is None:
        return "general"
    if isinstance(out, UncertifiedStep):
        assert _canonical(list(out.qp)) == _canonical(list(ref.qp))
        for got, want in zip(out.parts, ref.parts, strict=True):
            assert got.labels == want.labels
            for field in ("A_u", "A_z", "b", "values"):
                assert _canonical(getattr(got, field)) == _canonical(getattr(want, field)), field
        assert (out.solution.status, out.solution.message, out.solution.x) == (ref.solution.status, ref.solution.message, ref.solution.x)
        return out.solution.status
    (u, info), (u_ref, info_ref) = out, ref
    assert _canonical(u) == _canonical(u_ref)
    assert _canonical(info) == _canonical(info_ref)
    return "optimal"


def _random_inputs(env, spread: float, rng, count: int):
    base = env.unwrapped
    x0 = np.asarray(base.state, dtype=float)
    bounds = base.safety_spec.input_bounds
    lo = np.where(np.isfinite(bounds.lower), bounds.lower, -1.0)
    hi = np.where(np.isfinite(bounds.upper), bounds.upper, 1.0)
    for _ in range(count):
        yield float(rng.uniform(0.0, 3.0)), x0 + spread * rng.uniform(-1.0, 1.0, x0.shape), rng.uniform(1.5 * lo, 1.5 * hi)
    yield 0.0, np.full_like(x0, math.nan), np.zeros_like(lo)  # non-finite data: both return None


@pytest.mark.parametrize("case", list(CASES))
def test_native_step_equals_the_cpython_step_on_random_states(case, filters, rng):
    native, python, _ = filters[case]
    spread = CASES[case][-1]
    native.reset(seed=0)
    python.reset(seed=0)
    kinds = set()
    for t, x, u_nom in _random_inputs(native, spread, rng, 250):
        kinds.add(_assert_identical(native.compiled_step.step(t, x, u_nom), python.compiled_step.step(t, x, u_nom)))
        # the whole filter too: a handed-over QP through the general path's fallback
        out, ref = native.filter(t, x, u_nom), python.filter(t, x, u_nom)
        _assert_identical(out, ref)
    assert {"optimal", "general"} <= kinds and kinds & {"infeasible", "error"}, kinds


def _assert_same_steps_on_random_states(first, second, case: str, rng, count: int) -> None:
    """Two filters' compiled steps give the same outcome bit for bit on random states of ``case``,
    among them optimal, uncertified and non-finite ones."""
    first.reset(seed=0)
    second.reset(seed=0)
    kinds = set()
    for t, x, u_nom in _random_inputs(first, CASES[case][-1], rng, count):
        kinds.add(_assert_identical(first.compiled_step.step(t, x, u_nom), second.compiled_step.step(t, x, u_nom)))
    assert {"optimal", "general"} <= kinds and kinds & {"infeasible", "error"}, kinds


def _assert_same_closed_loops(first, second, rng, steps: int) -> None:
    """Two episodes of random actions: the same observations, terminations and ``info["safety"]``."""
    for episode in range(2):
        first.reset(seed=episode)
        second.reset(seed=episode)
        for _ in range(steps):
            action = rng.uniform(first.action_space.low, first.action_space.high)
            a, b = first.step(action), second.step(action)
            assert _canonical(a[0]) == _canonical(b[0])
            assert _canonical(a[4]["safety"]) == _canonical(b[4]["safety"])
            assert (a[2], a[3]) == (b[2], b[3])
            if a[2] or a[3]:
                break


@pytest.mark.parametrize("case", MODEL_CASES)
def test_two_call_native_step_equals_the_cpython_step_on_daqp_model(case, model_filters, rng):
    native, python = model_filters[case]
    _assert_same_steps_on_random_states(native, python, case, rng, 150)


@pytest.mark.parametrize("case", MODEL_CASES)
def test_the_c_path_solves_as_daqp_model(case, filters, model_filters, rng):
    """The compiled step's solve through DAQP's C API (setup, then update(f=, A=, blower=) with its
    mask 30) against ``daqp.Model`` making those calls: the same outcome bit for bit, on random states
    (setups after failures) and along closed loops (the warm start)."""
    on_c, on_model = filters[case][1], model_filters[case][1]
    _assert_same_steps_on_random_states(on_c, on_model, case, rng, 150)
    _assert_same_closed_loops(on_c, on_model, rng, 60)


def test_the_one_call_kernel_times_its_solve(filters):
    """solve_time_s is the solve's time on perf_counter's clock: a positive float below the step's."""
    from time import perf_counter

    native = filters["quadrotor-robust-cbf"][0]
    native.reset(seed=0)
    x = np.asarray(native.unwrapped.state, dtype=float)
    start = perf_counter()
    out = native.compiled_step.step(0.0, x, np.zeros(4))
    elapsed = perf_counter() - start
    solve_time = out[1]["solve_time_s"]
    assert type(solve_time) is float and 0.0 < solve_time < elapsed


def _assert_close_to_general(out, ref):
    """What tests/test_compiled_step.py asserts of the CPython step against the general path (the
    residuals relative to their size too: far-off random states give rows of 1e5)."""
    (u, diag), (u_ref, diag_ref) = out, ref
    np.testing.assert_allclose(u, u_ref, atol=1e-7)
    for key in ("status", "fallback", "intervened"):
        assert diag[key] == diag_ref[key], key
    assert diag["conditions"].keys() == diag_ref["conditions"].keys()
    for label, row in diag["conditions"].items():
        ref_row = diag_ref["conditions"][label]
        assert row["value"] == pytest.approx(ref_row["value"], rel=1e-12, abs=1e-12, nan_ok=True)
        assert row["residual"] == pytest.approx(ref_row["residual"], rel=1e-9, abs=1e-6)
        assert row["slack"] == (None if ref_row["slack"] is None else pytest.approx(ref_row["slack"], rel=1e-9, abs=1e-9))


@pytest.mark.parametrize("case", list(CASES))
def test_native_step_agrees_with_the_general_path(case, filters, rng):
    native, _, general = filters[case]
    native.reset(seed=0)
    general.reset(seed=0)
    for t, x, u_nom in _random_inputs(native, CASES[case][-1], rng, 120):
        _assert_close_to_general(native.filter(t, x, u_nom), general.filter(t, x, u_nom))


@pytest.mark.parametrize("case", list(CASES))
def test_native_closed_loop_is_bit_identical(case, filters, rng):
    """Consecutive similar QPs (the DAQP warm start), estimators and stateful conditions that move
    every step: the same states, actions and diagnostics on every step of two episodes."""
    native, python, _ = filters[case]
    _assert_same_closed_loops(native, python, rng, 80)


def test_the_highway_kernel_reads_the_sensed_traffic_from_python(filters):
    """The raw sensed traffic comes from one Python call before the kernel, as an array the kernel reads
    in place; the kernel holds every row (the prediction, two tanh per vehicle), and the study's
    10-vehicle step is over the default threshold."""
    native = filters["highway-cbf"][0].compiled_step.native
    kernel = _kernel_source(native)
    assert "sensed_traffic_native_array(t)" in native.driver_source and "sensed" not in kernel
    assert kernel.startswith("def step(t, data, work, state, sense0, z, x, u_nominal, in0):")
    assert "pack_inputs" not in native.driver_source and "tolist" not in native.driver_source.split("step_kernel(")[0]
    assert kernel.count("math.tanh(") == 6 and native.operations >= NATIVE_MIN_OPERATIONS
    ten = make_filter(gym.make(HIGHWAY, disable_env_checker=True), "cbf", compile_step=False)
    qp = ten.plan.qp
    step = CompiledFilterStep.build_or_reason(ten.layout, ten.conditions, qp.solver, dict(qp.solver_options), False, native=False)
    assert step.source.count("math.tanh(") == 20 and len(step._labels) == 11


def test_a_call_on_a_computed_value_keeps_the_cpython_step(monkeypatch):
    """A row that calls a Python object on a value it computes (here the RA-CBF's h(I_L) (5.13) written
    as a call of the condition's level_value(B), as before it had its source on the level table): no
    kernel, and the reason names it."""
    from wrappers.cbf.stochastic import RiskAwareLevel

    def as_a_call(self, b, code):
        return code.once(("ra-cbf-level", id(self.condition)), f"{code.bind('level_value', self.condition.level_value)}({b})")

    monkeypatch.setattr(RiskAwareLevel, "expression", as_a_call)
    env = _filter(HIGHWAY, {"n_vehicles": 3}, "ra-cbf", {}, True)
    step = env.compiled_step
    assert step.native is None and step.step == step.python_step
    assert step.native_reason.startswith("level_value is called on values the step computes")


def test_a_small_step_gets_the_one_call_kernel_and_keeps_the_cpython_step_on_daqp_model(monkeypatch):
    """The potential well's two rows are a few dozen operations: the one-call kernel still pays (it
    saves daqp.Model's Python layer), the two-call kernels do not (below the threshold)."""
    env = _filter(WELL, {}, "cbf", {}, None)
    assert env.compiled_step.native is not None and env.compiled_step.native.one_call
    assert env.compiled_step.native.operations < NATIVE_MIN_OPERATIONS
    monkeypatch.setattr(daqp_native, "unavailable", lambda: "unavailable (test)")
    env = _filter(WELL, {}, "cbf", {}, None)
    assert env.compiled_step.native is None
    assert f"< {NATIVE_MIN_OPERATIONS}" in env.compiled_step.native_reason


def test_native_false_and_the_closed_form_keep_the_cpython_step():
    assert _filter(HIGHWAY, {}, "cbf", {}, False).compiled_step.native_reason == "turned off (native=False)"
    one_row = _filter(STG, {}, "cbf", {"constraints": ["obstacle_1"], "relaxation": None, "clf": None, "nominal_theta": [-1.0, 1.0]}, True)
    assert one_row.compiled_step.native is None and one_row.compiled_step.native_reason.startswith("closed form")


def test_turned_off_by_the_environment(monkeypatch):
    monkeypatch.setenv(NATIVE_ENV, "0")
    env = _filter(QUADROTOR, {}, "robust-cbf", {}, True)
    assert env.compiled_step.native is None and env.compiled_step.step == env.compiled_step.python_step
    assert "turned off" in env.compiled_step.native_reason
    env.reset(seed=0)
    assert env.step(np.zeros(4))[4]["safety"]["status"] in ("optimal", "infeasible")


def test_without_numba_the_cpython_step_runs(monkeypatch):
    """compile_kernel's reason (here: numba missing) becomes the step's native_reason."""
    monkeypatch.setattr(compiled_step, "compile_kernel", lambda *a: "numba is not installed (test)")
    env = _filter(QUADROTOR, {}, "robust-cbf", {}, True)
    assert env.compiled_step.native is None and env.compiled_step.native_reason == "numba is not installed (test)"


def test_where_cpython_raises_the_native_step_hands_over_to_the_general_path(filters):
    """math.cos(inf) raises in CPython; the kernel computes NaN, fails its finiteness check and returns
    None, so the filter's general path decides (module docstring of NativeStep)."""
    native, python, _ = filters["highway-cbf"]
    native.reset(seed=0)
    x = np.asarray(native.unwrapped.state, dtype=float).copy()
    x[2] = math.inf
    with pytest.raises(ValueError):
        python.compiled_step.python_step(0.0, x, np.zeros(2))
    assert native.compiled_step.step(0.0, x, np.zeros(2)) is None


@pytest.mark.parametrize("case", ["highway-cbf", "stg-bla", "quadrotor-robust-cbf"])
def test_arrays_the_kernel_cannot_take_go_to_the_cpython_step(case, filters, rng):
    """The kernel reads x and u_nominal in place; a strided view, another dtype, another length or a
    0-d array is handed to the CPython step, so the outcome (result, or exception and message) is its."""
    native, python, _ = filters[case]
    native.reset(seed=0)
    python.reset(seed=0)
    x0 = np.asarray(native.unwrapped.state, dtype=float)
    u0 = np.zeros(native.unwrapped.safety_spec.model.control_dim)
    wide = np.repeat(x0, 2)
    odd = [
        (wide[::2], u0),  # the same floats, not contiguous
        (x0, np.repeat(u0, 2)[::2]),
        (np.round(x0).astype(int), u0),  # integers
        (x0[:-1], u0),  # too short
        (np.append(x0, 1.0), u0),  # too long
        (x0, np.append(u0, 0.0)),
        (np.asarray(1.0), u0),  # 0-d
        (x0.astype(np.float32), u0),
    ]

    def outcome(step, x, u):
        try:
            return step(0.5, x, u)
        except Exception as raised:  # noqa: BLE001 — the exception is what is compared
            return (type(raised), str(raised))

    for x, u in odd:
        got, want = outcome(native.compiled_step.step, x, u), outcome(python.compiled_step.python_step, x, u)
        if isinstance(want, tuple) and len(want) == 2 and isinstance(want[0], type):
            assert got == want
        else:
            _assert_identical(got, want)
